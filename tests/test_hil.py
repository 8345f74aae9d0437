"""Hardware in the loop (auvfleet/hil.py, world/hil/): the world core's mission flown by the agent on its devices.

The agent is its own process (``auvfleet agent --hardware``) on a real gpsd fed NMEA from
a pty, a MAVLink autopilot over UDP on 127.0.0.1 and a radio pty, all played by the
world; the world core computes the physics (its currents, eq. 2.5) and the record. The
record is compared with the fully simulated run's (run_inproc, same scenario and seed).

Tolerance, and why: the vehicle takes its fix of stop k a latency lat_k after the stop's
instant (the climb seen in 10 Hz telemetry, then the next fix of a 5 Hz GPS: lat_k < 0.45 s;
the record lists them), so its dive is shorter by lat_k and ends where the simulated one
does less the current over lat_k: |w_k| lat_k; each fix is the truth to NMEA's precision
(1e-6 arc-minute: q, position_quantum), and the MAVLink velocity is float32 (1e-7 m/s).
With h2 (eq. 2.34) the waypoints do not depend on when the fix came (they lie on the
ideal line, eq. 2.37): at stop k, |x_hil - x_sim| <= |w_k| lat_{k-1} + q + 1e-6, no sum.
h1 (eq. 2.27) is evaluated at the fix's clock reading t: W = x + (x_T - x)(t_{k+1} - t) /
(t_N - t) moves with t, and the gap carries over, shrunk by 1 - g: the bound is the
recursion B_{k+1} = B_k (1 - g(t_k)) + |x_T - x_hil| |g(t_hil) - g(t_k)| + |w_k| lat_k + q + 1e-6,
g(t) = (t_{k+1} - t) / (t_N - t). The estimate's w_bar = drift / dt is the current itself in
both runs (eq. 4.3), so mu agrees to 2 q / dt.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.hil.devices import gpsd_available
from auvfleet.world.hil.nmea import position_quantum
from tests.conftest import pid_alive

pytestmark = pytest.mark.skipif(gpsd_available() is None, reason="gpsd is not installed (apt-get install gpsd)")

SHORT = Path(__file__).parent / "data" / "hardware" / "short.toml"


def _fly(tmp_path: Path, strategy: str):
    from auvfleet.hil import run_hil

    scn = load_scenario(SHORT)
    hil = run_hil(scn, scenario_path=SHORT, agent_id=1, out_dir=tmp_path, seed=1, strategy=strategy)
    sim = run_inproc(scn, seed=1, strategy=strategy)
    return scn, hil, sim


def _common(tmp_path: Path, hil: dict, sim: dict) -> tuple[list, list, list]:
    h, s = hil["agents"]["1"], sim["agents"]["1"]
    assert hil["outcome"] == sim["outcome"] == "complete"
    assert h["status"] == s["status"] == "arrived"
    assert hil["hil"]["exit"] == 0
    assert [st["k"] for st in h["stops"]] == [st["k"] for st in s["stops"]] == [0, 1, 2, 3, 4]
    lat = [a["t_local"] - b["t_local"] for a, b in zip(h["stops"], s["stops"])]
    assert lat[0] == 0.0 and all(0.0 < x < 0.45 for x in lat[1:]), lat
    assert hil["hil"]["departure_latency_s"] == pytest.approx(lat[:4], abs=1e-9)
    for k, (a, b) in enumerate(zip(h["stops"], s["stops"])):
        if k:
            assert a["current"] == pytest.approx(b["current"], abs=1e-12)  # the same draw, keyed by (seed, agent, dive)
        assert math.dist(a["x_fix"], a["x"]) <= Q  # the fix came through gpsd: the truth to the NMEA quantum
    mu_h, mu_s = hil["estimate"]["mu"], sim["estimate"]["mu"]
    assert mu_h == pytest.approx(mu_s, abs=2 * Q / 3.5)
    assert len((tmp_path / "vehicle-1" / "stops.jsonl").read_text().splitlines()) == 5  # the vehicle's own record
    # nothing is left: the agent and gpsd, by pid
    assert not pid_alive(hil["hil"]["pid"]) and not any(pid_alive(p) for p in hil["hil"]["gpsd_pids"])
    return h["stops"], s["stops"], lat


Q = math.hypot(*position_quantum(43.295))


def test_hil_record_equals_the_simulated_one_within_the_rates_h2(tmp_path):
    _, hil, sim = _fly(tmp_path, "h2")
    hs, ss, lat = _common(tmp_path, hil, sim)
    for k in range(1, 5):
        a, b = hs[k], ss[k]
        bound = math.hypot(*b["current"]) * lat[k - 1] + Q + 1e-6
        assert math.dist(a["x"], b["x"]) <= bound, (k, a["x"], b["x"], bound)
        assert a["waypoint"] == pytest.approx(b["waypoint"], abs=Q)  # h2: on the ideal line whenever the fix came
    last = math.hypot(*ss[4]["current"]) * lat[3] + Q + 1e-6
    assert hil["agents"]["1"]["final_error"] == pytest.approx(sim["agents"]["1"]["final_error"], abs=last)


def test_hil_record_equals_the_simulated_one_within_the_rates_h1(tmp_path):
    scn, hil, sim = _fly(tmp_path, "h1")
    hs, ss, lat = _common(tmp_path, hil, sim)
    t_n, target = scn.mission.t_target, scn.mission.target
    bound = 0.0
    for k in range(4):
        t_k, t_next = ss[k]["t_local"], ss[k + 1]["t_local"]

        def g(t: float) -> float:
            return (t_next - t) / (t_n - t)

        bound = (bound * (1 - g(t_k)) + math.dist(target, hs[k]["x_fix"]) * abs(g(hs[k]["t_local"]) - g(t_k))
                 + math.hypot(*ss[k + 1]["current"]) * lat[k] + Q + 1e-6)
        gap = math.dist(hs[k + 1]["x"], ss[k + 1]["x"])
        assert gap <= bound, (k + 1, gap, bound)
    assert gap > 0.05  # (h1 does move with the fix's time: the bound is not idle)


def test_hil_refuses_what_it_cannot_fly(tmp_path):
    ex3 = Path(__file__).parents[1] / "examples" / "example3.toml"
    for extra, says in ((["--hil", "9"], "--hil 9: no such agent (agents [1, 2, 3, 4, 5])"),
                        (["--hil", "3", "--speed", "5"], "--hil runs at the vehicle's pace, real time"),
                        (["--hil", "3", "--transport", "inproc"], "--hil runs the world here")):
        r = subprocess.run([sys.executable, "-m", "auvfleet.cli", "run", str(ex3), *extra, "--out", str(tmp_path)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, (extra, r.stdout, r.stderr)
        assert says in r.stdout + r.stderr and "Traceback" not in r.stdout + r.stderr


SHORT3 = Path(__file__).parent / "data" / "hardware" / "short3.toml"


def _fleet_against_simulation(tmp_path: Path, path: Path, *, frames: int, reports: int, faults=None) -> dict:
    """A formation in real time: agent 3 as its own process on a real gpsd, MAVLink over UDP and a radio pty;
    the others simulated on the same hardware shell in process; the world the bench's sea, moving each dive
    with the world's physics (auvfleet.hil.run_hil_fleet, world/hil/sea.py). Against the simulated run
    (run_inproc):

    - statuses, lost rounds, every frame sent and the leader's reports as in simulation;
    - each drift delta = x - W within |w| lat of the simulated one (lat: when the vehicle left the stop after
      its instant, from its record) plus |u + w| s, s the dive's length error: the loop's longest tick at
      each end (when the world sees the dive start and end) and the hardware shell's 20 ms poll at its end
      (lat: the fix comes the GPS's acquire_s = 0.4 s after surfacing, then on its 5 Hz, then the leader's
      gathering: under 1.5 s);
    - the leader's mean of the reports w_bar = (x_k - x_{k-1} - u dt) / dt (eq. 4.3): the current itself in
      both runs, but for |u + w| s / dt;
    - h2: the waypoints are the simulation's (they do not depend on when a fix came);
    - agent 3's fixes came through gpsd: the truth to NMEA's precision;
    - the agent process and gpsd are gone afterwards (by pid).
    """
    from auvfleet.hil import run_hil_fleet

    scn = load_scenario(path)
    hil = run_hil_fleet(scn, scenario_path=path, agent_id=3, out_dir=tmp_path, seed=1, faults=faults)
    sim = run_inproc(scn, seed=1)
    assert hil["hil"]["exit"] == 0
    assert hil["radio"]["frames_tx"] == sim["radio"]["frames_tx"] == frames
    tick = hil["hil"]["max_tick_s"]
    assert tick < 0.5, tick  # the loop kept up (it would fail on a machine too loaded for real time)
    slack = 2 * tick + 0.02  # s: the dive's length error (above)
    w_bar_error = 0.0
    n = len(sim["agents"]["1"]["stops"])
    for i in scn.ids:
        a, b = hil["agents"][str(i)], sim["agents"][str(i)]
        assert a["status"] == b["status"] == "arrived"
        assert a["lost_rounds"] == b["lost_rounds"] == []
        assert [s["k"] for s in a["stops"]] == list(range(n))
        for k in range(1, n):
            sa, sb = a["stops"][k], b["stops"][k]
            assert sa["current"] == pytest.approx(sb["current"], abs=1e-12)
            lat = a["departures"][k - 1] - sb["t_local"] + 4.0  # when it left stop k-1, after its instant
            assert 0.0 <= lat < 1.5, (i, k, lat)
            u, w = sb["u_applied"], sb["current"]
            bound = math.hypot(*w) * lat + slack * math.hypot(u[0] + w[0], u[1] + w[1])
            w_bar_error = max(w_bar_error, slack * math.hypot(u[0] + w[0], u[1] + w[1]) / (4.0 - lat))
            assert math.dist(sa["drift"], sb["drift"]) <= bound, (i, k, sa["drift"], sb["drift"], bound)
            if scn.strategy == "h2":
                assert sa["waypoint"] == pytest.approx(sb["waypoint"], abs=1e-6)
            fix_error = Q if i == 3 else 1e-6  # agent 3's through NMEA and gpsd, the others' direct
            assert math.dist(sa["x_fix"], sa["x_true"]) <= fix_error
    est, sest = hil["agents"]["1"]["estimates"][-1], sim["estimate"]
    assert est["n"] == sest["n_reports"] == reports
    assert est["mu"] == pytest.approx(sest["mu"], abs=w_bar_error)
    assert not pid_alive(hil["hil"]["pid"]) and not any(pid_alive(p) for p in hil["hil"]["gpsd_pids"])
    return hil


def test_hil_fleet_agent_3_on_real_devices_the_others_simulated(tmp_path):
    _fleet_against_simulation(tmp_path, SHORT3, frames=20, reports=12)  # h2, four dives: about 21 s


def test_hil_example3_agent_3_on_real_devices(tmp_path):
    """Thesis example 3 (h1, 25 dives of 4 s: about 105 s of wall time) with agent 3 on the bench."""
    _fleet_against_simulation(tmp_path, Path(__file__).parents[1] / "examples" / "example3.toml", frames=225,
                              reports=125)


def test_hil_faults_a_refused_dive_on_the_real_link(tmp_path):
    """docs/at-sea.md, faults: the bench vehicle's autopilot answers the arming MAV_RESULT_DENIED over UDP.
    The agent process logs it and stays surfaced (its vehicle never moves), its stops still come at each dive's
    end, the formation goes on; nothing is left running."""
    from auvfleet.hil import run_hil_fleet
    from pymavlink.dialects.v20 import ardupilotmega as mav

    scn = load_scenario(SHORT3)
    hil = run_hil_fleet(scn, scenario_path=SHORT3, agent_id=3, out_dir=tmp_path, seed=1,
                        reject=frozenset({mav.MAV_CMD_COMPONENT_ARM_DISARM}))
    log = (tmp_path / "agent-3.log").read_text()
    assert log.count("dive failed (arm: COMMAND_ACK MAV_RESULT_DENIED)") == 8  # each dive tried twice
    assert log.count("commanding it again in 1 s") == 4
    assert "the vehicle stays surfaced" in log
    a3 = hil["agents"]["3"]
    assert [s["k"] for s in a3["stops"]] == [0, 1, 2, 3, 4]
    assert all(s["x_true"] == [-30.0, -30.0] for s in a3["stops"])  # it never left its start
    assert all(math.dist(s["x_fix"], s["x_true"]) <= Q for s in a3["stops"])
    assert hil["agents"]["1"]["status"] == hil["agents"]["2"]["status"] == "arrived"
    assert not pid_alive(hil["hil"]["pid"]) and not any(pid_alive(p) for p in hil["hil"]["gpsd_pids"])


def test_hil_faults_no_fix_for_a_while(tmp_path):
    """docs/at-sea.md, faults: the bench vehicle's GPS goes silent from 7 s to 10 s of the mission (its fix of
    stop 2, due at 8 s, cannot come). It stays surfaced and listening, warns (gps.no_fix_warn = 1 s), takes the
    fix when the receiver has one again, and goes on: the stop comes late, the mission ends arrived."""
    from auvfleet.hil import run_hil_fleet

    scn = load_scenario(SHORT3)
    hil = run_hil_fleet(scn, scenario_path=SHORT3, agent_id=3, out_dir=tmp_path, seed=1, gps_off=(7.0, 10.0),
                        gps_toml="no_fix_warn = 1.0")
    log = (tmp_path / "agent-3.log").read_text()
    assert log.count("no accepted fix for") >= 1 and "staying surfaced and listening" in log
    a3 = hil["agents"]["3"]
    assert [s["k"] for s in a3["stops"]] == [0, 1, 2, 3, 4]
    assert 9.9 <= a3["stops"][2]["t"] <= 10.6  # its fix once the GPS was back
    assert a3["status"] == "arrived"
    assert not pid_alive(hil["hil"]["pid"]) and not any(pid_alive(p) for p in hil["hil"]["gpsd_pids"])
