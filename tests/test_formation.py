"""Tests for auvfleet.agents.formation (agents/formation/): closed forms, defining properties, thesis numbers."""

from __future__ import annotations

import json
import math
import pickle
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import csgraph, csr_matrix

from auvfleet.agents.formation.bounds import collision_bound, range_bound
from auvfleet.agents.formation.checks import FormationDisconnected
from auvfleet.agents.formation.graph import (
    components,
    connected_components,
    degree_matrix,
    distance_matrix,
    edges,
    hop_levels,
    laplacian,
    range_adjacency,
)
from auvfleet.agents.formation.report import formation_report, grid_formation
from auvfleet.agents.formation.trees import spanning_tree, tree_children, tree_depth, tree_path_to_root

from .conftest import EXAMPLES

PROPERTY = settings(max_examples=60, deadline=None, derandomize=True)

# Thesis section 5.2 / figure 5.5 (docs/thesis-reading.md, note 10): chevron, a1 leads, r = 90 m.
THESIS_IDS = [1, 2, 3, 4, 5]
THESIS_POSITIONS = np.array(
    [(0.0, 0.0), (-50.0, 50.0), (-50.0, -50.0), (-100.0, 100.0), (-100.0, -100.0)]
)
THESIS_RANGE = 90.0
THESIS_A = np.array(
    [
        [0, 1, 1, 0, 0],
        [1, 0, 0, 1, 0],
        [1, 0, 0, 0, 1],
        [0, 1, 0, 0, 0],
        [0, 0, 1, 0, 0],
    ]
)
THESIS_D = np.diag([2, 2, 2, 1, 1])
THESIS_L = np.array(
    [
        [2, -1, -1, 0, 0],
        [-1, 2, 0, -1, 0],
        [-1, 0, 2, 0, -1],
        [0, -1, 0, 1, 0],
        [0, 0, -1, 0, 1],
    ]
)


# ---------------------------------------------------------------------------
# Helpers and strategies


def tree_edges(parents: dict[int, int | None]) -> set[tuple[int, int]]:
    return {
        (min(node, parent), max(node, parent))
        for node, parent in parents.items()
        if parent is not None
    }


def tree_weight(parents, ids, positions) -> float:
    row = {agent: k for k, agent in enumerate(ids)}
    d = distance_matrix(positions)
    return sum(d[row[i], row[j]] for i, j in tree_edges(parents))


def reference_bfs_parents(ids, adjacency, root) -> dict[int, int | None]:
    """Plain BFS expanding neighbours in increasing id order (the documented rule)."""
    row = {agent: k for k, agent in enumerate(ids)}
    parents: dict[int, int | None] = {root: None}
    queue = deque([root])
    while queue:
        node = queue.popleft()
        for other in sorted(ids):
            if adjacency[row[node], row[other]] and other not in parents:
                parents[other] = node
                queue.append(other)
    return parents


@st.composite
def connected_formations(draw, max_agents: int = 12):
    """Distinct integer points, a radio range that connects them, shuffled ids."""
    n = draw(st.integers(min_value=2, max_value=max_agents))
    points = draw(
        st.lists(
            st.tuples(st.integers(-30, 30), st.integers(-30, 30)),
            min_size=n,
            max_size=n,
            unique=True,
        )
    )
    positions = np.array(points, dtype=float)
    d = distance_matrix(positions)
    # The bottleneck edge of the Euclidean MST is the least range that connects.
    bottleneck = csgraph.minimum_spanning_tree(csr_matrix(d)).toarray().max()
    extra = draw(st.sampled_from([0.0, 0.25, 0.5, 1.0]))
    radio_range = float(bottleneck + extra * (d.max() - bottleneck))
    ids = draw(st.permutations(list(range(1, n + 1))))
    ids = [10 * i for i in ids]  # ids are not row indices
    root = draw(st.sampled_from(ids))
    return list(ids), positions, radio_range, root


@st.composite
def random_graphs(draw, max_nodes: int = 14):
    n = draw(st.integers(min_value=1, max_value=max_nodes))
    bits = draw(st.lists(st.booleans(), min_size=n * n, max_size=n * n))
    upper = np.triu(np.array(bits, dtype=bool).reshape(n, n), k=1)
    return upper | upper.T


# ---------------------------------------------------------------------------
# Distances and the range graph


