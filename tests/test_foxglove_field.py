"""A field scenario's current in Foxglove: arrows on /world/scene (SceneUpdate ArrowPrimitive), valid against
Foxglove's published schema, each along the file's omega(x, t) at its message's time."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.events import write_record

from .conftest import EXAMPLES, ROOT
from .foxglove_check import ns
from .gyre_check import gyre_at as _gyre_at
from .test_foxglove_export import read_all

pytest.importorskip("xarray")


def test_the_gyre_is_drawn_as_arrows_along_the_file_s_current(tmp_path):
    journal: list[dict] = []
    rec = run_inproc(load_scenario(EXAMPLES / "example3-gyre.toml"), journal=journal)
    write_record(rec, tmp_path / "run", journal)
    out = tmp_path / "run.mcap"
    done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "export", str(tmp_path / "run"), "--mcap", str(out)],
                          capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    msgs, meta = read_all(out)  # (every message checked against its channel's schema: Foxglove's SceneUpdate)
    start = int(meta["auvfleet"]["start"])
    fields = [(lt, e) for topic, schema, lt, m in msgs if topic == "/world/scene" for e in m["entities"]
              if e["id"] == "current-field"]
    t_eps = journal[0]["schedule"]["t_eps"]
    times = [(lt - start) / 1e9 for lt, _ in fields]
    assert times[0] == 0.0 and len(times) >= rec["mission"]["t_target"] / t_eps - 2  # (t0, then each dive)
    assert all(b - a >= t_eps - 1e-9 for a, b in zip(times, times[1:]))
    for (lt, e), t in zip(fields[:: max(1, len(fields) // 3)], times[:: max(1, len(fields) // 3)]):
        assert ns(e["timestamp"]) == lt and e["frame_id"] == "world"
        arrows = e["arrows"]
        assert len(arrows) >= 100
        xs = sorted({a["pose"]["position"]["x"] for a in arrows})
        ys = sorted({a["pose"]["position"]["y"] for a in arrows})
        cell = min(xs[1] - xs[0], ys[1] - ys[0])
        lengths = [a["shaft_length"] + a["head_length"] for a in arrows]
        assert max(lengths) == pytest.approx(0.8 * cell)  # (the fastest: 0.8 of a grid step)
        ks = []
        for a in arrows[::29]:  # a few nodes: along the file's current there and then, lengths in proportion
            p, q = a["pose"]["position"], a["pose"]["orientation"]
            u, v = _gyre_at(rec, p["x"], p["y"], t)
            yaw = 2 * math.atan2(q["z"], q["w"])
            assert math.remainder(yaw - math.atan2(v, u), 2 * math.pi) == pytest.approx(0.0, abs=1e-4), (p, t)
            ks.append((a["shaft_length"] + a["head_length"]) / math.hypot(u, v))
        assert max(ks) == pytest.approx(min(ks), rel=1e-4)
        kv = {kv["key"]: kv["value"] for kv in e["metadata"]}
        assert float(kv["t"]) == t and "gyre.nc" in kv["source"]
    assert fields[0][1]["arrows"] != fields[-1][1]["arrows"]  # (the gyre moves)


def test_no_field_arrows_without_a_field(tmp_path):
    journal: list[dict] = []
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"), journal=journal)
    write_record(rec, tmp_path / "run", journal)
    from auvfleet.export import export_mcap

    export_mcap(tmp_path / "run", tmp_path / "run.mcap")
    msgs, _ = read_all(tmp_path / "run.mcap")
    assert not [e for topic, _, _, m in msgs if topic == "/world/scene" for e in m["entities"]
                if e["id"] == "current-field"]


def test_the_live_server_sends_the_field_and_latches_the_last(tmp_path):
    """The live Publisher (auvfleet foxglove) makes the same field messages, the last latched for late subscribers."""
    import json

    import foxglove

    from auvfleet.export import Messages
    from auvfleet.live_foxglove import Publisher

    journal: list[dict] = []
    run_inproc(load_scenario(EXAMPLES / "example3-gyre.toml"), journal=journal)
    pub = Publisher(foxglove.Context())
    for e in journal:
        pub.feed(json.loads(json.dumps(e)))
    messages = Messages()
    fields = [m for e in journal for m in messages.feed(e) if m.latch == "field"]
    assert len(fields) > 2 and pub.latched["/world/scene"]["field"].data == fields[-1].data
