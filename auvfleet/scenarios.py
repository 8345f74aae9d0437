"""``auvfleet.load_scenario``: a scenario from a file, a shipped example's name, a dict or TOML text."""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from auvfleet.protocol.scenario import Scenario, ScenarioError, parse_scenario
from auvfleet.protocol.scenario import load_scenario as _load_file

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["load_scenario"]


def _is_file(text: str) -> bool:
    try:
        return Path(text).is_file()
    except (OSError, ValueError):  # too long a name, a NUL in it: not a file's
        return False


def _looks_like_toml(text: str) -> bool:
    """TOML text, not a path or a name: it has a line break, or an ``=`` and names no file."""
    return "\n" in text or ("=" in text and not _is_file(text))


def _shipped(name: str) -> Path:
    """The file of a shipped example (``"example3"``), or FileNotFoundError naming what was tried."""
    try:
        from auvfleet.shipped import resolve
    except ImportError:
        raise FileNotFoundError(
            f"scenario {name!r}: no such file, and this auvfleet ships no examples to look the name up in"
        ) from None
    return resolve(name)


def load_scenario(source: str | os.PathLike[str] | Mapping[str, Any] | Scenario) -> Scenario:
    """A validated scenario (:class:`auvfleet.protocol.scenario.Scenario`) from wherever it is.

    Parameters
    ----------
    source : str, path, dict or Scenario
        A TOML file (``"examples/example3.toml"``, a :class:`pathlib.Path`); the name of
        an example shipped with auvfleet (``"example3"``); the scenario's TOML text
        (a string holding a line break or an ``=``); the scenario as a dict (parsed
        TOML: ``{"name": ..., "mission": {...}, "agents": [...]}``); or a Scenario,
        returned as it is.

    Returns
    -------
    Scenario
        Frozen and validated; :meth:`~auvfleet.protocol.scenario.Scenario.with_overrides`
        makes a changed copy.

    Raises
    ------
    ScenarioError
        The file, text or dict is not a valid scenario: names the source, the field
        and why (a ``ValueError``).
    FileNotFoundError
        A string that is no file and no shipped example's name.
    TypeError
        ``source`` is none of these.
    """
    if isinstance(source, Scenario):
        return source
    if isinstance(source, Mapping):
        return parse_scenario(dict(source), source="<dict>")
    if isinstance(source, os.PathLike):
        return _load_file(Path(source))
    if not isinstance(source, str):
        raise TypeError(f"load_scenario: expected a path, a name, TOML text or a dict, got {type(source).__name__}")
    if _looks_like_toml(source):
        try:
            data = tomllib.loads(source)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"<TOML text>: not valid TOML: {exc}") from None
        return parse_scenario(data, source="<TOML text>")
    path = Path(source) if _is_file(source) else _shipped(source)
    return _load_file(path)
