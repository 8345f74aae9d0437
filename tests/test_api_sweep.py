"""``auvfleet.sweep`` (a DataFrame of sweep.csv's rows) and the sweep's answer to its own question (issue 23,
items 3 and 5): the missed share and the mean final error beside the loss share, in the summary, the
terminal text and sweep.png, each equal to what the rows say.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

import auvfleet
from auvfleet.sweep.grid import SweepError, _fmt
from auvfleet.sweep.plot import GID_LOST_SHARE, GID_MAX_ERROR, GID_MEAN_ERROR, GID_MISSED_SHARE, sweep_figure
from auvfleet.sweep.rows import CSV_METRICS
from auvfleet.sweep.summary import wilson_interval

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE5 = ROOT / "examples" / "example5.toml"


def _cells(frame: pd.DataFrame) -> list[list[str]]:
    """Every cell as sweep.csv writes it (None and NaN as empty)."""
    return [[_fmt(None if (isinstance(v, float) and v != v) else v) for v in row]
            for row in frame.astype(object).itertuples(index=False)]


def test_the_dataframe_is_the_csv_the_cli_writes(tmp_path: Path) -> None:
    subprocess.run([sys.executable, "-m", "auvfleet.cli", "sweep", str(EXAMPLE5), "--set", "epsilon=10,20",
                    "--seeds", "20", "--workers", "1", "--out", str(tmp_path / "cli")],
                   check=True, capture_output=True, timeout=300)
    cli = pd.read_csv(tmp_path / "cli" / "sweep.csv", dtype=str, keep_default_na=False)
    df = auvfleet.sweep(EXAMPLE5, grid={"mission.epsilon": [10, 20]}, seeds=20, workers=1, progress=False,
                        out=tmp_path / "api")
    assert len(df) == 40
    assert list(df.columns) == list(cli.columns) == ["mission.epsilon", *CSV_METRICS]
    assert df["mission.epsilon"].tolist() == [10.0] * 20 + [20.0] * 20 and df["seed"].tolist() == [*range(20)] * 2
    wall = list(df.columns).index("wall_s")
    strip = lambda rows: [r[:wall] + r[wall + 1:] for r in rows]  # noqa: E731 - (wall_s: the time it took)
    assert strip(_cells(df)) == strip(cli.values.tolist())
    # the API's own files are the CLI's too
    own = pd.read_csv(tmp_path / "api" / "sweep.csv", dtype=str, keep_default_na=False)
    assert _cells(df) == own.values.tolist()
    assert df.attrs["summary"] == json.loads((tmp_path / "api" / "sweep_summary.json").read_text())["points"]


def test_a_scenario_model_and_other_names_sweep_too(tmp_path: Path) -> None:
    scn = auvfleet.load_scenario(EXAMPLE5).with_overrides({"radio.range": 100.0})
    df = auvfleet.sweep(scn, grid={"strategy": ["h1", "h2"], "epsilon": [20]}, seeds=2, engine="event", workers=1,
                        progress=False)
    assert list(df.columns)[:2] == ["mission.epsilon", "seed"]  # (strategy is a column anyway)
    assert df["strategy"].tolist() == ["h1", "h1", "h2", "h2"] and set(df["engine"]) == {"event"}
    one = auvfleet.simulate(scn.with_overrides({"mission.epsilon": 20.0}), seed=1, strategy="h2")
    assert df.iloc[3]["max_final_error"] == max(a.final_error for a in one.agents.values())


@pytest.mark.parametrize(("grid", "message"), [
    ({"epsilon": 10}, r"grid 'epsilon': give its values as a list"),
    ({"epsilon": []}, r"grid 'epsilon': no values"),
    ({"epsilon": [10, 10.0]}, r"grid 'epsilon': value 10.0 is repeated"),
    ({"flavour": [1]}, r"grid 'flavour': unknown parameter"),
    ({"strategy": ["h3"]}, r"grid 'strategy': unknown strategy \['h3'\]"),
    ({"mission.epsilon": [10, -1]}, r"grid point 2/2 \(mission.epsilon=-1.0\) is invalid: scenario example5: invalid scenario\n  mission.epsilon: Input"),
])
def test_a_bad_grid_is_refused_naming_it(grid: dict, message: str) -> None:
    with pytest.raises(SweepError, match=message):
        auvfleet.sweep(EXAMPLE5, grid=grid, seeds=1, workers=1, progress=False)


# -- item 5: the sweep answers its own question -----------------------------------------

@pytest.fixture(scope="module")
def eps_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The CLI's sweep of example 5 over epsilon 5, 10, 20 (small: 12 seeds a point)."""
    out = tmp_path_factory.mktemp("sweep")
    run = subprocess.run([sys.executable, "-m", "auvfleet.cli", "sweep", str(EXAMPLE5), "--set", "epsilon=5,10,20",
                          "--seeds", "12", "--workers", "1", "--out", str(out)],
                         check=True, capture_output=True, text=True, timeout=300)
    return out, run.stdout


