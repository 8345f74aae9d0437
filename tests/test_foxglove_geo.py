"""A geo-referenced scenario end to end: its record's lat/lon (the world's pyproj frame) is
what Foxglove's Map panel gets (foxglove.LocationFix), at the scenario's own start time."""

from __future__ import annotations

import json
import subprocess
import sys
from datetime import datetime, timezone

import pytest

pytest.importorskip("pyproj")

from auvfleet.protocol.scenario import load_scenario

from .conftest import EXAMPLES, ROOT
from .test_foxglove_export import read_all

ORIGIN = {"lat": 43.1, "lon": 5.9}  # off Toulon


def test_a_geo_scenarios_fixes_are_its_records_lat_lon_from_its_start_time(tmp_path):
    d = load_scenario(EXAMPLES / "example3.toml").model_dump(exclude_defaults=True, by_alias=True)
    d["frame"] = {"origin": ORIGIN}
    d["mission"]["start_time"] = "2026-03-01T12:30:00"
    d["mission"]["target"] = {"lat": 43.1, "lon": 5.9 + 500.0 / (111195.0 * 0.7302)}  # ~500 m east, given in lat/lon
    import tomli_w

    scn_path = tmp_path / "geo.toml"
    scn_path.write_text(tomli_w.dumps(d), encoding="utf-8")
    run_dir = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "run", str(scn_path), "--transport", "inproc",
                           "--out", str(run_dir), "--no-plots"], capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    rec = json.loads((run_dir / "summary.json").read_text())
    assert rec["frame"]["origin"] == ORIGIN
    out = tmp_path / "run.mcap"
    done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "export", str(run_dir), "--mcap", str(out)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    msgs, meta = read_all(out)
    start = round(datetime(2026, 3, 1, 12, 30, tzinfo=timezone.utc).timestamp() * 1e9)  # (a naive time is UTC)
    assert meta["auvfleet"]["start"] == str(start) and min(lt for _, _, lt, _ in msgs) == start
    fixes = {(topic, lt): m for topic, schema, lt, m in msgs if schema == "foxglove.LocationFix"}
    n = 0
    for aid, a in rec["agents"].items():
        for s in a["stops"]:
            fix = fixes[(f"/agent/{aid}/fix", start + round(s["t"] * 1e9))]
            lat, lon = s["latlon"]
            assert fix["latitude"] == pytest.approx(lat, abs=1e-9) and fix["longitude"] == pytest.approx(lon, abs=1e-9)
            n += 1
    assert n == sum(len(a["stops"]) for a in rec["agents"].values()) > 100