def test_distance_matrix_closed_form_345_triangle():
    d = distance_matrix([(0, 0), (3, 0), (0, 4)])
    np.testing.assert_allclose(d, [[0, 3, 4], [3, 0, 5], [4, 5, 0]])


def test_range_adjacency_is_inclusive_at_the_range():
    positions = [(0, 0), (3, 0), (0, 4)]
    a = range_adjacency(positions, radio_range=4.0)
    assert a.dtype == bool
    np.testing.assert_array_equal(a, [[0, 1, 1], [1, 0, 0], [1, 0, 0]])
    assert not range_adjacency(positions, radio_range=3.999).any(axis=1)[2]


def test_thesis_edges_and_matrices():
    a = range_adjacency(THESIS_POSITIONS, radio_range=THESIS_RANGE)
    assert edges(THESIS_IDS, a) == [(1, 2), (1, 3), (2, 4), (3, 5)]
    np.testing.assert_array_equal(a.astype(int), THESIS_A)
    np.testing.assert_array_equal(degree_matrix(a), THESIS_D)
    np.testing.assert_array_equal(laplacian(a), THESIS_L)
    assert connected_components(a) == 1
    assert components(THESIS_IDS, a) == [[1, 2, 3, 4, 5]]


def test_thesis_distances_are_50_root_2():
    # note 10: smallest distance and longest connected edge are both 50*sqrt(2).
    d = distance_matrix(THESIS_POSITIONS)
    a = range_adjacency(THESIS_POSITIONS, radio_range=THESIS_RANGE)
    assert d[~np.eye(5, dtype=bool)].min() == pytest.approx(50 * math.sqrt(2))
    assert d[a].max() == pytest.approx(50 * math.sqrt(2))


def test_edges_use_ids_and_sort_them():
    a = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]])
    assert edges([30, 7, 12], a) == [(7, 12), (7, 30)]


# ---------------------------------------------------------------------------
# Laplacian and components


def test_thesis_laplacian_eigenvalues_are_those_of_the_path_p5():
    # The thesis graph is the path a4-a2-a1-a3-a5: eigenvalues 2 - 2 cos(k pi / 5).
    eig = np.linalg.eigvalsh(THESIS_L.astype(float))
    expected = sorted(2 - 2 * math.cos(k * math.pi / 5) for k in range(5))
    np.testing.assert_allclose(eig, expected, atol=1e-12)
    report = formation_report(THESIS_IDS, THESIS_POSITIONS, radio_range=THESIS_RANGE)
    np.testing.assert_allclose(report["laplacian_eigenvalues"], expected, atol=1e-12)


@PROPERTY
@given(random_graphs())
def test_laplacian_defining_properties(a):
    lap = laplacian(a)
    n = a.shape[0]
    np.testing.assert_array_equal(lap, lap.T)
    np.testing.assert_array_equal(lap.sum(axis=1), np.zeros(n))
    np.testing.assert_array_equal(np.diag(lap), a.sum(axis=1))
    # Quadratic form: x^T L x = sum over edges (x_i - x_j)^2.
    x = np.random.default_rng(n).normal(size=n)
    rows, cols = np.nonzero(np.triu(a, k=1))
    assert x @ lap @ x == pytest.approx(float(np.sum((x[rows] - x[cols]) ** 2)), abs=1e-9)
    assert np.linalg.eigvalsh(lap.astype(float)).min() >= -1e-9


@PROPERTY
@given(random_graphs())
def test_zero_eigenvalue_count_equals_components(a):
    n = a.shape[0]
    ids = list(range(100, 100 + n))
    groups = components(ids, a)
    assert connected_components(a) == len(groups)
    # Partition of the ids, no edge between groups, each group connected.
    assert sorted(i for g in groups for i in g) == ids
    label = {agent: k for k, g in enumerate(groups) for agent in g}
    for i, j in edges(ids, a):
        assert label[i] == label[j]
    for group in groups:
        rows = [ids.index(agent) for agent in group]
        assert connected_components(a[np.ix_(rows, rows)]) == 1


def test_components_closed_form_disjoint_paths():
    # Three disjoint paths of lengths 1, 2 and 4 nodes, plus their ordering rule.
    a = np.zeros((7, 7), dtype=bool)
    for i, j in [(1, 2), (3, 4), (4, 5), (5, 6)]:
        a[i, j] = a[j, i] = True
    ids = [70, 60, 50, 40, 30, 20, 10]
    assert connected_components(a) == 3
    assert components(ids, a) == [[10, 20, 30, 40], [50, 60], [70]]


