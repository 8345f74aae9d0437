"""Live in Foxglove: a client speaking foxglove.websocket.v1 gets, from a running fleet, the MCAP file's messages.

Over real Zenoh on loopback (bounded in time; every process ended by pid): example 3 at
--speed 10 with ``auvfleet foxglove`` attached by the launcher (``run --foxglove``); a
websocket client subscribes to every channel as it is advertised and decodes each
message against the channel's schema; each is, byte for byte and at the same log time,
a message of the same channel of the run's MCAP export, and the record is that of a
run without it.
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import threading
import time
from collections import Counter

import pytest
import websockets

from auvfleet.engine import run_inproc
from auvfleet.export import export_mcap
from auvfleet.launcher import LaunchOptions, launch
from auvfleet.protocol.zenoh_config import free_loopback_port
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, pid_alive
from .foxglove_check import Checker
from .test_foxglove_export import read_all

#: the protocol's names: foxglove.websocket.v1, and foxglove.sdk.v1 as the SDK's server (0.30) calls it (the same
#: messages and framing); the SDK's server refuses a client offering only the first (HTTP 400): auvfleet's relay
#: in front of it (auvfleet/foxglove_compat.py) takes that name too
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


async def _client(url: str, got: list, channels: dict, done: threading.Event, deadline: float,
                  offer: str = "foxglove.websocket.v1") -> None:
    """Connect offering ``offer`` only (retrying while the server starts), subscribe to every channel advertised,
    keep what arrives."""
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=[offer], max_size=None, open_timeout=2)
            break
        except (OSError, websockets.InvalidHandshake):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    async with ws:
        assert ws.subprotocol == offer
        subs: dict[int, int] = {}
        while not done.is_set() and time.monotonic() < deadline:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except asyncio.TimeoutError:
                continue
            if isinstance(raw, bytes):
                op = raw[0]
                if op == 0x01:  # message data: subscription id, log time, payload
                    sub, log_time = struct.unpack_from("<IQ", raw, 1)
                    got.append((subs[sub], log_time, raw[13:]))
                continue
            msg = json.loads(raw)
            if msg["op"] == "advertise":
                new = []
                for ch in msg["channels"]:
                    channels[ch["id"]] = ch
                    subs[ch["id"]] = ch["id"]  # (subscription id = channel id)
                    new.append({"id": ch["id"], "channelId": ch["id"]})
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))


def test_a_foxglove_client_gets_the_record_live(tmp_path):
    path = EXAMPLES / "example3.toml"
    scn = load_scenario(path)
    port = free_loopback_port()
    said: list[str] = []
    servers: list = []
    opts = LaunchOptions(scenario_path=path, out_dir=tmp_path / "run", speed=10.0, foxglove_port=port)
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(rec=launch(scn, opts, say=said.append, viewer=servers)))
    got: list = []
    channels: dict = {}
    done = threading.Event()
    client = threading.Thread(target=lambda: asyncio.run(
        _client(f"ws://127.0.0.1:{port}", got, channels, done, time.monotonic() + 120)))
    th.start()
    try:
        client.start()
        th.join(timeout=120)
        rec = result["rec"]
        assert rec["complete"] and f"foxglove: ws://127.0.0.1:{port}" in said
        # the run's end reaches the client (the server reads the rest from the journal)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any(channels[c]["topic"] == "/world/end" for c, _, _ in got):
            time.sleep(0.2)
        n = -1
        while n != len(got) and time.monotonic() < deadline:  # (and what follows it: 1 s without a message)
            n = len(got)
            time.sleep(1.0)
        done.set()
        client.join(timeout=10)
        # a client that comes after the run: each channel's latched messages (the fleet as it ended)
        late, late_channels, late_done = [], {}, threading.Event()
        threading.Timer(5.0, late_done.set).start()
        asyncio.run(_client(f"ws://127.0.0.1:{port}", late, late_channels, late_done, time.monotonic() + 30,
                            offer="foxglove.sdk.v1"))
    finally:
        done.set()
        th.join(timeout=60)
        for s in servers:
            s.terminate()
            s.wait(timeout=10)
    assert all(not pid_alive(s.pid) for s in servers)
    # two clients came and went: the server said nothing amiss (the SDK calls every listener method it has)
    said_log = (tmp_path / "run" / "foxglove.log").read_text()
    assert "Callback failed" not in said_log and "Traceback" not in said_log, said_log[-2000:]
    assert comparable(rec) == comparable(run_inproc(scn))  # the record as without it
    # what arrived: each message valid against the channel's advertised schema ...
    checkers = {}
    for cid, ch in channels.items():
        data = base64.b64decode(ch["schema"]) if ch["schemaEncoding"] == "protobuf" else ch["schema"].encode()
        checkers[cid] = Checker(ch["schemaName"], ch["schemaEncoding"], data)
    for cid, _, data in got:
        checkers[cid].decode(data)
    # ... and a message of the same channel, at the same time, of the MCAP file of this run
    msgs, _ = read_all_raw(tmp_path / "run", tmp_path / "run.mcap")
    recorded = {(t, lt, d) for t, s, lt, d in msgs}
    schema_of = {t: s for t, s, _, _ in msgs}
    live = [(channels[cid]["topic"], lt, data) for cid, lt, data in got]
    assert live and all(m in recorded for m in live), [m[:2] for m in live if m not in recorded][:5]
    assert all(channels[c]["schemaName"] == schema_of[channels[c]["topic"]] for c in channels
               if channels[c]["topic"] in schema_of)
    assert set(schema_of) <= {ch["topic"] for ch in channels.values()}  # every channel of the file is served
    kinds = {schema_of[t] for t, _, _ in live}
    assert {"foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.Log", "auvfleet.stop",
            "auvfleet.header"} <= kinds, kinds
    # nothing dropped: on every channel, from the first message that came on, every later one of the file
    by_topic: dict[str, list] = {}
    for t, lt, d in live:
        by_topic.setdefault(t, []).append((lt, d))
    for t, got_t in by_topic.items():
        first = got_t[0][0]
        want = Counter((lt, d) for t2, _, lt, d in msgs if t2 == t and lt > first)
        came = Counter((lt, d) for lt, d in got_t if lt > first)
        assert not want - came and set(came) == set(want), (t, len(came), len(want))  # (a latched one may come twice)
    stops = [(t, lt) for t, lt, _ in live if t.endswith("/stop")]
    assert len(set(stops)) >= 5 * 10, len(stops)  # (most of the mission: the client was up before its 10th stop)
    # the pose of each vehicle at the end is its last stop's
    for aid in rec["agents"]:
        last = [lt for t, lt, _ in live if t == f"/agent/{aid}/pose"]
        assert last and max(last) == max(lt for t, s, lt, _ in msgs if t == f"/agent/{aid}/pose")


    late_live = {(late_channels[cid]["topic"], lt, data) for cid, lt, data in late}
    assert late_live <= recorded and ("/world/header", msgs[0][2], msgs[0][3]) in late_live
    for aid in rec["agents"]:
        for t in (f"/agent/{aid}/pose", f"/agent/{aid}/scene"):
            assert max((lt, d) for t2, _, lt, d in msgs if t2 == t)[0] == max(lt for t2, lt, _ in late_live if t2 == t)
    assert not [t for t, _, _ in late_live if t in ("/log", "/world/totals")]  # (not latched: what happened, once)


def read_all_raw(run_dir, path):
    """The export's messages, raw: (topic, schema name, log time, bytes)."""
    from mcap.reader import make_reader

    export_mcap(run_dir, path)
    read_all(path)  # (each valid: tests/test_foxglove_export.py)
    with open(path, "rb") as fh:
        return [(ch.topic, sc.name, m.log_time, m.data)
                for sc, ch, m in make_reader(fh).iter_messages(log_time_order=False)], None


def test_foxglove_refuses_a_run_directory_and_a_bad_endpoint(tmp_path):
    import subprocess
    import sys

    from .conftest import ROOT

    for arg, said in ((str(tmp_path), "auvfleet export"), ("nonsense", "nonsense")):
        done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "foxglove", arg, "--port", "0"],
                              capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert done.returncode == 2 and said in done.stderr + done.stdout, done.stderr
        assert "Traceback" not in done.stderr


@pytest.mark.parametrize("argv,want", [
    (["auvfleet", "run", "s.toml", "--foxglove"], ["auvfleet", "run", "s.toml", "--foxglove", "8765"]),
    (["auvfleet", "run", "--foxglove", "s.toml"], ["auvfleet", "run", "--foxglove", "8765", "s.toml"]),
    (["auvfleet", "run", "s.toml", "--foxglove", "0"], ["auvfleet", "run", "s.toml", "--foxglove", "0"]),
])
def test_a_bare_foxglove_flag_is_foxgloves_port(argv, want):
    from auvfleet.cli import _foxglove_default

    assert _foxglove_default(argv) == want
