"""The world's own outages: freezes (SIGSTOP, a debugger's breakpoint, a paused machine), and its link.

While the world process is stopped, nobody answers its agents: their sessions' leases
(1 s, protocol.transport) expire, they close their links, and when the world runs
again it sees every agent's liveliness token vanish at once. Those agents are not dead:
each waits (``auvfleet agent --rejoin-grace``, 10 s) for the world's token, and Zenoh
reconnects it a moment later. :class:`FreezeWatch` notices the world's freeze by a
heartbeat thread (a gap in its beats), so that the shell holds the token losses that
follow for :data:`HOLD_S` instead of counting the agents dead: an agent whose token
comes back in time goes on as if nothing had happened (its outstanding step is re-sent
and answered); one that does not is counted dead then, noticed when its token went.
"""

from __future__ import annotations

import threading
import time

__all__ = ["BEAT_S", "GAP_S", "HOLD_S", "FreezeWatch", "LINK_HOLD_S", "LINK_BACK_S", "LINK_SETTLE_S", "LinkHold"]

#: the heartbeat's period
BEAT_S = 0.05
#: a gap between two beats longer than this is a freeze (the agents' lease is 1 s)
GAP_S = 0.5
#: how long after a freeze a lost token may come back before its agent is counted dead
HOLD_S = 5.0


class FreezeWatch:
    """A daemon thread that beats every :data:`BEAT_S` and notes each gap longer than :data:`GAP_S`."""

    def __init__(self, *, hold_s: float = HOLD_S, start: bool = True) -> None:
        self.hold_s = hold_s
        #: (wall clock when the world ran again, seconds it was frozen), in order
        self.freezes: list[tuple[float, float]] = []
        self._last = time.monotonic()
        self._until = float("-inf")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="freeze-watch", daemon=True)
        if start:  # (tests beat it by hand)
            self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(BEAT_S):
            self._beat(time.monotonic())

    def _beat(self, now: float) -> None:
        gap, self._last = now - self._last, now
        if gap > GAP_S:
            self.freezes.append((time.time(), gap))
            self._until = now + self.hold_s

    def recent(self, now: float | None = None) -> bool:
        """Is the world just out of a freeze (within the hold), or in one its heartbeat has not seen yet?"""
        now = time.monotonic() if now is None else now
        return now < self._until or now - self._last > GAP_S

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)


#: how long a world whose own link to its router is down holds its agents' lost tokens
#: (as long as an agent waits for the world's: ``auvfleet agent --rejoin-grace``)
LINK_HOLD_S = 10.0
#: once the link is back, how long a held token may take to come back with it
LINK_BACK_S = 2.0
#: how long a client world waits before a lost token counts: the first tokens to go with
#: its own link can go before the session's list of routers is empty (seen: one in five runs)
LINK_SETTLE_S = 0.25


class LinkHold:
    """A client world's own link to its router: down, so its agents' lost tokens are held.

    A world that is a client of its fleet's router (``--router launcher``, several hosts,
    docker-compose) sees every agent's token vanish when its own link to that router goes
    (a cut, a router restarting): the agents are not dead, they wait for the world's
    token. Every token lost waits :attr:`settle_s` before it counts; the shell tells
    :meth:`went` once its session has no router; the losses are then held, as after a
    freeze, until the link is back
    (:meth:`poll`, which returns the outage to record) and :data:`LINK_BACK_S` after, for
    at most :data:`LINK_HOLD_S` from the link's loss.
    """

    def __init__(self, *, hold_s: float = LINK_HOLD_S, back_s: float = LINK_BACK_S,
                 settle_s: float = LINK_SETTLE_S) -> None:
        self.hold_s, self.back_s, self.settle_s = hold_s, back_s, settle_s
        self.down_since: float | None = None  # monotonic clock: the first token lost with the link
        self._back_at: float | None = None

    def went(self, now: float) -> bool:
        """A token went while the link is down: hold it. True the first time for this outage."""
        first = self.down_since is None
        if first:
            self.down_since, self._back_at = now, None
        return first

    def poll(self, now: float, *, linked: bool) -> float | None:
        """The link's state now; returns the outage's length (s) the first time it is seen back."""
        if self.down_since is None or not linked or self._back_at is not None:
            return None
        self._back_at = now
        return now - self.down_since

    def holding(self, now: float) -> bool:
        """Are lost tokens still held (the link down, or just back, within the hold)?"""
        if self.down_since is None:
            return False
        if now - self.down_since >= self.hold_s:
            return False
        return self._back_at is None or now - self._back_at < self.back_s

    def clear(self) -> None:
        """The held losses are settled: the next loss is a new outage."""
        self.down_since = self._back_at = None
