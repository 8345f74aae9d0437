"""The conditions on the position uncertainty epsilon: no collision (eq. 3.18), links kept in range (eq. 3.19)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .checks import FormationDisconnected, _as_ids
from .graph import distance_matrix, range_adjacency

__all__ = ["collision_bound", "range_bound"]


def collision_bound(positions: ArrayLike) -> float:
    """Collision condition on the position uncertainty (eq. 3.18).

    ``epsilon`` must be *strictly below* the returned value,
    ``0.5 * min_{i != j} d_ij``, or two uncertainty discs may overlap.

    Parameters
    ----------
    positions : array_like, shape (M, 2)
        Nominal formation positions.

    Returns
    -------
    float
        ``inf`` for a single agent (no pair can collide); ``0.0`` if two nominal
        positions coincide.
    """
    d = distance_matrix(positions)
    if d.shape[0] < 2:
        return math.inf
    off_diagonal = d[~np.eye(d.shape[0], dtype=bool)]
    return 0.5 * float(off_diagonal.min())


def range_bound(
    positions: ArrayLike,
    *,
    radio_range: float,
    ids: Sequence[int] | None = None,
) -> float:
    """Range condition on the position uncertainty (eq. 3.19).

    ``epsilon <= min_{i in A} 0.5 * (r - max_{j in N(i)} d_ij)`` keeps every agent
    within range of every neighbour it has in the nominal formation. Because each
    agent's own term is ``0.5 * (r - `` its longest link ``)``, the result equals
    ``0.5 * (r - longest edge of the range graph)``. The bound is never negative,
    since neighbours are at most ``r`` apart.

    Parameters
    ----------
    positions : array_like, shape (M, 2)
        Nominal formation positions.
    radio_range : float
        Communication range ``r``.
    ids : sequence of int, optional
        Agent ids aligned with ``positions``, used to name agents in errors.
        Defaults to the thesis numbering ``1..M``.

    Returns
    -------
    float
        ``inf`` for a single agent (it has no link to keep).

    Raises
    ------
    FormationDisconnected
        If some agent has no neighbour in range, for which eq. 3.19 is undefined;
        ``.agents`` holds their ids. A graph whose components all have two or more
        agents does not raise: eq. 3.19 only protects existing links.
    """
    d = distance_matrix(positions)
    m = d.shape[0]
    agent_ids = _as_ids(range(1, m + 1) if ids is None else ids, m)
    if m < 2:
        return math.inf
    adjacency = range_adjacency(positions, radio_range=radio_range)
    isolated = [agent_ids[k] for k in np.flatnonzero(~adjacency.any(axis=1)).tolist()]
    if isolated:
        raise FormationDisconnected(
            f"agents {sorted(isolated)} have no neighbour within radio_range="
            f"{float(radio_range):g}; the range condition (eq. 3.19) is undefined",
            isolated,
        )
    r = float(radio_range)
    longest_link = np.where(adjacency, d, -np.inf).max(axis=1)
    return float(np.min(0.5 * (r - longest_link)))
