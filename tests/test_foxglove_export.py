"""The MCAP export in Foxglove's well-known schemas: every message valid against its channel's schema, and what it draws is the record."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from datetime import datetime, timezone

import pytest
from mcap.reader import make_reader

from auvfleet.engine import run_inproc
from auvfleet.export import export_mcap
from auvfleet.protocol.scenario import load_scenario
from auvfleet.scene import DEFAULT_START, flat_latlon, frame_latlon, start_ns
from auvfleet.world.events import write_record

from .conftest import EXAMPLES, ROOT
from .foxglove_check import Checker, ns

ORIGIN = {"lat": 43.2, "lon": 5.3}  # made up: a point off Marseille
START = "2026-03-01T12:30:00Z"


@pytest.fixture(scope="module")
def run3(tmp_path_factory):
    journal: list[dict] = []
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"), journal=journal)
    return rec, journal


def _write(tmp_path, rec, journal, name, *, geo=False):
    journal = copy.deepcopy(journal)
    if geo:  # as a geo-referenced scenario's header would say (frame.origin, mission.start_time)
        journal[0]["scenario"]["frame"] = {"origin": dict(ORIGIN)}
        journal[0]["scenario"]["mission"]["start_time"] = START
    run_dir = tmp_path / name
    write_record(rec, run_dir, journal)
    return run_dir, journal


def read_all(path):
    """Every message of the file: (topic, schema name, log time, decoded), each checked against its channel's schema."""
    out = []
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        checkers = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if channel.id not in checkers:
                checkers[channel.id] = Checker(schema.name, schema.encoding, schema.data)
                assert channel.message_encoding == {"jsonschema": "json", "protobuf": "protobuf"}[schema.encoding]
            out.append((channel.topic, schema.name, msg.log_time, checkers[channel.id].decode(msg.data)))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return out, meta


