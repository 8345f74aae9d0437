"""The leader's part of the agent core: its estimator, and the waypoint frames it issues.

Only the agent that leads holds one (the scenario's leader from the start, a successor
from its takeover, issue 12). It folds every report that reaches it into the fleet's
estimate (:class:`agents.fleet_estimate.FleetEstimate`, section 4.3) and stamps its
waypoint frames with its receipt, and, with leadership succession on, with the
estimate itself so that a successor carries it on.
"""

from __future__ import annotations

from typing import Callable

from auvfleet.protocol.codec import DecodeError, decode_frame, encode
from auvfleet.protocol.messages import ReportFrame, Tx, WaypointFrame
from auvfleet.protocol.reports import Reports

from .config import AgentConfig
from .dissemination import Flooding, TreeDissemination
from .fleet_estimate import FleetEstimate
from .planner import Plan
from .role import Role

__all__ = ["Leading"]


def _vec(v) -> tuple[float, float]:
    return (float(v[0]), float(v[1]))


class Leading:
    """The leader's estimator and frame issuer, for one role (this agent leading)."""

    def __init__(
        self, cfg: AgentConfig, role: Role, *, fleet: tuple[int, ...], reject: Callable[[str], None],
        estimate: FleetEstimate | None = None,
    ) -> None:
        self.cfg = cfg
        self.role = role
        self.fleet = fleet  # the bit order of the receipts (sorted ids)
        self.estimate = estimate if estimate is not None else FleetEstimate()
        self._reject = reject

    def frames(self, plan: Plan, *, k: int, scheme: Flooding | TreeDissemination) -> tuple[Tx, ...]:
        """The waypoint frames of plan, with the receipt (and estimate) as they stand now."""
        cfg = self.cfg
        if len(cfg.ids) == 1:
            return ()
        me = cfg.agent_id
        # the receipt: which reports of the last report_history rounds the leader holds
        rounds = range(max(1, k - cfg.report_history + 1), k + 1)
        est = self.estimate.estimate if cfg.succession_on else None  # carried on by a successor (issue 12)
        frame = WaypointFrame(
            src=me, origin=me, basis=me, round=plan.round, w=_vec(plan.waypoint),
            arrival=plan.arrival, final=plan.final,
            acked_to=k, acked=self.estimate.receipt(self.fleet, rounds),
            est_n=None if est is None else est.n,
            est_mu=None if est is None else _vec(est.mu),
            est_sigma=None if est is None else (_vec(est.sigma[0]), _vec(est.sigma[1])),
        )
        if est is not None and cfg.max_frame_bytes and len(encode(frame)) > cfg.max_frame_bytes:
            # the estimate rides along only within the modem's frame budget: the waypoint comes first
            frame = frame.model_copy(update={"est_n": None, "est_mu": None, "est_sigma": None})
        return scheme.send(frame)

    def on_report(self, frame: ReportFrame) -> None:
        self.estimate.ingest(self._unpack_carried(frame))

    def ingest(self, entries: Reports) -> None:
        """Fold new reports into the estimate, each (origin, round) once (section 4.3)."""
        self.estimate.ingest(entries)

    def _unpack_carried(self, frame: ReportFrame, depth: int = 0) -> Reports:
        """All entries of a report frame and of the frames it carries.

        A carried frame must come from a child of the frame's sender in the tree; anything
        else is rejected (and counted), not folded into the estimate.
        """
        entries = frame.entries
        if depth > len(self.cfg.ids):
            self._reject(f"report frames nested deeper than the formation (from {frame.src})")
            return entries
        for blob in frame.carried:
            try:
                inner = decode_frame(blob)
            except DecodeError as exc:
                self._reject(f"carried frame from {frame.src}: {exc}")
                continue
            if inner.kind != "report" or self.role.tree_parent.get(inner.src) != frame.src:
                self._reject(f"frame carried by {frame.src} is not a report of one of its children")
                continue
            entries = entries + self._unpack_carried(inner, depth + 1)
        return entries