def test_connected_components_on_100_agent_path_uses_safe_tolerance():
    n = 100
    a = np.zeros((n, n), dtype=bool)
    idx = np.arange(n - 1)
    a[idx, idx + 1] = a[idx + 1, idx] = True
    assert connected_components(a) == 1
    a[49, 50] = a[50, 49] = False
    assert connected_components(a) == 2


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.array([[0, 1], [0, 0]]), "symmetric"),
        (np.array([[1, 0], [0, 0]]), "loops"),
        (np.array([[0, 2], [2, 0]]), "0/1"),
        (np.zeros((2, 3)), "square"),
    ],
)
def test_bad_adjacency_is_rejected(bad, message):
    with pytest.raises(ValueError, match=message):
        laplacian(bad)


# ---------------------------------------------------------------------------
# Conditions on epsilon


def test_thesis_bounds():
    assert collision_bound(THESIS_POSITIONS) == pytest.approx(25 * math.sqrt(2))
    bound = range_bound(THESIS_POSITIONS, radio_range=THESIS_RANGE)
    assert bound == pytest.approx(0.5 * (90 - 50 * math.sqrt(2)))
    assert bound == pytest.approx(9.64466, abs=1e-5)
    # The thesis prints 9.65 (rounded up); it is within a centimetre.
    assert abs(bound - 9.65) < 0.01


def test_two_agent_bounds_are_eqs_3_12_and_3_13():
    positions = [(0.0, 0.0), (-30.0, 40.0)]  # ||c_LF|| = 50
    assert collision_bound(positions) == pytest.approx(25.0)
    assert range_bound(positions, radio_range=80.0) == pytest.approx(15.0)
    assert range_bound(positions, radio_range=50.0) == 0.0


@PROPERTY
@given(connected_formations())
def test_bounds_defining_properties(formation):
    ids, positions, radio_range, _ = formation
    d = distance_matrix(positions)
    a = range_adjacency(positions, radio_range=radio_range)
    off = d[~np.eye(len(ids), dtype=bool)]
    # Collision: every pair is at least 2*bound apart, and one pair exactly.
    collision = collision_bound(positions)
    assert np.all(off >= 2 * collision)
    assert off.min() == pytest.approx(2 * collision)
    # Range: worst-case drift 2*eps + d_ij stays within r on every link, tight on one.
    bound = range_bound(positions, radio_range=radio_range, ids=ids)
    assert bound >= 0.0
    assert np.all(d[a] + 2 * bound <= radio_range + 1e-9)
    assert (d[a] + 2 * bound).max() == pytest.approx(radio_range)


def test_isolated_agent_raises_naming_it():
    positions = np.vstack([THESIS_POSITIONS, [(-300.0, 0.0)]])
    ids = THESIS_IDS + [6]
    with pytest.raises(FormationDisconnected, match=r"\[6\]") as info:
        range_bound(positions, radio_range=THESIS_RANGE, ids=ids)
    assert info.value.agents == (6,)
    assert isinstance(info.value, ValueError)
    clone = pickle.loads(pickle.dumps(info.value))
    assert clone.agents == (6,) and str(clone) == str(info.value)


def test_range_bound_default_ids_are_thesis_numbering():
    with pytest.raises(FormationDisconnected) as info:
        range_bound(THESIS_POSITIONS, radio_range=60.0)
    assert info.value.agents == (1, 2, 3, 4, 5)


def test_single_agent_bounds_are_unbounded():
    assert collision_bound([(0.0, 0.0)]) == math.inf
    assert range_bound([(0.0, 0.0)], radio_range=10.0) == math.inf


# ---------------------------------------------------------------------------
# Spanning trees


@pytest.mark.parametrize("kind", ["bfs", "mst"])
def test_thesis_spanning_tree_is_the_graph_itself(kind):
    parents = spanning_tree(
        THESIS_IDS, THESIS_POSITIONS, radio_range=THESIS_RANGE, root=1, kind=kind
    )
    assert parents == {1: None, 2: 1, 3: 1, 4: 2, 5: 3}
    assert tree_children(parents) == {1: [2, 3], 2: [4], 3: [5], 4: [], 5: []}
    assert tree_depth(parents) == {1: 0, 2: 1, 3: 1, 4: 2, 5: 2}
    assert tree_path_to_root(parents, 4) == [4, 2, 1]