def test_every_message_is_valid_and_draws_the_record(tmp_path, run3):
    rec, journal = run3
    run_dir, journal = _write(tmp_path, rec, journal, "geo", geo=True)
    out = tmp_path / "run.mcap"
    done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "export", str(run_dir), "--mcap", str(out)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    msgs, meta = read_all(out)
    start = round(datetime(2026, 3, 1, 12, 30, tzinfo=timezone.utc).timestamp() * 1e9)
    assert meta["auvfleet"]["start"] == str(start)
    by_schema: dict[str, list] = {}
    for topic, schema, lt, m in msgs:
        by_schema.setdefault(schema, []).append((topic, lt, m))
    assert {"foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.LocationFix", "foxglove.Log",
            "auvfleet.stop", "auvfleet.header"} <= set(by_schema)
    # the auvfleet.* channels: every entry, in order, at start + its true time
    assert [m for _, s, _, m in msgs if s.startswith("auvfleet.")] == json.loads(json.dumps(journal))
    assert min(lt for _, _, lt, _ in msgs) == start
    # every message's own stamp is its log time
    for _, schema, lt, m in msgs:
        if schema.startswith("foxglove."):
            stamps = [m["timestamp"]] if "timestamp" in m else [e["timestamp"] for e in m["entities"]]
            assert all(ns(s) == lt for s in stamps), (schema, m)
    eps = journal[0]["scenario"]["mission"]["epsilon"]
    to_latlon = frame_latlon(journal[0]["scenario"])  # (the frame's own projection where installed, else flat)
    assert to_latlon is not None and to_latlon(0.0, 0.0) == pytest.approx((ORIGIN["lat"], ORIGIN["lon"]), abs=1e-12)
    try:  # the frame's own projection (the world's: pyproj's azimuthal equidistant) where installed
        from auvfleet.protocol.ocean import Frame

        own = Frame.model_validate({"origin": ORIGIN}).to_latlon
        own(0.0, 0.0)
    except ImportError:
        own = flat_latlon((ORIGIN["lat"], ORIGIN["lon"]))
    assert to_latlon(0.0, 1000.0) == pytest.approx(own(0.0, 1000.0), abs=1e-12)
    assert to_latlon(0.0, 1000.0)[0] - ORIGIN["lat"] == pytest.approx(flat_latlon((43.2, 5.3))(0.0, 1000.0)[0] - 43.2,
                                                                     rel=2e-3)  # (flat: a sphere; the frame: WGS84)
    poses = {(t, lt): m for t, lt, m in by_schema["foxglove.FrameTransform"]}
    fixes = {(t, lt): m for t, lt, m in by_schema["foxglove.LocationFix"]}
    scenes: dict[str, list] = {}
    for t, lt, m in by_schema["foxglove.SceneUpdate"]:
        scenes.setdefault(t, []).append((lt, m))
    n = 0
    for aid, a in rec["agents"].items():
        for s in a["stops"]:
            lt = start + round(s["t"] * 1e9)
            # the vehicle's frame at its true position
            tf = poses[(f"/agent/{aid}/pose", lt)]
            assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", f"a{aid}")
            assert [tf["translation"][c] for c in "xyz"] == [s["x"][0], s["x"][1], 0.0]
            # a fix on the map where it surfaced
            fix = fixes[(f"/agent/{aid}/fix", lt)]
            lat, lon = to_latlon(*s["x"])
            assert math.isclose(fix["latitude"], lat, abs_tol=1e-12) and math.isclose(fix["longitude"], lon, abs_tol=1e-12)
            # its scene at that stop: surfaced, its waypoint and eps disc
            here = [e for lt2, m in scenes[f"/agent/{aid}/scene"] if lt2 == lt for e in m["entities"]]
            ents = {e["id"]: e for e in here}
            assert "surfaced" in [e for e in here if e["id"] == f"a{aid}"][0]["texts"][0]["text"]
            wp = ents[f"a{aid}/waypoint"]
            if s["waypoint"] is not None and a.get("status") != "dead":
                cyl = wp["cylinders"][0]
                assert [cyl["pose"]["position"]["x"], cyl["pose"]["position"]["y"]] == s["waypoint"]
                assert cyl["size"]["x"] == cyl["size"]["y"] == 2 * eps
            n += 1
    assert n == 130
    # a dive: diving from its departure on
    departs = [e for e in journal if e["kind"] == "depart"]
    for d in departs[:10]:
        lt = start + round(d["t"] * 1e9)
        texts = [e["texts"][0]["text"] for lt2, m in scenes[f"/agent/{d['agent']}/scene"] if lt2 == lt
                 for e in m["entities"] if e["id"] == f"a{d['agent']}"]
        assert texts[-1].startswith(f"a{d['agent']} diving")
    # the radio links of each connectivity snapshot, each edge once, by its lower id
    for snap in rec["connectivity"]:
        lt = start + round(snap["t"] * 1e9)
        drawn = set()
        for topic, got in scenes.items():
            for lt2, m in got:
                for e in m["entities"]:
                    if lt2 == lt and e["id"].endswith("/links"):
                        for line in e["lines"]:
                            p = [(q["x"], q["y"]) for q in line["points"]]
                            drawn |= {(p[i], p[i + 1]) for i in range(0, len(p), 2)}
        pos = {int(k): tuple(v) for k, v in snap["positions"].items()}
        assert drawn == {(pos[a], pos[b]) for a, b in snap["edges"]}
    # the estimate's ellipse, at each estimate
    ests = [e["estimate"] for e in journal if e["kind"] == "estimate"]
    ell = [(lt, e) for lt, m in scenes[f"/agent/{ests[0]['agent']}/scene"] for e in m["entities"]
           if e["id"].endswith("/estimate") and e["cylinders"]]
    assert [lt for lt, _ in ell] == [start + round(e["t"] * 1e9) for e in ests]
    # the log: every action of every agent, and the end
    logs = [(lt, m) for _, lt, m in by_schema["foxglove.Log"]]
    acts = [(start + round(e["t"] * 1e9), f"a{e['agent']}", " ".join(e["out"])) for e in journal if e["kind"] == "actions"]
    assert [(lt, m["name"], m["message"]) for lt, m in logs if m["level"] == "DEBUG"] == acts
    assert logs[-1][1]["message"] == "mission complete"


