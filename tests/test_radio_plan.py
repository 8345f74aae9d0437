"""``auvfleet plan``'s radio (issue 25, section 3): link and round delivery probabilities.

Closed forms (the disc gives 1 within range and 0 beyond; a tree's round is the product
of its links' for one try; a star with n tries is (1 - (1 - q)^n)^k), flooding's exact
sum against brute force over every arc set, and the Monte Carlo within its error of
the exact values.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from auvfleet.cli import app
from auvfleet.plan import plan_scenario
from auvfleet.protocol.scenario import Radio, load_scenario
from auvfleet.radio_plan import (flood_exact, link_probability, round_monte_carlo, tree_exact, tree_exact_timed,
                                 tx_offsets)

from .conftest import EXAMPLES

LOGISTIC = {"radio.model": "logistic", "radio.d50": 80.0, "radio.width": 5.0}


def _brute_flood(q: np.ndarray, root: int) -> float:
    """P(all reachable from root), summing over every set of present arcs."""
    M = q.shape[0]
    arcs = [(i, j) for i in range(M) for j in range(M) if i != j]
    total = 0.0
    for present in itertools.product((False, True), repeat=len(arcs)):
        w = 1.0
        adj = {i: [] for i in range(M)}
        for (i, j), on in zip(arcs, present):
            w *= q[i, j] if on else 1.0 - q[i, j]
            if on:
                adj[i].append(j)
        seen, todo = {root}, [root]
        while todo:
            for j in adj[todo.pop()]:
                if j not in seen:
                    seen.add(j)
                    todo.append(j)
        total += w * (len(seen) == M)
    return total


def test_the_disc_delivers_within_range_and_nothing_beyond():
    r = Radio(range=90.0)
    assert link_probability(r, np.array([0.0, 89.9, 90.0, 90.1])).tolist() == [1.0, 1.0, 1.0, 0.0]
    assert link_probability(Radio(range=90.0, loss=0.25), 50.0) == 0.75
    p = plan_scenario(load_scenario(EXAMPLES / "example3.toml"))["radio"]
    assert {lk["p_nominal"] for lk in p["links"]} == {1.0}  # 70.7 m links
    assert {lk["p_stretched"] for lk in p["links"]} == {0.0}  # 70.7 + 20 > 90 m
    for name in ("broadcast", "tree-bfs", "tree-mst"):
        assert p["rounds"][name]["p_nominal"] == 1.0 and p["rounds"][name]["p_stretched"] == 0.0
    p5 = plan_scenario(load_scenario(EXAMPLES / "example5.toml"))["radio"]
    assert p5["rounds"]["broadcast"]["p_nominal"] == 1.0


def test_a_trees_round_is_the_product_of_its_links():
    scn = load_scenario(EXAMPLES / "example3.toml", overrides=LOGISTIC)
    plan = plan_scenario(scn)
    q = 1.0 / (1.0 + math.exp((math.hypot(50, 50) - 80.0) / 5.0))
    for kind in ("bfs", "mst"):
        links = plan["trees"][kind]["links"]
        assert len(links) == 4
        row = plan["radio"]["rounds"][f"tree-{kind}"]
        assert row["p_nominal"] == pytest.approx(q**4, rel=1e-12) and row["stderr_nominal"] == 0.0
        assert row["p_all_rounds_nominal"] == pytest.approx(q ** (4 * 25), rel=1e-9)
    # example 3's graph at 90 m is itself a tree: flooding has no other path
    assert plan["radio"]["rounds"]["broadcast"]["p_nominal"] == pytest.approx(q**4, rel=1e-12)
    assert all(lk["p_nominal"] == pytest.approx(q) for lk in plan["radio"]["links"])


def test_flooding_exact_equals_brute_force():
    rng = np.random.default_rng(5)
    for M in (2, 3, 4):
        q = rng.uniform(0.0, 1.0, (M, M))
        np.fill_diagonal(q, 0.0)
        assert flood_exact(q, 0) == pytest.approx(_brute_flood(q, 0), abs=1e-12)
        assert flood_exact(q, M - 1) == pytest.approx(_brute_flood(q, M - 1), abs=1e-12)
    # a triangle with one weak direct arc: flooding beats the direct link
    q = np.array([[0, 0.9, 0.2], [0.9, 0, 0.9], [0.2, 0.9, 0]])
    # 1 hears 0 and 2 hears 0 or 1; or 1 misses 0, 2 hears 0 and 1 hears 2
    assert flood_exact(q, 0) == pytest.approx(0.9 * (1 - 0.8 * 0.1) + 0.1 * 0.2 * 0.9, abs=1e-12)
    assert flood_exact(q, 0) > tree_exact(q, [(0, 1), (1, 2)])


def test_the_monte_carlo_agrees_with_the_exact_values():
    rng = np.random.default_rng(9)
    q = rng.uniform(0.3, 1.0, (5, 5))
    np.fill_diagonal(q, 0.0)
    p, se = round_monte_carlo(q, 0, arcs=None, offsets=[0.0], latency=0.0, window=2.0)
    exact = flood_exact(q, 0)
    assert 0 < se < 0.01 and abs(p - exact) < 4 * se, (p, se, exact)
    links = [(0, 1), (0, 2), (1, 3), (2, 4)]
    arcs = np.zeros((5, 5), dtype=bool)
    for a, b in links:
        arcs[a, b] = True
    p, se = round_monte_carlo(q, 0, arcs=arcs, offsets=[0.0], latency=0.0, window=2.0)
    assert abs(p - tree_exact(q, links)) < 4 * se


def test_re_sends_count_while_the_window_is_open():
    q = np.full((4, 4), 0.4)
    np.fill_diagonal(q, 0.0)
    star = np.zeros((4, 4), dtype=bool)
    star[0, 1:] = True
    offsets = [0.0, 0.2, 0.4, 0.5]
    for window, tries in ((2.0, 4), (0.25, 2), (0.1, 1)):
        p, se = round_monte_carlo(q, 0, arcs=star, offsets=offsets, latency=0.0, window=window)
        exact = (1 - 0.6**tries) ** 3
        assert abs(p - exact) < 4 * max(se, 1e-3), (window, p, exact)
    # latency pushes the later tries out of the window
    p, se = round_monte_carlo(q, 0, arcs=star, offsets=offsets, latency=0.2, window=0.45)
    assert abs(p - (1 - 0.6**2) ** 3) < 4 * se
    scn = load_scenario(EXAMPLES / "example3.toml", overrides={"comms.hold": 0.5, "comms.resend_interval": 0.2})
    assert tx_offsets(scn) == [0.0, 0.2, 0.4, 0.5]
    assert tx_offsets(load_scenario(EXAMPLES / "example3.toml")) == [0.0]


def test_plan_json_and_text_show_the_radio():
    res = CliRunner().invoke(app, ["plan", str(EXAMPLES / "example3.toml"), "--json"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.output)["radio"]
    assert r["model"] == "disc" and set(r["rounds"]) == {"broadcast", "tree-bfs", "tree-mst"}
    assert {"p_nominal", "p_stretched", "stderr_nominal", "method_nominal"} <= set(r["rounds"]["broadcast"])
    res = CliRunner().invoke(app, ["plan", str(EXAMPLES / "example3.toml")])
    assert "link 1-2  70.71 m: 1.0000 / 0.0000" in res.output
    assert "broadcast  1.0000 / 0.0000" in res.output


def test_a_trees_round_with_re_sends_is_exact_and_the_monte_carlo_agrees():
    rng = np.random.default_rng(3)
    q = rng.uniform(0.4, 0.95, (6, 6))
    links = [(0, 1), (0, 2), (1, 3), (3, 4), (2, 5)]
    arcs = np.zeros((6, 6), dtype=bool)
    for a, b in links:
        arcs[a, b] = True
    # one try: the product of the links
    assert tree_exact_timed(q, links, 0, offsets=[0.0], latency=0.0, window=2.0) == pytest.approx(tree_exact(q, links))
    # every try of every depth within the window: each link gets n tries
    n3 = float(np.prod([1 - (1 - q[a, b]) ** 3 for a, b in links]))
    assert tree_exact_timed(q, links, 0, offsets=[0.0, 0.5, 1.0], latency=0.0, window=5.0) == pytest.approx(n3)
    # a tight window and latency: only the recursion knows; the Monte Carlo agrees with it
    for offsets, latency, window in (([0.0, 0.5, 1.0], 0.0, 1.2), ([0.0, 0.2, 0.4, 0.5], 0.1, 0.75)):
        exact = tree_exact_timed(q, links, 0, offsets=offsets, latency=latency, window=window)
        p, se = round_monte_carlo(q, 0, arcs=arcs, offsets=offsets, latency=latency, window=window)
        assert exact < n3 and abs(p - exact) < 4 * se, (offsets, latency, window, p, se, exact)


def test_plan_uses_the_exact_tree_with_re_sends():
    scn = load_scenario(EXAMPLES / "example3.toml", overrides={**LOGISTIC, "comms.hold": 1.0})
    rounds = plan_scenario(scn)["radio"]["rounds"]
    q = 1.0 / (1.0 + math.exp((math.hypot(50, 50) - 80.0) / 5.0))
    for kind in ("tree-bfs", "tree-mst"):  # tries at 0, 0.5 and 1 s, all within the 2 s window at depth 2
        assert rounds[kind]["p_nominal"] == pytest.approx((1 - (1 - q) ** 3) ** 4) and rounds[kind]["stderr_nominal"] == 0
    b = rounds["broadcast"]
    assert b["method_nominal"].startswith("monte carlo") and abs(b["p_nominal"] - (1 - (1 - q) ** 3) ** 4) < 4 * max(
        b["stderr_nominal"], 1e-4)
