"""examples/thesis.ipynb (issue 23, item 3): stored without outputs, and it runs, top to bottom, in a kernel of
this interpreter (nbclient), from the examples folder, drawing its figures.

The kernel is this test's own Python (``sys.executable -m ipykernel_launcher``), named in a kernelspec the test
writes into a folder of its own put first on JUPYTER_PATH: whatever "python3" kernel a machine has registered
elsewhere, the notebook runs in the virtualenv under test (CI's fresh one).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "examples" / "thesis.ipynb"
KERNEL = "auvfleet-test"


def test_the_notebook_is_stored_without_outputs() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert len(code) >= 6
    dirty = [n for n, c in enumerate(code) if c.outputs or c.execution_count is not None]
    assert dirty == [], f"code cells {dirty} hold outputs: clear them (jupyter nbconvert --clear-output)"


@pytest.fixture
def kernel(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    spec = tmp_path / "jupyter" / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "auvfleet under test", "language": "python",
    }))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    monkeypatch.setenv("JUPYTER_RUNTIME_DIR", str(tmp_path / "runtime"))  # (its connection file: not in $HOME)
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    return KERNEL


def test_the_notebook_runs(kernel: str) -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    before = sorted(p.name for p in NOTEBOOK.parent.iterdir())
    NotebookClient(nb, kernel_name=kernel, timeout=600, resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "\n".join(o.get("text", "") + o.get("data", {}).get("text/plain", "") for o in outputs)
    assert "<Record example3 seed 1 h1 broadcast inproc: complete, 5 agents>" in text
    assert "mission.epsilon" in text and "missed_agents" in text  # the sweep's table
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 3  # the formation and disturbance, the controls, the sweep
    sweep_cell = next(c for c in nb.cells if c.cell_type == "code" and "auvfleet.sweep(" in c.source)
    widgets = [o for o in sweep_cell.outputs if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert len(widgets) == 1  # the sweep's progress bar, a widget in the notebook
    assert not [o for o in sweep_cell.outputs if o.output_type == "stream" and "Warning" in o.text]
    assert sorted(p.name for p in NOTEBOOK.parent.iterdir()) == before  # it wrote nothing beside itself