@PROPERTY
@given(connected_formations(), st.sampled_from(["bfs", "mst"]))
def test_spanning_tree_defining_properties(formation, kind):
    ids, positions, radio_range, root = formation
    parents = spanning_tree(ids, positions, radio_range=radio_range, root=root, kind=kind)
    graph_edges = set(edges(ids, range_adjacency(positions, radio_range=radio_range)))
    assert list(parents) == ids
    assert [node for node, parent in parents.items() if parent is None] == [root]
    assert len(tree_edges(parents)) == len(ids) - 1
    assert tree_edges(parents) <= graph_edges
    for node in ids:
        path = tree_path_to_root(parents, node)
        assert path[0] == node and path[-1] == root
        assert len(set(path)) == len(path)


@PROPERTY
@given(connected_formations())
def test_bfs_depths_are_hop_distances_and_ties_follow_the_rule(formation):
    ids, positions, radio_range, root = formation
    a = range_adjacency(positions, radio_range=radio_range)
    parents = spanning_tree(ids, positions, radio_range=radio_range, root=root, kind="bfs")
    hops = csgraph.shortest_path(csr_matrix(a.astype(int)), unweighted=True)
    r = ids.index(root)
    depth = tree_depth(parents)
    assert {agent: int(hops[r, k]) for k, agent in enumerate(ids)} == depth
    assert parents == reference_bfs_parents(ids, a, root)


@PROPERTY
@given(connected_formations())
def test_mst_weight_matches_scipy_and_beats_bfs(formation):
    ids, positions, radio_range, root = formation
    d = distance_matrix(positions)
    a = range_adjacency(positions, radio_range=radio_range)
    scipy_weight = csgraph.minimum_spanning_tree(csr_matrix(np.where(a, d, 0.0))).sum()
    mst = spanning_tree(ids, positions, radio_range=radio_range, root=root, kind="mst")
    bfs = spanning_tree(ids, positions, radio_range=radio_range, root=root, kind="bfs")
    assert tree_weight(mst, ids, positions) == pytest.approx(scipy_weight)
    assert tree_weight(mst, ids, positions) <= tree_weight(bfs, ids, positions) + 1e-9


@PROPERTY
@given(connected_formations(), st.sampled_from(["bfs", "mst"]), st.randoms())
def test_spanning_tree_does_not_depend_on_input_order(formation, kind, rnd):
    ids, positions, radio_range, root = formation
    order = list(range(len(ids)))
    rnd.shuffle(order)
    tree = spanning_tree(ids, positions, radio_range=radio_range, root=root, kind=kind)
    shuffled = spanning_tree(
        [ids[k] for k in order], positions[order], radio_range=radio_range,
        root=root, kind=kind,
    )
    assert shuffled == tree


@pytest.mark.parametrize("radio_range, n_edges", [(10.0, 4), (15.0, 6)])
@pytest.mark.parametrize("kind", ["bfs", "mst"])
def test_square_with_cycle_gives_three_tree_edges_and_lower_id_wins(
    kind, radio_range, n_edges
):
    # Square: a cycle at r = 10, complete graph K4 at r = 15 (diagonals 14.1).
    ids = [1, 2, 3, 4]
    positions = np.array([(0.0, 0.0), (0.0, 10.0), (10.0, 0.0), (10.0, 10.0)])
    a = range_adjacency(positions, radio_range=radio_range)
    assert len(edges(ids, a)) == n_edges
    parents = spanning_tree(ids, positions, radio_range=radio_range, root=1, kind=kind)
    assert len(tree_edges(parents)) == 3
    if radio_range == 10.0:
        # Agent 4 can hang off 2 or 3 (equal hops, equal distance): lower id wins.
        assert parents == {1: None, 2: 1, 3: 1, 4: 2}
    elif kind == "bfs":
        assert parents == {1: None, 2: 1, 3: 1, 4: 1}
    else:
        # Kruskal over (d, min id, max id): 1-2, 1-3, 2-4 (all 10 m); diagonals unused.
        assert parents == {1: None, 2: 1, 3: 1, 4: 2}


