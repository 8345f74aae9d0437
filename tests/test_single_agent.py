"""Chapter 2 on the in-process engine: theorems 1-3, eqs. 2.30/2.37/2.41/2.42, the
schedule of the thesis's examples, reachability conditions 1-3 and u_max clipping.

Every check reads the run record of :func:`auvfleet.engine.run_inproc`; stop k of an
agent holds the true position ``x`` at stop k, the waypoint ``W_k`` the dive aimed
for, the drift ``delta_k = x_k - W_k`` (eq. 2.25), the dive's control ``u`` and the
true current ``omega`` of the dive (``current``, known to the world only).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from auvfleet.agents.reachability import harmonic, reachability
from auvfleet.mission.schedule import waypoint_schedule
from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
PROPERTY = settings(max_examples=25, deadline=None, derandomize=True)
TOL = 1e-9
BIG_U = 1e9  # u_max large enough that nothing clips


def single(
    *,
    t_target: float = 140.0,
    epsilon: float = 20.0,
    gamma: float = 2.5,
    u_max: float = BIG_U,
    start: tuple[float, float] = (0.0, 0.0),
    target: tuple[float, float] = (500.0, 500.0),
    t0: float = 0.0,
    current: dict[str, Any] | None = None,
    clock: dict[str, Any] | None = None,
    gps: dict[str, Any] | None = None,
    seed: int = 1,
) -> Any:
    """A one-agent scenario (defaults: the mission of examples 1 and 2)."""
    agent: dict[str, Any] = {"id": 1, "role": "leader"}
    if clock is not None:
        agent["clock"] = clock
    data: dict[str, Any] = {
        "name": "single",
        "seed": seed,
        "mission": {
            "t0": t0, "t_target": t_target, "epsilon": epsilon, "gamma": gamma,
            "u_max": u_max, "start": list(start), "target": list(target),
        },
        "current": current or {"model": "none"},
        "agents": [agent],
    }
    if gps is not None:
        data["gps"] = gps
    return parse_scenario(data)


def stops_of(record: dict[str, Any], agent: int = 1) -> list[dict[str, Any]]:
    return record["agents"][str(agent)]["stops"]


def stop(record: dict[str, Any], k: int, agent: int = 1) -> dict[str, Any]:
    found = [s for s in stops_of(record, agent) if s["k"] == k]
    assert len(found) == 1, f"agent {agent} has {len(found)} records of stop {k}"
    return found[0]


def vec(v: Any) -> np.ndarray:
    return np.asarray(v, dtype=float)


THESIS_CURRENT = {"model": "normal-per-dive", "mean": [-1.0, 1.0], "cov": [[0.25, 0.0], [0.0, 0.25]]}

# hypothesis strategies -----------------------------------------------------------
coord = st.floats(min_value=-800.0, max_value=800.0, allow_nan=False)
mean_c = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
chol = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
chol_off = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


@st.composite
def missions(draw: st.DrawFn) -> dict[str, Any]:
    """Open-ended missions: eps, gamma, t0, N in 1..30, a fractional remainder, any start and target."""
    eps = draw(st.floats(min_value=1.0, max_value=50.0))
    gamma = draw(st.floats(min_value=0.2, max_value=5.0))
    n = draw(st.integers(min_value=1, max_value=30))
    frac = draw(st.sampled_from([0.0, 0.25, 0.5, 0.9]))
    t0 = draw(st.sampled_from([0.0, 37.5, -20.0]))  # t0 != 0: the general law of docs/thesis-reading.md, note 3
    t_eps = eps / gamma
    return {
        "epsilon": eps, "gamma": gamma, "t0": t0, "t_target": t0 + t_eps * (n + frac),
        "start": (draw(coord), draw(coord)), "target": (draw(coord), draw(coord)),
    }


@st.composite
def normal_currents(draw: st.DrawFn) -> dict[str, Any]:
    """N(mu, Sigma) with Sigma = L L^T for a random lower-triangular L (always PSD)."""
    a, c, b = draw(chol), draw(chol), draw(chol_off)
    sigma = [[a * a, a * b], [a * b, b * b + c * c]]
    return {"model": "normal-per-dive", "mean": [draw(mean_c), draw(mean_c)], "cov": sigma}


# --- theorems 1 and 2 (eqs. 2.28, 2.35) -------------------------------------------------


def check_theorem_1_2(record: dict[str, Any], scn: Any) -> None:
    n = record["schedule"]["n_waypoints"]
    s_n = stop(record, n)
    target = vec(scn.mission.target)
    # x(t_N) = x_target + delta_N, delta_N as the agent measured it ...
    np.testing.assert_allclose(vec(s_n["x"]), target + vec(s_n["drift"]), rtol=0, atol=TOL)
    # ... and delta_N = omega_N * (dive length) from the world's truth (eq. 2.6)
    prev = stop(record, n - 1)
    dt = s_n["t"] - prev["t_depart"]
    np.testing.assert_allclose(vec(s_n["drift"]), vec(s_n["current"]) * dt, rtol=0, atol=TOL)
    assert record["agents"]["1"]["error_at_tN"] == pytest.approx(
        float(np.hypot(*s_n["drift"])), abs=TOL
    )
    assert not record["agents"]["1"]["clipped_stops"]


@pytest.mark.parametrize("strategy", ["h1", "h2"])
@pytest.mark.parametrize("seed", range(8))
def test_theorems_1_2_thesis_disturbance_many_seeds(strategy: str, seed: int) -> None:
    scn = single(current=THESIS_CURRENT, seed=seed)
    record = run_inproc(scn, strategy=strategy)
    assert record["complete"]
    assert record["agents"]["1"]["status"] == "arrived"
    check_theorem_1_2(record, scn)


@pytest.mark.parametrize("strategy", ["h1", "h2"])
@PROPERTY
@given(mission=missions(), current=normal_currents(), seed=st.integers(0, 2**31))
def test_theorems_1_2_any_disturbance(strategy: str, mission: dict[str, Any], current: dict[str, Any], seed: int) -> None:
    scn = single(current=current, seed=seed, **mission)
    record = run_inproc(scn, strategy=strategy)
    check_theorem_1_2(record, scn)


@pytest.mark.parametrize("strategy", ["h1", "h2"])
@PROPERTY
@given(
    mission=missions(),
    direction=st.floats(min_value=0.0, max_value=2 * math.pi),
    fraction=st.floats(min_value=0.0, max_value=0.999),
)
def test_bounded_current_keeps_every_stop_within_eps(
    strategy: str, mission: dict[str, Any], direction: float, fraction: float
) -> None:
    """|omega| <= gamma => ||delta_k|| <= gamma t_eps = eps at every stop (eq. 2.26)."""
    w = fraction * mission["gamma"] * np.array([math.cos(direction), math.sin(direction)])
    scn = single(current={"model": "constant", "mean": w.tolist()}, **mission)
    record = run_inproc(scn, strategy=strategy)
    check_theorem_1_2(record, scn)
    eps = mission["epsilon"]
    t_eps = record["schedule"]["t_eps"]
    for s in stops_of(record)[1 : record["schedule"]["n_waypoints"] + 1]:
        np.testing.assert_allclose(vec(s["drift"]), w * t_eps, rtol=0, atol=TOL)  # closed form
        assert math.dist(s["x"], s["waypoint"]) <= eps + TOL


@pytest.mark.parametrize("strategy", ["h1", "h2"])
@pytest.mark.parametrize("seed", range(4))
def test_tiny_sigma_normal_current_keeps_every_stop_within_eps(strategy: str, seed: int) -> None:
    # |mu| = 1.4 < gamma = 2.5 and sigma = 1e-3: |omega| <= gamma with overwhelming odds
    cur = {"model": "normal-per-dive", "mean": [-1.0, 1.0], "cov": [[1e-6, 0.0], [0.0, 1e-6]]}
    record = run_inproc(single(current=cur, seed=seed), strategy=strategy)
    for s in stops_of(record)[1:]:
        assert np.hypot(*s["current"]) <= 2.5
        if s["k"] <= record["schedule"]["n_waypoints"]:
            assert math.dist(s["x"], s["waypoint"]) <= 20.0 + TOL


# --- theorem 3: the final approach (eqs. 2.43-2.46, docs/thesis-reading.md, note 2) ------------------------------


@pytest.mark.parametrize("strategy", ["h1", "h2"])
def test_final_approach_without_current_lands_on_target(strategy: str) -> None:
    record = run_inproc(single(), strategy=strategy)  # example 1's plan: t_f = 4 s
    sch = record["schedule"]
    assert sch["t_f"] == pytest.approx(4.0)
    stops = stops_of(record)
    assert [s["k"] for s in stops] == list(range(sch["n_waypoints"] + 2))
    final = stops[-1]
    np.testing.assert_allclose(final["x"], [500.0, 500.0], rtol=0, atol=TOL)
    assert final["t"] == pytest.approx(140.0, abs=TOL)
    assert record["agents"]["1"]["final_error"] <= TOL


@pytest.mark.parametrize("strategy", ["h1", "h2"])
@pytest.mark.parametrize("seed", range(3))
def test_final_approach_control_is_minus_drift_over_tf(strategy: str, seed: int) -> None:
    """u_f = -delta_N / t_f (eq. 2.43 with docs/thesis-reading.md, note 2), and W_f = x_target (eq. 2.44)."""
    record = run_inproc(single(current=THESIS_CURRENT, seed=seed), strategy=strategy)
    n = record["schedule"]["n_waypoints"]
    s_n, s_f = stop(record, n), stop(record, n + 1)
    np.testing.assert_allclose(s_f["waypoint"], [500.0, 500.0], rtol=0, atol=TOL)
    np.testing.assert_allclose(vec(s_f["u"]), -vec(s_n["drift"]) / 4.0, rtol=0, atol=TOL)
    # x_f = x_target + delta_f (eq. 2.45) with delta_f = omega_f t_f
    np.testing.assert_allclose(vec(s_f["x"]), vec([500.0, 500.0]) + vec(s_f["current"]) * 4.0, rtol=0, atol=TOL)


@pytest.mark.parametrize("strategy", ["h1", "h2"])
@PROPERTY
@given(
    mission=missions(),
    direction=st.floats(min_value=0.0, max_value=2 * math.pi),
    fraction=st.floats(min_value=0.0, max_value=1.0),
)
def test_final_error_bounded_by_gamma_tf(strategy: str, mission: dict[str, Any], direction: float, fraction: float) -> None:
    """||x_f - x_target|| <= gamma t_f when |omega| <= gamma (eq. 2.46)."""
    w = fraction * mission["gamma"] * np.array([math.cos(direction), math.sin(direction)])
    scn = single(current={"model": "constant", "mean": w.tolist()}, **mission)
    record = run_inproc(scn, strategy=strategy)
    t_f = record["schedule"]["t_f"]
    assume(t_f > 0)
    final = stops_of(record)[-1]
    assert final["k"] == record["schedule"]["n_waypoints"] + 1
    err = record["agents"]["1"]["final_error"]
    assert err == pytest.approx(float(np.hypot(*w)) * t_f, abs=1e-7)
    assert err <= mission["gamma"] * t_f + 1e-7


def test_no_final_approach_when_tf_is_zero() -> None:
    record = run_inproc(single(gamma=1.0, current=THESIS_CURRENT))  # example 2: t_f = 0
    assert record["schedule"]["t_f"] == 0.0
    assert stops_of(record)[-1]["k"] == 7
    assert record["agents"]["1"]["final_error"] == record["agents"]["1"]["error_at_tN"]


# --- waypoints: eqs. 2.30 and 2.37 ------------------------------------------------------------


@PROPERTY
@given(mission=missions(), current=normal_currents(), seed=st.integers(0, 2**31))
def test_h2_waypoints_lie_on_the_ideal_line(mission: dict[str, Any], current: dict[str, Any], seed: int) -> None:
    """W_{k+1} = x0 + (k+1)/N (x_target - x0) for h2 (eq. 2.37), whatever the drifts."""
    scn = single(current=current, seed=seed, **mission)
    record = run_inproc(scn, strategy="h2")
    n = record["schedule"]["n_waypoints"]
    x0, xt = vec(mission["start"]), vec(mission["target"])
    for s in stops_of(record)[1 : n + 1]:
        np.testing.assert_allclose(vec(s["waypoint"]), x0 + s["k"] / n * (xt - x0), rtol=0, atol=TOL)


@pytest.mark.parametrize("seed", range(4))
def test_h1_waypoints_follow_eq_2_30(seed: int) -> None:
    """W_{i+1} = x0 + (i+1)/N (x_t - x0) + sum_k (N-(i+1))/(N-k) delta_k (eq. 2.30)."""
    scn = single(current=THESIS_CURRENT, seed=seed)
    record = run_inproc(scn, strategy="h1")
    n = record["schedule"]["n_waypoints"]
    x0, xt = vec(scn.mission.start), vec(scn.mission.target)
    stops = stops_of(record)
    drifts = {s["k"]: vec(s["drift"]) for s in stops[1 : n + 1]}
    for i in range(n):
        expected = x0 + (i + 1) / n * (xt - x0)
        for k in range(1, i + 1):
            expected = expected + (n - (i + 1)) / (n - k) * drifts[k]
        np.testing.assert_allclose(vec(stop(record, i + 1)["waypoint"]), expected, rtol=0, atol=TOL)
    # and h1 is sensitive to drift: its waypoints leave the ideal line (section 2.3.7)
    off_line = [
        np.linalg.norm(vec(stop(record, k)["waypoint"]) - (x0 + k / n * (xt - x0))) for k in range(2, n)
    ]
    assert max(off_line) > 1.0


@pytest.mark.parametrize("seed", range(5))
def test_h1_h2_share_draws_and_mean_control(seed: int) -> None:
    """Same seed -> the same omega draws; mean control u_bar of eqs. 2.41 and 2.42."""
    scn = single(current=THESIS_CURRENT, seed=seed)
    r1, r2 = run_inproc(scn, strategy="h1"), run_inproc(scn, strategy="h2")
    s1, s2 = stops_of(r1), stops_of(r2)
    assert len(s1) == len(s2)
    assert [s["current"] for s in s1[1:]] == [s["current"] for s in s2[1:]]
    n = r1["schedule"]["n_waypoints"]
    u1 = np.mean([s["u"] for s in s1[1 : n + 1]], axis=0)
    u2 = np.mean([s["u"] for s in s2[1 : n + 1]], axis=0)
    x0, xt = vec(scn.mission.start), vec(scn.mission.target)
    t_n = n * r1["schedule"]["t_eps"]
    w_bars = [vec(s["current"]) for s in s1[1:n]]  # omega_bar_1 .. omega_bar_{N-1}
    closed = (xt - x0) / t_n - np.sum(w_bars, axis=0) / n
    np.testing.assert_allclose(u1, closed, rtol=0, atol=TOL)
    np.testing.assert_allclose(u2, closed, rtol=0, atol=TOL)
    # the peaks differ though (section 2.3.7): not the same control signal
    assert not np.allclose([s["u"] for s in s1[2 : n + 1]], [s["u"] for s in s2[2 : n + 1]])


# --- the thesis's schedules (section 5.1, 5.2; docs/thesis-reading.md) -------------------------------------


@pytest.mark.parametrize(
    ("example", "t_eps", "n", "t_f"),
    [(1, 8.0, 17, 4.0), (2, 20.0, 7, 0.0), (3, 4.0, 25, 0.0), (4, 20.0 / 3.0, 15, 0.0), (5, 40.0 / 3.0, 7, 20.0 / 3.0)],
)
def test_example_schedules(example: int, t_eps: float, n: int, t_f: float) -> None:
    scn = load_scenario(EXAMPLES / f"example{example}.toml")
    m = scn.mission
    sch = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma)
    assert sch.t_eps == pytest.approx(t_eps, abs=1e-12)
    assert sch.n_waypoints == n
    assert sch.t_f == pytest.approx(t_f, abs=1e-9)
    if t_f == 0.0:
        assert sch.t_f == 0.0  # snapped, so there is no micro final approach
    assert sch.t0 + sch.n_waypoints * sch.t_eps + sch.t_f == pytest.approx(m.t_target, abs=1e-9)  # eq. 2.20


def test_example_4_floor_tolerance() -> None:
    # note 8: in floating point the naive floor / mod of eqs. 2.21-2.22 give N = 14 and
    # t_f ~ t_eps, yet example 4 has N = 15 and t_f = 0
    assert 100.0 // (10.0 / 1.5) == 14.0
    assert 100.0 % (10.0 / 1.5) == pytest.approx(10.0 / 1.5)
    sch = waypoint_schedule(t0=0.0, t_target=100.0, epsilon=10.0, gamma=1.5)
    assert (sch.n_waypoints, sch.t_f, sch.last_stop) == (15, 0.0, 15)


def test_example_1_and_5_schedules_in_the_record() -> None:
    r1 = run_inproc(load_scenario(EXAMPLES / "example1.toml"))
    assert r1["schedule"] == {"t_eps": 8.0, "n_waypoints": 17, "t_f": pytest.approx(4.0)}
    assert [s["k"] for s in stops_of(r1)] == list(range(19))  # N stops + the final approach
    assert [round(s["t"], 9) for s in stops_of(r1)] == [8.0 * k for k in range(18)] + [140.0]
    r5 = run_inproc(load_scenario(EXAMPLES / "example5.toml"))
    assert r5["schedule"]["t_eps"] == pytest.approx(13.33, abs=0.005)
    assert r5["schedule"]["n_waypoints"] == 7
    assert r5["schedule"]["t_f"] == pytest.approx(6.67, abs=0.005)


@PROPERTY
@given(
    eps=st.floats(min_value=0.1, max_value=100.0),
    gamma=st.floats(min_value=0.05, max_value=10.0),
    horizon=st.floats(min_value=1.0, max_value=1000.0),
)
def test_schedule_partition_property(eps: float, gamma: float, horizon: float) -> None:
    """t_target = t0 + N t_eps + t_f with 0 <= t_f < t_eps (eqs. 2.20-2.22)."""
    assume(eps / gamma <= horizon)
    sch = waypoint_schedule(t0=3.0, t_target=3.0 + horizon, epsilon=eps, gamma=gamma)
    assert sch.n_waypoints >= 1
    assert 0.0 <= sch.t_f < sch.t_eps * (1 + 1e-9)
    assert sch.t0 + sch.n_waypoints * sch.t_eps + sch.t_f == pytest.approx(sch.t_target, rel=1e-9)


# --- reachability conditions 1-3 (eqs. 2.11, 2.32, 2.39) -------------------------------------


def test_harmonic_numbers_closed_form() -> None:
    assert harmonic(0) == 0.0
    assert harmonic(1) == 1.0
    assert harmonic(2) == 1.5
    assert harmonic(3) == pytest.approx(11 / 6, abs=1e-15)
    assert harmonic(4) == pytest.approx(25 / 12, abs=1e-15)
    # H_k - ln k -> Euler-Mascheroni gamma
    assert harmonic(10_000) - math.log(10_000) == pytest.approx(0.5772156649, abs=1e-4)


def test_reachability_example_1_numbers() -> None:
    scn = load_scenario(EXAMPLES / "example1.toml")
    m = scn.mission
    sch = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma)
    rep = reachability(x_0=m.start, x_target=m.target, schedule=sch, gamma=m.gamma, u_max=m.u_max)
    d = 500 * math.sqrt(2)
    assert rep.distance == pytest.approx(d)
    assert rep.u_required == pytest.approx(d / 140)  # condition 1
    assert rep.u_main == pytest.approx(d / 136)  # t_N = 17 * 8
    assert rep.harmonic_n_minus_1 == pytest.approx(harmonic(16))
    assert rep.h1_bound == pytest.approx(d / 136 + 2.5 * harmonic(16))  # condition 2
    assert rep.h2_bound == pytest.approx(d / 136 + 2.5)  # condition 3
    assert rep.h1_bound == pytest.approx(13.651, abs=1e-3)
    assert (rep.condition1, rep.condition2, rep.condition3) == (True, True, True)
    assert rep.holds("h1") and rep.holds("h2")
    # u_max between the two bounds: h2's condition holds and h1's does not
    mid = reachability(x_0=m.start, x_target=m.target, schedule=sch, gamma=m.gamma, u_max=10.0)
    assert (mid.condition1, mid.condition2, mid.condition3) == (True, False, True)


def test_unreachable_target_fails_condition_1() -> None:
    sch = waypoint_schedule(t0=0.0, t_target=140.0, epsilon=20.0, gamma=2.5)
    rep = reachability(x_0=(0.0, 0.0), x_target=(500.0, 500.0), schedule=sch, gamma=2.5, u_max=5.0)
    assert rep.u_required == pytest.approx(500 * math.sqrt(2) / 140) and rep.u_required > 5.0
    assert (rep.condition1, rep.condition2, rep.condition3) == (False, False, False)
    # and a run under that u_max indeed does not make it, even without any current
    record = run_inproc(single(u_max=5.0))
    assert record["agents"]["1"]["final_error"] > 1.0
    assert record["agents"]["1"]["clipped_stops"]


@pytest.mark.parametrize("strategy", ["h1", "h2"])
@pytest.mark.parametrize("n", [1, 2, 5, 17])
def test_worst_case_current_attains_the_reachability_bound(strategy: str, n: int) -> None:
    """With every drift delta* = -eps (x_t - x0)/|x_t - x0| the peak control is exactly
    u_main + gamma H_{N-1} for h1 (condition 2) and u_main + gamma for h2 (condition 3)."""
    eps, gamma = 20.0, 2.5
    xt = np.array([300.0, 400.0])
    w_star = -gamma * xt / np.linalg.norm(xt)
    scn = single(t_target=n * eps / gamma, epsilon=eps, gamma=gamma, target=tuple(xt), current={"model": "constant", "mean": w_star.tolist()})
    m = scn.mission
    sch = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma)
    rep = reachability(x_0=m.start, x_target=m.target, schedule=sch, gamma=gamma, u_max=BIG_U)
    record = run_inproc(scn, strategy=strategy)
    peak = max(np.hypot(*s["u"]) for s in stops_of(record)[1 : n + 1])
    bound = rep.h1_bound if strategy == "h1" else rep.h2_bound
    if n == 1:
        bound = rep.u_main  # a single dive never sees a drift
    assert peak == pytest.approx(bound, abs=1e-9)


# --- u_max (eq. 2.9): clipping is recorded, nothing hidden --------------------------------------


@pytest.mark.parametrize("strategy", ["h1", "h2"])
def test_tiny_u_max_clips_and_says_so(strategy: str) -> None:
    u_max = 0.5
    record = run_inproc(single(u_max=u_max, current=THESIS_CURRENT), strategy=strategy)
    agent = record["agents"]["1"]
    stops = stops_of(record)
    assert agent["clipped_stops"] == [s["k"] for s in stops[1:]]
    assert agent["max_u"] == pytest.approx(u_max, abs=1e-12)
    for prev, s in zip(stops, stops[1:]):
        assert s["clipped"] is True
        assert np.hypot(*s["u"]) == pytest.approx(u_max, abs=1e-12)
        assert np.hypot(*s["u_requested"]) > u_max
        # clipping keeps the direction of the requested control
        cos = np.dot(s["u"], s["u_requested"]) / (np.hypot(*s["u"]) * np.hypot(*s["u_requested"]))
        assert cos == pytest.approx(1.0, abs=1e-12)
        # and the world moved the vehicle with the clipped control (eq. 2.5)
        dt = s["t"] - prev["t_depart"]
        np.testing.assert_allclose(
            vec(s["x"]), vec(prev["x"]) + (vec(s["u"]) + vec(s["current"])) * dt, rtol=0, atol=TOL
        )


def test_no_clipping_reports_requested_equal_to_applied() -> None:
    record = run_inproc(single(u_max=14.0, current=THESIS_CURRENT))
    for s in stops_of(record)[1:]:
        assert s["clipped"] is False
        assert s["u"] == s["u_requested"]
