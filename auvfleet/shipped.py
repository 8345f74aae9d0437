"""The scenarios that ship inside the package: the thesis's examples and a 25-agent grid.

They are the repository's ``examples/*.toml``, installed as the package
``auvfleet.examples`` (pyproject's package-dir), so an installed wheel runs
``auvfleet run example3`` with no checkout. Every command that takes a SCENARIO takes
a file path or one of these names (:func:`resolve`).
"""

from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["ShippedExists", "copy_examples", "describe", "names", "path_of", "resolve"]

#: the package that holds the shipped TOML files
PACKAGE = "auvfleet.examples"


class ShippedExists(FileExistsError):
    """``copy_examples`` would overwrite a file (``overwrite`` not given)."""


def _folder() -> Path:
    # an installed (unzipped) package or the checkout: a real folder on disk
    return Path(str(resources.files(PACKAGE)))


def names() -> list[str]:
    """The shipped scenarios' names (file stems), sorted: ``["example1", ..., "grid25"]``."""
    return sorted(p.stem for p in _folder().glob("*.toml"))


def path_of(name: str) -> Path:
    """The file of the shipped scenario ``name`` (``"example3"`` or ``"example3.toml"``).

    Raises
    ------
    FileNotFoundError
        No shipped scenario has that name; the message lists the names there are.
    """
    stem = name[:-5] if name.endswith(".toml") else name
    if stem in names():
        return _folder() / f"{stem}.toml"
    raise FileNotFoundError(f"{name}: no shipped scenario of that name (shipped: {', '.join(names())})")


def resolve(spec: str | Path) -> Path:
    """The scenario file a SCENARIO argument names.

    An existing path is itself; a bare name (no folder in it) such as ``example3`` or
    ``example3.toml`` is the shipped file of that name.

    Raises
    ------
    FileNotFoundError
        Neither a file nor a shipped name; the message names the shipped choices.
    """
    text = str(spec)
    path = Path(spec)
    if text and path.exists():
        return path
    if path.name == text and text not in ("", ".", ".."):
        try:
            return path_of(text)
        except FileNotFoundError:
            pass
    raise FileNotFoundError(
        f"{text}: no such scenario file, and no shipped scenario of that name (shipped: {', '.join(names())}; "
        "auvfleet examples lists them)"
    )


def describe() -> dict[str, str]:
    """Each shipped scenario's name -> its ``description`` (one line)."""
    found = {}
    for name in names():
        data = tomllib.loads((_folder() / f"{name}.toml").read_text(encoding="utf-8"))
        found[name] = " ".join(str(data.get("description", "")).split())
    return found


def copy_examples(directory: Path, *, overwrite: bool = False) -> list[Path]:
    """Write every shipped scenario, and the field files they use, into ``directory`` (created if missing).

    Returns the files written.

    Raises
    ------
    ShippedExists
        A file of that name is there already and ``overwrite`` is false; nothing is written.
    NotADirectoryError
        ``directory`` exists and is not a folder.
    """
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise NotADirectoryError(f"{directory}: not a directory")
    # the scenarios and the data files they name (a current field's NetCDF file, beside them)
    files = [f"{name}.toml" for name in names()] + sorted(p.name for p in _folder().glob("*.nc"))
    targets = [(directory / name, _folder() / name) for name in files]
    there = [str(t) for t, _ in targets if t.exists()]
    if there and not overwrite:
        raise ShippedExists(f"{there[0]}: exists (and {len(there) - 1} more); --overwrite replaces them"
                            if len(there) > 1 else f"{there[0]}: exists; --overwrite replaces it")
    directory.mkdir(parents=True, exist_ok=True)
    for target, source in targets:
        target.write_bytes(source.read_bytes())
    return [t for t, _ in targets]