def test_mst_keeps_coincident_agents_connected():
    # scipy treats a zero weight as "no edge"; the rank weights must not.
    ids = [1, 2, 3]
    positions = np.array([(0.0, 0.0), (0.0, 0.0), (5.0, 0.0)])
    parents = spanning_tree(ids, positions, radio_range=6.0, root=3, kind="mst")
    assert parents == {1: 3, 2: 1, 3: None}


def test_mst_differs_from_bfs_when_hops_and_metres_disagree():
    # Leader 1 reaches 2 and 3 directly, but 3 is much nearer to 2 than to 1.
    ids = [1, 2, 3]
    positions = np.array([(0.0, 0.0), (-10.0, 0.0), (-12.0, 8.0)])
    bfs = spanning_tree(ids, positions, radio_range=20.0, root=1, kind="bfs")
    mst = spanning_tree(ids, positions, radio_range=20.0, root=1, kind="mst")
    assert bfs == {1: None, 2: 1, 3: 1}
    assert mst == {1: None, 2: 1, 3: 2}


def test_spanning_tree_unreachable_agents_raise_naming_them():
    positions = np.array([(0, 0), (5, 0), (100, 0), (105, 0)], dtype=float)
    with pytest.raises(FormationDisconnected, match=r"\[30, 40\]") as info:
        spanning_tree([10, 20, 30, 40], positions, radio_range=10.0, root=10, kind="mst")
    assert info.value.agents == (30, 40)


def test_spanning_tree_argument_errors():
    with pytest.raises(ValueError, match="root 9"):
        spanning_tree(THESIS_IDS, THESIS_POSITIONS, radio_range=90.0, root=9, kind="bfs")
    with pytest.raises(ValueError, match="kind 'dfs'"):
        spanning_tree(THESIS_IDS, THESIS_POSITIONS, radio_range=90.0, root=1, kind="dfs")
    with pytest.raises(ValueError, match="unique"):
        spanning_tree([1, 1, 2, 3, 4], THESIS_POSITIONS, radio_range=90.0, root=1, kind="bfs")
    with pytest.raises(ValueError, match="align"):
        spanning_tree([1, 2], THESIS_POSITIONS, radio_range=90.0, root=1, kind="bfs")


@pytest.mark.parametrize(
    "parents, message",
    [
        ({1: None, 2: None}, "exactly one root"),
        ({1: None, 2: 3}, "not a node"),
        ({1: None, 2: 3, 3: 2}, "cycle"),
    ],
)
def test_malformed_trees_are_rejected(parents, message):
    with pytest.raises(ValueError, match=message):
        tree_children(parents)


def test_path_to_unknown_node_is_rejected():
    with pytest.raises(ValueError, match="node 7"):
        tree_path_to_root({1: None, 2: 1}, 7)


# ---------------------------------------------------------------------------
# Report and grid formations


def test_thesis_report_is_plain_json():
    report = formation_report(THESIS_IDS, THESIS_POSITIONS, radio_range=THESIS_RANGE)
    assert json.loads(json.dumps(report, allow_nan=False)) == report
    assert report["edges"] == [[1, 2], [1, 3], [2, 4], [3, 5]]
    assert report["laplacian"] == THESIS_L.tolist()
    assert report["components"] == 1
    assert report["laplacian_eigenvalues"][0] == 0.0
    assert report["collision_bound"] == pytest.approx(25 * math.sqrt(2))
    assert report["range_bound"] == pytest.approx(9.64466, abs=1e-5)
    assert report["disconnected"] == []


def test_report_of_disconnected_formation():
    positions = np.vstack([THESIS_POSITIONS, [(-300.0, 0.0)]])
    report = formation_report(THESIS_IDS + [6], positions, radio_range=THESIS_RANGE)
    json.dumps(report, allow_nan=False)
    assert report["range_bound"] is None
    assert report["disconnected"] == [6]
    assert report["components"] == 2
    assert report["laplacian_eigenvalues"][:2] == [0.0, 0.0]


@pytest.mark.parametrize("n, cols, rows", [(1, 1, 1), (5, 3, 2), (25, 5, 5), (100, 10, 10)])
def test_grid_formation_benchmark_sizes(n, cols, rows):
    grid = grid_formation(n, spacing=20.0)
    assert grid.shape == (n, 2)
    np.testing.assert_array_equal(grid[0], [0.0, 0.0])
    assert np.all(grid[:, 0] <= 0.0)
    assert len(np.unique(grid[:, 1])) == cols
    assert len(np.unique(grid[:, 0])) == rows


