"""A formation's summary (``auvfleet plan``: its links, components and bounds), and the benchmarks' grid formations."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .bounds import collision_bound, range_bound
from .checks import FormationDisconnected, _as_ids, _as_int, _as_positions
from .graph import connected_components, edges, laplacian, range_adjacency

__all__ = ["formation_report", "grid_formation"]


def formation_report(
    ids: Sequence[int], positions: ArrayLike, *, radio_range: float
) -> dict:
    """Graph facts and epsilon bounds of a formation, as plain JSON-ready values.

    Parameters
    ----------
    ids : sequence of int
        Agent ids aligned with ``positions``.
    positions : array_like, shape (M, 2)
        Nominal formation positions.
    radio_range : float
        Communication range ``r``.

    Returns
    -------
    dict
        ``"ids"`` (list of int), ``"radio_range"`` (float),
        ``"edges"`` (list of ``[i, j]``, ``i < j``),
        ``"laplacian"`` (list of lists of int, eq. 3.2, rows in ``ids`` order),
        ``"laplacian_eigenvalues"`` (ascending floats; those within 1e-9 of zero
        reported as 0.0), ``"components"`` (int, zero eigenvalues, section 3.1.1),
        ``"collision_bound"`` (float, eq. 3.18, epsilon must be strictly below it),
        ``"range_bound"`` (float, eq. 3.19, epsilon may equal it, or None when some
        agent has no neighbour), ``"disconnected"`` (ids of agents with no
        neighbour, ``[]`` if none). For a single agent both bounds are None
        (unbounded).
    """
    p = _as_positions(positions)
    agent_ids = _as_ids(ids, p.shape[0])
    adjacency = range_adjacency(p, radio_range=radio_range)
    lap = laplacian(adjacency)
    eigenvalues = np.linalg.eigvalsh(lap.astype(float))
    eigenvalues = np.where(np.abs(eigenvalues) <= 1e-9, 0.0, eigenvalues)
    try:
        bound: float | None = range_bound(p, radio_range=radio_range, ids=agent_ids)
        disconnected: list[int] = []
    except FormationDisconnected as error:
        bound, disconnected = None, list(error.agents)
    collision = collision_bound(p)
    return {
        "ids": list(agent_ids),
        "radio_range": float(radio_range),
        "edges": [[i, j] for i, j in edges(agent_ids, adjacency)],
        "laplacian": lap.tolist(),
        "laplacian_eigenvalues": [float(v) for v in eigenvalues],
        "components": connected_components(adjacency),
        "collision_bound": None if math.isinf(collision) else collision,
        "range_bound": None if bound is None or math.isinf(bound) else bound,
        "disconnected": disconnected,
    }


def grid_formation(n: int, *, spacing: float) -> NDArray[np.float64]:
    """Near-square grid formation for benchmarks (5, 25, 100 agents).

    ``cols = ceil(sqrt(n))`` agents per row and ``rows = ceil(n / cols)`` rows, so
    ``cols - rows`` is 0 or 1. Agent ``k`` sits in row ``k // cols`` and column
    ``k % cols`` at ``(-row * spacing, col * spacing)``: the leader (``k = 0``) is at
    the origin, heading +x, and every other agent is behind it (``x <= 0``) or
    level with it to port (``y > 0``). At ``radio_range >= spacing`` the range graph
    is connected.

    Parameters
    ----------
    n : int
        Number of agents, at least 1.
    spacing : float
        Distance between grid neighbours, positive.

    Returns
    -------
    ndarray of float, shape (n, 2)
    """
    n = _as_int(n, "n")
    if n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    step = float(spacing)
    if not (math.isfinite(step) and step > 0.0):
        raise ValueError(f"spacing must be positive and finite, got {spacing!r}")
    cols = math.isqrt(n - 1) + 1  # ceil(sqrt(n)) for n >= 1, exact in integers
    k = np.arange(n)
    row, col = k // cols, k % cols
    return np.column_stack((-row * step, col * step)).astype(float)
