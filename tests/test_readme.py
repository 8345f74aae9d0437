"""The README's sample output is today's (issue 23, item 4): the same command, run now, prints it.

The README shows what ``auvfleet run example3`` printed, over Zenoh processes. This
runs that command (in a temporary folder, where its ``runs/`` goes) and compares the
two on everything deterministic: the title, every cell of the summary table but the
process ids, the outcome, radio and estimate lines; the timing line only in its shape
(its numbers are wall-clock). The README's table of columns names every column.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from .conftest import ROOT

README = ROOT / "README.md"
BORDER = re.compile(r"^[\s━┏┳┓┡╇┩└┴┘─┃│]*$")


def _sample() -> tuple[str, list[str]]:
    """The README's command (``auvfleet ...``) and the lines of the output it shows."""
    text = README.read_text(encoding="utf-8")
    m = re.search(r"One real output: `(auvfleet [^`]+)`.*?```\n(.*?)```", text, re.S)
    assert m, "README.md: no 'One real output: `auvfleet ...`' with a code block after it"
    return m.group(1), m.group(2).splitlines()


def _normalised(lines: list[str]) -> list[object]:
    """The output's deterministic content: table rows as cells (pid masked), other lines stripped."""
    rows: list[object] = []
    pid_col = None
    for line in lines:
        if not line.strip() or BORDER.match(line):
            continue
        if line.lstrip().startswith(("┃", "│")):
            cells = [c.strip() for c in re.split(r"[┃│]", line.strip())[1:-1]]
            if pid_col is None and "pid" in cells:
                pid_col = cells.index("pid")
            elif pid_col is not None:
                cells[pid_col] = "PID" if cells[pid_col].isdigit() else cells[pid_col]
            rows.append(cells)
        elif line.startswith("wall "):
            rows.append(re.sub(r"\d+(\.\d+)?", "#", line.strip()))
        else:
            rows.append(line.strip())
    return rows


def test_the_readme_sample_is_what_the_command_prints_today(tmp_path: Path) -> None:
    command, shown = _sample()
    args = command.split()[1:]
    res = subprocess.run([sys.executable, "-m", "auvfleet.cli", *args], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    printed = res.stdout.splitlines()
    assert _normalised(printed) == _normalised(shown), (
        f"README.md's sample of `{command}` is not today's; it prints now:\n{res.stdout}"
    )


def test_the_readme_explains_every_column() -> None:
    _, shown = _sample()
    header = next(cells for cells in _normalised(shown) if isinstance(cells, list))
    text = README.read_text(encoding="utf-8")
    table = text[text.index("| column | what |"):]
    table = table[: table.index("\n\n")]
    explained = " ".join(re.findall(r"^\| ([^|]*(?:\\\|[^|]*)*) \|", table, re.M)).replace("\\|", "|")
    for col in header:
        assert f"`{col}`" in explained or col in ("agent", "role"), f"README.md does not explain the column {col!r}"


def test_the_comparison_can_fail() -> None:
    """A changed number, a changed status, a missing row: each is a difference; another pid is not."""
    _, shown = _sample()
    base = _normalised(shown)
    row = next(i for i, line in enumerate(shown) if line.startswith("│     1 │"))
    assert _normalised([*shown[:row], re.sub(r"\b\d{3,7}\b", "99999", shown[row], count=1), *shown[row + 1:]]) == base
    for changed in (shown[row].replace("arrived", "missed "), re.sub(r"(\d)\.(\d\d) │\s*$", r"\1.9\2 │", shown[row])):
        assert changed != shown[row]
        assert _normalised([*shown[:row], changed, *shown[row + 1:]]) != base
    assert _normalised(shown[:row] + shown[row + 1:]) != base
