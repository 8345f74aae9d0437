"""Formation graphs: range connectivity, Laplacian, bounds on epsilon, spanning trees.

Implements the graph side of thesis chapter 3 (sections 3.1, 3.3.1 and 3.3.3):

* the range graph of a formation (section 3.1.2): agents ``a_i`` and ``a_j`` are
  adjacent iff their nominal distance ``d_ij = ||c_ij||`` (eq. 3.17) is at most the
  common communication range ``r``;
* its adjacency, degree and Laplacian matrices (eqs. 3.1 and 3.2) and the count of
  connected components as the number of zero Laplacian eigenvalues (section 3.1.1);
* the collision and range conditions on the position uncertainty ``epsilon``
  (eqs. 3.18 and 3.19);
* spanning trees rooted at the leader for relaying waypoints parent to child
  (eq. 3.15), breadth-first or minimum-weight (footnote 3 of section 3.3.2).

Agents are identified by integer ids (thesis ``a1..a5`` are ids ``1..5``). Functions
take ``ids`` and ``positions`` -- an ``(M, 2)`` array of nominal formation positions,
row ``k`` belonging to ``ids[k]`` -- and return results in ids, never row indices.
Matrices (adjacency, degree, Laplacian) are indexed like ``positions``.

This module is pure math: no I/O, no messaging.
"""

from __future__ import annotations

import math
import operator
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from scipy.sparse import csr_matrix

# scipy.sparse.csgraph is imported where it is used: it costs an agent process 0.37 s of
# CPU at start-up (about 40 % of it), and a flooding agent needs only hop_levels.

__all__ = [
    "FormationDisconnected",
    "TreeKind",
    "distance_matrix",
    "range_adjacency",
    "edges",
    "degree_matrix",
    "laplacian",
    "connected_components",
    "components",
    "collision_bound",
    "range_bound",
    "spanning_tree",
    "tree_children",
    "tree_depth",
    "tree_path_to_root",
    "formation_report",
    "grid_formation",
    "hop_levels",
]

TreeKind = Literal["bfs", "mst"]

# scipy.sparse.csgraph marks "no predecessor" with this value.
_NO_PREDECESSOR = -9999


class FormationDisconnected(ValueError):
    """The range graph of a formation leaves some agents without a link.

    Parameters
    ----------
    message : str
        What was wrong, naming the agents.
    agents : sequence of int
        Ids of the agents that are cut off (no neighbour in range, or not
        reachable from the root of a spanning tree).

    Attributes
    ----------
    agents : tuple of int
        The ids passed in, sorted.
    """

    def __init__(self, message: str, agents: Sequence[int] = ()) -> None:
        # Both values go to args so that the exception pickles and unpickles whole.
        super().__init__(message, tuple(sorted(int(a) for a in agents)))

    @property
    def agents(self) -> tuple[int, ...]:
        return self.args[1]

    def __str__(self) -> str:
        return str(self.args[0])


# ---------------------------------------------------------------------------
# Input checks


def _as_positions(positions: ArrayLike) -> NDArray[np.float64]:
    array = np.asarray(positions, dtype=float)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"positions must have shape (M, 2), got shape {array.shape}")
    if array.shape[0] == 0:
        raise ValueError("positions is empty: a formation needs at least one agent")
    if not np.isfinite(array).all():
        rows = sorted({int(k) for k in np.argwhere(~np.isfinite(array))[:, 0]})
        raise ValueError(f"positions has non-finite entries in rows {rows}")
    return array


def _as_int(value: object, what: str) -> int:
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{what} is a bool ({value!r}); agent ids are integers")
    try:
        return operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{what} = {value!r} is not an integer") from None


def _as_ids(ids: Sequence[int], count: int) -> tuple[int, ...]:
    out = tuple(_as_int(value, f"ids[{k}]") for k, value in enumerate(ids))
    if len(out) != count:
        raise ValueError(f"got {len(out)} ids for {count} agents; they must align")
    repeated = sorted(i for i, c in Counter(out).items() if c > 1)
    if repeated:
        raise ValueError(f"ids must be unique; repeated: {repeated}")
    return out