def test_grid_formation_is_row_major():
    np.testing.assert_array_equal(
        grid_formation(5, spacing=10.0),
        [(0, 0), (0, 10), (0, 20), (-10, 0), (-10, 10)],
    )


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(min_value=2, max_value=150), st.sampled_from([1.0, 7.5, 30.0]))
def test_grid_formation_properties(n, spacing):
    grid = grid_formation(n, spacing=spacing)
    ids = list(range(1, n + 1))
    cols = len(np.unique(grid[:, 1]))
    rows = len(np.unique(grid[:, 0]))
    assert cols - rows in (0, 1) and rows * cols >= n
    assert len(np.unique(grid, axis=0)) == n
    assert collision_bound(grid) == pytest.approx(spacing / 2)
    # Connected at r = spacing (4-neighbour lattice); tree reaches everyone.
    a = range_adjacency(grid, radio_range=spacing)
    assert connected_components(a) == 1
    assert range_bound(grid, radio_range=spacing) == pytest.approx(0.0, abs=1e-12)
    parents = spanning_tree(ids, grid, radio_range=spacing, root=1, kind="bfs")
    # Hop distance in the lattice is the Manhattan distance in grid steps.
    manhattan = np.rint((-grid[:, 0] + grid[:, 1]) / spacing).astype(int)
    assert tree_depth(parents) == dict(zip(ids, manhattan.tolist()))


@pytest.mark.parametrize("n, spacing", [(0, 1.0), (3, 0.0), (3, -1.0), (True, 1.0), (2.5, 1.0)])
def test_grid_formation_rejects_bad_arguments(n, spacing):
    with pytest.raises(ValueError):
        grid_formation(n, spacing=spacing)


@pytest.mark.parametrize("name", ["checks", "graph", "bounds", "trees", "report"])
def test_module_is_pure_math(name):
    import importlib

    module = importlib.import_module(f"auvfleet.agents.formation.{name}")
    source = open(module.__file__, encoding="utf-8").read()
    assert "zenoh" not in source
    assert "open(" not in source
    assert set(module.__all__) <= set(dir(module))


@pytest.mark.parametrize("n, edges", [(5, 8), (25, 72), (100, 342)])
def test_bench_grid_links_per_agent_are_the_kings_graph(n, edges):
    # 40 m spacing, range 60 m: grid and diagonal neighbours. 5 agents: a 3 + 2 grid;
    # a full c x c grid has 2 c (c - 1) straight and 2 (c - 1)^2 diagonal links
    from bench.bench_fleet import mean_degree

    assert mean_degree(n) == pytest.approx(2 * edges / n)


@PROPERTY
@given(random_graphs(), st.integers(min_value=0, max_value=13))
def test_hop_levels_are_scipys_unweighted_shortest_paths(a, root):
    """hop_levels (no scipy import) equals csgraph.shortest_path on any graph, disconnected ones too."""
    root = root % a.shape[0]
    want = csgraph.shortest_path(csr_matrix(a.astype(int)), unweighted=True, indices=root)
    got = hop_levels(a, root)
    assert got.tolist() == [int(h) if np.isfinite(h) else -1 for h in want]


def test_hop_levels_refuses_a_root_outside_the_graph():
    with pytest.raises(ValueError, match="outside"):
        hop_levels(np.zeros((3, 3), dtype=bool), 3)


def test_a_flooding_agent_starts_without_scipy():
    """Broadcast agents load neither scipy nor the leader's gamma^k code at start-up (0.37 s of CPU each)."""
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys\n"
        "from auvfleet.protocol.scenario import load_scenario\n"
        "from auvfleet.agents.config import AgentConfig\n"
        "from auvfleet.agents.core import AgentCore\n"
        "import auvfleet.agents.shell\n"
        f"scn = load_scenario({str(EXAMPLES / 'example5.toml')!r})\n"
        "for i in scn.ids:\n"
        "    AgentCore(AgentConfig.from_scenario(scn, i, dissemination='broadcast'), pid=1)\n"
        "print(sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.')))\n"
    )
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
