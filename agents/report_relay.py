"""The report relay: a follower's side of section 4.3 (a part of the agent core).

Each follower sends its own mean disturbances (eq. 4.3) towards the leader and passes
on what agents farther from the leader send: up the report tree (a parent forwards its
children's frames unopened) or flooded down the hop gradient (each (origin, round)
once per stop, never one the leader's receipt names). One frame per stop: it waits
for its report children (or the end of the instant, the ``flush`` timer) before
sending. Built for one role; a change of leader builds it anew.
"""

from __future__ import annotations

from auvfleet.protocol.codec import encode
from auvfleet.protocol.messages import CancelTimer, ReportFrame, SetTimer, Tx
from auvfleet.protocol.reports import NO_RECEIPT, Receipt, Reports

from .role import Role

__all__ = ["ReportRelay"]


class ReportRelay:
    """What a follower holds of the reports on their way to the leader, and when it sends them."""

    def __init__(self, role: Role, *, acked: Receipt = NO_RECEIPT) -> None:
        self.role = role
        self.acked = acked  # the leader's last receipt: what it names is not re-sent
        self.relayed: set[int] = set()  # keys (Reports.key_list) of the reports relayed since the last fix
        self._outbox = Reports.empty()  # reports to transmit (see flush)
        self._outbox_keys: set[int] = set()  # their keys
        self._carried: list[bytes] = []  # children's report frames to forward (tree)
        self.awaiting: set[int] = set()  # report children not yet heard from at this stop
        self._flushed = True
        self._flush_pending = False  # a "flush" timer is set and has not fired

    def at_stop(self, my_reports: Reports, *, t: float) -> list:
        """A new stop: this agent's history goes out once its report children are heard."""
        self.relayed = set()
        self.queue(my_reports)
        self.awaiting = set(self.role.report_children)
        self._flushed = False
        if not self.awaiting:
            return []
        # end of this instant, after the deeper agents gave up waiting
        self._flush_pending = True
        return [SetTimer(at=t, tag="flush", patience=self.role.report_patience)]

    def on_report(self, frame: ReportFrame, raw: bytes, *, me: int, k: int) -> bool:
        """Take a report frame heard; False when it is not this agent's to pass on (left out)."""
        if self.role.reports_on_tree:
            if frame.src not in self.role.report_children:
                # not a child in the tree of the leader it follows (it follows another one,
                # issue 12): forwarding it could send frames round a cycle of two trees
                return False
            # forward the child's frame unopened (decoded once, by the leader)
            self._carried.append(raw)
            self.awaiting.discard(frame.src)
            return True
        # flooded: relay each (origin, round) once per stop, and never one already queued
        # or acknowledged (one pass over the frame's rows)
        entries = frame.entries
        fresh = entries.not_in(self.relayed, self._outbox_keys, skip_origin=me, receipt=self.acked)
        if fresh:
            self.relayed.update(fresh.key_list())
            self._enqueue(fresh)
        if self.awaiting:  # the origins of this round's rows (a key is round << 32 | origin)
            self.awaiting.difference_update([key & 0xFFFFFFFF for key in entries.key_list() if key >> 32 == k])
        return True

    def on_flush_timer(self) -> None:
        """The instant's radio is quiet: children still missing will not report now."""
        self.awaiting.clear()
        self._flush_pending = False

    def end_of_step(self, *, me: int) -> list:
        """What leaves at the end of a step: the report frame once due, and the flush timer's cancel.

        Reports go out as one frame per stop: once the reports of the agents it waits
        for (its report children) are in, or at the end of the instant if some never
        come; anything heard after that is relayed at once. So a round costs about one
        report frame per agent, however deep the formation.
        """
        actions: list = []
        if (self._outbox or self._carried) and (self._flushed or not self.awaiting):
            # (the outbox holds each key once: only the leader's receipt can leave rows out)
            outbox = self._outbox.not_in(set(), receipt=self.acked) if self.acked else self._outbox
            actions.extend(self._send(me, outbox, self._carried))
            self._outbox = Reports.empty()
            self._outbox_keys = set()
            self._carried = []
            self._flushed = True
        if self._flush_pending and not self.awaiting:
            # every report child was heard: no need to be woken at the end of the instant
            actions.append(CancelTimer(tag="flush"))
            self._flush_pending = False
        return actions

    def queue(self, entries: Reports) -> None:
        """Relay or send these reports (flooded, or to the tree parent) at the end of the step."""
        new = entries.not_in(self._outbox_keys)
        if new:
            self._enqueue(new)

    def send_now(self, entries: Reports) -> None:
        """Queue these and send them at the end of this step, without waiting (a leader that stepped down)."""
        self.queue(entries)
        self._flushed = True

    def _enqueue(self, new: Reports) -> None:
        """Append reports known not to be queued yet (their keys kept for the next look-up)."""
        self._outbox_keys.update(new.key_list())
        self._outbox = self._outbox + new

    def _send(self, me: int, entries: Reports, carried: list[bytes]) -> list:
        if not entries and not carried:
            return []
        data = encode(ReportFrame(src=me, entries=entries, carried=carried or []))
        if self.role.reports_on_tree:
            return [Tx(dst=self.role.report_parent, data=data)] if self.role.report_parent is not None else []
        return [Tx(dst=None, data=data)]
