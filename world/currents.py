"""Current models acting on submerged vehicles: none, constant, normal-per-dive.

normal-per-dive holds omega constant over each dive and draws it per agent per dive
from N(mean, cov), keyed by (seed, agent, dive) (ERRATA, "Disturbance in the
examples"), so the drift of dive k is delta_k = omega_k * dt_k (eq. 2.6).
"""

from __future__ import annotations

import numpy as np

from protocol.scenario import Current

from .rng import keyed_rng

__all__ = ["current_velocity"]


def current_velocity(model: Current, *, seed: int, agent_id: int, dive: int) -> np.ndarray:
    """omega for dive ``dive`` (1-based) of agent ``agent_id``."""
    if model.model == "none":
        return np.zeros(2)
    mean = np.asarray(model.mean, dtype=float)
    if model.model == "constant":
        return mean
    rng = keyed_rng(seed, "current", agent_id, dive)
    z = rng.standard_normal(2)
    cov = np.asarray(model.cov, dtype=float)
    # Cholesky of a PSD 2x2 (works for singular cov, where numpy's cholesky fails)
    a, b, d = cov[0, 0], cov[0, 1], cov[1, 1]
    l11 = np.sqrt(max(a, 0.0))
    l21 = b / l11 if l11 > 0 else 0.0
    l22 = np.sqrt(max(d - l21 * l21, 0.0))
    return mean + np.array([l11 * z[0], l21 * z[0] + l22 * z[1]])
