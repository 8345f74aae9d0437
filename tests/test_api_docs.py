"""Every code example of docs/api.md runs (issue 23, item 3): its ```python blocks in order, in one namespace,
in an empty temporary folder (the examples by their shipped names)."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "api.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.S | re.M)


def test_the_extraction_finds_every_block() -> None:
    text = DOC.read_text(encoding="utf-8")
    assert len(python_blocks(text)) == text.count("```python") >= 8


def test_every_example_of_api_md_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)  # (an empty folder: the examples are loaded by their shipped names)
    namespace: dict = {"__name__": "api_md"}
    for n, block in enumerate(python_blocks(DOC.read_text(encoding="utf-8")), 1):
        try:
            exec(compile(block, f"docs/api.md block {n}", "exec"), namespace)  # noqa: S102 - the doc's own code
        except Exception as exc:  # pragma: no cover - (the failure says which block)
            pytest.fail(f"docs/api.md block {n} failed: {type(exc).__name__}: {exc}\n{block}")
    said = capsys.readouterr().out
    assert "example3 10.0 m, 5 agents" in said and "leader (100.0, 0.0)" in said
    assert "mission.epsilon: Input should be greater than 0" in said  # the error example names the field
    assert "12 rows" in said
    assert (tmp_path / "example3.png").stat().st_size > 10_000 and (tmp_path / "sweep.png").stat().st_size > 10_000
    assert (tmp_path / "runs" / "example3" / "summary.json").exists()
    assert (tmp_path / "runs" / "example3-zenoh" / "world.log").exists()
