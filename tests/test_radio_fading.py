"""A radio that fades with distance (issue 25, section 3): the models, the relay's keyed draws, the record.

The disc stays the thesis's radio bit for bit (the record-comparison tests hold that);
here: p(d) in closed form, validation naming the field, draws keyed by (seed, frame,
receiver) and not by the order of events, counters that add up, the limits (d50 far
beyond the range is the disc, d50 -> 0 delivers nothing), and the batch engine
leaving fading radios to the event engine.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import Radio, ScenarioError, load_scenario, parse_scenario
from auvfleet.world.fading import delivery_probability, fading_uniform, margin_db
from auvfleet.world.record import comparable
from auvfleet.world.relay import Geometry, Relay

from .conftest import EXAMPLES

DATA = Path(__file__).parent / "data"
LOGISTIC = {"radio.model": "logistic", "radio.d50": 80.0, "radio.width": 5.0}
LOGDIST = dict(model="log-distance", tx_power_dbm=20.0, pl0_db=40.0, exponent=3.0, sensitivity_dbm=-80.0)


# -- the models ---------------------------------------------------------------------


def test_logistic_closed_form():
    r = Radio(model="logistic", d50=80.0, width=5.0)
    d = np.array([0.0, 70.0, 80.0, 90.0, 1e6])
    p = delivery_probability(r, d)
    assert p[2] == 0.5
    with np.errstate(over="ignore"):
        assert p == pytest.approx(1.0 / (1.0 + np.exp((d - 80.0) / 5.0)), rel=1e-12, abs=1e-300)
    assert p[4] == 0.0 and np.all(np.diff(p) < 0)


def test_log_distance_closed_form():
    from scipy.stats import norm

    r = Radio(**LOGDIST, shadowing_db=6.0)
    d = np.array([10.0, 50.0, 100.0, 200.0])
    m = 20.0 - (40.0 + 30.0 * np.log10(d)) + 80.0  # mean margin: 0 at 100 m
    assert margin_db(r, d) == pytest.approx(m)
    assert delivery_probability(r, d) == pytest.approx(norm.cdf(m / 6.0), rel=1e-12)
    assert delivery_probability(r, 100.0) == pytest.approx(0.5)
    # no shadowing: delivered exactly when the margin is positive (d0_m defaults to 1 m)
    step = delivery_probability(Radio(**LOGDIST), np.array([99.0, 100.0, 101.0]))
    assert step.tolist() == [1.0, 0.0, 0.0]
    # d0 = 10 m moves PL0 out to 10 m: the margin is 0 at 1000 m
    assert delivery_probability(Radio(**LOGDIST, d0_m=10.0), np.array([999.0, 1001.0])).tolist() == [1.0, 0.0]


def test_disc_delivers_everything_inside_range():
    assert delivery_probability(Radio(range=90.0), np.array([0.0, 89.0, 500.0])).tolist() == [1.0, 1.0, 1.0]


@pytest.mark.parametrize(
    "radio, says",
    [
        ({"model": "logistic", "d50": 80.0}, "radio.model = 'logistic' needs radio.width"),
        ({"model": "logistic"}, "needs radio.d50, radio.width"),
        ({"d50": 80.0}, "radio.d50 is a field of model = 'logistic', not of model = 'disc'"),
        ({"model": "logistic", "d50": 80.0, "width": 5.0, "exponent": 3.0}, "radio.exponent is a field of model = 'log-distance'"),
        ({"model": "log-distance", "tx_power_dbm": 20.0, "pl0_db": 40.0, "exponent": 3.0}, "needs radio.sensitivity_dbm"),
        ({"model": "logistic", "d50": 80.0, "width": 0.0}, "radio.width"),
        ({"model": "logistic", "d50": -1.0, "width": 5.0}, "radio.d50"),
        ({"model": "log-distance", **{k: v for k, v in LOGDIST.items() if k != "model"}, "shadowing_db": -1.0}, "radio.shadowing_db"),
        ({"model": "rayleigh"}, "radio.model"),
    ],
)
def test_a_bad_radio_is_refused_naming_the_field(radio, says):
    data = {"name": "x", "mission": {"t_target": 10.0, "epsilon": 1.0, "gamma": 1.0, "u_max": 5.0, "target": [5.0, 0.0]},
            "radio": radio}
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data, source="s.toml")
    assert "s.toml" in str(err.value) and says in str(err.value)


# -- the relay's draws ----------------------------------------------------------------


def test_the_keyed_uniforms_are_uniform_and_independent_of_each_key():
    from scipy.stats import kstest

    u = np.array([[fading_uniform(7, 2, i, j) for j in range(1, 6)] for i in range(20000)])
    assert np.all((0 <= u) & (u < 1))
    assert kstest(u.ravel(), "uniform").pvalue > 1e-3
    # neighbouring receivers, frames and seeds are not correlated
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.03
    assert abs(np.corrcoef(u[:-1, 0], u[1:, 0])[0, 1]) < 0.03
    other = np.array([fading_uniform(8, 2, i, 1) for i in range(20000)])
    assert abs(np.corrcoef(u[:, 0], other)[0, 1]) < 0.03
    assert fading_uniform(7, 2, 5, 3) == fading_uniform(7, 2, 5, 3) != fading_uniform(7, 3, 5, 2)


def _geometry(xs: dict[int, tuple[float, float]]) -> Geometry:
    ids = sorted(xs)
    return Geometry.build(ids, {i: np.asarray(xs[i], dtype=float) for i in ids}, set(ids), set(ids))


def test_a_delivery_does_not_depend_on_the_order_of_frames_or_on_who_else_is_in_range():
    radio = Radio(range=500.0, model="logistic", d50=60.0, width=10.0)
    g = _geometry({1: (0, 0), 2: (60, 0), 3: (0, 60), 4: (300, 0)})
    a, b = Relay(radio, seed=3), Relay(radio, seed=3)
    heard_a = {}
    for n in range(50):
        for src in (1, 2, 3):
            heard_a[src, n] = {j for j, _ in a.transmit(t=0.0, src=src, dst=None, data=b"x", geometry=g)}
    heard_b = {}
    for n in range(50):  # the senders in another order
        for src in (3, 1, 2):
            heard_b[src, n] = {j for j, _ in b.transmit(t=0.0, src=src, dst=None, data=b"x", geometry=g)}
    assert heard_a == heard_b
    assert a.counters == b.counters
    # agent 4 moved out of range: what 2 and 3 heard of 1's frames is the same
    far = _geometry({1: (0, 0), 2: (60, 0), 3: (0, 60), 4: (3000, 0)})
    c = Relay(radio, seed=3)
    for n in range(50):
        for src in (1, 2, 3):
            got = {j for j, _ in c.transmit(t=0.0, src=src, dst=None, data=b"x", geometry=far)}
            assert got == heard_a[src, n] - {4}
    # another seed draws otherwise
    d = Relay(radio, seed=4)
    other = [{j for j, _ in d.transmit(t=0.0, src=1, dst=None, data=b"x", geometry=g)} for _ in range(50)]
    assert other != [heard_a[1, n] for n in range(50)]


def test_the_share_delivered_is_p_of_d():
    radio = Radio(range=500.0, model="logistic", d50=60.0, width=10.0)
    g = _geometry({1: (0, 0), 2: (50, 0), 3: (0, 70)})
    relay = Relay(radio, seed=11)
    n = 4000
    got = {2: 0, 3: 0}
    for _ in range(n):
        for j, _ in relay.transmit(t=0.0, src=1, dst=None, data=b"x", geometry=g):
            got[j] += 1
    for j, d in ((2, 50.0), (3, 70.0)):
        p = 1.0 / (1.0 + math.exp((d - 60.0) / 10.0))
        assert abs(got[j] / n - p) < 4 * math.sqrt(p * (1 - p) / n), (j, got[j] / n, p)
    c = relay.counters
    assert c.dropped_fading == 2 * n - sum(got.values()) and c.outcomes() == c.attempts


# -- whole runs -------------------------------------------------------------------------


def _radio_adds_up(r: dict) -> None:
    other = sum(v for k, v in r.items() if k.startswith("dropped_"))
    assert r["frames_rx"] + other + r["in_flight"] == r["attempts"], r


@pytest.mark.parametrize("name", ["fading-logistic.toml", "fading-logdistance.toml"])
@pytest.mark.parametrize("dissemination", ["broadcast", "tree-bfs"])
def test_a_fading_run_is_reproducible_and_its_counts_add_up(name, dissemination):
    scn = load_scenario(DATA / name)
    rec = run_inproc(scn, seed=2, dissemination=dissemination)
    r = rec["radio"]
    _radio_adds_up(r)
    assert r["dropped_fading"] > 0 and r["frames_rx"] > 0
    if dissemination == "broadcast":
        assert r["dropped_range"] > 0  # (a tree's frames go to children, within range when the tree was built)
    if "logistic" in name:
        assert r["dropped_loss"] > 0  # loss and fading are drawn apart and counted apart
    assert comparable(run_inproc(scn, seed=2, dissemination=dissemination)) == comparable(rec)
    assert comparable(run_inproc(scn, seed=3, dissemination=dissemination)) != comparable(rec)


@pytest.mark.parametrize("dissemination", ["broadcast", "tree-mst"])
def test_d50_far_beyond_the_range_is_the_disc(dissemination):
    disc = load_scenario(EXAMPLES / "example5.toml")
    far = load_scenario(EXAMPLES / "example5.toml", overrides={"radio.model": "logistic", "radio.d50": 1e6, "radio.width": 1.0})
    for seed in (1, 7):
        a = comparable(run_inproc(disc, seed=seed, dissemination=dissemination))
        b = comparable(run_inproc(far, seed=seed, dissemination=dissemination))
        assert "dropped_fading" not in a["radio"] and b["radio"].pop("dropped_fading") == 0
        assert a == b


def test_a_near_zero_d50_delivers_nothing():
    scn = load_scenario(EXAMPLES / "example3.toml", overrides={"radio.model": "logistic", "radio.d50": 1e-3, "radio.width": 1e-3})
    rec = run_inproc(scn, seed=1)
    r = rec["radio"]
    assert r["frames_rx"] == 0 and r["dropped_fading"] > 0
    _radio_adds_up(r)
    followers = [a for i, a in rec["agents"].items() if a["role"] == "follower"]
    assert all(a["lost_rounds"] and a["lost_rounds"][0] == 0 for a in followers)


def test_the_disc_record_has_no_fading_key():
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"), seed=1)
    assert "dropped_fading" not in rec["radio"]


# -- the batch engine ---------------------------------------------------------------


def test_the_batch_engine_leaves_a_fading_radio_to_the_event_engine(tmp_path):
    from auvfleet.batch import unsupported
    from auvfleet.sweep.grid import SweepError, SweepSpec
    from auvfleet.sweep.run import run_sweep
    from auvfleet.sweep.overrides import parse_set

    ex5 = EXAMPLES / "example5.toml"
    assert unsupported(load_scenario(ex5, overrides=LOGISTIC)) == ["radio.model = logistic"]
    assert unsupported(load_scenario(ex5)) == []
    sets = [parse_set("radio.model=disc,logistic"), parse_set("radio.d50=80"), parse_set("radio.width=5")]
    with pytest.raises(SweepError, match="radio.d50 is a field of model = 'logistic'"):  # d50 under the disc
        run_sweep(SweepSpec(ex5, params=sets, seeds=2, workers=1), out_dir=tmp_path / "bad", progress=False)
    spec = SweepSpec(ex5, params=[parse_set("radio.model=logistic"), parse_set("radio.d50=80"),
                                  parse_set("radio.width=5")], seeds=2, workers=1)
    result = run_sweep(spec, out_dir=tmp_path / "auto", progress=False)
    assert {r["engine"] for r in result.rows} == {"event"}
    assert "event engine" in result.summary_text and "radio.model = logistic" in result.summary_text
    with pytest.raises(SweepError, match="batch engine does not model radio.model = logistic"):
        run_sweep(SweepSpec(ex5, params=spec.params, seeds=2, workers=1, engine="batch"), out_dir=tmp_path / "b",
                  progress=False)


def test_run_says_how_many_frames_faded(tmp_path):
    from typer.testing import CliRunner

    from auvfleet.cli import app

    res = CliRunner().invoke(app, ["run", str(EXAMPLES / "example3-logistic.toml"), "--transport", "inproc",
                                   "--no-plots", "--out", str(tmp_path / "f")])
    assert res.exit_code in (0, 3), res.output
    rec = __import__("json").loads((tmp_path / "f" / "summary.json").read_text())
    assert f"out of range, {rec['radio']['dropped_fading']} faded, " in res.output
    res = CliRunner().invoke(app, ["run", str(EXAMPLES / "example3.toml"), "--transport", "inproc", "--no-plots",
                                   "--out", str(tmp_path / "d")])
    assert "faded" not in res.output and "out of range, 0 submerged" in res.output
