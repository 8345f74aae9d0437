"""``auvfleet plan``'s radio: each formation link's delivery probability, and one round's chance to reach everyone.

A frame over distance d reaches one receiver with probability q(d) = p(d) (1 - loss)
inside the hard cut-off ``radio.range`` and 0 beyond it, independently per (frame,
receiver) (:mod:`auvfleet.world.fading`, the relay's draws). A round's waypoint
reaches every agent when every follower hears it before its listening window closes
(DESIGN "One stop", step 4):

* **broadcast** (eq. 3.14): every agent that has the waypoint floods it once, so with
  one transmission each, zero latency, the informed set is the set reachable from the
  leader in a random digraph whose arc i -> j is present with q(|c_i - c_j|). Its
  probability is exact over the subsets containing the leader (3^(M-1) terms):
  C(S) = 1 - sum over T < S, leader in T, of C(T) prod_{i in T, j in S \\ T} (1 - q_ij);
* **a tree** (eq. 3.15): each parent sends once to each child, so with one
  transmission the round reaches everyone with probability prod over the tree's links
  of q_e (exact); with re-sends and latency, exactly by a recursion over the tree
  (:func:`tree_exact_timed`).

With ``comms.hold > 0`` the leader and every agent that has the waypoint re-send it
every ``resend_interval`` while holding and once more as they leave (agents/core.py,
agents/diving.py), and a frame counts only if it arrives (``latency`` after it left)
within the receiver's ``listen_window``: flooding's rounds are then estimated by
Monte Carlo (a stated sample count from a fixed seed, with the binomial standard error). The
model is the nominal formation (every agent on its waypoint's slot) or every link
stretched to |c_ij| + 2 eps (each link's worst case on its own, as eq. 3.19 bounds
it); it ignores bitrate, frame limits, rate limits and outages.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from auvfleet.protocol.scenario import Radio, Scenario
from auvfleet.world.fading import delivery_probability

__all__ = ["link_probability", "tx_offsets", "flood_exact", "tree_exact", "tree_exact_timed", "round_monte_carlo",
           "radio_plan",
           "MC_SAMPLES", "EXACT_MAX_AGENTS", "MC_MAX_AGENTS"]

#: Monte Carlo samples per estimate (the standard error is at most 0.5 / sqrt(MC_SAMPLES) = 0.0016)
MC_SAMPLES = 100_000
#: flooding's exact sum has 3^(M-1) terms: beyond this many agents, Monte Carlo
EXACT_MAX_AGENTS = 10
#: flooding's Monte Carlo holds samples x M x M arrays: beyond this many agents it is not estimated
MC_MAX_AGENTS = 100
_MIN_DIVE = 1e-6  # agents.planner.MIN_DIVE: the last re-send is before the hold's end by more than this


def link_probability(radio: Radio, d: np.ndarray | float) -> np.ndarray:
    """q(d) = p(d) (1 - loss) for d <= range, else 0: one frame reaching one receiver at distance d (metres)."""
    d = np.asarray(d, dtype=float)
    q = delivery_probability(radio, d) * (1.0 - radio.loss)
    return np.where(d <= radio.range, q, 0.0)


def tx_offsets(scenario: Scenario) -> list[float]:
    """When an agent holding a waypoint sends it, after it got it (or planned it): [0] without a hold.

    With ``comms.hold`` h > 0: at 0, every ``resend_interval`` while before h - MIN_DIVE,
    and at h as it leaves (agents/core.py ``_on_timer``, agents/diving.py ``_adopt``).
    """
    c = scenario.comms
    if c.hold <= 0:
        return [0.0]
    out = [0.0]
    m = 1
    while m * c.resend_interval < c.hold - _MIN_DIVE:
        out.append(m * c.resend_interval)
        m += 1
    out.append(c.hold)
    return out


def flood_exact(q: np.ndarray, root: int) -> float:
    """P(every node is reachable from ``root``) in the random digraph with arc i -> j present with q[i, j].

    Flooding with one transmission per agent and zero latency (eq. 3.14). C(S), the
    probability that every node of S is reached using arcs inside S, over the subsets S
    containing the root: C(S) = 1 - sum_{T < S, root in T} C(T) prod_{i in T, j in S\\T} (1 - q_ij).
    """
    M = q.shape[0]
    others = [j for j in range(M) if j != root]
    n = len(others)
    # miss[j][t]: prod over i in T of (1 - q_ij), T given by the bitmask t over `others` plus the root
    miss = np.ones((M, 1 << n))
    for t in range(1 << n):
        members = [root] + [others[b] for b in range(n) if t >> b & 1]
        for j in range(M):
            miss[j, t] = float(np.prod([1.0 - q[i, j] for i in members]))
    C = np.zeros(1 << n)
    for s in range(1 << n):
        total = 0.0
        t = (s - 1) & s  # the proper subsets of s (with the root in each)
        while True:
            if t != s:
                prod = C[t]
                rest = s & ~t
                b = 0
                while rest:
                    if rest & 1:
                        prod *= miss[others[b], t]
                    rest >>= 1
                    b += 1
                total += prod
            if t == 0:
                break
            t = (t - 1) & s
        C[s] = 1.0 - total
    return float(min(1.0, max(0.0, C[(1 << n) - 1])))


def tree_exact(q: np.ndarray, links: list[tuple[int, int]]) -> float:
    """prod over the tree's links (parent, child) of q: one transmission per link (eq. 3.15)."""
    return float(np.prod([q[p, c] for p, c in links])) if links else 1.0


