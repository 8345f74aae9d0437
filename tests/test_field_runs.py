"""Missions under a current field (issue 25): what a seed changes, the residual, sweeps over dates, both transports."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("xarray")

from auvfleet.engine import run_inproc
from auvfleet.oceanfields import dataset, write_netcdf
from auvfleet.protocol.scenario import load_scenario
from auvfleet.sweep.overrides import parse_set
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, pid_alive

GYRE = EXAMPLES / "example3-gyre.toml"


def stops(rec):
    return {aid: [s["x"] for s in a["stops"]] for aid, a in rec["agents"].items()}


def test_a_seed_changes_the_launch_in_its_window_and_nothing_else_of_the_field():
    scn = load_scenario(GYRE)
    a, b, a2 = run_inproc(scn, seed=1), run_inproc(scn, seed=2), run_inproc(scn, seed=1)
    assert comparable(a) == comparable(a2)
    la, lb = a["current_field"]["launch_s"], b["current_field"]["launch_s"]
    assert 0 <= la <= 1800 and 0 <= lb <= 1800 and la != lb
    assert stops(a) != stops(b)
    # without the window (no residual, no GPS noise) the field is all there is: seeds give the same mission
    still = load_scenario(GYRE, overrides={"current.launch_window": 0.0})
    c, d = run_inproc(still, seed=1), run_inproc(still, seed=2)
    assert c["current_field"]["launch_s"] == 0.0 and stops(c) == stops(d)
    # the start time moves the mission in the field's time
    later = load_scenario(GYRE, overrides={"current.launch_window": 0.0, "mission.start_time": "2026-01-01T00:05:00"})
    e = run_inproc(later, seed=1)
    assert e["current_field"]["start_s"] == 300.0 and stops(e) != stops(c)
    # and is the same for every seed (written another way, the same instant)
    assert stops(e) == stops(run_inproc(load_scenario(GYRE, overrides={
        "current.launch_window": 0.0, "mission.start_time": "2026-01-01T00:05:00.000Z"}), seed=7))


def test_the_residual_is_todays_normal_per_dive_on_top_of_the_field(tmp_path):
    """A uniform field W plus the residual N(m, C) flies exactly as normal-per-dive N(W + m, C), draw for draw."""
    ds = dataset(lambda x, y, t: (0.4 + 0 * x, -0.2 + 0 * y), x=np.arange(-400.0, 1001.0, 100.0),
                 y=np.arange(-400.0, 401.0, 100.0), times=None, dtype=np.float64)
    nc = tmp_path / "w.nc"
    write_netcdf(ds, nc)
    cov = [[0.25, 0.05], [0.05, 0.16]]
    fld = load_scenario(EXAMPLES / "example3.toml", overrides={
        "current.model": "field", "current.file": str(nc), "current.mean": [-0.1, 0.3], "current.cov": cov})
    npd = load_scenario(EXAMPLES / "example3.toml", overrides={"current.mean": [0.3, 0.1], "current.cov": cov})
    a, b = run_inproc(fld, seed=5), run_inproc(npd, seed=5)
    assert a["current_field"]["residual"] is True
    for aid in b["agents"]:
        for p, q in zip(a["agents"][aid]["stops"], b["agents"][aid]["stops"]):
            assert np.allclose(p["x"], q["x"], rtol=0, atol=1e-9)
            if q.get("current") is not None:
                assert np.allclose(p["current"], q["current"], rtol=0, atol=1e-9)


def test_sweeps_set_the_start_time():
    name, values = parse_set("mission.start_time=2026-01-01T00:00:00,2026-01-01T00:30:00")
    assert name == "mission.start_time" and values == ["2026-01-01T00:00:00", "2026-01-01T00:30:00"]
    recs = [run_inproc(load_scenario(GYRE, overrides={name: v, "current.launch_window": 0.0}), seed=1) for v in values]
    assert [r["current_field"]["start_s"] for r in recs] == [0.0, 1800.0]
    assert stops(recs[0]) != stops(recs[1])


def test_the_batch_engine_leaves_fields_to_the_event_engine():
    from auvfleet.batch import unsupported
    from auvfleet.sweep.grid import SweepSpec, point_engine

    scn = load_scenario(GYRE)
    assert "current.model = field" in unsupported(scn)
    assert point_engine(SweepSpec(scenario=GYRE, params=[], seeds=1), scn) == "event"


def test_a_field_run_over_zenoh_processes_has_the_in_process_record(tmp_path):
    from auvfleet.launcher import LaunchOptions, launch

    scn = load_scenario(GYRE)
    rec = launch(scn, LaunchOptions(scenario_path=GYRE, out_dir=tmp_path, seed=3), say=lambda s: None)
    try:
        assert rec["complete"] and rec["transport"] == "zenoh"
        assert rec["current_field"]["counts"]["samples"] > 0
        ref = run_inproc(scn, seed=3)
        a, b = comparable(rec), comparable(ref)
        a.pop("rejected_inputs", None)
        b.pop("rejected_inputs", None)
        assert a == b
    finally:
        for name, p in rec.get("processes", {}).items():
            assert not pid_alive(p["pid"]), f"{name} (pid {p['pid']}) is still running"


def test_the_formation_figure_draws_the_field_under_the_tracks(tmp_path):
    from auvfleet.field_plot import GID_FIELD, field_at_mid
    from auvfleet.plot import formation_figure

    rec = run_inproc(load_scenario(GYRE), seed=1)
    fig = formation_figure(rec)
    ax = fig.axes[0]
    quivers = [a for a in ax.get_children() if a.get_gid() == GID_FIELD]
    assert len(quivers) == 1
    t = field_at_mid(rec)
    assert t == pytest.approx(rec["current_field"]["launch_s"] + 50.0)
    # the arrows are the field at that time: one against the field itself
    from auvfleet.world.field_io import read_whole

    f = read_whole(rec["current_field"]["file"])
    q = quivers[0]
    n = len(q.U.ravel()) // 2 + 3  # an arrow inside the region the run read
    (x, y), u, v = q.get_offsets()[n], q.U.ravel()[n], q.V.ravel()[n]
    assert np.hypot(u, v) > 0.1
    assert (u, v) == pytest.approx(f.velocity(float(x), float(y), t), abs=1e-6)
    tracks = [a for a in ax.get_lines() if (a.get_gid() or "").startswith("true")]
    assert tracks and all(line.get_zorder() > q.get_zorder() for line in tracks)
    plain = formation_figure(run_inproc(load_scenario(EXAMPLES / "example3.toml"), seed=1))
    assert not [a for a in plain.axes[0].get_children() if a.get_gid() == GID_FIELD]


def test_the_record_rebuilt_from_the_journal_has_the_field():
    from auvfleet.world.replay import rebuild_record

    journal: list = []
    rec = run_inproc(load_scenario(GYRE), seed=2, journal=journal)
    again = rebuild_record(journal)
    assert again["current_field"] == rec["current_field"]
    assert comparable(again)["agents"] == comparable(rec)["agents"]


def test_a_vehicle_leaving_the_field_under_refuse_aborts_the_run_saying_where(tmp_path):
    """The file covers exactly the mission's box (margin 0); a northward current pushes agent 4 out of it."""
    ds = dataset(lambda x, y, t: (0.0 * x, 2.0 + 0.0 * y), x=np.arange(-100.0, 501.0, 50.0),
                 y=np.arange(-100.0, 101.0, 50.0), times=None, dtype=np.float64)
    nc = tmp_path / "tight.nc"
    write_netcdf(ds, nc)
    over = {"current.model": "field", "current.file": str(nc), "current.mean": [0.0, 0.0],
            "current.cov": [[0.0, 0.0], [0.0, 0.0]], "current.margin": 0.0}
    scn = load_scenario(EXAMPLES / "example3.toml", overrides=over)
    rec = run_inproc(scn, seed=1)
    assert rec["outcome"] == "aborted"
    assert "agent 4" in rec["aborted"] and "outside the field" in rec["aborted"] and str(nc) in rec["aborted"]
    assert rec["current_field"]["counts"]["outside"] == 1
    # zero flies on, counting the samples outside
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml", overrides={**over, "current.outside": "zero"}), seed=1)
    assert rec["outcome"] == "complete" and rec["current_field"]["counts"]["outside"] > 0