def test_without_frame_no_fix_and_the_stated_epoch(tmp_path, run3):
    rec, journal = run3
    run_dir, _ = _write(tmp_path, rec, journal, "plain")
    counts = export_mcap(run_dir, tmp_path / "plain.mcap")
    assert not [t for t in counts if t.endswith("/fix")]
    msgs, meta = read_all(tmp_path / "plain.mcap")
    epoch = round(DEFAULT_START.timestamp() * 1e9)
    assert int(meta["auvfleet"]["start"]) == epoch == min(lt for _, _, lt, _ in msgs)
    # a projection handed in (a scenario's own) is used as it is
    counts = export_mcap(run_dir, tmp_path / "own.mcap", to_latlon=lambda x, y: (10.0 + y, 20.0 + x))
    fixes = [m for t, s, _, m in read_all(tmp_path / "own.mcap")[0] if s == "foxglove.LocationFix"]
    first = rec["agents"]["1"]["stops"][0]["x"]
    assert len(fixes) == 130 and (fixes[0]["latitude"], fixes[0]["longitude"]) == (10.0 + first[1], 20.0 + first[0])


def test_start_time_forms():
    assert start_ns({"mission": {"start_time": "1970-01-01T00:00:01Z"}}) == 1_000_000_000
    assert start_ns({"mission": {"start_time": 2.5}}) == 2_500_000_000
    assert start_ns({"mission": {}}) == round(DEFAULT_START.timestamp() * 1e9)
    with pytest.raises(ValueError, match="mission.start_time"):
        start_ns({"mission": {"start_time": "tomorrow"}})


def test_the_layout_shipped_is_built_and_reads_this_export(tmp_path, run3):
    from auvfleet.foxglove_layout import layout_json

    text = (ROOT / "docs" / "foxglove-layout.json").read_text(encoding="utf-8")
    assert text == layout_json([1, 2, 3, 4, 5])  # (python -m auvfleet.foxglove_layout > docs/foxglove-layout.json)
    lay = json.loads(text)
    panels = []
    todo = [lay["content"]]
    while todo:
        c = todo.pop()
        if c["type"] == "panel":
            panels.append(c)
        todo.extend(i["content"] for i in c.get("items", []))
    kinds = {p["panelType"]: p for p in panels}
    assert {"ThreeDee", "Map", "Plot", "Log"} <= set(kinds)
    rec, journal = run3
    run_dir, _ = _write(tmp_path, rec, journal, "geo", geo=True)
    msgs, _ = read_all_export(run_dir, tmp_path / "geo.mcap")
    topics = {t for t, _, _, _ in msgs}
    assert set(kinds["ThreeDee"]["config"]["topics"]) <= topics
    assert set(kinds["Map"]["config"]["topicConfig"]) <= topics and kinds["Map"]["config"]["followTopic"] in topics
    assert kinds["Log"]["config"]["topicToRender"] in topics
    # every plotted path names a number in its topic's messages
    for p in (p for p in panels if p["panelType"] == "Plot"):
        for series in p["config"]["paths"]:
            topic, _, path = series["value"].partition(".")
            values = []
            for t, _, _, m in msgs:
                if t != topic:
                    continue
                for part in path.replace("]", "").split("."):
                    name, _, index = part.partition("[")
                    m = m[name] if not index else m[name][int(index)]
                values.append(m)
            assert values and all(isinstance(v, (int, float)) for v in values), series["value"]


def read_all_export(run_dir, path):
    export_mcap(run_dir, path)
    return read_all(path)


def test_a_frame_with_its_own_projection_is_used():
    from auvfleet.scene import frame_latlon

    class Frame:  # a loaded scenario's frame (after the geographic-frame change: protocol.ocean.Frame)
        origin = {"lat": 1.0, "lon": 2.0}

        def to_latlon(self, x, y):
            return (1.0 + y, 2.0 + x)

    class Scn:
        frame = Frame()

    assert frame_latlon(Scn())(3.0, 4.0) == (5.0, 5.0)
    assert frame_latlon({"frame": None}) is None and frame_latlon({}) is None
    flat = frame_latlon({"frame": {"origin": {"lat": 43.2, "lon": 5.3}}})  # (the frame's projection, or flat)
    assert flat(0.0, 0.0) == pytest.approx((43.2, 5.3), abs=1e-12)