def _as_adjacency(adjacency: ArrayLike) -> NDArray[np.bool_]:
    array = np.asarray(adjacency)
    if array.ndim != 2 or array.shape[0] != array.shape[1]:
        raise ValueError(f"adjacency must be square, got shape {array.shape}")
    if not np.all((array == 0) | (array == 1)):
        raise ValueError("adjacency entries must be 0/1 (eq. 3.1)")
    boolean = array.astype(bool)
    if not np.array_equal(boolean, boolean.T):
        i, j = np.argwhere(boolean != boolean.T)[0]
        raise ValueError(
            f"adjacency must be symmetric (undirected graph); a[{i},{j}] != a[{j},{i}]"
        )
    if np.any(np.diag(boolean)):
        loops = [int(k) for k in np.flatnonzero(np.diag(boolean))]
        # A loop would make the row sums of L = D - A non-zero and break the
        # zero-eigenvalue count of components; range graphs never have loops.
        raise ValueError(f"adjacency has loops on rows {loops}; range graphs have none")
    return boolean


def _check_radio_range(radio_range: float) -> float:
    value = float(radio_range)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"radio_range must be positive and finite, got {radio_range!r}")
    return value


# ---------------------------------------------------------------------------
# Distances and the range graph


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


# ---------------------------------------------------------------------------
# Matrices and components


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


# ---------------------------------------------------------------------------
# Conditions on epsilon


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


# ---------------------------------------------------------------------------
# Spanning trees


def spanning_tree(
    ids: Sequence[int],
    positions: ArrayLike,
    *,
    radio_range: float,
    root: int,
    kind: TreeKind,
) -> dict[int, int | None]:
    """Spanning tree of the range graph rooted at the leader.

    Section 3.3.1: waypoints go from parent to child, ``W^j = W^i + c_ij``
    (eq. 3.15), which by telescoping gives ``W^j = W^L + c_Lj`` (eq. 3.16) on any
    tree. Two trees are offered:

    ``"bfs"``
        Breadth-first tree from ``root``: every agent's depth is its hop distance
        to the root. Neighbours are expanded in increasing id order, so an agent's
        parent is its first-visited neighbour one hop nearer the root (for a tie
        between neighbours at the same depth, the one visited first, which among
        children of one node is the lower id).
    ``"mst"``
        Minimum spanning tree with edge weight ``d_ij`` (footnote 3 of section
        3.3.2: least total transmission distance), oriented away from ``root``.
        Ties in distance are broken by the id pair: the tree is the one Kruskal's
        algorithm builds scanning edges sorted by ``(d_ij, min id, max id)``. It is
        computed by scipy on those ranks, which are distinct, so the tree is unique
        and coincident agents (``d_ij = 0``) still get an edge.

    The result does not depend on the order of ``ids``.

    Parameters
    ----------
    ids : sequence of int
        Agent ids aligned with ``positions``.
    positions : array_like, shape (M, 2)
        Nominal formation positions.
    radio_range : float
        Communication range ``r`` defining the range graph.
    root : int
        Id of the root (the leader, ``a_1`` in the thesis).
    kind : {"bfs", "mst"}
        Which tree.

    Returns
    -------
    dict of int to int or None
        Parent id of each agent, ``None`` for the root; keys in the order of ``ids``.

    Raises
    ------
    FormationDisconnected
        If some agents cannot be reached from the root; ``.agents`` holds them.
    ValueError
        If ``root`` is not one of ``ids`` or ``kind`` is unknown.
    """
    if kind not in ("bfs", "mst"):
        raise ValueError(f"unknown spanning tree kind {kind!r}; expected 'bfs' or 'mst'")
    p = _as_positions(positions)
    agent_ids = _as_ids(ids, p.shape[0])
    root = _as_int(root, "root")
    if root not in agent_ids:
        raise ValueError(f"root {root!r} is not one of ids {sorted(agent_ids)}")

    from scipy.sparse import csgraph

    # Work in ascending-id order so that scipy's column order is id order.
    order = sorted(range(len(agent_ids)), key=agent_ids.__getitem__)
    sorted_ids = [agent_ids[k] for k in order]
    p_sorted = p[order]
    adjacency = range_adjacency(p_sorted, radio_range=radio_range)
    root_index = sorted_ids.index(root)

    reached = csgraph.breadth_first_order(
        _csr(adjacency.astype(np.int8)), root_index, directed=True,
        return_predecessors=False,
    )
    if reached.size < len(sorted_ids):
        reached_set = set(reached.tolist())
        unreachable = [a for k, a in enumerate(sorted_ids) if k not in reached_set]
        raise FormationDisconnected(
            f"agents {unreachable} cannot be reached from root {root} within "
            f"radio_range={float(radio_range):g}",
            unreachable,
        )

    if kind == "bfs":
        tree = adjacency
    else:
        tree = _mst_by_rank(p_sorted, adjacency)

    _, predecessors = csgraph.breadth_first_order(
        _csr(tree.astype(np.int8)), root_index, directed=True, return_predecessors=True
    )
    parent_by_id: dict[int, int | None] = {}
    for k, pred in enumerate(predecessors.tolist()):
        parent_by_id[sorted_ids[k]] = None if pred == _NO_PREDECESSOR else sorted_ids[pred]
    return {agent: parent_by_id[agent] for agent in agent_ids}