def _by_point(rows: pd.DataFrame) -> dict[float, dict]:
    """What the rows themselves say, per epsilon (computed here, not by the sweep's code)."""
    out = {}
    for eps, g in rows.groupby("mission.epsilon", sort=False):
        n = len(g)
        lost, missed = int((g["any_lost"] == 1).sum()), int((g["missed_agents"] > 0).sum())
        out[float(eps)] = {"n": n, "lost": lost, "missed": missed, "mean_error": g["mean_final_error"].mean(),
                           "worst_error": g["max_final_error"].mean()}
    return out


def test_the_summary_counts_missed_runs_and_final_errors_as_the_rows_do(eps_sweep) -> None:
    out, stdout = eps_sweep
    rows = pd.read_csv(out / "sweep.csv")
    want = _by_point(rows)
    points = json.loads((out / "sweep_summary.json").read_text())["points"]
    assert [p["params"]["mission.epsilon"] for p in points] == [5.0, 10.0, 20.0]
    for p in points:
        w = want[p["params"]["mission.epsilon"]]
        assert (p["runs"], p["any_lost"], p["runs_with_missed"]) == (w["n"], w["lost"], w["missed"])
        assert p["missed_share"] == pytest.approx(w["missed"] / w["n"])
        assert p["missed_ci95"] == list(wilson_interval(w["missed"], w["n"]))
        assert p["mean_final_error"] == pytest.approx(w["mean_error"], rel=1e-12)
        assert p["mean_max_final_error"] == pytest.approx(w["worst_error"], rel=1e-12)
    # the question of the issue: small eps loses no agent but ends agents outside eps; eps = 20 the reverse
    assert want[5.0]["missed"] > 0 and want[20.0]["lost"] > 0
    # and the terminal says both, per point
    said = " ".join(stdout.split()).split("epsilon=")[1:]  # (the terminal wraps long lines)
    assert len(said) == 3
    for p, line in zip(points, said):
        w = want[p["params"]["mission.epsilon"]]
        assert f"{w['lost']}/{w['n']} runs lost an agent" in line
        assert f"{w['missed']}/{w['n']} ended an agent outside eps" in line
        assert f"mean final error {w['mean_error']:.3g} m" in line


def _series(ax, gid: str) -> list[tuple[float, float]]:
    line = next(ln for ln in ax.get_lines() if ln.get_gid() == gid)
    return list(zip(line.get_xdata().tolist(), line.get_ydata().tolist()))


def test_sweep_png_shows_both_shares_and_the_errors_with_units(eps_sweep) -> None:
    out, _ = eps_sweep
    want = _by_point(pd.read_csv(out / "sweep.csv"))
    doc = json.loads((out / "sweep_summary.json").read_text())
    # the CLI's figure, from its summary (what sweep.png is drawn from) ...
    fig = sweep_figure(params=[(q["name"], q["values"]) for q in doc["parameters"]], points=doc["points"], title="t")
    shares, errors = fig.axes
    # ... and the notebook's, from the rows
    mine = auvfleet.plot.sweep(pd.read_csv(out / "sweep.csv"))
    mine_err = auvfleet.plot.sweep(pd.read_csv(out / "sweep.csv"), metric="final_error")
    for ax in (shares, mine):
        lost, missed = _series(ax, GID_LOST_SHARE), _series(ax, GID_MISSED_SHARE)
        assert [round(y, 9) for _, y in lost] == [round(100 * w["lost"] / w["n"], 9) for w in want.values()]
        assert [round(y, 9) for _, y in missed] == [round(100 * w["missed"] / w["n"], 9) for w in want.values()]
        assert [round(x) for x, _ in lost] == [5, 10, 20]
        assert ax.get_ylabel() == "share of runs (%), 95 % Wilson interval" and ax.get_xlabel() == "epsilon (m)"
    for ax in (errors, mine_err):
        assert [y for _, y in _series(ax, GID_MEAN_ERROR)] == pytest.approx([w["mean_error"] for w in want.values()])
        assert [y for _, y in _series(ax, GID_MAX_ERROR)] == pytest.approx([w["worst_error"] for w in want.values()])
        assert ax.get_ylabel() == "final error, mean over runs (m)" and ax.get_xlabel() == "epsilon (m)"
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ctrl_c_raises_with_the_rows_that_finished(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from auvfleet.sweep import pool
    from auvfleet.sweep.frame import SweepInterrupted

    real, calls = pool._run_one, []

    def run_one(*args, **kwargs):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt  # Ctrl-C during the 4th mission (a notebook's "interrupt the kernel")
        return real(*args, **kwargs)

    monkeypatch.setattr(pool, "_run_one", run_one)
    with pytest.raises(SweepInterrupted) as info:
        auvfleet.sweep(EXAMPLE5, grid={"epsilon": [10, 20]}, seeds=3, engine="event", workers=1, progress=False,
                       out=tmp_path)
    assert isinstance(info.value, KeyboardInterrupt)
    frame = info.value.frame
    assert frame["seed"].tolist() == [0, 1, 2] and set(frame["mission.epsilon"]) == {10.0}
    assert len(pd.read_csv(tmp_path / "sweep.csv")) == 3  # and the files hold them
