"""Current models acting on submerged vehicles: none, constant, normal-per-dive.

normal-per-dive holds omega constant over each dive and draws it per agent per dive
from N(mean, cov) (docs/thesis-reading.md, note 7), so the drift of dive k is
delta_k = omega_k * dt_k (eq. 2.6). omega_k = mean + L z_k with L the Cholesky factor
of cov and z_k row k-1 of one block of standard normals per (seed, agent): one
generator keyed by (seed, "current", agent) draws the dives in order, so dive k's
draw depends only on (seed, agent, k) (keyed draws, world/rng.py), and the batch engine
(auvfleet/batch) draws a whole mission's dives in one call per agent
(:func:`normal_block`), the same numbers the world draws one dive at a time.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from auvfleet.protocol.scenario import Current

from .rng import keyed_rng

__all__ = ["current_velocity", "normal_block", "cholesky_2x2", "velocities"]

_BLOCK = 64  # dives drawn at once per (seed, agent); doubled when a mission needs more
_CACHE: "OrderedDict[tuple[int, int], np.ndarray]" = OrderedDict()
_CACHE_MAX = 4096
#: cov -> its Cholesky factors (cholesky_2x2), worked out once per current model
_FACTORS: dict[tuple, tuple[float, float, float]] = {}


def normal_block(seed: int, agent_id: int, n: int) -> np.ndarray:
    """(n, 2) standard normals: row k-1 is z_k, agent ``agent_id``'s draw for dive k.

    Prefix-stable: the first rows do not depend on n (the generator fills in order).
    """
    return keyed_rng(seed, "current", agent_id).standard_normal((n, 2))


def _z(seed: int, agent_id: int, dive: int) -> np.ndarray:
    key = (int(seed), int(agent_id))
    block = _CACHE.get(key)
    if block is None or dive > len(block):
        size = _BLOCK if block is None else len(block)
        while size < dive:
            size *= 2
        block = normal_block(seed, agent_id, size)
        _CACHE[key] = block
        if len(_CACHE) > _CACHE_MAX:
            _CACHE.popitem(last=False)
    return block[dive - 1]


def cholesky_2x2(cov) -> tuple[float, float, float]:
    """(l11, l21, l22) of a PSD 2x2 (works for a singular cov, where numpy's cholesky fails)."""
    a, b, d = float(cov[0][0]), float(cov[0][1]), float(cov[1][1])
    l11 = float(np.sqrt(max(a, 0.0)))
    l21 = b / l11 if l11 > 0 else 0.0
    l22 = float(np.sqrt(max(d - l21 * l21, 0.0)))
    return l11, l21, l22


def velocities(model: Current, z: np.ndarray) -> np.ndarray:
    """omega = mean + L z for standard normals z of shape (..., 2); the same float
    operations as :func:`current_velocity`, so the batch engine's omegas equal the world's."""
    mean = np.asarray(model.mean, dtype=float)
    if model.model == "none":
        return np.zeros(z.shape)
    if model.model == "constant":
        return np.broadcast_to(mean, z.shape).copy()
    l11, l21, l22 = cholesky_2x2(model.cov)
    out = np.empty(z.shape)
    out[..., 0] = mean[0] + l11 * z[..., 0]
    out[..., 1] = mean[1] + (l21 * z[..., 0] + l22 * z[..., 1])
    return out


def current_velocity(model: Current, *, seed: int, agent_id: int, dive: int) -> np.ndarray:
    """omega for dive ``dive`` (1-based) of agent ``agent_id``."""
    if model.model == "none":
        return np.zeros(2)
    if model.model == "constant":
        return np.asarray(model.mean, dtype=float)
    m0, m1 = float(model.mean[0]), float(model.mean[1])
    z0, z1 = _z(seed, agent_id, dive).tolist()
    factors = _FACTORS.get(model.cov)
    if factors is None:
        if len(_FACTORS) >= _CACHE_MAX:
            _FACTORS.clear()
        factors = _FACTORS[model.cov] = cholesky_2x2(model.cov)
    l11, l21, l22 = factors
    # mean + L z element by element: the same float operations as the array form (and velocities)
    return np.array([m0 + l11 * z0, m1 + (l21 * z0 + l22 * z1)])
