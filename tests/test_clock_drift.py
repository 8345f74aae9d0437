"""Clock drift (thesis section 2.4) on the in-process engine.

A clock that lags by tau per dive makes the vehicle surface tau seconds late, so the
ideal stopping point becomes W^tau = W + u tau. In a formation, a follower that
surfaces earlier than the listen window or later than the leader's hold misses its
waypoint (it is lost for that round, section 5.2.2).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvfleet.mission.schedule import waypoint_schedule
from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import Clock, parse_scenario
from auvfleet.world.clock import VehicleClock

TOL = 1e-9
PROPERTY = settings(max_examples=20, deadline=None, derandomize=True)


def single(*, clock: dict[str, Any] | None = None, resync: bool = True, current: dict[str, Any] | None = None,
           strategy: str = "h2", seed: int = 0) -> Any:
    """Example 1's mission (t_eps = 8, N = 17, t_f = 4) with a large u_max."""
    agent: dict[str, Any] = {"id": 1, "role": "leader"}
    if clock is not None:
        agent["clock"] = clock
    return parse_scenario({
        "name": "clock", "seed": seed, "strategy": strategy,
        "mission": {"t_target": 140.0, "epsilon": 20.0, "gamma": 2.5, "u_max": 1e6, "target": [500.0, 500.0]},
        "current": current or {"model": "none"},
        "gps": {"resync_clock": resync},
        "agents": [agent],
    })


def stops(record: dict[str, Any], agent: int = 1) -> list[dict[str, Any]]:
    return record["agents"][str(agent)]["stops"]


def v(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=float)


W_CONST = [0.7, -1.1]
SCHEDULE = waypoint_schedule(t0=0.0, t_target=140.0, epsilon=20.0, gamma=2.5)


# --- the vehicle clock model -------------------------------------------------------------


def test_vehicle_clock_closed_form() -> None:
    c = VehicleClock.start(Clock(offset=2.0, skew=0.01, tau=0.3), seed=0, agent_id=1, t0=10.0)
    assert c.local(10.0) == 12.0
    assert c.local(20.0) == pytest.approx(12.0 + 10.0 * 1.01)
    assert c.true_at(c.local(17.5)) == pytest.approx(17.5)
    # a dive "until local L" lasts (L - local_now) / (1 + skew) + tau true seconds
    assert c.dive_duration(t_true=10.0, until_local=22.1, dive=1) == pytest.approx(10.1 / 1.01 + 0.3)
    c.surface(t_true=30.0, reads=31.0, resync=False)
    assert c.local(30.0) == 31.0
    c.surface(t_true=40.0, reads=41.0, resync=True)
    assert c.local(40.0) == 40.0


def test_tau_std_draws_are_keyed_per_dive() -> None:
    spec = Clock(tau=0.1, tau_std=0.05)
    a = VehicleClock.start(spec, seed=3, agent_id=2, t0=0.0)
    b = VehicleClock.start(spec, seed=3, agent_id=2, t0=0.0)
    assert [a.tau(k) for k in (5, 1, 3)] == [b.tau(k) for k in (5, 1, 3)]
    assert a.tau(1) != a.tau(2)
    assert VehicleClock.start(spec, seed=3, agent_id=3, t0=0.0).tau(1) != a.tau(1)


# --- section 2.4: W^tau = W + u tau ---------------------------------------------------------


@pytest.mark.parametrize("tau", [0.5, -0.5, 1.75, -2.0])
@pytest.mark.parametrize("current", [None, {"model": "constant", "mean": W_CONST}])
@pytest.mark.parametrize("strategy", ["h1", "h2"])
def test_tau_shifts_the_first_stop_by_u_tau(tau: float, current: dict[str, Any] | None, strategy: str) -> None:
    """Same seed, tau vs 0: the ideal stopping point moves by u tau (the current acts tau longer too)."""
    base = run_inproc(single(current=current, strategy=strategy))
    lag = run_inproc(single(clock={"tau": tau}, current=current, strategy=strategy))
    b1, l1 = stops(base)[1], stops(lag)[1]
    assert b1["u"] == l1["u"]  # the first dive is planned identically
    assert l1["t"] == pytest.approx(b1["t"] + tau, abs=TOL)
    u, w = v(l1["u"]), v(l1["current"])
    # ideal stopping point W^tau = x - omega * (true dive length)
    ideal_lag = v(l1["x"]) - w * (l1["t"] - stops(lag)[0]["t_depart"])
    ideal_base = v(b1["x"]) - w * (b1["t"] - stops(base)[0]["t_depart"])
    np.testing.assert_allclose(ideal_lag - ideal_base, u * tau, rtol=0, atol=TOL)
    np.testing.assert_allclose(v(l1["x"]) - v(b1["x"]), (u + w) * tau, rtol=0, atol=TOL)


