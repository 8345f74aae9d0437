"""The hardware shell's drivers on recorded device traffic (tests/data/hardware; docs/at-sea.md).

gpsd.jsonl is what Debian's gpsd 3.22 sent a watching client while it read NMEA from a
pty (tests/hardware/record_gpsd.py); the MAVLink and radio recordings are byte streams
made with pymavlink and the framing (tests/hardware/record_traffic.py), with line noise.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from auvfleet.agents.hardware.config import HardwareError, load_hardware, parse_endpoint
from auvfleet.agents.hardware.gpsd import ClockOffset, FixRule, GpsdStream, Tpv, parse_time
from auvfleet.agents.hardware.mavlink import VELOCITY_MASK, Autopilot
from auvfleet.mission.geo import Datum, metres_per_degree
from auvfleet.protocol.framing import OVERHEAD, FrameDecoder, FramingError, encode_frame
from auvfleet.world.hil.autopilot import AutopilotEndpoint
from auvfleet.world.hil.nmea import checksum, fix_sentences, gga, position_quantum, rmc

DATA = Path(__file__).parent / "data" / "hardware"


# ---------------------------------------------------------------- gpsd
def _gpsd_reports() -> list[dict]:
    s = GpsdStream()
    return s.feed((DATA / "gpsd.jsonl").read_bytes())


def test_gpsd_recording_parses_every_report_class():
    reps = _gpsd_reports()
    classes = [r["class"] for r in reps]
    assert classes[:4] == ["VERSION", "DEVICES", "WATCH", "DEVICE"]
    assert {"TPV", "SKY"} <= set(classes)
    assert reps[0]["release"] == "3.22" and reps[0]["proto_major"] == 3


@settings(max_examples=50, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=9000), max_size=30))
def test_gpsd_stream_is_the_same_however_the_socket_cuts_it(cuts):
    data = (DATA / "gpsd.jsonl").read_bytes()
    s = GpsdStream()
    out = []
    prev = 0
    for c in sorted(set(cuts)) + [len(data)]:
        out += s.feed(data[prev:c])
        prev = max(prev, c)
    assert out == _gpsd_reports()


def test_gpsd_stream_drops_what_is_not_a_report():
    s = GpsdStream()
    got = s.feed(b'not json\n[1,2]\n{"no":"class"}\n' + b"x" * 20000 + b'\n{"class":"TPV","mode":1}\n')
    assert [r["class"] for r in got] == ["TPV"]
    assert s.dropped == {"not json": 1, "no class": 2, "too long": 1}


def test_tpv_fields_and_the_fix_rule_on_the_recording():
    tpvs = [Tpv.of(r) for r in _gpsd_reports() if r["class"] == "TPV"]
    rule = FixRule(modes=frozenset({2, 3}), max_error=20.0)
    verdicts = [rule.check(t) for t in tpvs]
    assert verdicts[0] == "no time or position"  # gpsd's first TPV: GGA before any RMC gave the date
    assert any(v and v.startswith("mode 1") for v in verdicts)  # the lost fixes (GGA quality 0, RMC V)
    good = [t for t, v in zip(tpvs, verdicts) if v is None]
    assert len(good) >= 8
    assert all(t.eph == 17.1 for t in good)  # gpsd's eph from HDOP 0.9
    assert good[0].lat == pytest.approx(43.29501) and good[0].lon == pytest.approx(5.37202)
    assert good[0].time == parse_time("2026-12-23T16:27:56.260Z")
    # the bound is a rule: tighter refuses every one of them, with the reason
    tight = FixRule(max_error=10.0)
    assert all(tight.check(t) == "horizontal error 17.1 m above 10 m" for t in good)
    assert FixRule(modes=frozenset({2})).check(good[0]) == "mode 3 is not one of [2]"
    assert FixRule(max_error=None).check(Tpv(3, 1.0, 1.0, 1.0, None, None, None)) is None
    assert FixRule().check(Tpv(3, 1.0, 1.0, 1.0, None, None, None)) == "no error estimate (eph, epx/epy)"
    assert Tpv(3, 1.0, 1.0, 1.0, 4.0, 6.0, None).horizontal_error == 6.0


def test_clock_offset_measures_and_flags_jumps():
    c = ClockOffset(jump=1.0)
    assert c.measure(100.0, 99.75) == (0.25, None)
    assert c.measure(101.0, 100.70) == (pytest.approx(0.30), None)
    off, jumped = c.measure(102.0, 96.0)  # the vehicle's clock stepped back 4.7 s
    assert off == pytest.approx(6.0) and jumped == pytest.approx(5.7)
    assert c.jumps == 1 and c.first == 0.25 and c.n == 3


def test_parse_time_refuses_what_is_not_utc():
    with pytest.raises(ValueError):
        parse_time("2026-12-23T16:27:56")
    assert parse_time("1970-01-01T00:00:01.500Z") == 1.5


# ---------------------------------------------------------------- NMEA and geo
def test_nmea_checksum_of_the_standard_example():
    # the GGA example of the NMEA 0183 literature: $GPGGA,123519,...*47
    assert checksum("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") == "47"


def test_nmea_sentences_are_well_formed():
    t = 1798043276.26
    for s in (gga(t=t, lat=-43.5, lon=-5.25), rmc(t=t, lat=-43.5, lon=-5.25)):
        text = s.decode()
        assert text.startswith("$GP") and text.endswith("\r\n")
        body, cs = text[1:-2].split("*")
        assert checksum(body) == cs
    f = gga(t=t, lat=-43.5, lon=-5.25).decode().split(",")
    assert f[2:6] == ["4330.000000", "S", "00515.000000", "W"] and f[1] == "162756.26"
    assert rmc(t=t, lat=1, lon=2).decode().split(",")[9] == "231226"


def test_geo_round_trip_and_the_ellipsoid():
    # a degree of WGS84 latitude and longitude by the usual series (within 5 cm of the point value):
    # 111132.954 - 559.822 cos 2phi + 1.175 cos 4phi and 111412.84 cos phi - 93.5 cos 3phi + 0.118 cos 5phi
    for phi in (0.0, 30.0, 45.0, 60.0):
        r = math.radians(phi)
        kx, ky = metres_per_degree(phi)
        assert ky == pytest.approx(111132.954 - 559.822 * math.cos(2 * r) + 1.175 * math.cos(4 * r), abs=0.05)
        assert kx == pytest.approx(111412.84 * math.cos(r) - 93.5 * math.cos(3 * r) + 0.118 * math.cos(5 * r), abs=0.05)
    kx, ky = metres_per_degree(45.0)
    d = Datum(43.295, 5.372)
    for x, y in ((0.0, 0.0), (500.0, -450.0), (-1234.5, 987.25)):
        lat, lon = d.to_latlon(x, y)
        assert d.to_xy(lat, lon) == pytest.approx((x, y), abs=1e-6)
    assert d.to_xy(43.295 + 1 / ky, 5.372) == pytest.approx((0.0, 1.0), abs=0.01)  # (ky at 43.295, not 45)
    with pytest.raises(ValueError):
        Datum(91.0, 0.0)
    qx, qy = position_quantum(43.3)
    assert 0.001 < qx < qy < 0.002  # 1e-6 arc-minute: 1.85 mm north, less east


# ---------------------------------------------------------------- radio framing
def test_radio_recording_gives_exactly_its_good_frames():
    meta = json.loads((DATA / "radio_stream.json").read_text())
    dec = FrameDecoder(max_payload=meta["max_payload"])
    frames = dec.feed((DATA / "radio_stream.bin").read_bytes())
    assert [(f.src, f.dst, f.payload.hex()) for f in frames] == [(m["src"], m["dst"], m["hex"]) for m in meta["frames"]]
    assert dec.dropped == meta["dropped"]
    assert dec.pending() == meta["pending_at_end"]
    dec.flush_partial()
    assert dec.dropped["partial"] == 1 and dec.pending() == 0


@settings(max_examples=60, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=3300), max_size=40))
def test_radio_decoder_is_the_same_however_the_line_cuts_the_bytes(cuts):
    data = (DATA / "radio_stream.bin").read_bytes()
    meta = json.loads((DATA / "radio_stream.json").read_text())
    dec = FrameDecoder(max_payload=meta["max_payload"])
    frames = []
    prev = 0
    for c in sorted(set(cuts)) + [len(data)]:
        frames += dec.feed(data[prev:c])
        prev = max(prev, c)
    assert [f.payload.hex() for f in frames] == [m["hex"] for m in meta["frames"]]
    assert dec.dropped == meta["dropped"]


@settings(max_examples=100, deadline=None)
@given(payload=st.binary(max_size=700), src=st.integers(1, 2**32 - 1), dst=st.none() | st.integers(1, 2**32 - 1))
def test_frames_round_trip_and_carry_no_zero_inside(payload, src, dst):
    b = encode_frame(payload, src=src, dst=dst)
    assert b[0] == 0 and b[-1] == 0 and 0 not in b[1:-1]
    (f,) = FrameDecoder().feed(b)
    assert (f.src, f.dst, f.payload) == (src, dst, payload)


def test_the_frame_bound_holds_both_ways():
    with pytest.raises(FramingError, match="above the bound of 100 bytes"):
        encode_frame(bytes(101), src=1, max_payload=100)
    dec = FrameDecoder(max_payload=100)
    assert dec.feed(encode_frame(bytes(200), src=1)) == []
    assert dec.dropped == {"too large": 1}
    assert len(dec.feed(encode_frame(bytes(100), src=1))) == 1
    assert OVERHEAD == 15


def test_every_single_bit_flip_is_caught():
    b = bytearray(encode_frame(b"waypoint for round 7", src=1))
    for i in range(1, len(b) - 1):
        for bit in range(8):
            bad = bytearray(b)
            bad[i] ^= 1 << bit
            assert FrameDecoder().feed(bytes(bad)) == [] or bad[i] == 0  # a new 0x00 splits it: dropped pieces
    # (and a flip that creates a 0x00 yields no frame either)
    assert all(not FrameDecoder().feed(bytes(b[:i]) + b"\x00") for i in range(1, len(b) - 1))


# ---------------------------------------------------------------- MAVLink
def _replay(name: str, ap: Autopilot) -> tuple[list, bytes]:
    """Feed the autopilot's recorded bytes at their times, and make the driver act as recorded."""
    events, written = [], bytearray()
    for line in (DATA / name).read_text().splitlines():
        x = json.loads(line)
        t = x["t"]
        if x["from"] == "autopilot":
            events += [(t, e.kind, e.why) for e in ap.feed(bytes.fromhex(x["hex"]), t)]
            continue
        if abs(t - 2.0) < 1e-9:
            data, ev = ap.dive((0.8, -0.6), t)
        elif abs(t - 6.0) < 1e-9:
            data, ev = ap.surface(t)
        else:
            data, ev = ap.poll(t)
        events += [(t, e.kind, e.why) for e in ev]
        written += data
    return events, bytes(written)


