"""The order of events within one virtual instant of the world's queue (world/core.py).

The queue holds (t, priority, seq, kind, agent, payload): at one instant radio events
(deliveries, surfacings, re-admissions) come first, then timers, in increasing
``patience`` (priority ``PRIO_TIMER + patience``), each group after the radio the
groups before it caused; ``seq`` keeps the order they were queued in.
"""

from __future__ import annotations

__all__ = ["PRIO_RADIO", "PRIO_TIMER"]

PRIO_RADIO = 0
PRIO_TIMER = 1
