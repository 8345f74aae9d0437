"""The Vehicle (agents/hardware/vehicle.py): the unchanged AgentCore flown by drivers, and faults at sea.

In process, on a virtual clock (tests/hardware/bench.py): the autopilot is the world's
MAVLink endpoint (world.hil.autopilot), fixes are gpsd-style TPVs of the true position
while surfaced. docs/at-sea.md states each fault's safe behaviour; each is checked here.
"""

from __future__ import annotations

import math
import os
import random

import pytest

from auvfleet.protocol.codec import encode
from auvfleet.protocol.framing import FrameDecoder, encode_frame
from auvfleet.protocol.messages import WaypointFrame
from auvfleet.protocol.scenario import load_scenario
from tests.hardware.bench import Bench, hardware

EX = os.path.join(os.path.dirname(__file__), "..", "examples")


@pytest.fixture(scope="module")
def ex1():
    return load_scenario(os.path.join(EX, "example1.toml"))


@pytest.fixture(scope="module")
def clean(ex1):
    return Bench(ex1, current=(-0.5, 0.4)).run(limit=200)


def _strip(stops):
    return [{k: v for k, v in s.items() if k != "gps"} for s in stops]


def test_example1_flies_through_the_drivers(ex1, clean):
    b = clean
    assert b.vehicle.finished == "arrived" and b.vehicle.core.rejected == 0
    assert [s["k"] for s in b.stops] == list(range(19))
    target = ex1.mission.target
    assert math.dist(b.x_end, target) < ex1.mission.epsilon
    # h1 (eq. 2.27) does not cancel the current on the last leg: the miss is the current over that dive
    last = b.stops[-1]
    leg = 140.0 - b.stops[-2]["t"]
    assert last["drift"] == pytest.approx([-0.5 * leg, 0.4 * leg], abs=0.05)
    assert math.dist(b.x_end, target) == pytest.approx(math.hypot(0.5, 0.4) * leg, abs=0.05)
    sched = [0.0] + [8.0 * k for k in range(1, 18)] + [140.0]
    for s, t in zip(b.stops, sched):
        assert t <= s["t"] <= t + 0.5  # the fix of each stop: after the telemetry says surfaced, one GPS period
    depart = [r for r in b.records if r["kind"] == "depart"]
    assert len(depart) == 18 and all(r["until"] in sched for r in depart)
    assert b.stops[3]["gps"]["eph"] == 4.5 and b.stops[3]["gps"]["mode"] == 3
    assert b.stops[5]["x_fix"] == b.stops[5]["x"] and b.stops[5]["u_applied"] is None
    assert [r["status"] for r in b.records if r["kind"] == "finish"] == ["arrived"]
    # the leader's estimate of the current, from its own drifts (eqs. 4.3, 4.6): close to the truth
    est = [r for r in b.records if r["kind"] == "estimate"][-1]
    assert est["mu"] == pytest.approx([-0.5, 0.4], abs=0.05)


def test_a_refused_dive_leaves_the_vehicle_surfaced(ex1):
    b = Bench(ex1, reject=frozenset({400})).run(limit=200)  # arming denied
    assert b.vehicle.counters["dives failed"] == 18
    assert any("arm: COMMAND_ACK MAV_RESULT_DENIED" in line for line in b.log)
    assert any("the vehicle stays surfaced" in line for line in b.log)
    assert b.x_end == (0.0, 0.0)  # it never moved
    assert [s["k"] for s in b.stops] == list(range(19))  # and its stops came at each dive's end


def test_an_autopilot_gone_silent_at_the_surface(ex1):
    b = Bench(ex1, silent_from=8.15).run(limit=200)
    assert any("autopilot: link lost (no HEARTBEAT" in line for line in b.log)
    assert any("the first accepted fix says the vehicle is up" in line for line in b.log)
    assert any("dive failed (no autopilot link (no HEARTBEAT))" in line for line in b.log)  # not dived blind
    assert len(b.stops) == 19 and b.vehicle.finished is not None  # it went on, from the surface
    assert math.dist(b.x_end, b.stops[1]["x"]) < 1e-6  # and stayed where stop 1 was


def test_no_fix_for_a_long_time_warns_then_gives_up(ex1):
    hw = hardware(gps={"max_error": 20.0, "no_fix_warn": 5.0, "no_fix_give_up": 16.0})
    b = Bench(ex1, hw=hw, gps_off=(40.0, 1000.0)).run(limit=200)
    warns = [line for line in b.log if "no accepted fix for" in line and "staying surfaced" in line]
    assert len(warns) == 3  # every 5 s, up to the give-up at 16 s
    assert any("gps.no_fix_give_up" in line for line in b.log)
    assert [r["status"] for r in b.records if r["kind"] == "finish"] == ["stopped"]
    assert len(b.stops) == 6  # stops 0-4, and stop 5's record as it finished there (no fix: the last one known)


