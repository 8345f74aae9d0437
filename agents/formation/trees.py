"""Spanning trees rooted at the leader, for relaying waypoints parent to child (eq. 3.15).

Breadth-first or minimum-weight (footnote 3 of section 3.3.2), over the range graph;
and a tree's children, depths and paths to its root. A tree is ``{id: parent id}``,
None for the root.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .checks import FormationDisconnected, _as_ids, _as_int, _as_positions
from .graph import distance_matrix, range_adjacency

if TYPE_CHECKING:
    from scipy.sparse import csr_matrix

# scipy.sparse.csgraph is imported where it is used: it costs an agent process 0.37 s of
# CPU at start-up (about 40 % of it), and a flooding agent needs only hop_levels.

__all__ = ["TreeKind", "spanning_tree", "tree_children", "tree_depth", "tree_path_to_root"]


TreeKind = Literal["bfs", "mst"]


# scipy.sparse.csgraph marks "no predecessor" with this value.
_NO_PREDECESSOR = -9999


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