def _agent_bytes(name: str) -> bytes:
    return b"".join(bytes.fromhex(json.loads(s)["hex"]) for s in (DATA / name).read_text().splitlines()
                    if json.loads(s)["from"] == "agent")


def _messages(data: bytes) -> list:
    m = mav.MAVLink(None)
    m.robust_parsing = True
    return [x for x in m.parse_buffer(data) or [] if x.get_type() != "BAD_DATA"]


def test_mavlink_dive_on_the_recording():
    ap = Autopilot(flavour="ardusub", dive_depth=5.0)
    events, written = _replay("mavlink_dive.jsonl", ap)
    kinds = [k for _, k, _ in events]
    assert kinds[0] == "link up"
    assert "dive started" in kinds and kinds[-1] == "surfaced"
    assert ap.bad_data >= 2  # the line noise and the corrupted HEARTBEAT, counted, not raised
    # what the driver writes is what it wrote when the recording was made, byte for byte
    assert written == _agent_bytes("mavlink_dive.jsonl")
    msgs = _messages(written)
    cmds = [(m.command, m.param1, m.param2) for m in msgs if m.get_type() == "COMMAND_LONG"]
    assert cmds == [(mav.MAV_CMD_DO_SET_MODE, 1.0, 4.0), (mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)]
    sps = [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert all(m.type_mask == VELOCITY_MASK and m.coordinate_frame == mav.MAV_FRAME_LOCAL_NED for m in sps)
    diving = [m for m in sps if m.vz >= 0]
    assert (diving[0].vx, diving[0].vy) == (pytest.approx(-0.6), pytest.approx(0.8))  # north, east of u = (0.8, -0.6)
    assert diving[0].vz == pytest.approx(0.5) and diving[-1].vz == 0.0  # down to dive_depth, then level
    assert [m.vz for m in sps if m.vz < 0] and all(m.vx == 0 == m.vy for m in sps if m.vz < 0)
    assert sum(m.get_type() == "HEARTBEAT" for m in msgs) >= 8  # 1 Hz over 8 s
    assert ap.mode == 4 and ap.armed and ap.depth <= 0.5


def test_mavlink_refused_arming_fails_the_dive():
    ap = Autopilot(flavour="ardusub")
    events, _ = _replay("mavlink_denied.jsonl", ap)
    assert ("dive failed", "arm: COMMAND_ACK MAV_RESULT_DENIED") in [(k, w) for _, k, w in events]
    assert "dive started" not in [k for _, k, _ in events]
    assert ap.surface(6.0) == (b"", []) and ap.state == "idle"  # nothing to climb from: still at the surface


def test_mavlink_an_autopilot_that_does_not_answer():
    ap = Autopilot(flavour="ardurover", ack_timeout=1.0, retries=3, heartbeat_timeout=3.0)
    world = AutopilotEndpoint(flavour="ardurover")
    ap.feed(world.poll(0.0), 0.0)  # one heartbeat, then silence
    assert ap.linked
    sent, events = bytearray(), []
    data, ev = ap.dive((1.0, 0.0), 0.5)
    sent += data
    events += ev
    for n in range(6, 60):
        data, ev = ap.poll(n / 10)
        sent += data
        events += ev
    kinds = [(e.kind, e.why) for e in events]
    assert ("link lost", "no HEARTBEAT for 3.1 s") in kinds
    assert ("dive failed", "set mode guided: no COMMAND_ACK after 3 tries") in kinds
    tries = [m for m in _messages(bytes(sent)) if m.get_type() == "COMMAND_LONG"]
    assert [m.confirmation for m in tries] == [0, 1, 2] and tries[0].param2 == 15.0  # ArduRover GUIDED


def test_mavlink_no_dive_with_the_link_lost():
    """docs/at-sea.md, faults: with no HEARTBEAT for heartbeat_timeout, a dive is not commanded blind (the last
    HEARTBEAT said guided and armed, so no command would be due and none could fail)."""
    ap = Autopilot(heartbeat_timeout=3.0)
    ap.feed(AutopilotEndpoint(mode=4, armed=True).poll(0.0), 0.0)
    assert [e.kind for e in ap.poll(3.5)[1]] == ["link lost"]
    data, events = ap.dive((0.0, 1.0), 3.6)
    assert [(e.kind, e.why) for e in events] == [("dive failed", "no autopilot link (no HEARTBEAT)")]
    assert data == b"" and ap.state == "failed"
    assert ap.surface(4.0) == (b"", []) and ap.state == "idle"


def test_mavlink_skips_what_the_heartbeat_already_says():
    ap = Autopilot()
    world = AutopilotEndpoint(mode=4, armed=True)
    ap.feed(world.poll(0.0), 0.0)
    data, events = ap.dive((0.0, 1.0), 0.1)
    assert [e.kind for e in events] == ["dive started"]
    assert [m.get_type() for m in _messages(data)] == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED"]


def test_world_autopilot_endpoint_follows_guided_targets_only():
    world = AutopilotEndpoint(flavour="ardusub")
    ap = Autopilot()
    sp = ap._setpoint(1.0, 2.0, 0.5)
    world.feed(sp, 0.0)
    assert world.velocity == (0.0, 0.0, 0.0) and not world.submerged  # not guided, not armed: ignored
    world.mode, world.armed = 4, True
    world.feed(sp, 0.1)
    assert world.velocity == (1.0, 2.0, 0.5) and world.submerged
    world.feed(ap._setpoint(1.0, 2.0, 0.0), 0.2)
    assert world.submerged  # level: the depth held
    world.feed(ap._setpoint(0.0, 0.0, -0.5), 0.3)
    assert not world.submerged
    world.silent = True
    assert world.poll(5.0) == b"" and world.feed(ap.heartbeat(), 5.0) == b""


# ---------------------------------------------------------------- the hardware file
def _hw(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "hw.toml"
    p.write_text(text)
    return p


def test_hardware_file_loads_with_defaults(tmp_path):
    hw = load_hardware(_hw(tmp_path, '[datum]\nlat = 43.3\nlon = 5.4\n[radio]\ndevice = "/dev/ttyUSB0"\n'))
    assert hw.gps.port == 2947 and hw.gps.modes == [2, 3] and hw.gps.max_error == 20.0
    assert hw.autopilot.flavour == "ardusub" and hw.radio.baud == 57600
    assert hw.record.dir == tmp_path / "vehicle-run"


@pytest.mark.parametrize("text, says", [
    ('[radio]\ndevice = "x"\n', "datum: Field required"),
    ('[datum]\nlat = 95\nlon = 0\n[radio]\ndevice = "x"\n', "datum.lat: Input should be less than or equal to 89"),
    ('[datum]\nlat = 1\nlon = 0\n[radio]\ndevice = "x"\n[gps]\nmodes = [1]\n', "gps.modes.0: Input should be 2 or 3"),
    ('[datum]\nlat = 1\nlon = 0\n[radio]\ndevice = "x"\n[autopilot]\nendpoint = "tcp:1"\n', "autopilot.endpoint"),
    ('[datum]\nlat = 1\nlon = 0\n[radio]\ndevice = "x"\nbuad = 9600\n', "radio.buad: Extra inputs are not permitted"),
    ('[datum\n', "not TOML"),
])
def test_hardware_file_errors_name_the_field(tmp_path, text, says):
    with pytest.raises(HardwareError) as exc:
        load_hardware(_hw(tmp_path, text))
    assert str(exc.value).startswith(str(tmp_path / "hw.toml") + ": ") and says in str(exc.value)


def test_hardware_file_missing(tmp_path):
    with pytest.raises(HardwareError, match="no such hardware file"):
        load_hardware(tmp_path / "nope.toml")


def test_autopilot_endpoints():
    assert parse_endpoint("udpin:127.0.0.1:14550") == ("udpin", "127.0.0.1", 14550)
    assert parse_endpoint("udpout:localhost:14551") == ("udpout", "localhost", 14551)
    assert parse_endpoint("serial:/dev/ttyACM0:115200") == ("serial", "/dev/ttyACM0", 115200)
    assert parse_endpoint("serial:/dev/ttyACM0") == ("serial", "/dev/ttyACM0", 57600)
    with pytest.raises(ValueError):
        parse_endpoint("udpin:127.0.0.1:0")


def test_fix_sentences_hold_the_position_to_the_quantum():
    # a position written as NMEA and read back (as gpsd does: ddmm.mmmmmm) is within the quantum
    d = Datum(43.295, 5.372)
    lat, lon = d.to_latlon(123.456789, -98.765432)
    text = fix_sentences(t=1.0e9, lat=lat, lon=lon).decode().split("\r\n")[0].split(",")
    la = int(text[2][:2]) + float(text[2][2:]) / 60
    lo = int(text[4][:3]) + float(text[4][3:]) / 60
    x, y = d.to_xy(la, lo)
    qx, qy = position_quantum(lat)
    assert abs(x - 123.456789) <= qx / 2 + 1e-9 and abs(y + 98.765432) <= qy / 2 + 1e-9
