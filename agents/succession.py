"""Leadership succession (scenario ``[leadership]``, issue 12): who leads when the leader goes silent.

Ranks are the succession order (rank 0 the scenario's leader). After ``takeover_rounds``
rounds without a waypoint a follower follows the next agent in rank after the leader it
followed, and takes over when that is itself; the higher rank leads: a leader that hears
a higher-ranked one steps down, and a lower-ranked claimant gets this round's waypoint
once a round. A part of :class:`agents.core.AgentCore` (it holds the state; this is its
behaviour on those rules).
"""

from __future__ import annotations

from auvfleet.protocol.codec import encode
from auvfleet.protocol.messages import Lead, Tx, WaypointFrame

from .fleet_estimate import FleetEstimate
from .role import Role

__all__ = ["Succession"]


class Succession:
    """AgentCore's leadership rules: takeover, stepping down, answering a claimant."""

    def _claimant(self) -> bool:
        """A successor leading: the waypoints of a higher-ranked leader would make it step down."""
        return self.role.is_leader and self.cfg.succession_on and self.cfg.rank(self.cfg.agent_id) > 0

    def _succession_timeout(self) -> list | None:
        """Another round without a waypoint: after takeover_rounds, follow the next in rank.

        The leader this agent follows is taken to be gone (it knows only what its radio
        told it); it follows the next agent of the succession order, and takes over
        when that is itself. Returns the actions of a takeover, else None.
        """
        cfg = self.cfg
        self.silent_rounds += 1
        if self.silent_rounds < cfg.takeover_rounds:
            return None
        old = self.role.leader_id
        nxt = cfg.rank(old) + 1
        if nxt >= len(cfg.succession):
            return None  # nobody left to follow after it: on alone
        self.silent_rounds = 0
        new = cfg.succession[nxt]
        if new != cfg.agent_id:
            self._set_role(new)
            self.log.append(f"no waypoint from a{old} for {cfg.takeover_rounds} rounds at stop {self.k}: following a{new}")
            return None
        reason = f"takeover: no waypoint from a{old} for {cfg.takeover_rounds} rounds"
        self.log.append(f"{reason} (stop {self.k}, t={self.t:.3f})")
        frame = self._last_waypoint
        carried = None
        if frame is not None and frame.est_n is not None and frame.est_mu is not None and frame.est_sigma is not None:
            carried = FleetEstimate.resume(
                n=frame.est_n, mu=frame.est_mu, sigma=frame.est_sigma,
                fleet=self._fleet, acked_to=frame.acked_to, acked=frame.acked,
            )
        self._set_role(cfg.agent_id, estimate=carried)
        assert self.leading is not None
        self.leading.ingest(self.my_reports)  # its own reports, which it kept
        self.alone = False
        actions: list = [Lead(k=self.k, leader=cfg.agent_id, reason=reason)]
        plan = self._leader_plan()
        if plan is None:
            return actions + self._finish("stopped")
        return actions + self._adopt(plan)

    def _ranks_decide(self, frame: WaypointFrame) -> list | None:
        """A waypoint from an origin other than the leader followed: the higher rank leads.

        A leader that hears a higher-ranked one steps down (its dive of this round goes
        on, its frames are not sent again, its own reports go to the new leader); a
        follower follows the higher-ranked origin. A lower-ranked origin's waypoint is
        ignored (returns []); None: go on with it.
        """
        cfg = self.cfg
        if cfg.rank(frame.origin) > cfg.rank(self.role.leader_id):
            # a lower-ranked claimant (it lost the leader, but this agent hears it): tell it
            # once a round, with this round's waypoint, that a higher rank leads
            answer = self._answer
            if answer is None or self.role.is_leader or (frame.origin, answer.round) in self._answered:
                return []
            self._answered.add((frame.origin, answer.round))
            self.log.append(f"a{frame.origin} claims the lead: told of a{self.role.leader_id}")
            return [Tx(dst=frame.origin, data=encode(answer))]
        was_leader = self.role.is_leader
        self._set_role(frame.origin)
        if not was_leader:
            return None
        reason = f"step down: a{frame.origin} ranks higher"
        self.log.append(f"{reason} (stop {self.k}, t={self.t:.3f})")
        if self.plan is not None:
            self.plan.frames = ()
        assert self.relay is not None
        self.relay.send_now(self.my_reports)
        return [Lead(k=self.k, leader=frame.origin, reason=reason)]

    def _set_role(self, leader_id: int, *, estimate: FleetEstimate | None = None) -> None:
        """Follow (or be) leader_id from now on: the parts rooted at the old leader are replaced."""
        if leader_id == self.role.leader_id:
            return
        self.role = Role.rooted_at(self.cfg, leader_id)
        self._build_parts(estimate=estimate)
        self._role_changed = True
