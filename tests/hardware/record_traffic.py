"""Write the MAVLink and radio recordings of tests/data/hardware: ``python -m tests.hardware.record_traffic DIR``.

- ``mavlink_dive.jsonl``: a dive as an ArduSub-style autopilot answers it, one line per
  burst, ``{"t": s, "from": "autopilot"|"agent", "hex": ...}``: the agent's driver
  (agents.hardware.mavlink.Autopilot) against the world's autopilot endpoint
  (world.hil.autopilot), 10 Hz, every byte made by pymavlink, with 13 bytes of line
  noise and a corrupted copy of a HEARTBEAT among the autopilot's bytes at t = 1.3 s.
- ``mavlink_denied.jsonl``: the same, the autopilot answering the arming MAV_RESULT_DENIED.
- ``radio_stream.bin`` (+ ``radio_stream.json``, what it holds): framed radio frames
  (protocol.framing) with line noise, a cut frame, a frame with a flipped bit and an
  overlong run without a delimiter between them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from auvfleet.agents.hardware.mavlink import Autopilot
from auvfleet.protocol.framing import encode_frame
from auvfleet.world.hil.autopilot import AutopilotEndpoint

NOISE = bytes.fromhex("a5ff00137e0d0a55aa01fe02fd")


def dive(reject: frozenset[int] = frozenset()) -> list[dict]:
    ap = Autopilot(flavour="ardusub", dive_depth=5.0)
    world = AutopilotEndpoint(flavour="ardusub", rate_hz=5.0, reject=reject)
    world.set_state(lat=43.295, lon=5.372, depth=0.0)
    lines: list[dict] = []
    depth = 0.0
    for n in range(0, 101):
        t = round(n * 0.1, 1)
        if n == 20:
            data, _ = ap.dive((0.8, -0.6), t)
        elif n == 60:
            data, _ = ap.surface(t)
        else:
            data, _ = ap.poll(t)
        if data:
            lines.append({"t": t, "from": "agent", "hex": data.hex()})
        answer = world.feed(data, t)
        # the world's dynamics in depth: down at vz while submerged, up when climbing
        vz = world.velocity[2] if world.armed else 0.0
        depth = min(5.0, max(0.0, depth + vz * 0.1 * 4))
        world.set_state(lat=43.295, lon=5.372, depth=depth)
        answer += world.poll(t)
        if n == 13:
            hb = world._mav.heartbeat_encode(12, 3, 0, 0, 4).pack(world._mav)
            bad = bytearray(hb)
            bad[7] ^= 0x40
            answer = NOISE + bytes(bad) + answer
        if answer:
            lines.append({"t": t, "from": "autopilot", "hex": answer.hex()})
            ap.feed(answer, t)
    return lines


def radio() -> tuple[bytes, dict]:
    good = [
        (3, None, bytes.fromhex("84a46b696e64a67265706f7274a373726303a7656e7472696573c420") + bytes(32) + b"\xa7carried\x90"),
        (1, None, b"\x8a\xa4kind\xa8waypoint" + bytes(range(40))),
        (2, 4, bytes(300)),  # zeros: COBS's worst case, addressed to agent 4
        (5, None, bytes(range(256)) * 2),
    ]
    stream = bytearray(NOISE)
    stream += encode_frame(good[0][2], src=good[0][0], dst=good[0][1])
    stream += encode_frame(good[1][2], src=good[1][0], dst=good[1][1])[:-9]  # cut: the rest lost
    stream += b"\x13\x37garbage\x00"
    flipped = bytearray(encode_frame(good[1][2], src=good[1][0]))
    flipped[20] ^= 0x04
    stream += flipped
    stream += encode_frame(good[1][2], src=good[1][0], dst=good[1][1])
    stream += bytes([0x55]) * 2000 + b"\x00"  # an too long a run for max_payload 1024
    stream += encode_frame(good[2][2], src=good[2][0], dst=good[2][1])
    stream += encode_frame(good[3][2], src=good[3][0], dst=good[3][1])
    stream += encode_frame(good[0][2], src=good[0][0], dst=good[0][1])[:26]  # partial at the end
    meta = {
        "max_payload": 1024,
        "frames": [{"src": s, "dst": d, "hex": p.hex()} for s, d, p in (good[0], good[1], good[2], good[3])],
        # not COBS: the noise's two pieces (it holds a 0x00) and the cut frame run into the garbage after
        # it; a bad CRC: the flipped bit; too large: the run of 2000 bytes
        "dropped": {"not cobs": 3, "crc": 1, "too large": 1},
        "pending_at_end": 25,  # the last frame's first 26 bytes, its leading 0x00 a delimiter
    }
    return bytes(stream), meta


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, lines in (("mavlink_dive.jsonl", dive()), ("mavlink_denied.jsonl", dive(frozenset({400})))):
        (out / name).write_text("".join(json.dumps(x) + "\n" for x in lines), encoding="utf-8")
    data, meta = radio()
    (out / "radio_stream.bin").write_bytes(data)
    (out / "radio_stream.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
