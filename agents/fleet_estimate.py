"""The leader's estimator: the fleet's disturbance estimate and which reports it holds.

A part the agent core composes (a part that owns its state). Only the agent
that leads folds reports; a successor resumes from the estimate the last leader's
waypoint frames carried (issue 12), so the estimate carries on across a change of
leader.
"""

from __future__ import annotations

import numpy as np

from auvfleet.mission.estimation import RecursiveEstimate
from auvfleet.protocol.reports import Reports, receipt_bits, receipt_keys

__all__ = ["FleetEstimate"]


class FleetEstimate:
    """Reports folded into one estimate, each (origin, round) once (eqs. 4.6, 4.7; section 4.3)."""

    __slots__ = ("estimate", "ingested", "changed")

    def __init__(self) -> None:
        self.estimate = RecursiveEstimate()
        self.ingested: set[int] = set()  # keys (Reports.key_list) of the reports folded in
        self.changed = False  # since the last estimate record

    @classmethod
    def resume(
        cls, *, n: int, mu: tuple[float, float], sigma: tuple[tuple[float, float], tuple[float, float]],
        fleet: tuple[int, ...], acked_to: int, acked: list[bytes],
    ) -> "FleetEstimate":
        """Carry on the estimate a waypoint frame carried (n reports, mu_n, Sigma_n).

        The reports its receipt names are held already: they are not folded in twice.
        """
        part = cls()
        part.estimate.n = int(n)
        part.estimate.mu = np.asarray(mu, dtype=float)
        part.estimate.sigma = np.asarray(sigma, dtype=float)
        part.ingested = receipt_keys(fleet, acked_to, acked)
        return part

    def ingest(self, entries: Reports) -> None:
        """Fold new reports in the order they arrived (eqs. 4.6, 4.7, one at a time)."""
        new = entries.not_in(self.ingested)
        if not new:
            return
        self.ingested.update(new.key_list())
        self.estimate.fold_valid(new.w_bar.tolist())  # (a report table's rows are checked finite)
        self.changed = True

    def receipt(self, fleet: tuple[int, ...], rounds: range) -> list[bytes]:
        """Which reports of these rounds it holds, one bitmap a round over the sorted fleet."""
        return receipt_bits(fleet, self.ingested, rounds)
