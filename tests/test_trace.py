"""The stop-path trace (AUVFLEET_TRACE, protocol/trace.py) and the profile hook (AUVFLEET_PROFILE).

Both are for finding where a stop's time goes over Zenoh (bench/bench_stop.py); neither
may change what a run does.
"""

from __future__ import annotations

import pstats

from auvfleet.engine import run_inproc
from auvfleet.launcher import LaunchOptions, launch
from bench.bench_stop import SEGMENTS, _load, segments
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import comparable

from .conftest import EXAMPLES


def test_a_traced_and_profiled_run_is_the_same_run_and_every_step_is_matched(tmp_path, monkeypatch):
    path = EXAMPLES / "example3.toml"
    monkeypatch.setenv("AUVFLEET_TRACE", str(tmp_path / "trace"))
    monkeypatch.setenv("AUVFLEET_PROFILE", str(tmp_path / "prof"))
    rec = launch(load_scenario(path), LaunchOptions(scenario_path=path, out_dir=tmp_path / "run"), say=lambda s: None)
    assert rec["complete"]
    assert comparable(rec) == comparable(run_inproc(load_scenario(path)))
    traces = _load(tmp_path / "trace")
    assert len(traces) == 6  # the world and five agents, one file each
    seg = segments(traces)
    # every step of the mission is matched with its ack, none twice
    steps = rec["mission"]["steps"]
    assert len(seg["step round trip"]) == steps, (len(seg["step round trip"]), steps)
    assert set(seg) == {name for name, _ in SEGMENTS}
    assert all(v > 0 for v in seg["step round trip"]) and all(v >= 0 for v in seg["agent computes"])
    # a batch's last ack, then the next batch's first step (the last: the shutdown steps); a
    # re-sent step on a loaded machine (RESEND_AFTER_S) puts a wait between some of them
    assert 0.9 * rec["mission"]["batches"] <= len(seg["world computes"]) <= rec["mission"]["batches"]
    for name in ("world", *(f"agent-{i}" for i in range(1, 6))):
        stats = pstats.Stats(str(tmp_path / "prof" / f"{name}.prof"))
        assert stats.total_calls > 0
