"""The range graph of a formation and its matrices (thesis sections 3.1.1, 3.1.2).

Agents ``a_i`` and ``a_j`` are adjacent iff their nominal distance ``d_ij = ||c_ij||``
(eq. 3.17) is at most the common communication range ``r``; the adjacency, degree and
Laplacian matrices (eqs. 3.1 and 3.2), and the count of connected components as the
number of zero Laplacian eigenvalues (section 3.1.1). Matrices are indexed like
``positions``; results name agents by id, never by row.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .checks import _as_adjacency, _as_ids, _as_positions, _check_radio_range

# scipy.sparse.csgraph is imported where it is used: it costs an agent process 0.37 s of
# CPU at start-up (about 40 % of it), and a flooding agent needs only hop_levels.

__all__ = ["distance_matrix", "range_adjacency", "hop_levels", "edges", "degree_matrix", "laplacian", "connected_components", "components"]


def distance_matrix(positions: ArrayLike) -> NDArray[np.float64]:
    """Nominal inter-agent distances.

    Implements eq. 3.17, ``d_ij = ||c_ij||`` with ``c_ij = p_j - p_i`` the desired
    relative position of agent ``j`` seen from agent ``i``.

    Parameters
    ----------
    positions : array_like, shape (M, 2)
        Nominal formation positions.

    Returns
    -------
    ndarray of float, shape (M, M)
        Symmetric, zero diagonal.
    """
    p = _as_positions(positions)
    diff = p[None, :, :] - p[:, None, :]
    return np.hypot(diff[..., 0], diff[..., 1])


def range_adjacency(positions: ArrayLike, *, radio_range: float) -> NDArray[np.bool_]:
    """Adjacency matrix of the range graph.

    Section 3.1.2 and eq. 3.1: ``a_ij = 1`` iff ``i != j`` and ``d_ij <= r``. The
    comparison is inclusive and exact (no tolerance), so an agent at exactly the
    range is a neighbour.

    Parameters
    ----------
    positions : array_like, shape (M, 2)
        Nominal formation positions.
    radio_range : float
        Communication range ``r``, the same for all agents.

    Returns
    -------
    ndarray of bool, shape (M, M)
    """
    r = _check_radio_range(radio_range)
    d = distance_matrix(positions)
    adjacency = d <= r
    np.fill_diagonal(adjacency, False)
    return adjacency


def hop_levels(adjacency: ArrayLike, root: int) -> NDArray[np.int64]:
    """Hops from row ``root`` to every row of the range graph (-1: not reachable).

    A level-synchronous breadth-first search: level d+1 is every neighbour of level d
    not yet reached (one boolean row-OR per level). It equals
    ``scipy.sparse.csgraph.shortest_path(..., unweighted=True)`` (a test checks it)
    without importing scipy, which a flooding agent would otherwise load only for this.
    """
    a = _as_adjacency(adjacency)
    m = a.shape[0]
    if not 0 <= int(root) < m:
        raise ValueError(f"root row {root} is outside the {m} x {m} adjacency")
    hops = np.full(m, -1, dtype=np.int64)
    frontier = np.zeros(m, dtype=bool)
    frontier[root] = True
    level = 0
    while frontier.any():
        hops[frontier] = level
        frontier = a[frontier].any(axis=0) & (hops < 0)
        level += 1
    return hops


def edges(ids: Sequence[int], adjacency: ArrayLike) -> list[tuple[int, int]]:
    """Edge set ``E`` of a graph, in agent ids.

    Parameters
    ----------
    ids : sequence of int
        Agent ids aligned with the rows of ``adjacency``.
    adjacency : array_like, shape (M, M)
        Symmetric 0/1 matrix with zero diagonal (eq. 3.1).

    Returns
    -------
    list of (int, int)
        Each edge once as ``(i, j)`` with ``i < j``, sorted.
    """
    a = _as_adjacency(adjacency)
    agent_ids = _as_ids(ids, a.shape[0])
    rows, cols = np.nonzero(np.triu(a, k=1))
    pairs = {
        (min(agent_ids[r], agent_ids[c]), max(agent_ids[r], agent_ids[c]))
        for r, c in zip(rows.tolist(), cols.tolist())
    }
    return sorted(pairs)


def degree_matrix(adjacency: ArrayLike) -> NDArray[np.int64]:
    """Degree matrix ``D`` (definition 13).

    Parameters
    ----------
    adjacency : array_like, shape (M, M)
        Symmetric 0/1 matrix with zero diagonal.

    Returns
    -------
    ndarray of int, shape (M, M)
        Diagonal, ``D_ii`` = number of edges incident on node ``i``.
    """
    a = _as_adjacency(adjacency)
    return np.diag(a.sum(axis=1).astype(np.int64))


def laplacian(adjacency: ArrayLike) -> NDArray[np.int64]:
    """Graph Laplacian ``L = D - A`` (eq. 3.2).

    Parameters
    ----------
    adjacency : array_like, shape (M, M)
        Symmetric 0/1 matrix with zero diagonal.

    Returns
    -------
    ndarray of int, shape (M, M)
        Symmetric, positive semi-definite, rows summing to zero.
    """
    a = _as_adjacency(adjacency)
    return degree_matrix(a) - a.astype(np.int64)


def connected_components(adjacency: ArrayLike, *, tol: float = 1e-9) -> int:
    """Number of connected components, as the number of zero eigenvalues of ``L``.

    Section 3.1.1: since ``L`` (eq. 3.2) is positive semi-definite, the multiplicity of
    its zero eigenvalue equals the number of connected components.

    Parameters
    ----------
    adjacency : array_like, shape (M, M)
        Symmetric 0/1 matrix with zero diagonal.
    tol : float, optional
        Eigenvalues ``<= tol`` count as zero. The smallest non-zero eigenvalue of a
        connected graph on ``M`` nodes is at least that of the path,
        ``2 (1 - cos(pi / M))`` (about ``1e-3`` for ``M = 100``), far above the
        default.

    Returns
    -------
    int
    """
    if not tol > 0.0:
        raise ValueError(f"tol must be positive, got {tol!r}")
    eigenvalues = np.linalg.eigvalsh(laplacian(adjacency).astype(float))
    return int(np.count_nonzero(eigenvalues <= tol))


def components(ids: Sequence[int], adjacency: ArrayLike) -> list[list[int]]:
    """Connected components (definition 11), as lists of agent ids.

    Parameters
    ----------
    ids : sequence of int
        Agent ids aligned with the rows of ``adjacency``.
    adjacency : array_like, shape (M, M)
        Symmetric 0/1 matrix with zero diagonal.

    Returns
    -------
    list of list of int
        Each component sorted by id; components ordered by their smallest id.
    """
    from scipy.sparse import csgraph, csr_matrix

    a = _as_adjacency(adjacency)
    agent_ids = _as_ids(ids, a.shape[0])
    _, labels = csgraph.connected_components(
        csr_matrix(a.astype(np.int8)), directed=False
    )
    groups: dict[int, list[int]] = {}
    for agent, label in zip(agent_ids, labels.tolist()):
        groups.setdefault(label, []).append(agent)
    return sorted((sorted(group) for group in groups.values()), key=lambda g: g[0])