def test_a_short_gap_in_fixes_delays_one_stop(ex1, clean):
    b = Bench(ex1, current=(-0.5, 0.4), gps_off=(40.0, 43.0)).run(limit=200)
    assert b.vehicle.finished == "arrived"
    assert b.stops[5]["t"] == pytest.approx(43.0, abs=0.3)  # the fix once the receiver had one again
    assert [s["k"] for s in b.stops] == list(range(19))


def test_garbage_on_the_modem_is_counted_and_changes_nothing(ex1, clean):
    rng = random.Random(27)

    def line_noise(n: int) -> bytes:  # no 0x00: the pieces are where the test puts them
        return bytes(rng.randrange(1, 256) for _ in range(n))

    # three bursts, each a piece and a tail without its end (dropped once the line is quiet for 2 s)
    noise = {t: line_noise(300) + b"\x00" + line_noise(50) for t in (3.0, 20.5, 77.7)}
    noise[90.0] = encode_frame(b"\x81\xa4kind\xa5bogus", src=1)  # our own frame echoed: not for us
    noise[100.0] = encode_frame(b"cut short", src=2)[:9]  # a frame whose end never comes
    b = Bench(ex1, current=(-0.5, 0.4)).run(limit=200, inject=noise)
    assert b.vehicle.radio.dropped_total >= 3
    assert any("damaged frames dropped" in line for line in b.log)
    assert _strip(b.stops) == _strip(clean.stops)
    assert b.vehicle.core.rejected == 0 and b.vehicle.counters.get("rx filtered") == 1
    assert sum(b.vehicle.radio.dropped.values()) == 7  # 3 pieces, 3 tails, the cut frame
    assert sum("a partial frame dropped" in line for line in b.log) == 4


def test_a_clock_jump_is_logged_and_the_mission_clock_keeps_time(ex1, clean):
    b = Bench(ex1, current=(-0.5, 0.4), wall_jump=(50.0, 3600.0)).run(limit=200)
    jumps = [line for line in b.log if line.startswith("clock jump")]
    assert any("wall clock stepped by +3600.000 s" in line for line in jumps)
    assert any("offset changed by -3600.000 s" in line for line in jumps)
    assert _strip(b.stops) == _strip(clean.stops)
    assert clean.stops[10]["gps"]["clock_offset"] == pytest.approx(0.0, abs=1e-6)
    assert b.stops[10]["gps"]["clock_offset"] == pytest.approx(-3600.0, abs=1e-6)


def test_frames_from_the_radio_reach_a_follower_and_its_frames_go_out():
    scn = load_scenario(os.path.join(EX, "example3.toml"))
    from auvfleet.agents.hardware.shell import build_vehicle

    v = build_vehicle(scn, 3, hardware())
    ap_bytes = __import__("auvfleet.world.hil.autopilot", fromlist=["x"]).AutopilotEndpoint(mode=4, armed=True).poll(0)
    v.on_autopilot_bytes(ap_bytes, mono=0.0)
    lat, lon = v.datum.to_latlon(-50.0, -50.0)
    out = v.on_tpv({"class": "TPV", "mode": 3, "time": "2026-12-23T16:00:00.000Z", "lat": lat, "lon": lon,
                    "eph": 3.0}, mono=0.0, wall=1.0)
    assert v.core.mode.value == "listening"
    wp = WaypointFrame(src=1, origin=1, basis=1, round=1, w=(20.0, 0.0), arrival=4.0)
    # a frame to someone else, then our own echo, then the leader's waypoint, split across reads
    stream = encode_frame(encode(wp), src=1, dst=4) + encode_frame(b"x", src=3) + encode_frame(encode(wp), src=1)
    out = v.on_radio_bytes(stream[:20], mono=0.1)
    out.extend(v.on_radio_bytes(stream[20:], mono=0.1))
    assert v.counters["rx filtered"] == 2 and v.core.mode.value == "diving"
    sent = FrameDecoder().feed(bytes(out.radio))
    assert [(f.src, f.dst) for f in sent] == [(3, None)]  # it repeats the waypoint (flooding, eq. 3.14)
    assert any(r["kind"] == "stop" and r["k"] == 0 for r in out.records)
    assert any(r["kind"] == "depart" and r["until"] == 4.0 for r in out.records)
