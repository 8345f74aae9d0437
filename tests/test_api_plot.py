"""Figures as functions on matplotlib Axes (issue 23, item 3): what they draw is the record's content,
on the Axes given or a new pyplot figure's, and the CLI's figures are made of the same calls."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import auvfleet  # noqa: E402
from auvfleet import plot  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rec5() -> auvfleet.Record:
    return auvfleet.simulate(ROOT / "examples" / "example5.toml", seed=7)  # a3 and a5 lost


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _lines(ax, prefix: str) -> dict[str, np.ndarray]:
    return {ln.get_gid()[len(prefix):]: np.asarray(ln.get_xydata()) for ln in ax.get_lines()
            if (ln.get_gid() or "").startswith(prefix)}


def test_formation_draws_one_track_per_agent_through_its_stops(rec5: auvfleet.Record) -> None:
    fig, ax = plt.subplots()
    assert plot.formation(rec5, ax=ax) is ax
    tracks = _lines(ax, f"{plot.GID_TRUE}-")
    raw = rec5.to_dict()
    assert sorted(tracks, key=int) == ["1", "2", "3", "4", "5"]
    for key, xy in tracks.items():
        assert xy.tolist() == [s["x"] for s in raw["agents"][key]["stops"]]
    lost = next(ln for ln in ax.get_lines() if ln.get_gid() == plot.GID_LOST)
    assert len(lost.get_xdata()) == sum(len(a["lost_rounds"]) for a in raw["agents"].values()) > 0
    links = next(c for c in ax.collections if c.get_gid() == plot.GID_LINKS)
    assert len(links.get_segments()) == sum(len(s["edges"]) for s in raw["connectivity"])
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (m)", "y (m)")


def test_without_ax_a_new_pyplot_figure(rec5: auvfleet.Record) -> None:
    ax = plot.formation(rec5)
    assert ax.figure.canvas.manager is not None  # pyplot's: shown in a notebook
    assert plot.formation(rec5.to_dict()).figure is not ax.figure  # a dict works too, and a figure each


def test_controls_are_the_dives_norms(rec5: auvfleet.Record) -> None:
    raw = rec5.to_dict()
    ax = plot.controls(rec5, agents=[3])
    (line,) = [ln for ln in ax.get_lines() if ln.get_gid() == plot.GID_CONTROL]
    dives = [s for s in raw["agents"]["3"]["stops"] if s["k"] >= 1 and s["u"] is not None]
    assert line.get_xdata().tolist() == [s["t"] for s in dives]
    assert line.get_ydata().tolist() == [math.hypot(*s["u"]) for s in dives]
    assert next(ln for ln in ax.get_lines() if ln.get_gid() == plot.GID_U_MAX).get_ydata()[0] == 15.0
    every = plot.controls(rec5)
    assert len([ln for ln in every.get_lines() if ln.get_gid() == plot.GID_CONTROL]) == 5
    with pytest.raises(plot.InvalidRecord, match="no agent '9'"):
        plot.controls(rec5, agents=[9])


def test_disturbance_and_errors_are_the_estimate(rec5: auvfleet.Record) -> None:
    est = rec5.estimate
    ax = plot.disturbance(rec5)
    e1 = next(ln for ln in ax.get_lines() if ln.get_gid() == f"{plot.GID_EST_ELLIPSE}-1")
    assert np.asarray(e1.get_xydata())[:-1].mean(axis=0) == pytest.approx(est["mu"], abs=1e-6)  # centred on mu_N (closed: the last point is the first)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("w_x (m/s)", "w_y (m/s)")
    a_sigma, a_mu = plot.estimation_errors(rec5)
    (mu_line,) = [ln for ln in a_mu.get_lines() if ln.get_gid() == plot.GID_E_MU]
    assert mu_line.get_ydata().tolist() == [h["e_mu"] for h in est["history"]]
    one = auvfleet.simulate(ROOT / "examples" / "example2.toml").to_dict()
    one["estimate"]["mu"] = None
    with pytest.raises(plot.InvalidRecord, match="holds no estimate"):
        plot.disturbance(one)


def test_trajectory_is_one_agents_stops(rec5: auvfleet.Record) -> None:
    ax = plot.trajectory(rec5, 2)
    (true,) = [ln for ln in ax.get_lines() if ln.get_gid() == plot.GID_TRUE]
    assert np.asarray(true.get_xydata()).tolist() == [s["x"] for s in rec5.to_dict()["agents"]["2"]["stops"]]


def test_the_cli_figures_are_made_of_the_same_functions(rec5: auvfleet.Record) -> None:
    fig = plot.formation_figure(rec5.to_dict())
    (ax,) = fig.axes
    mine = plot.formation(rec5)
    assert {k: v.tolist() for k, v in _lines(ax, f"{plot.GID_TRUE}-").items()} == {
        k: v.tolist() for k, v in _lines(mine, f"{plot.GID_TRUE}-").items()}
    panels = plot.control_figure(rec5.to_dict()).axes
    assert len(panels) == 5
    for key, panel in zip("12345", panels):
        (line,) = [ln for ln in panel.get_lines() if ln.get_gid() == plot.GID_CONTROL]
        (want,) = [ln for ln in plot.controls(rec5, agents=[key]).get_lines() if ln.get_gid() == plot.GID_CONTROL]
        assert line.get_ydata().tolist() == want.get_ydata().tolist()
    top = max(max(ln.get_ydata().max() for ln in p.get_lines() if ln.get_gid() == plot.GID_CONTROL) for p in panels)
    assert panels[0].get_ylim()[1] >= top  # (shared: no panel's line is cut off)
