"""The world's range-gated radio relay (docs/architecture.md: every agent-to-agent byte goes through it).

A frame transmitted by i at true time t reaches j only if both are surfaced at that
instant and |x_i - x_j| <= range (thesis section 3.1.2), and, once a latency has
passed, j is still surfaced. Options in the spirit of MOOS-IvP's uFldNodeComms:
per-frame loss (seeded, keyed by (seed, src, tx index, dst)), latency, bitrate
(adds 8*len/bitrate seconds), maximum frame length, minimum interval between one
sender's frames, scenario-driven outages of one agent's radio (``radio.outages``:
frames from or to it dropped over a true-time interval, ``dropped_outage``), and a
radio that fades with distance inside the range (``radio.model``, world/fading.py:
delivered when a uniform keyed by (seed, sender, tx index, receiver) is below p(d),
else ``dropped_fading``). Every (frame, candidate receiver) pair ends in
exactly one counter, so the counters add up.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Iterable, Mapping

import numpy as np

from auvfleet.protocol.scenario import Radio

from .fading import delivery_probability, fades, fading_uniform
from .rng import keyed_rng

__all__ = ["RadioCounters", "Relay", "Geometry"]


@dataclass
class RadioCounters:
    frames_tx: int = 0
    bytes_tx: int = 0
    attempts: int = 0  # (frame, candidate receiver) pairs
    frames_rx: int = 0
    bytes_rx: int = 0
    dropped_range: int = 0
    dropped_loss: int = 0
    dropped_submerged: int = 0
    dropped_length: int = 0
    dropped_rate: int = 0
    dropped_dead: int = 0
    in_flight: int = 0
    rx_filtered: int = 0  # of frames_rx: dropped by the receiver's own filter (Listen), no step
    dropped_outage: int = 0  # sender or receiver in a scenario outage (radio.outages)
    dropped_fading: int = 0  # within range, lost to a fading radio (radio.model, world/fading.py)

    def outcomes(self) -> int:
        return (
            self.frames_rx + self.dropped_range + self.dropped_loss + self.dropped_submerged
            + self.dropped_length + self.dropped_rate + self.dropped_dead + self.in_flight + self.dropped_outage
            + self.dropped_fading
        )

    def to_dict(self, *, outages: bool = True, fading: bool = True) -> dict[str, int]:
        """Every counter; ``dropped_outage`` only when the scenario has outages, ``dropped_fading`` only with a
        fading radio (records without either keep their keys)."""
        d = asdict(self)
        if not outages:
            del d["dropped_outage"]
        if not fading:
            del d["dropped_fading"]
        return d


@dataclass(frozen=True)
class Geometry:
    """Who is where at one instant: agent ids, positions, surfaced and live masks (aligned)."""

    ids: np.ndarray  # (M,) int
    index: Mapping[int, int]
    positions: np.ndarray  # (M, 2)
    surfaced: np.ndarray  # (M,) bool
    live: np.ndarray  # (M,) bool

    @classmethod
    def build(cls, ids: Iterable[int], positions: Mapping[int, np.ndarray], surfaced: set[int], live: set[int]) -> "Geometry":
        ids_list = list(ids)
        return cls(
            ids=np.asarray(ids_list, dtype=np.int64),
            index={i: n for n, i in enumerate(ids_list)},
            positions=np.asarray([positions[i] for i in ids_list], dtype=float).reshape(-1, 2),
            surfaced=np.asarray([i in surfaced for i in ids_list], dtype=bool),
            live=np.asarray([i in live for i in ids_list], dtype=bool),
        )


class Relay:
    def __init__(self, radio: Radio, *, seed: int) -> None:
        self.radio = radio
        self.seed = seed
        self.counters = RadioCounters()
        self._last_tx: dict[int, float] = {}
        self._tx_index: dict[int, int] = {}
        self._reach_geometry: Geometry | None = None  # the geometry _reach_cache is of
        self._reach_cache: dict[tuple[int, int | None], tuple] = {}
        self._reach_base: tuple = ()  # of that geometry: live, surfaced (lists), their counts, live & surfaced
        self._fading = fades(radio)
        self._p_cache: dict[int, dict[int, float]] = {}  # of _reach_geometry: sender -> {j: p(|x_j - x_src|)}

    def transmit(self, *, t: float, src: int, dst: int | None, data: bytes, geometry: Geometry) -> list[tuple[int, float]]:
        """Decide who hears a frame; return (receiver, true delivery time) pairs.

        Vectorised over the candidate receivers: one frame costs O(M) array work, done
        once per (geometry, sender, destination) (:meth:`_reach`): every other frame of
        that instant from that sender costs a few counter updates.
        """
        c = self.counters
        n = len(data)
        c.frames_tx += 1
        c.bytes_tx += n
        idx = self._tx_index.get(src, 0)
        self._tx_index[src] = idx + 1
        radio = self.radio
        attempts, dead, live, src_up, submerged, rest, near, dropped_range, receivers = self._reach(geometry, src, dst)
        c.attempts += attempts
        last = self._last_tx.get(src)
        too_soon = radio.min_interval > 0 and last is not None and t - last < radio.min_interval
        if not too_soon:
            self._last_tx[src] = t
        c.dropped_dead += dead
        if radio.max_frame_bytes and n > radio.max_frame_bytes:
            c.dropped_length += live
            return []
        if too_soon:
            c.dropped_rate += live
            return []
        if not src_up:
            c.dropped_submerged += live
            return []
        c.dropped_submerged += submerged
        if radio.outages:
            g = geometry
            out_now = self._out(t, g)
            cut = rest & out_now if not out_now[g.index[src]] else rest
            c.dropped_outage += int(cut.sum())
            rest = rest & ~cut
            dropped_range = int((rest & ~near).sum())
            receivers = g.ids[rest & near].tolist()
        c.dropped_range += dropped_range
        if self._fading and receivers:
            receivers = self._fade(geometry, src, idx, receivers)
        latency = radio.latency + (8.0 * n / radio.bitrate if radio.bitrate > 0 else 0.0)
        out: list[tuple[int, float]] = []
        for j in receivers:
            if radio.loss > 0 and keyed_rng(self.seed, "loss", src, idx, j).random() < radio.loss:
                c.dropped_loss += 1
                continue
            c.in_flight += 1
            out.append((j, t + latency))
        return out

    def _reach(self, g: Geometry, src: int, dst: int | None) -> tuple:
        """Who a frame from src (to dst, or None: everyone) can reach in geometry g, before time-dependent cuts.

        (attempts, dead, live, src surfaced, submerged, rest, near, dropped by range,
        receivers): the candidate receivers, those dead, those live, whether the sender
        is surfaced, live candidates submerged, the mask of those left (live and
        surfaced), the mask of agents within range of src (|x_j - x_src| <= range),
        those of the rest out of range and the ids of those within it. A geometry is
        never changed once built (the world builds a new one when someone moves), so
        this is kept until the next geometry.
        """
        if g is not self._reach_geometry:
            self._reach_geometry = g
            self._reach_cache = {}
            self._p_cache = {}
            up = g.live & g.surfaced
            self._reach_base = (g.live.tolist(), g.surfaced.tolist(), int(g.live.sum()),
                                int((g.live & ~g.surfaced).sum()), int(up.sum()), up)
        key = (src, dst)
        hit = self._reach_cache.get(key)
        if hit is None:
            live_l, surf_l, n_live, n_live_sub, n_up, up = self._reach_base
            s = g.index[src]
            if dst is None:  # everyone but the sender
                attempts = len(live_l) - 1
                live = n_live - live_l[s]
                submerged = n_live_sub - (live_l[s] and not surf_l[s])
                rest = up.copy()
                rest[s] = False
                n_rest = n_up - up[s]
            else:
                j = g.index[dst]
                attempts = 1
                live = int(live_l[j])
                submerged = int(live_l[j] and not surf_l[j])
                rest = np.zeros(len(live_l), dtype=bool)
                rest[j] = n_rest = live_l[j] and surf_l[j]
            d = g.positions - g.positions[s]
            near = np.hypot(d[:, 0], d[:, 1]) <= self.radio.range
            receivers = g.ids[rest & near].tolist()
            hit = (attempts, attempts - live, live, surf_l[s], submerged, rest, near,
                   int(n_rest) - len(receivers), receivers)
            self._reach_cache[key] = hit
        return hit

    def _fade(self, g: Geometry, src: int, idx: int, receivers: list[int]) -> list[int]:
        """The receivers (all within range) a fading radio delivers this frame to; count the others.

        Receiver j hears the frame when u = fading_uniform(seed, src, tx index, j) is
        below p(|x_j - x_src|) (world/fading.py); no draw depends on the order of events
        or on who else is in range, and none is made where p is 1 or 0 (the outcome is
        certain). (transmit has called _reach for this geometry, which keeps _p_cache to it.)
        """
        p = self._p_cache.get(src)
        if p is None:
            p = self._p_cache[src] = {}
        index, seed = g.index, self.seed
        new = [j for j in receivers if j not in p]
        if new:  # p(d) of the receivers not seen yet from src in this geometry, in one array call
            rows = [index[j] for j in new]
            d = g.positions[rows] - g.positions[index[src]]
            p.update(zip(new, delivery_probability(self.radio, np.hypot(d[:, 0], d[:, 1])).tolist()))
        kept = []
        for j in receivers:
            pj = p[j]
            if pj >= 1.0 or (pj > 0.0 and fading_uniform(seed, src, idx, j) < pj):  # (u is in [0, 1))
                kept.append(j)
        self.counters.dropped_fading += len(receivers) - len(kept)
        return kept

    def _out(self, t: float, g: Geometry) -> np.ndarray:
        """(M,) bool: whose radio is out at true time t (radio.outages)."""
        out = np.zeros(len(g.ids), dtype=bool)
        for o in self.radio.outages:
            if o.start <= t <= o.end and o.agent in g.index:
                out[g.index[o.agent]] = True
        return out

    def delivered(self, n_bytes: int) -> None:
        self.counters.in_flight -= 1
        self.counters.frames_rx += 1
        self.counters.bytes_rx += n_bytes

    def filtered(self) -> None:
        """A delivered frame the receiver said it does not listen to."""
        self.counters.rx_filtered += 1

    def dropped_at_delivery(self, *, dead: bool) -> None:
        self.counters.in_flight -= 1
        if dead:
            self.counters.dropped_dead += 1
        else:
            self.counters.dropped_submerged += 1
