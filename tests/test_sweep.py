"""Tests for auvfleet.sweep (auvfleet/sweep/): --set parsing, the Wilson interval, and real sweeps of example 5.

Example 5 (thesis section 5.2) sets eps = 20, beyond the range bound of eq. 3.19
(eps <= 9.65 for the chevron of figure 5.5 at r = 90 m), so agents get lost; at
eps = 10 they should not, or at least not more often.
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
import signal
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest, norm

from auvfleet.engine import run_inproc
from auvfleet.sweep import chunks, pool
from auvfleet.sweep.grid import SweepError, SweepPoint, SweepSpec
from auvfleet.sweep.overrides import parse_set
from auvfleet.sweep.rows import CSV_METRICS, mission_row
from auvfleet.sweep.run import run_sweep
from auvfleet.sweep.summary import percent, wilson_interval
from auvfleet.protocol.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE5 = ROOT / "examples" / "example5.toml"
PROPERTY = settings(max_examples=60, deadline=None, derandomize=True)
SEEDS = 12


# -- parse_set ----------------------------------------------------------------------

GOOD = [
    ("epsilon=5,10,15,20", "mission.epsilon", [5.0, 10.0, 15.0, 20.0]),
    (" epsilon = 5 , 7.5 ", "mission.epsilon", [5.0, 7.5]),
    ("gamma=1.5,2.5", "mission.gamma", [1.5, 2.5]),
    ("u_max=10,15", "mission.u_max", [10.0, 15.0]),
    ("t_target=100,1e3", "mission.t_target", [100.0, 1000.0]),
    ("range=70,90,inf", "radio.range", [70.0, 90.0, math.inf]),
    ("loss=0,0.1", "radio.loss", [0.0, 0.1]),
    ("latency=0,0.25", "radio.latency", [0.0, 0.25]),
    ("listen_window=1,2", "comms.listen_window", [1.0, 2.0]),
    ("hold=0.5", "comms.hold", [0.5]),
    ("strategy=h1,h2", "strategy", ["h1", "h2"]),
    ("dissemination=broadcast,tree-bfs,tree-mst", "dissemination", ["broadcast", "tree-bfs", "tree-mst"]),
    ("comms.report_history=2,4", "comms.report_history", [2, 4]),
    ("estimation.adaptive=true,False", "estimation.adaptive", [True, False]),
    ("current.model=none,constant", "current.model", ["none", "constant"]),
    ("gps.noise_std=0,1", "gps.noise_std", [0.0, 1.0]),
    # not a scenario field: accepted as-is, typed by the text alone (validation names it later)
    ("mission.flavour=1,2.5,x,true", "mission.flavour", [1, 2.5, "x", True]),
]


@pytest.mark.parametrize(("spec", "name", "values"), GOOD)
def test_parse_set_table(spec, name, values):
    got_name, got = parse_set(spec)
    assert got_name == name
    assert got == values
    assert [type(v) for v in got] == [type(v) for v in values]  # 5 -> 5.0 for a float field, 2 stays int


BAD = [
    ("epsilon", "NAME=V1"),
    ("=5,10", "name before '=' is empty"),
    ("epsilon=", "no values"),
    ("epsilon=5,,10", "empty value"),
    ("epsilon=5,", "empty value"),
    ("eps=5", "unknown parameter 'eps'"),
    ("seed=1,2", "unknown parameter 'seed'"),
    ("strategy=h1,h3", "unknown strategy"),
    ("dissemination=tree", "unknown dissemination"),
    ("epsilon=5,5.0", "repeated"),
    ("mission..epsilon=5", "not a dotted field path"),
    ("mission.epsilon.=5", "not a dotted field path"),
]


@pytest.mark.parametrize(("spec", "why"), BAD)
def test_parse_set_refuses(spec, why):
    with pytest.raises(SweepError, match=None) as info:
        parse_set(spec)
    assert isinstance(info.value, ValueError)
    assert why in str(info.value)
    assert repr(spec) in str(info.value)  # says which --set was wrong


@PROPERTY
@given(st.lists(st.floats(min_value=1e-3, max_value=1e6, allow_nan=False), min_size=1, max_size=6, unique=True))
def test_parse_set_round_trips_floats(values):
    name, got = parse_set("epsilon=" + ",".join(repr(v) for v in values))
    assert name == "mission.epsilon"
    assert got == values and all(type(v) is float for v in got)


# -- wilson_interval ------------------------------------------------------------------


Z95 = float(norm.ppf(0.975))  # 1.959964...


def test_wilson_known_values():
    # closed forms: k = 0 gives (0, z^2 / (n + z^2)); k = n/2 is symmetric about 1/2
    z2 = Z95**2
    assert wilson_interval(0, 10) == (0.0, pytest.approx(z2 / (10 + z2), abs=1e-12))
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.236593, abs=1e-6), pytest.approx(0.763407, abs=1e-6))
    assert lo + hi == pytest.approx(1.0, abs=1e-12)
    assert wilson_interval(10, 10) == (pytest.approx(1 - z2 / (10 + z2), abs=1e-12), 1.0)
    # the usual table values (to 4 d.p.)
    assert wilson_interval(0, 10)[1] == pytest.approx(0.2775, abs=5e-5)
    assert wilson_interval(1, 10) == (pytest.approx(0.0179, abs=5e-5), pytest.approx(0.4042, abs=5e-5))


@pytest.mark.parametrize(("k", "n"), [(0, 10), (1, 10), (5, 10), (7, 12), (12, 12), (3, 200), (150, 200)])
def test_wilson_is_scipys(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = wilson_interval(k, n)
    assert lo == (0.0 if k == 0 else float(ci.low))
    assert hi == (1.0 if k == n else float(ci.high))


@PROPERTY
@given(st.integers(min_value=1, max_value=5000).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_defining_property(kn):
    k, n = kn
    z = Z95
    lo, hi = wilson_interval(k, n)
    p = k / n
    assert 0.0 <= lo <= p <= hi <= 1.0
    # the endpoints are where the score test is exactly at z: (p_hat - p)^2 = z^2 p (1 - p) / n
    for end, free in ((lo, k > 0), (hi, k < n)):
        if free:
            assert (p - end) ** 2 == pytest.approx(z * z * end * (1 - end) / n, rel=1e-9, abs=1e-15)
    # and just inside them it accepts, just outside it rejects
    inside = (lo + hi) / 2
    assert (p - inside) ** 2 <= z * z * inside * (1 - inside) / n
    # mirror symmetry: k successes is n - k failures
    lo2, hi2 = wilson_interval(n - k, n)
    assert lo == pytest.approx(1 - hi2, abs=1e-12) and hi == pytest.approx(1 - lo2, abs=1e-12)


def test_wilson_narrows_with_n_and_widens_with_confidence():
    widths = [wilson_interval(n // 4, n)[1] - wilson_interval(n // 4, n)[0] for n in (8, 40, 200, 1000)]
    assert widths == sorted(widths, reverse=True)
    assert wilson_interval(3, 10, confidence=0.99)[0] < wilson_interval(3, 10, confidence=0.95)[0]


def test_percent_shows_enough_digits_to_be_true():
    # the case: 11 of 10000 runs is not "0 %, CI 0-0 %"
    lo, hi = wilson_interval(11, 10000)
    assert (percent(11 / 10000), percent(lo), percent(hi)) == ("0.11", "0.061", "0.20")
    assert [percent(x) for x in (0.0, 1.0, 0.45, 0.5, 0.05, 0.9989, 0.999999)] == [
        "0", "100", "45", "50", "5.0", "99.89", "99.99990"]
    # never a nonzero share shown as 0 or a share below 1 shown as 100
    for x in (1e-7, 3e-4, 0.0049, 0.995, 0.99996):
        assert percent(x) not in ("0", "100") and float(percent(x)) != 0


@pytest.mark.parametrize(("k", "n"), [(0, 0), (-1, 10), (11, 10), (1.5, 10), (True, 10)])
def test_wilson_refuses(k, n):
    with pytest.raises(ValueError, match="wilson_interval"):
        wilson_interval(k, n)


# -- real sweeps of example 5 -------------------------------------------------------


def _read(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        return list(reader.fieldnames or []), rows


def _no_wall(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """Rows without what depends on how they ran: the wall time and the engine (both give the same row)."""
    return [{k: v for k, v in r.items() if k not in ("wall_s", "engine")} for r in rows]


def _spec(workers: int, seeds: int = SEEDS, engine: str = "auto") -> SweepSpec:
    return SweepSpec(EXAMPLE5, params=[parse_set("epsilon=10,20")], seeds=seeds, strategy="h1",
                     dissemination="broadcast", workers=workers, engine=engine)


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory):
    return run_sweep(_spec(2), out_dir=tmp_path_factory.mktemp("sweep2"), progress=False)


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    return run_sweep(_spec(1), out_dir=tmp_path_factory.mktemp("sweep1"), progress=False)


def test_sweep_csv_rows_and_columns(two_workers):
    cols, rows = _read(two_workers.csv_path)
    assert cols == ["mission.epsilon", *CSV_METRICS]
    assert len(rows) == 2 * SEEDS and two_workers.finished == two_workers.total == 2 * SEEDS
    assert not two_workers.interrupted
    # sorted by grid point, then seed
    assert [(float(r["mission.epsilon"]), int(r["seed"])) for r in rows] == [
        (e, s) for e in (10.0, 20.0) for s in range(SEEDS)
    ]
    for r in rows:
        assert r["error"] == ""
        assert (r["strategy"], r["dissemination"], r["n_agents"]) == ("h1", "broadcast", "5")
        ids = [int(i) for i in r["lost_ids"].split(";")] if r["lost_ids"] else []
        assert len(ids) == int(r["lost_agents"]) and set(ids) <= {1, 2, 3, 4, 5}
        assert int(r["any_lost"]) == int(bool(ids))
        assert float(r["mean_final_error"]) <= float(r["max_final_error"])
        assert 0.0 < float(r["max_u"]) <= 15.0  # u_max of example 5
        assert float(r["wall_s"]) > 0


def test_sweep_row_matches_a_direct_run(two_workers):
    # the reduction of a record, checked against the engine run here for one (eps, seed)
    scn = load_scenario(EXAMPLE5, overrides={"mission.epsilon": 20.0})
    rec = run_inproc(scn, seed=3, strategy="h1", dissemination="broadcast")
    lost = sorted(int(i) for i, a in rec["agents"].items() if a["lost_rounds"] or a["status"] == "lost")
    row = next(r for r in two_workers.rows if r["mission.epsilon"] == 20.0 and r["seed"] == 3)
    assert row["lost_ids"] == ";".join(map(str, lost))
    assert row["max_final_error"] == max(a["final_error"] for a in rec["agents"].values())
    assert row["max_error_at_tN"] == max(a["error_at_tN"] for a in rec["agents"].values())
    point = SweepPoint(index=0, values={"mission.epsilon": 20.0}, overrides={}, strategy="h1", dissemination="broadcast")
    # example 5 runs on the batch engine; its row must equal the one reduced from the event engine's record
    assert row["engine"] == "batch"
    assert {k: v for k, v in mission_row(rec, point=point, seed=3).items() if k not in ("wall_s", "engine")} == {
        k: v for k, v in row.items() if k not in ("wall_s", "engine")
    }


def test_summary_text(two_workers):
    lines = two_workers.summary_text.splitlines()
    p10, p20 = two_workers.points
    assert lines[0].startswith(f"epsilon=10.0: {p10['any_lost']}/{SEEDS} runs lost an agent")
    assert lines[1].startswith(f"epsilon=20.0: {p20['any_lost']}/{SEEDS} runs lost an agent")
    assert lines[-1] == f"{2 * SEEDS} of {2 * SEEDS} missions; wrote {two_workers.csv_path.parent}"


def test_seed_base_and_default_workers(tmp_path):
    spec = SweepSpec(EXAMPLE5, params=[parse_set("epsilon=20")], seeds=2, seed_base=5, workers=None)
    assert spec.worker_count() >= 1
    result = run_sweep(SweepSpec(EXAMPLE5, params=[parse_set("epsilon=20")], seeds=2, seed_base=5, workers=1),
                       out_dir=tmp_path, progress=False)
    assert [r["seed"] for r in result.rows] == [5, 6]


def test_sweep_loses_more_beyond_the_range_bound(two_workers):
    share = {p["params"]["mission.epsilon"]: p["share"] for p in two_workers.points}
    assert share[20.0] >= share[10.0]
    assert share[20.0] > 0  # eps = 20 breaks eq. 3.19 (eps <= 9.65): some runs must lose an agent


def test_sweep_summary_and_plot(two_workers):
    doc = json.loads(two_workers.summary_path.read_text())
    _, rows = _read(two_workers.csv_path)
    assert doc["total_runs"] == doc["finished_runs"] == 2 * SEEDS and doc["interrupted"] is False
    assert [p["params"] for p in doc["points"]] == [{"mission.epsilon": 10.0}, {"mission.epsilon": 20.0}]
    for p in doc["points"]:
        mine = [r for r in rows if float(r["mission.epsilon"]) == p["params"]["mission.epsilon"]]
        k = sum(int(r["any_lost"]) for r in mine)
        assert (p["runs"], p["any_lost"], p["errors"]) == (len(mine), k, 0)
        assert p["share"] == pytest.approx(k / len(mine))
        assert p["ci95"] == list(wilson_interval(k, len(mine)))
    assert two_workers.png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sweep_does_not_depend_on_workers(one_worker, two_workers):
    assert _read(one_worker.csv_path)[0] == _read(two_workers.csv_path)[0]
    assert _no_wall(_read(one_worker.csv_path)[1]) == _no_wall(_read(two_workers.csv_path)[1])
    assert one_worker.points == two_workers.points


def test_invalid_override_is_refused_before_any_run(tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise AssertionError("a mission ran before the grid was validated")

    monkeypatch.setattr(chunks, "run_inproc", boom)
    monkeypatch.setattr(pool, "ProcessPoolExecutor", boom)
    out = tmp_path / "out"
    # the bad point is the second one: a sweep that validated lazily would run the first
    spec = SweepSpec(EXAMPLE5, params=[parse_set("epsilon=10,-1")], seeds=3, workers=2)
    with pytest.raises(SweepError) as info:
        run_sweep(spec, out_dir=out, progress=False)
    msg = str(info.value)
    assert "mission.epsilon=-1" in msg and "grid point 2/2" in msg  # the point
    assert "mission.epsilon: Input should be greater than 0" in msg  # the field, from the scenario
    assert not out.exists()


@pytest.mark.parametrize(
    ("spec", "why"),
    [
        (SweepSpec(EXAMPLE5, params=[("mission.epsilonn", [5.0])], seeds=2), "mission.epsilonn"),
        (SweepSpec(EXAMPLE5, params=[("radio.loss", [0.5, 1.0])], seeds=2), "radio.loss"),
        (SweepSpec(EXAMPLE5, params=[("mission.epsilon.x", [5.0])], seeds=2), "mission.epsilon.x"),
        (SweepSpec(EXAMPLE5, params=[parse_set("epsilon=5"), parse_set("epsilon=6")], seeds=2), "more than once"),
        (SweepSpec(EXAMPLE5, seeds=0), "seeds"),
        (SweepSpec(EXAMPLE5, seeds=2, workers=0), "workers"),
        (SweepSpec(EXAMPLE5, seeds=2, engine="fast"), "unknown engine 'fast'"),
        (SweepSpec(EXAMPLE5, seeds=2, cluster=" "), "cluster"),
        (SweepSpec(EXAMPLE5, seeds=2, strategy="h9"), "strategy"),
        (SweepSpec(ROOT / "examples" / "nope.toml", seeds=2), "cannot read"),
    ],
)
def test_bad_specs_are_refused(spec, why, tmp_path, monkeypatch):
    monkeypatch.setattr(chunks, "run_inproc", lambda *a, **k: pytest.fail("ran a mission"))
    with pytest.raises(SweepError, match=None) as info:
        run_sweep(spec, out_dir=tmp_path / "out", progress=False)
    assert why in str(info.value)
    assert not (tmp_path / "out").exists()


# -- Ctrl-C ---------------------------------------------------------------------------


def _interrupt_on_wait(monkeypatch, *, again: bool = False, sig: int = signal.SIGINT):
    """Deliver SIGINT (or ``sig``) to this (main) thread in the pool loop's wait() once a chunk was collected.

    With ``again``, a second SIGINT comes two wait() calls later: the first call of the
    drain collects what is done, the second is interrupted while missions still run.
    """
    real_wait = pool.wait
    state = {"calls": 0, "first": None, "harvested": False}

    def wait(fs, *args, **kwargs):
        state["calls"] += 1
        if state["first"] is None and state["harvested"]:
            state["first"] = state["calls"]
            signal.raise_signal(sig)
        elif again and state["first"] is not None and state["calls"] == state["first"] + 2:
            signal.raise_signal(sig)
        done, not_done = real_wait(fs, *args, **kwargs)
        state["harvested"] = state["harvested"] or bool(done)
        return done, not_done

    monkeypatch.setattr(pool, "wait", wait)
    return state


def _check_partial(result, full):
    cols, rows = _read(result.csv_path)
    doc = json.loads(result.summary_path.read_text())
    assert result.interrupted and doc["interrupted"] is True
    assert 0 < result.finished < result.total == doc["total_runs"]
    assert len(rows) == result.finished == doc["finished_runs"] == sum(p["runs"] for p in doc["points"])
    assert cols == ["mission.epsilon", *CSV_METRICS] and all(r["error"] == "" for r in rows)
    # what finished is exactly what a full sweep computes for those (eps, seed)
    ref = {(r["mission.epsilon"], r["seed"]): r for r in _no_wall(_read(full.csv_path)[1])}
    overlap = [r for r in _no_wall(rows) if (r["mission.epsilon"], r["seed"]) in ref]
    assert overlap and all(ref[(r["mission.epsilon"], r["seed"])] == r for r in overlap)
    assert multiprocessing.active_children() == []  # no worker left behind


def test_ctrl_c_in_the_pool_drains_and_writes(tmp_path, monkeypatch, two_workers):
    state = _interrupt_on_wait(monkeypatch)
    result = run_sweep(_spec(2, seeds=200, engine="event"), out_dir=tmp_path, progress=False)
    assert state["first"] is not None
    _check_partial(result, two_workers)
    assert result.abandoned == 0
    # everything handed to the workers was finished: whole chunks only, more than was done at Ctrl-C
    assert result.finished % 4 == 0 and result.finished >= 8


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_or_sighup_drains_and_writes_as_ctrl_c_does(tmp_path, monkeypatch, two_workers, sig):
    """Left to their default action they ended the sweep alone: its workers ran on, nothing written."""

    def not_handled(signum, frame):  # (instead of the default, which would end pytest too)
        pytest.fail(f"the sweep left {signal.Signals(signum).name} to whatever handled it before")

    previous = signal.signal(sig, not_handled)
    try:
        state = _interrupt_on_wait(monkeypatch, sig=sig)
        result = run_sweep(_spec(2, seeds=200, engine="event"), out_dir=tmp_path, progress=False)
        assert signal.getsignal(sig) is not_handled  # (put back as it was)
    finally:
        signal.signal(sig, previous)
    assert state["first"] is not None
    _check_partial(result, two_workers)
    assert result.abandoned == 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_second_ctrl_c_abandons_running_missions(tmp_path, monkeypatch, two_workers, sig):
    if sig != signal.SIGINT:  # (not left to the default, which would end pytest too)
        previous = signal.signal(sig, lambda signum, frame: pytest.fail("the sweep did not handle it"))
    try:
        _interrupt_on_wait(monkeypatch, again=True, sig=sig)
        result = run_sweep(_spec(2, seeds=200, engine="event"), out_dir=tmp_path, progress=False)
    finally:
        if sig != signal.SIGINT:
            signal.signal(sig, previous)
    _check_partial(result, two_workers)
    assert result.abandoned > 0
    assert json.loads(result.summary_path.read_text())["abandoned_runs"] == result.abandoned


def test_ctrl_c_serial(tmp_path, monkeypatch, one_worker):
    real = pool._run_one
    calls = {"n": 0}

    def run_one(*args):
        calls["n"] += 1
        if calls["n"] == 6:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(pool, "_run_one", run_one)
    result = run_sweep(_spec(1, seeds=200, engine="event"), out_dir=tmp_path, progress=False)
    assert result.finished == 5 and result.abandoned == 1  # the mission running at Ctrl-C is dropped
    _check_partial(result, one_worker)


# -- engines ----------------------------------------------------------------------------


def test_engines_give_the_same_rows(tmp_path, two_workers):
    """The batch engine's rows (the fixtures: example 5 is batch-capable) equal the event engine's."""
    event = run_sweep(_spec(2, engine="event"), out_dir=tmp_path / "event", progress=False)
    assert {r["engine"] for r in two_workers.rows} == {"batch"}
    assert {r["engine"] for r in event.rows} == {"event"}
    assert _no_wall(_read(event.csv_path)[1]) == _no_wall(_read(two_workers.csv_path)[1])
    assert json.loads(event.summary_path.read_text())["rows_by_engine"] == {"batch": 0, "event": 2 * SEEDS}


def test_auto_runs_what_the_batch_engine_cannot_on_the_event_engine(tmp_path):
    spec = SweepSpec(EXAMPLE5, params=[parse_set("latency=0,0.1")], seeds=3, workers=1)
    result = run_sweep(spec, out_dir=tmp_path, progress=False)
    by_latency = {(r["radio.latency"], r["engine"]) for r in result.rows}
    assert by_latency == {(0.0, "batch"), (0.1, "event")}
    with pytest.raises(SweepError, match="batch engine does not model radio.latency"):
        run_sweep(SweepSpec(EXAMPLE5, params=[parse_set("latency=0,0.1")], seeds=3, workers=1, engine="batch"),
                  out_dir=tmp_path / "b", progress=False)


def test_irregular_seeds_fall_back_to_the_event_engine(tmp_path, monkeypatch):
    """Seeds the batch engine marks irregular are run, and marked, on the event engine."""
    from auvfleet.batch import engine as be

    real = be._run

    def mark_odd(*args, **kwargs):
        run = real(*args, **kwargs)
        run.irregular = run.seeds % 2 == 1
        return run

    monkeypatch.setattr(be, "_run", mark_odd)
    result = run_sweep(_spec(1, seeds=4), out_dir=tmp_path, progress=False)
    assert [(r["seed"], r["engine"]) for r in result.rows[:4]] == [(0, "batch"), (1, "event"), (2, "batch"), (3, "event")]
    ref = run_sweep(_spec(1, seeds=4, engine="event"), out_dir=tmp_path / "ref", progress=False)
    assert _no_wall(_read(result.csv_path)[1]) == _no_wall(_read(ref.csv_path)[1])