def tree_exact_timed(q: np.ndarray, links: list[tuple[int, int]], root: int, *, offsets: list[float],
                     latency: float, window: float) -> float:
    """A tree's round with re-sends and latency, exactly: F_root(0) of the recursion over the tree

    F_v(tau) = prod_{c child of v} sum_m (1 - q_vc)^m q_vc [t_m <= window] F_c(t_m), t_m = tau + s_m + latency:
    v has the waypoint at tau and sends it at tau + s_m (``offsets``), each try reaching c
    with q_vc independently; c must have it within ``window`` of the round's start, and
    then sends on from then. One transmission and no latency is :func:`tree_exact`.
    """
    if window <= 0 and links:
        return 0.0
    children: dict[int, list[int]] = {}
    for a, b in links:
        children.setdefault(a, []).append(b)
    memo: dict[tuple[int, float], float] = {}

    def f(v: int, tau: float) -> float:
        key = (v, round(tau, 9))
        hit = memo.get(key)
        if hit is not None:
            return hit
        out = 1.0
        for c in children.get(v, ()):
            qc = float(q[v, c])
            total, miss = 0.0, 1.0
            for s_m in offsets:
                t = tau + s_m + latency
                if t > window + 1e-12:
                    break
                total += miss * qc * f(c, t)
                miss *= 1.0 - qc
            out *= total
        memo[key] = out
        return out

    return f(root, 0.0)


def round_monte_carlo(q: np.ndarray, root: int, *, arcs: np.ndarray | None, offsets: list[float], latency: float,
                      window: float, samples: int = MC_SAMPLES, seed: int = 0) -> tuple[float, float]:
    """P(one round's waypoint reaches every agent in time), by Monte Carlo: (estimate, standard error).

    Each agent that has the waypoint at time tau sends it at tau + offsets (one
    independent draw per (frame, receiver), success q[i, j]); j has it at the first
    arrival tau_i + offset + latency over the senders i; it counts, and j sends on,
    when that is within ``window`` of the round's start. ``arcs`` (M, M) bool: who
    sends to whom (None: everyone, flooding). First arrivals by Bellman-Ford, vectorised
    over the samples.
    """
    M = q.shape[0]
    if M == 1:
        return 1.0, 0.0
    if window <= 0:
        return 0.0, 0.0
    rng = np.random.default_rng(seed)
    off = np.asarray(offsets, dtype=float)
    samples = mc_samples(M, len(off), samples)
    # the first successful transmission of i to j: its index among the offsets, or none
    ok = rng.random((samples, M, M, len(off))) < q[None, :, :, None]
    if arcs is not None:
        ok &= arcs[None, :, :, None]
    ok[:, np.arange(M), np.arange(M), :] = False
    first = np.argmax(ok, axis=3)
    delay = np.where(ok.any(axis=3), off[first] + latency, np.inf)
    dist = np.full((samples, M), np.inf)
    dist[:, root] = 0.0
    for _ in range(M - 1):
        live = np.where(dist <= window + 1e-12, dist, np.inf)
        cand = (live[:, :, None] + delay).min(axis=1)
        new = np.minimum(dist, cand)
        if np.array_equal(new, dist):
            break
        dist = new
    hit = np.all(dist <= window + 1e-12, axis=1)
    p = float(hit.mean())
    return p, math.sqrt(p * (1.0 - p) / samples)


