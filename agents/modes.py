"""An agent's modes (agents/core.py's TRANSITIONS says which events each takes)."""

from __future__ import annotations

import enum

__all__ = ["Mode"]


class Mode(enum.Enum):
    INIT = "init"
    LISTENING = "listening"
    HOLDING = "holding"
    DIVING = "diving"
    ARRIVED = "arrived"
    STOPPED = "stopped"
