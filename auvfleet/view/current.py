"""The page's current field: a ``--field`` grid as given, or the scenario's own field (``GET /field?t=T``).

Where the journal's header says ``current.model = "field"``, the field is read once
(:func:`auvfleet.current_grid.grid_for_header`, in the viewer's own process) and
sampled over the mission's box at the world time the page asks (its current time,
rounded by the page), else at the mission's mid time. Until the header has come (a
live fleet), or when the scenario has no field, or the file cannot be read here, the
answer is null (the reason is logged once).
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from .source import JournalLines

__all__ = ["PageField"]

log = logging.getLogger("auvfleet.view")


class PageField:
    """What ``/field`` answers: ``given`` (a checked ``--field`` grid) or the journal's scenario's field."""

    def __init__(self, journal: JournalLines, given: dict[str, Any] | None = None) -> None:
        self.journal = journal
        self.given = given
        self.error: str | None = None
        self._grid: Any = None
        self._tried = False
        self._lock = threading.Lock()

    def _header(self) -> dict[str, Any] | None:
        import json

        first = self.journal.since(0, 1)
        if not first:
            return None
        entry = json.loads(first[0])
        return entry if entry.get("kind") == "header" else None

    def grid(self, t: float | None = None) -> dict[str, Any] | None:
        """The grid to draw at world time ``t`` (None: the mission's mid time), or None (blocking: reads the file once)."""
        if self.given is not None:
            return self.given
        with self._lock:
            if not self._tried:
                header = self._header()
                if header is None:
                    return None  # (asked again once the header is in)
                self._tried = True
                from auvfleet.current_grid import grid_for_header

                try:
                    self._grid = grid_for_header(header)
                except (ValueError, OSError) as exc:
                    self.error = str(exc)
                    log.warning("view: the scenario's current field is not drawn: %s", exc)
            if self._grid is None:
                return None
            return self._grid.at(t)