def mc_samples(M: int, n_tx: int, wanted: int = MC_SAMPLES) -> int:
    """The samples a Monte Carlo over M agents with n_tx transmissions draws: ``wanted``, fewer for large
    fleets (about 4e6 draws at most, at least 200 samples; beyond MC_MAX_AGENTS none)."""
    return int(min(wanted, max(200, 4_000_000 // (M * M * n_tx))))


def radio_plan(scenario: Scenario, positions: np.ndarray, trees: Mapping[str, list[tuple[int, int]] | None],
               edges: list[tuple[int, int]]) -> dict[str, Any]:
    """The ``radio`` section of ``auvfleet plan``: link and round delivery probabilities.

    ``positions`` (M, 2) the nominal positions in ``scenario.ids`` order; ``trees`` maps
    "bfs"/"mst" to the tree's (parent, child) links (None: cannot be built); ``edges``
    the formation graph's links [i, j] at range r.
    """
    radio = scenario.radio
    ids = scenario.ids
    index = {i: n for n, i in enumerate(ids)}
    eps = scenario.mission.epsilon
    diff = positions[:, None, :] - positions[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    root = index[scenario.leader_id]
    offsets = tx_offsets(scenario)
    latency = radio.latency
    window = scenario.comms.listen_window
    one_try = len(offsets) == 1 and latency == 0 and radio.bitrate == 0 and window > 0
    M = len(ids)
    n_rounds = scenario_rounds(scenario)
    out: dict[str, Any] = {
        "model": radio.model,
        "range": None if math.isinf(radio.range) else radio.range,
        "loss": radio.loss,
        "transmissions": len(offsets),
        "links": [],
        "rounds": {},
        "n_rounds": n_rounds,
    }
    for i, j in edges:
        d = float(dist[index[i], index[j]])
        out["links"].append({"link": [i, j], "length": d, "p_nominal": float(link_probability(radio, d)),
                             "p_stretched": float(link_probability(radio, d + 2 * eps))})
    for case, extra in (("nominal", 0.0), ("stretched", 2 * eps)):
        q = link_probability(radio, dist + extra)
        np.fill_diagonal(q, 0.0)
        schemes: dict[str, list[tuple[int, int]] | None] = {"broadcast": None}
        schemes.update({f"tree-{k}": v for k, v in trees.items()})
        for name, links in schemes.items():
            if name != "broadcast" and links is None:
                continue
            if links is None:
                arcs = None
            else:
                arcs = np.zeros((M, M), dtype=bool)
                for a, b in links:
                    arcs[index[a], index[b]] = True
            if links is not None:
                tree = [(index[a], index[b]) for a, b in links]
                if one_try:
                    p, method = tree_exact(q, tree), "exact (product over the tree's links)"
                else:
                    p = tree_exact_timed(q, tree, root, offsets=offsets, latency=latency, window=window)
                    method = "exact (over the tree, each link's tries within the window)"
                se = 0.0
            elif one_try and np.all((q == 0.0) | (q == 1.0)):  # a sure graph (the disc without loss): reachability
                p, method = _reaches_all(q > 0.5, root), "exact (every link sure or absent: graph reachability)"
                se = 0.0
            elif one_try and M <= EXACT_MAX_AGENTS:
                p, method = flood_exact(q, root), f"exact (flooding: reachability over the {3 ** (M - 1)} subset pairs)"
                se = 0.0
            elif M <= MC_MAX_AGENTS:
                p, se = round_monte_carlo(q, root, arcs=arcs, offsets=offsets, latency=latency, window=window)
                method = f"monte carlo ({mc_samples(M, len(offsets))} samples, seed 0)"
            else:
                p, se, method = None, None, f"not estimated beyond {MC_MAX_AGENTS} agents"
            row = out["rounds"].setdefault(name, {})
            row[f"p_{case}"] = p
            row[f"stderr_{case}"] = se
            row[f"method_{case}"] = method
            row[f"p_all_rounds_{case}"] = None if p is None else p ** n_rounds
    return out


def _reaches_all(adj: np.ndarray, root: int) -> float:
    """1.0 when every node is reachable from root over the arcs adj[i, j], else 0.0."""
    seen = np.zeros(adj.shape[0], dtype=bool)
    seen[root] = True
    frontier = seen.copy()
    while frontier.any():
        nxt = adj[frontier].any(axis=0) & ~seen
        seen |= nxt
        frontier = nxt
    return 1.0 if seen.all() else 0.0


def scenario_rounds(scenario: Scenario) -> int:
    """The rounds a mission disseminates a waypoint in: N waypoints, plus the final approach when t_f > 0."""
    from auvfleet.mission.schedule import waypoint_schedule

    m = scenario.mission
    sch = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma)
    return int(sch.last_stop)
