"""A fading radio over real Zenoh processes on loopback gives the in-process record (issue 25, section 3).

Each delivery is drawn from a generator keyed by (seed, sender, tx index) at the
receiver's rank (world/relay.py), never by the order frames or acks come in, so the
record is the same whichever transport carried them. Every test starts its own router
(the world process on a free 127.0.0.1 port, multicast scouting off), is bounded in
time and checks that no process it started is left behind.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from auvfleet.engine import run_inproc
from auvfleet.launcher import LaunchOptions, launch
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import comparable

from .conftest import pid_alive

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize(
    "name, dissemination, seed",
    [("fading-logistic.toml", "broadcast", 1), ("fading-logistic.toml", "tree-bfs", 2),
     ("fading-logdistance.toml", "tree-mst", 3)],
)
def test_a_fading_radio_gives_the_same_record_over_zenoh_and_in_process(tmp_path, name, dissemination, seed):
    path = DATA / name
    scn = load_scenario(path)
    rec = launch(scn, LaunchOptions(scenario_path=path, out_dir=tmp_path, seed=seed, dissemination=dissemination),
                 say=lambda s: None)
    try:
        assert rec["complete"] and rec["transport"] == "zenoh"
        assert rec["radio"]["dropped_fading"] > 0  # the fading radio really acted
        ref = run_inproc(scn, seed=seed, dissemination=dissemination)
        assert comparable(rec) == comparable(ref)
        # and events.jsonl, replayed, gives it too (its counters carry dropped_fading)
        from auvfleet.world.events import rebuild_run

        rebuilt, notes = rebuild_run(tmp_path)
        assert notes == [] and comparable(rebuilt) == comparable(json.loads((tmp_path / "summary.json").read_text()))
    finally:
        for proc, p in rec["processes"].items():
            assert not pid_alive(p["pid"]), f"{proc} (pid {p['pid']}) is still running"
