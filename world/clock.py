"""A vehicle's onboard clock (thesis section 2.4) as the world integrates it.

The local clock runs at rate (1 + skew) from an anchor (t_true, t_local). A dive
commanded "until local time L" lasts (L - local_now) / (1 + skew) + tau_k true
seconds, tau_k = tau + N(0, tau_std^2) keyed by (seed, agent, dive): tau > 0 is a
lag, tau < 0 a lead, and the stopping point moves by u * tau_k (W^tau = W + u tau).
When the vehicle surfaces its clock reads L; a GPS fix then resynchronises it to
true time unless the scenario turns that off.
"""

from __future__ import annotations

from dataclasses import dataclass

from auvfleet.protocol.scenario import Clock

from .rng import keyed_rng

__all__ = ["VehicleClock"]


@dataclass
class VehicleClock:
    spec: Clock
    seed: int
    agent_id: int
    anchor_true: float = 0.0
    anchor_local: float = 0.0

    @classmethod
    def start(cls, spec: Clock, *, seed: int, agent_id: int, t0: float) -> "VehicleClock":
        return cls(spec=spec, seed=seed, agent_id=agent_id, anchor_true=t0, anchor_local=t0 + spec.offset)

    @property
    def rate(self) -> float:
        return 1.0 + self.spec.skew

    def local(self, t_true: float) -> float:
        return self.anchor_local + (t_true - self.anchor_true) * self.rate

    def true_at(self, t_local: float) -> float:
        """True time at which the clock will read t_local (while not re-anchored)."""
        return self.anchor_true + (t_local - self.anchor_local) / self.rate

    def tau(self, dive: int) -> float:
        """tau_k for dive k (section 2.4)."""
        if self.spec.tau_std == 0:
            return self.spec.tau
        rng = keyed_rng(self.seed, "tau", self.agent_id, dive)
        return self.spec.tau + self.spec.tau_std * float(rng.standard_normal())

    def dive_duration(self, *, t_true: float, until_local: float, dive: int) -> float:
        """True length of a dive commanded at t_true to end when the clock reads until_local."""
        return max(0.0, (until_local - self.local(t_true)) / self.rate + self.tau(dive))

    def surface(self, *, t_true: float, reads: float, resync: bool) -> None:
        """The vehicle surfaced at t_true with its clock reading ``reads``; resync on a fix."""
        self.anchor_true = t_true
        self.anchor_local = t_true if resync else reads
