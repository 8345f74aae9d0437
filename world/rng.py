"""Keyed randomness: every draw is keyed by (seed, stream, agent, interval, ...).

Changing the order of events cannot change a draw, and h1 and h2
runs with one seed see the very same disturbance (docs/thesis-reading.md,
note 7).
"""

from __future__ import annotations

import zlib

from numpy.random import Generator, SeedSequence, default_rng  # at import, not at the mission's first draw

__all__ = ["keyed_rng", "STREAMS"]

STREAMS = {"current": 1, "gps": 2, "tau": 3, "loss": 4}


def keyed_rng(seed: int, stream: str, *keys: int) -> Generator:
    """A fresh generator determined only by (seed, stream, keys)."""
    code = STREAMS.get(stream)
    if code is None:
        code = zlib.crc32(stream.encode()) | (1 << 31)
    entropy = [int(seed) & 0xFFFFFFFFFFFFFFFF, code, *[int(k) & 0xFFFFFFFFFFFFFFFF for k in keys]]
    return default_rng(SeedSequence(entropy))