@pytest.mark.parametrize("resync", [True, False])
@PROPERTY
@given(tau=st.floats(min_value=-1.0, max_value=1.0), seed=st.integers(0, 1000))
def test_every_stop_is_w_plus_u_tau(resync: bool, tau: float, seed: int) -> None:
    """At every stop x_k = W_k + u_k tau + omega_k (true dive length) (section 2.4)."""
    cur = {"model": "normal-per-dive", "mean": [-1.0, 1.0], "cov": [[0.25, 0.0], [0.0, 0.25]]}
    record = run_inproc(single(clock={"tau": tau}, resync=resync, current=cur, seed=seed))
    assert record["complete"]  # |tau| <= 1: 18 s of lag at most, inside the world's horizon
    ss = stops(record)
    for prev, s in zip(ss, ss[1:]):
        dt_true = s["t"] - prev["t_depart"]
        expected = v(s["waypoint"]) + v(s["u"]) * tau + v(s["current"]) * dt_true
        np.testing.assert_allclose(v(s["x"]), expected, rtol=0, atol=1e-8)
        # the vehicle stayed under for what its clock said (until the planned t_k) plus tau
        local_depart = prev["t_local"] + (prev["t_depart"] - prev["t"])
        assert dt_true == pytest.approx(SCHEDULE.time(s["k"]) - local_depart + tau, abs=1e-9)


def test_no_drift_no_current_lands_exactly() -> None:
    for resync in (True, False):
        record = run_inproc(single(resync=resync))
        for s in stops(record)[1:]:
            np.testing.assert_allclose(s["x"], s["waypoint"], rtol=0, atol=TOL)


# --- skew -------------------------------------------------------------------------------------


@pytest.mark.parametrize("skew", [0.02, -0.03])
@pytest.mark.parametrize("resync", [True, False])
def test_skew_is_a_tau_of_minus_d_skew_over_one_plus_skew(skew: float, resync: bool) -> None:
    """A clock running at 1 + s ends a dive of local length D after D / (1 + s) true s:
    the same as tau = D (1/(1+s) - 1), so x_k = W_k + u_k (D/(1+s) - D)."""
    record = run_inproc(single(clock={"skew": skew}, resync=resync))
    assert record["complete"]
    ss = stops(record)
    for prev, s in zip(ss, ss[1:]):
        d_true = s["t"] - prev["t_depart"]
        d_local = SCHEDULE.time(s["k"]) - (prev["t_local"] + (prev["t_depart"] - prev["t"]) * (1 + skew))
        assert d_true == pytest.approx(d_local / (1 + skew), abs=1e-9)
        np.testing.assert_allclose(v(s["x"]), v(s["waypoint"]) + v(s["u"]) * (d_true - d_local), rtol=0, atol=1e-9)
    # first dive: equivalent to a per-dive tau
    tau = 8.0 * (1 / (1 + skew) - 1)
    eq = run_inproc(single(clock={"tau": tau}, resync=resync))
    np.testing.assert_allclose(stops(eq)[1]["x"], ss[1]["x"], rtol=0, atol=1e-9)
    assert stops(eq)[1]["t"] == pytest.approx(ss[1]["t"], abs=1e-9)


def test_skew_without_resync_offset_grows_linearly() -> None:
    skew = 0.02
    record = run_inproc(single(clock={"skew": skew}, resync=False))
    sch = SCHEDULE
    for s in stops(record)[: sch.n_waypoints + 1]:
        assert s["t_local"] == pytest.approx(sch.time(s["k"]), abs=1e-9)  # the clock reads the plan
        assert s["t"] == pytest.approx(sch.time(s["k"]) / (1 + skew), abs=1e-9)  # true time runs behind


# --- resync_clock = false: the offset accumulates ---------------------------------------------------


@pytest.mark.parametrize("tau", [0.4, -0.4])
def test_without_resync_the_offset_accumulates(tau: float) -> None:
    synced = run_inproc(single(clock={"tau": tau}, resync=True))
    free = run_inproc(single(clock={"tau": tau}, resync=False))
    assert synced["complete"] and free["complete"]
    n = synced["schedule"]["n_waypoints"]
    for s in stops(synced)[1 : n + 1]:
        assert s["t"] - s["t_local"] == pytest.approx(0.0, abs=TOL)  # GPS resets the clock
        assert s["t"] == pytest.approx(8.0 * s["k"] + tau, abs=TOL)  # late by tau, once
    for s in stops(free)[1 : n + 1]:
        assert s["t_local"] == pytest.approx(8.0 * s["k"], abs=TOL)
        assert s["t"] - s["t_local"] == pytest.approx(s["k"] * tau, abs=1e-9)  # k tau behind


