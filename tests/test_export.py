"""auvfleet export RUN_DIR --mcap FILE: read back with the mcap reader, every stop and frame is there."""

from __future__ import annotations

import json
import subprocess
import sys

from mcap.reader import make_reader

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.events import write_record

from .conftest import EXAMPLES, ROOT


def test_mcap_round_trip_has_every_stop_and_frame(tmp_path):
    journal: list[dict] = []
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"), journal=journal)
    run_dir = tmp_path / "run"
    write_record(rec, run_dir, journal)
    out = tmp_path / "run.mcap"
    done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "export", str(run_dir), "--mcap", str(out)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.id: s for s in summary.schemas.values()}
        ours = [c for c in summary.channels.values() if schemas[c.schema_id].name.startswith("auvfleet.")]
        topics = {c.topic for c in ours}
        for c in ours:  # JSON, each with a JSON Schema of its kind (the foxglove.* ones: test_foxglove_export.py)
            assert c.message_encoding == "json" and schemas[c.schema_id].encoding == "jsonschema"
            json.loads(schemas[c.schema_id].data)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        start = int(meta["auvfleet"]["start"])  # (t = 0: the scenario's start time, auvfleet.scene)
        messages = [(ch.topic, msg.log_time - start, json.loads(msg.data))
                    for sc, ch, msg in reader.iter_messages(log_time_order=False) if sc.name.startswith("auvfleet.")]
    assert meta["auvfleet"]["scenario"] == "example3"
    # one channel per agent and kind of fact, and the world's
    for aid in ("1", "2", "3", "4", "5"):
        assert {f"/agent/{aid}/stop", f"/agent/{aid}/actions", f"/agent/{aid}/depart"} <= topics
    assert {"/world/header", "/world/connectivity", "/world/estimate", "/world/totals", "/world/end"} <= topics
    # every entry, in order, unchanged
    assert [m for _, _, m in messages] == json.loads(json.dumps(journal))
    # every stop of the record, on its agent's channel at its true time
    stops = {(t, m["agent"], m["stop"]["k"]): (lt, m["stop"]) for t, lt, m in messages if m["kind"] == "stop"}
    n = 0
    for aid, a in rec["agents"].items():
        for s in a["stops"]:
            lt, got = stops[(f"/agent/{aid}/stop", int(aid), s["k"])]
            assert lt == round(s["t"] * 1e9) and got["x"] == s["x"] and got["waypoint"] == s["waypoint"]
            n += 1
    assert n == len(stops) == 130
    # every frame sent (the tx actions) and every connectivity snapshot (links in range)
    tx = [(m["agent"], m["t"]) for t, _, m in messages if m["kind"] == "actions" and "tx" in m["out"]]
    assert tx == [(e["agent"], e["t"]) for e in journal if e["kind"] == "actions" and "tx" in e["out"]] and tx
    snaps = [m["snapshot"] for t, _, m in messages if t == "/world/connectivity"]
    assert snaps == rec["connectivity"]


def test_export_of_a_directory_without_a_journal_says_so(tmp_path):
    done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "export", str(tmp_path), "--mcap",
                           str(tmp_path / "x.mcap")], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2 and "no events.jsonl" in done.stderr