def _csr(matrix: NDArray) -> csr_matrix:
    from scipy.sparse import csr_matrix

    graph = csr_matrix(matrix)
    graph.sort_indices()  # BFS expands neighbours in stored order; make it index order.
    return graph


def _mst_by_rank(
    positions: NDArray[np.float64], adjacency: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """Symmetric boolean adjacency of the tie-broken minimum spanning tree.

    Rows are in ascending-id order, so ``(d, row, col)`` sorts like
    ``(d, min id, max id)``. Kruskal's choice depends only on the order of the
    weights, so the MST under the ranks 1..E is an MST under the distances.
    """
    from scipy.sparse import csgraph, csr_matrix

    d = distance_matrix(positions)
    rows, cols = np.nonzero(np.triu(adjacency, k=1))
    ranking = np.lexsort((cols, rows, d[rows, cols]))
    weights = np.empty(rows.size, dtype=float)
    weights[ranking] = np.arange(1, rows.size + 1, dtype=float)
    m = adjacency.shape[0]
    graph = csr_matrix((weights, (rows, cols)), shape=(m, m))
    mst = csgraph.minimum_spanning_tree(graph).toarray() != 0
    return mst | mst.T


def _check_tree(parents: Mapping[int, int | None]) -> int:
    """Check that ``parents`` is a rooted tree; return its root."""
    roots = [node for node, parent in parents.items() if parent is None]
    if len(roots) != 1:
        raise ValueError(f"a rooted tree has exactly one root (parent None); got {roots}")
    for node, parent in parents.items():
        if parent is not None and parent not in parents:
            raise ValueError(f"parent {parent} of node {node} is not a node of the tree")
    for node in parents:
        seen = {node}
        current = parents[node]
        while current is not None:
            if current in seen:
                raise ValueError(f"parents has a cycle through node {current}")
            seen.add(current)
            current = parents[current]
    return roots[0]


def tree_children(parents: Mapping[int, int | None]) -> dict[int, list[int]]:
    """Children of each node of a rooted tree (who relays to whom, eq. 3.15).

    Parameters
    ----------
    parents : mapping of int to int or None
        Parent of each node, ``None`` for the root (as from `spanning_tree`).

    Returns
    -------
    dict of int to list of int
        Every node, leaves included (with ``[]``); children sorted by id.
    """
    _check_tree(parents)
    children: dict[int, list[int]] = {node: [] for node in parents}
    for node, parent in parents.items():
        if parent is not None:
            children[parent].append(node)
    return {node: sorted(kids) for node, kids in children.items()}


def tree_depth(parents: Mapping[int, int | None]) -> dict[int, int]:
    """Depth of each node (hops to the root; the root has depth 0).

    Parameters
    ----------
    parents : mapping of int to int or None
        Parent of each node, ``None`` for the root.

    Returns
    -------
    dict of int to int
    """
    _check_tree(parents)
    return {node: len(_path_to_root(parents, node)) - 1 for node in parents}


def tree_path_to_root(parents: Mapping[int, int | None], node: int) -> list[int]:
    """Path from ``node`` up to the root, both included.

    Reversed, it is the relay chain a waypoint follows from the leader (eq. 3.15).

    Parameters
    ----------
    parents : mapping of int to int or None
        Parent of each node, ``None`` for the root.
    node : int
        Start node.

    Returns
    -------
    list of int
        ``[node, parent(node), ..., root]``.
    """
    _check_tree(parents)
    if node not in parents:
        raise ValueError(f"node {node!r} is not in the tree (nodes: {sorted(parents)})")
    return _path_to_root(parents, node)


def _path_to_root(parents: Mapping[int, int | None], node: int) -> list[int]:
    path = [node]
    current = parents[node]
    while current is not None:
        path.append(current)
        current = parents[current]
    return path


# ---------------------------------------------------------------------------
# Report and benchmark formations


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