# --- multi-agent: the listen window and the hold ---------------------------------------------------


def trio(*, tau2: float = 0.0, window: float = 2.0, hold: float = 0.0, resync: bool = True,
         dissemination: str = "broadcast", resend: float = 0.5) -> Any:
    """Leader and two followers all in range (r = 200 m), no current, t_eps = 4 s, N = 25."""
    return parse_scenario({
        "name": "trio", "seed": 3, "dissemination": dissemination,
        "mission": {"t_target": 100.0, "epsilon": 10.0, "gamma": 2.5, "u_max": 50.0, "target": [500.0, 0.0]},
        "radio": {"range": 200.0},
        "comms": {"listen_window": window, "hold": hold, "resend_interval": resend},
        "gps": {"resync_clock": resync},
        "agents": [
            {"id": 1, "role": "leader"},
            {"id": 2, "offset": [-50.0, 50.0], "clock": {"tau": tau2}},
            {"id": 3, "offset": [-50.0, -50.0]},
        ],
    })


def lost(record: dict[str, Any], agent: int) -> list[int]:
    return record["agents"][str(agent)]["lost_rounds"]


@pytest.mark.parametrize("dissemination", ["broadcast", "tree-bfs"])
def test_late_follower_misses_waypoints_unless_the_leader_holds(dissemination: str) -> None:
    # tau = 0.8 s late; the leader dives at once (hold = 0) -> nobody is surfaced to talk to
    late = run_inproc(trio(tau2=0.8, hold=0.0, dissemination=dissemination))
    assert lost(late, 2) and lost(late, 2)[0] == 1
    assert late["agents"]["2"]["status"] == "lost"
    assert not lost(late, 3) and not lost(late, 1)
    # holding 1.5 s and re-sending every 0.5 s: the follower hears the re-send at +1.0 s
    held = run_inproc(trio(tau2=0.8, hold=1.5, dissemination=dissemination))
    assert all(not lost(held, j) for j in (1, 2, 3))
    assert all(a["status"] == "arrived" for a in held["agents"].values())


def test_early_follower_misses_waypoints_unless_the_window_is_wide() -> None:
    # 3 s early: it gives up listening after 2 s, 1 s before the leader surfaces
    early = run_inproc(trio(tau2=-3.0, window=2.0))
    assert lost(early, 2) and lost(early, 2)[0] == 1
    assert not lost(early, 3)
    wide = run_inproc(trio(tau2=-3.0, window=4.0))
    assert all(not lost(wide, j) for j in (1, 2, 3))
    # 1 s early with the 2 s window: fine
    assert not lost(run_inproc(trio(tau2=-1.0, window=2.0)), 2)


def test_perfect_clocks_lose_nobody_with_zero_hold() -> None:
    record = run_inproc(trio())
    assert all(not lost(record, j) for j in (1, 2, 3))
    lead = {s["k"]: s for s in stops(record, 1)}
    for s in stops(record, 2)[1:]:
        np.testing.assert_allclose(v(s["waypoint"]), v(lead[s["k"]]["waypoint"]) + [-50.0, 50.0], rtol=0, atol=TOL)


def test_accumulating_lag_loses_the_follower_once_it_exceeds_the_last_resend() -> None:
    """No resync: lag k * 0.3 s. The leader (hold 1.5 s, re-send every 0.5 s) sends at +0,
    +0.5, +1.0 and a last time as it dives at +1.5 s, so stops 1-5 (lag <= 1.5 s) hear it and
    stop 6 (lag 1.8 s) does not. With resync the lag stays 0.3 s and nothing is lost."""
    free = run_inproc(trio(tau2=0.3, hold=1.5, resync=False))
    assert lost(free, 2) and lost(free, 2)[0] == 6
    synced = run_inproc(trio(tau2=0.3, hold=1.5, resync=True))
    assert not lost(synced, 2)


def test_abandoning_the_schedule_is_not_arrived() -> None:
    # tau = 10 s > t_eps = 8 s: the vehicle surfaces at 18 s, after stop 2's time (16 s)
    # It surfaces after the next stop's time each dive, skips the stops it can no longer
    # make (keeping the schedule's times) and is out of stops at t = 146 > t_target.
    record = run_inproc(single(clock={"tau": 10.0}))
    agent = record["agents"]["1"]
    times = [s["t"] for s in agent["stops"]]
    assert times[:3] == [0.0, 18.0, 34.0]  # stop 2 (16 s) skipped, aimed at stop 3 (24 s) + 10 s lag
    assert agent["status"] == "incomplete"
    assert record["complete"]  # the run itself ended normally
