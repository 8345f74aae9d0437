"""What each key accepts: payload size limits per message kind, checked before decoding.

An input larger than its kind's limit is refused where it arrives (the Zenoh callback
looks at the payload's length before copying it) and counted by key and reason in the
run record (``rejections``), so no payload, however large, is decoded, queued or
copied into Python. The limits scale with the fleet: a step or ack grows with the
number of agents (flooded report frames carry about 32 bytes per agent a round), and
the largest measured at 200 agents was a 19 KB step and an 8 KB ack (bench grid,
broadcast), so ``64 KiB + 1 KiB x agents`` leaves a margin of more than 3x.

Zenoh itself refuses any message above :data:`TRANSPORT_MAX_MESSAGE` on every link
(``transport/link/rx/max_message_size``; its default is 1 GiB), so that a 50 MB put
is never reassembled in memory at all.
"""

from __future__ import annotations

__all__ = [
    "PROGRESS_MAX_BYTES",
    "TRANSPORT_MAX_MESSAGE",
    "INBOX_MAX_ITEMS",
    "message_max_bytes",
]

#: a Progress message is a handful of numbers (about 60 bytes encoded), and the last one why the run aborted
PROGRESS_MAX_BYTES = 4096

#: every Zenoh session refuses messages above this size at the link (bytes)
TRANSPORT_MAX_MESSAGE = 16 * 1024 * 1024

#: a shell's inbox holds at most this many unread inputs; beyond, new ones are dropped
#: and counted (a flood cannot grow a process's memory without bound; a dropped step or
#: ack is re-sent by the world's re-send timer like one lost on the way)
INBOX_MAX_ITEMS = 50_000


def message_max_bytes(n_agents: int) -> int:
    """The largest Step or Ack accepted in a fleet of ``n_agents``: 64 KiB + 1 KiB per agent."""
    return 65536 + 1024 * max(1, int(n_agents))
