"""The repository stands alone (issue 23, item 4): no file points at notes a clone does not have.

The project was written beside reading notes, a design card and measurement notes that
are not part of it; what it depends on from them is in docs/ in its own words
(docs/thesis-reading.md, docs/zenoh.md, docs/containers.md, docs/architecture.md). Every
tracked file (and every new one not ignored) is searched for a path or a name of those
notes, or a path of the machine it was written on.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from .conftest import ROOT

#: what a clone from the web cannot follow
OUTSIDE = [
    r"\.\./shared", r"seed/(ERRATA|thesis)", "ERRATA", "ZENOH_NOTES", r"CONTAINERS\.md", "PARCELS_NOTES",
    r"(?<![\w/])DESIGN\.md", r"(?<![\w/])STYLE\.md", "/" + "work/",
]
PATTERN = re.compile("|".join(f"(?:{p})" for p in OUTSIDE))


def _files(root: Path) -> list[Path]:
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                                capture_output=True, check=True, timeout=60).stdout.decode().split("\0")
        return [root / f for f in listed if f and (root / f).is_file()]
    except (OSError, subprocess.SubprocessError):
        return [p for p in root.rglob("*") if p.is_file() and not {".git", ".venv", "runs"} & set(p.parts)]


def outside_references(root: Path) -> list[str]:
    """``path:line: text`` for every line of a text file under ``root`` that points outside it."""
    found = []
    for path in _files(root):
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue  # a figure, a binary
        for n, line in enumerate(text.splitlines(), 1):
            if PATTERN.search(line):
                found.append(f"{path.relative_to(root)}:{n}: {line.strip()[:120]}")
    return found


def test_nothing_points_outside_the_repository() -> None:
    here = f"{Path(__file__).resolve().relative_to(ROOT)}:"  # (this file names them, to look for them)
    found = [f for f in outside_references(ROOT) if not f.startswith(here)]
    assert found == [], "references a clone cannot follow (write it into docs/ instead):\n" + "\n".join(found)


def test_the_search_finds_each_kind(tmp_path: Path) -> None:
    """The check itself: each kind of reference, in a file of a tree, is found; docs' own names are not."""
    # (assembled from pieces, so that this file does not itself read as such a reference)
    up, errata, work = "." + "./" + "shared", "ERR" + "ATA", "/" + "work/"
    bad = [f"see {up}/seed/thesis.txt", f"({errata} note 3)", "ZENOH_" + "NOTES.md says", "CONTAINERS" + ".md",
           "DESIGN" + ".md, step 4", "STYLE" + ".md rule 8", f"{work}main/README.md", f"seed/{errata}.md"]
    good = ["docs/thesis-reading.md, note 3", "docs/zenoh.md, fact 13", "docs/containers.md", "docs/architecture.md"]
    (tmp_path / "a.md").write_text("\n".join(bad + good) + "\n", encoding="utf-8")
    (tmp_path / "b.png").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe ERRATA")
    found = outside_references(tmp_path)
    assert [f.split(": ", 1)[1] for f in found] == bad
