"""Thesis example 3 with every agent on its hardware shell (tests/hardware/fleet_bench.py), against the simulation.

Five Vehicles on one virtual clock, each with its autopilot (the world's MAVLink endpoint),
gpsd-style fixes of its true position, and a serial modem on a shared air gated by
radio.range; every dive moves with the world's current draw of that (seed, agent, dive).
What the hardware shell must reproduce of the world's semantics (instants, the listening
window, gathering, end-of-instant timers by patience, frames sent while leaving) shows
in the record: the same statuses, no round lost, every frame the simulation sends, the
leader's estimate of the same reports.

Tolerances, and why: each vehicle takes its fix a latency after the stop's instant (the
climb seen in 10 Hz telemetry, then the next of its 5 Hz fixes: < 0.45 s), and a follower
leaves when the waypoint comes, which the leader sends once it has its fix and its report
children's reports (held up to (1 + patience) radio.quiet): it leaves a latency lat after
the instant (its record's departure; < LEAVE). Its dive to W is shorter by lat, so its
drift delta = x - W (eq. 2.25) is the current over the dive's length less lat:
|delta_hw - delta_sim| <= |w| lat, plus the bench's clock tick (10 ms of |u + w|) at each
end of the dive. With h2 (eq. 2.34) the
waypoints do not depend on when a fix came: they are the simulation's.
"""

from __future__ import annotations

import math
import os

import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from tests.hardware.fleet_bench import FleetBench

EX3 = os.path.join(os.path.dirname(__file__), "..", "examples", "example3.toml")
#: the latest a vehicle leaves a stop after its instant: its fix (< 0.45 s, as above), then the leader's
#: (< 0.45 s) held while the reports of its depth come in, up to (1 + patience) x radio.quiet (3 x 0.3 s)
LEAVE = 0.45 + 0.9


@pytest.fixture(scope="module", params=["h1", "h2"])
def runs(request):
    scn = load_scenario(EX3).model_copy(update={"strategy": request.param})
    return request.param, scn, FleetBench(scn, seed=1).run(limit=130), run_inproc(scn, seed=1)


def test_every_agent_ends_as_in_simulation(runs):
    _, scn, fb, sim = runs
    for i in scn.ids:
        status = [r["status"] for r in fb.records[i] if r["kind"] == "finish"]
        assert status == [sim["agents"][str(i)]["status"]] == ["arrived"]
        stops = fb.stops(i)
        assert [s["k"] for s in stops] == list(range(26))
        assert [s["k"] for s in stops if s["lost"]] == sim["agents"][str(i)]["lost_rounds"] == []
        assert fb.vehicles[i].core.rejected == 0
    assert sum(fb.sent.values()) == sim["radio"]["frames_tx"] == 225  # the leader's 25, each follower's 50


def test_drifts_differ_by_the_current_over_the_fix_latency(runs):
    law, scn, fb, sim = runs
    for i in scn.ids:
        hs, ss = fb.stops(i), sim["agents"][str(i)]["stops"]
        departs = {r["k"]: r["t_local"] for r in fb.records[i] if r["kind"] == "depart"}
        for k in range(1, 26):
            a, b = hs[k], ss[k]
            lat = departs[k - 1] - ss[k - 1]["t_local"]  # when it left stop k-1, after the instant
            assert 0.0 <= lat < LEAVE, (i, k, lat)
            u = b["u_applied"]
            w = b["current"]
            tick = 2 * 0.01 * math.hypot(u[0] + w[0], u[1] + w[1])
            gap = math.dist(a["drift"], b["drift"])
            assert gap <= math.hypot(*w) * lat + tick, (law, i, k, gap, lat)
            if law == "h2":  # on the ideal line (eq. 2.37) whenever the fix came
                assert a["waypoint"] == pytest.approx(b["waypoint"], abs=1e-6)


def test_the_leaders_estimate_holds_every_report(runs):
    _, scn, fb, sim = runs
    est = [r for r in fb.records[1] if r["kind"] == "estimate"][-1]
    assert est["n"] == sim["estimate"]["n_reports"] == 125  # 5 agents x 25 rounds, each folded in once
    # w_bar = (x_k - (x_{k-1} + u dt)) / dt is the current in both (eq. 4.3), but for the bench's 10 ms ticks
    assert est["mu"] == pytest.approx(sim["estimate"]["mu"], abs=0.02)


def test_h1_waypoints_move_with_the_latency(runs):
    law, scn, fb, sim = runs
    if law != "h1":
        pytest.skip("h1 only")
    # h1 (eq. 2.27) plans from the fix's clock reading: a late fix covers less of the way, the gap grows
    # mid-mission and closes at the target (the last waypoint is the target itself)
    gaps = [math.dist(a["x"], b["x"]) for a, b in zip(fb.stops(1), sim["agents"]["1"]["stops"])]
    assert max(gaps) > 1.0 and gaps[-1] < 1.0
