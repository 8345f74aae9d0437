"""Tests for auvfleet.plot: the figures of a run record (thesis chapter 5, figures 5.1-5.16).

Each figure is inspected, not just drawn: the artists found by their gid must
carry the record's numbers (stop positions, waypoints, links, errors) and the
thesis's own (eps = 20 m, N = 17, gamma t_f = 2.5 x 4 = 10 m for example 1).
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from auvfleet import plot
from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run(example: int, **kw) -> dict:
    return run_inproc(load_scenario(EXAMPLES / f"example{example}.toml"), **kw)


@pytest.fixture(scope="module")
def rec1() -> dict:
    """Example 1 with h2: one agent, N = 17, t_f = 4 s, gamma = 2.5, eps = 20."""
    return run(1, strategy="h2")


@pytest.fixture(scope="module")
def rec2() -> dict:
    """Example 2: one agent, t_f = 0 (no final approach)."""
    return run(2)


@pytest.fixture(scope="module")
def rec3() -> dict:
    """Example 3, nothing goes wrong: five agents, fixed graph."""
    return run(3, strategy="h2")


@pytest.fixture(scope="module")
def rec3_kill() -> dict:
    """Example 3 with agent 3 killed at t = 30 s: a3 dead, a5 (its only link) lost."""
    rec = run(3, kill={3: 30.0})
    assert rec["agents"]["3"]["status"] == "dead"
    assert rec["agents"]["5"]["lost_rounds"], "a5 should lose its relay when a3 dies"
    assert rec["agents"]["5"]["clipped_stops"], "a5 alone should end up clipped to u_max"
    return rec


@pytest.fixture(scope="module")
def rec5_lost() -> dict:
    """Example 5 (eps too big for the range bound) over a seed where a5, and only a5, is lost at the end.

    It misses only the final approach's waypoint (stop N = 7), which it knows (its target):
    it flies it alone and ends arrived, the stop marked lost (README, "How it ended").
    """
    rec = run(5, seed=121)  # only a5 lost; re-chosen when the current draws became one block per agent (issue 15)
    assert rec["agents"]["5"]["lost_rounds"] == [7] and rec["agents"]["5"]["status"] == "arrived"
    assert not any(a["lost_rounds"] for i, a in rec["agents"].items() if i != "5")
    return rec


# Figures are only read by the tests, so each is built once per module.
@pytest.fixture(scope="module")
def traj1(rec1: dict) -> Figure:
    return plot.trajectory_figure(rec1, 1)


@pytest.fixture(scope="module")
def ctrl_kill(rec3_kill: dict) -> Figure:
    return plot.control_figure(rec3_kill)


@pytest.fixture(scope="module")
def form_kill(rec3_kill: dict) -> Figure:
    return plot.formation_figure(rec3_kill)


@pytest.fixture(scope="module")
def dist1(rec1: dict) -> Figure:
    return plot.disturbance_figure(rec1)


def by_gid(fig: Figure, gid: str) -> list:
    """Every artist of the figure whose gid is ``gid``."""
    return fig.findobj(lambda a: a.get_gid() == gid)


def one(fig: Figure, gid: str):
    found = by_gid(fig, gid)
    assert len(found) == 1, f"expected one artist with gid {gid!r}, found {len(found)}"
    return found[0]


def line_xy(line) -> np.ndarray:
    return np.column_stack([line.get_xdata(), line.get_ydata()]).astype(float)


def legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    assert leg is not None, "axes has no legend"
    return [t.get_text() for t in leg.get_texts()]


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the IHDR chunk, which follows the 8-byte signature."""
    head = path.read_bytes()[:24]
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


# --- trajectory (figures 5.2, 5.3) ------------------------------------------------


def test_trajectory_true_path_is_the_stops(rec1: dict, traj1: Figure) -> None:
    fig = traj1
    stops = rec1["agents"]["1"]["stops"]
    xs = np.array([s["x"] for s in stops])
    for line in by_gid(fig, plot.GID_TRUE):  # main panel and final-approach zoom
        np.testing.assert_allclose(line_xy(line), xs)
    np.testing.assert_allclose(line_xy(by_gid(fig, plot.GID_STOPS)[0]), xs)


def test_trajectory_planned_path_is_start_then_waypoints(rec1: dict) -> None:
    fig = plot.trajectory_figure(rec1, "1")
    stops = rec1["agents"]["1"]["stops"]
    expected = [rec1["agents"]["1"]["start"]] + [s["waypoint"] for s in stops if s["k"] >= 1]
    np.testing.assert_allclose(line_xy(by_gid(fig, plot.GID_PLANNED)[0]), expected)


def test_trajectory_eps_discs_match_thesis_example_1(rec1: dict, traj1: Figure) -> None:
    """17 discs of radius eps = 20 m, centred on W_k = k/N (500, 500) (h2, straight line)."""
    fig = traj1
    main = fig.axes[0]
    discs = [p for p in main.patches if p.get_gid() == plot.GID_EPS_DISC]
    assert len(discs) == 17 == rec1["schedule"]["n_waypoints"]
    assert all(isinstance(d, Circle) and d.radius == pytest.approx(20.0) for d in discs)
    centres = np.array([d.center for d in discs])
    waypoints = np.array([s["waypoint"] for s in rec1["agents"]["1"]["stops"] if 1 <= s["k"] <= 17])
    np.testing.assert_allclose(centres, waypoints)
    np.testing.assert_allclose(centres, np.outer(np.arange(1, 18) / 17.0, [500.0, 500.0]), atol=1e-9)


def test_trajectory_final_approach_disc_is_gamma_t_f(rec1: dict, traj1: Figure) -> None:
    """Section 5.1: the final-approach circle has radius gamma t_f = 2.5 x 4 = 10 m round the target."""
    fig = traj1
    discs = by_gid(fig, plot.GID_FINAL_DISC)
    assert len(discs) == 2  # main panel and the zoom on the final approach
    for d in discs:
        assert d.radius == pytest.approx(10.0)
        np.testing.assert_allclose(d.center, [500.0, 500.0])
    zoom = fig.axes[1]
    lo, hi = zoom.get_xlim()
    assert lo < 490.0 and hi > 510.0 and hi - lo < 100.0, "zoom must frame the 10 m disc closely"


def test_trajectory_without_final_approach(rec2: dict) -> None:
    assert rec2["schedule"]["t_f"] == 0.0
    fig = plot.trajectory_figure(rec2, 1)
    assert by_gid(fig, plot.GID_FINAL_DISC) == []
    assert len(fig.axes) == 1
    assert len(by_gid(fig, plot.GID_EPS_DISC)) == rec2["schedule"]["n_waypoints"] == 7


def test_trajectory_is_a_readable_map(rec1: dict, traj1: Figure) -> None:
    fig = traj1
    ax = fig.axes[0]
    assert ax.get_aspect() == 1.0
    assert "(m)" in ax.get_xlabel() and "(m)" in ax.get_ylabel()
    labels = legend_texts(ax)
    assert any("planned" in t for t in labels) and any("true" in t for t in labels)
    assert any("10 m" in t for t in labels)
    title = fig.get_suptitle()
    assert "example1" in title and "h2" in title


def test_trajectory_of_a_follower_marks_its_lost_stops(rec3_kill: dict) -> None:
    fig = plot.trajectory_figure(rec3_kill, 5)
    lost = [s["x"] for s in rec3_kill["agents"]["5"]["stops"] if s["lost"]]
    np.testing.assert_allclose(line_xy(one(fig, plot.GID_LOST)), lost)
    target = one(fig, plot.GID_TARGET)
    np.testing.assert_allclose(line_xy(target), [rec3_kill["agents"]["5"]["target"]])


def test_trajectory_unknown_agent_is_a_clear_error(rec3: dict) -> None:
    with pytest.raises(ValueError, match=r"no agent '9'.*1, 2, 3, 4, 5"):
        plot.trajectory_figure(rec3, 9)


def test_missing_field_names_the_field(rec1: dict) -> None:
    broken = {k: v for k, v in rec1.items() if k != "schedule"}
    with pytest.raises(plot.InvalidRecord, match="'schedule'"):
        plot.trajectory_figure(broken, 1)


# --- control norms (figures 5.2e-f, 5.7, 5.9) --------------------------------------


def test_control_norms_are_the_record_u(rec3_kill: dict, ctrl_kill: Figure) -> None:
    fig = ctrl_kill
    lines = by_gid(fig, plot.GID_CONTROL)
    assert len(lines) == 5
    for key, line in zip(["1", "2", "3", "4", "5"], lines):
        dives = [s for s in rec3_kill["agents"][key]["stops"] if s["k"] >= 1]
        np.testing.assert_allclose(line.get_xdata(), [s["t"] for s in dives])
        np.testing.assert_allclose(line.get_ydata(), [math.hypot(*s["u"]) for s in dives])


def test_control_u_max_dashed_and_clipped_marked(rec3_kill: dict, ctrl_kill: Figure) -> None:
    fig = ctrl_kill
    limits = by_gid(fig, plot.GID_U_MAX)
    assert len(limits) == 5
    for line in limits:
        assert line.get_linestyle() == "--"
        np.testing.assert_allclose(line.get_ydata(), [15.0, 15.0])
    clipped = one(fig, plot.GID_CLIPPED)  # only a5 was clipped
    a5 = rec3_kill["agents"]["5"]
    times = [s["t"] for s in a5["stops"] if s["k"] in a5["clipped_stops"]]
    np.testing.assert_allclose(clipped.get_xdata(), times)
    np.testing.assert_allclose(clipped.get_ydata(), 15.0, rtol=1e-9)  # clipped onto u_max
    assert clipped.axes is fig.axes[4]


def test_control_no_clipping_no_marks(rec1: dict) -> None:
    assert rec1["agents"]["1"]["clipped_stops"] == []
    fig = plot.control_figure(rec1)
    assert by_gid(fig, plot.GID_CLIPPED) == []
    assert len(fig.axes) == 1 and "(m/s)" in fig.axes[0].get_ylabel() and "(s)" in fig.axes[0].get_xlabel()


# --- formation (figures 5.6, 5.8, 5.10, 5.12, 5.15) --------------------------------


def test_formation_one_dashed_segment_per_edge(rec3_kill: dict, form_kill: Figure) -> None:
    fig = form_kill
    links = one(fig, plot.GID_LINKS)
    assert isinstance(links, LineCollection)
    assert all(ls[1] is not None for ls in links.get_linestyles()), "links must be dashed"
    expected = [
        [snap["positions"][str(i)], snap["positions"][str(j)]]
        for snap in rec3_kill["connectivity"] for i, j in snap["edges"]
    ]
    segments = links.get_segments()
    assert len(segments) == sum(len(s["edges"]) for s in rec3_kill["connectivity"]) == len(expected)
    np.testing.assert_allclose(np.array(segments), np.array(expected))


def test_formation_graph_of_figure_5_5(rec3: dict) -> None:
    """Example 3 keeps the graph {a1a2, a1a3, a2a4, a3a5} at each of its 26 surfacings."""
    fig = plot.formation_figure(rec3)
    assert len(rec3["connectivity"]) == 26
    segments = {tuple(map(tuple, np.round(s, 9))) for s in one(fig, plot.GID_LINKS).get_segments()}
    for snap in rec3["connectivity"]:
        pos = snap["positions"]
        for i, j in ((1, 2), (1, 3), (2, 4), (3, 5)):
            seg = (tuple(np.round(pos[str(i)], 9)), tuple(np.round(pos[str(j)], 9)))
            assert seg in segments, f"link a{i}a{j} at t = {snap['t']} not drawn"
    assert by_gid(fig, plot.GID_LOST) == [] and by_gid(fig, plot.GID_DEAD) == []


def test_formation_paths_dead_lost_and_targets(rec3_kill: dict, form_kill: Figure) -> None:
    fig = form_kill
    for key, agent in rec3_kill["agents"].items():
        np.testing.assert_allclose(line_xy(one(fig, f"{plot.GID_TRUE}-{key}")), [s["x"] for s in agent["stops"]])
    dead = one(fig, plot.GID_DEAD)
    np.testing.assert_allclose(line_xy(dead), [rec3_kill["agents"]["3"]["stops"][-1]["x"]])
    lost = [s["x"] for a in rec3_kill["agents"].values() for s in a["stops"] if s["lost"]]
    np.testing.assert_allclose(line_xy(one(fig, plot.GID_LOST)), lost)
    targets = one(fig, plot.GID_TARGET)
    assert isinstance(targets, PathCollection)
    np.testing.assert_allclose(targets.get_offsets(), [a["target"] for a in rec3_kill["agents"].values()])
    ax = fig.axes[0]
    assert ax.get_aspect() == 1.0
    labels = legend_texts(ax)
    assert "a3, dead" in labels and "a5, lost" in labels


def test_formation_example_5_marks_its_lost_agent(rec5_lost: dict) -> None:
    fig = plot.formation_figure(rec5_lost)
    lost = [s["x"] for s in rec5_lost["agents"]["5"]["stops"] if s["lost"]]
    np.testing.assert_allclose(line_xy(one(fig, plot.GID_LOST)), lost)
    assert len(one(fig, plot.GID_LINKS).get_segments()) == sum(len(s["edges"]) for s in rec5_lost["connectivity"])


def test_formation_of_a_single_agent_has_no_links(rec1: dict) -> None:
    fig = plot.formation_figure(rec1)
    assert by_gid(fig, plot.GID_LINKS) == []
    assert len(by_gid(fig, f"{plot.GID_TRUE}-1")) == 1


# --- disturbance (figures 5.1, 5.4, 5.14) ------------------------------------------


def quad_form(points: np.ndarray, mu, sigma) -> np.ndarray:
    d = points - np.asarray(mu)
    return np.einsum("ij,jk,ik->i", d, np.linalg.inv(np.asarray(sigma)), d)


def test_disturbance_ellipses_are_e_mu_k2_sigma(rec1: dict, dist1: Figure) -> None:
    fig = dist1
    est = rec1["estimate"]
    true_lines = [l for k in plot.ELLIPSE_KS for l in by_gid(fig, f"{plot.GID_TRUE_ELLIPSE}-{k}")]
    est_lines = [l for k in plot.ELLIPSE_KS for l in by_gid(fig, f"{plot.GID_EST_ELLIPSE}-{k}")]
    assert len(true_lines) == 3 and len(est_lines) == 3
    for k, line in zip(plot.ELLIPSE_KS, true_lines):
        pts = line_xy(line)
        # closed form: Sigma = 0.5^2 I, so E(mu, k^2 Sigma) is the circle of radius k/2 round mu
        np.testing.assert_allclose(np.hypot(*(pts - [-1.0, 1.0]).T), 0.5 * k, rtol=1e-9)
        np.testing.assert_allclose(quad_form(pts, est["true"]["mu"], est["true"]["sigma"]), k * k, rtol=1e-9)
    for k, line in zip(plot.ELLIPSE_KS, est_lines):
        np.testing.assert_allclose(quad_form(line_xy(line), est["mu"], est["sigma"]), k * k, rtol=1e-6)


def test_disturbance_gamma_disc_of_figure_5_1(rec1: dict, dist1: Figure) -> None:
    """gamma = 2.5 >= |mu| + 2 sigma = 2.414 holds the k = 2 ellipse, not the k = 3 one (2.914)."""
    fig = dist1
    disc = one(fig, plot.GID_GAMMA_DISC)
    assert disc.radius == pytest.approx(2.5)
    np.testing.assert_allclose(disc.center, [0.0, 0.0])
    reach = {k: np.hypot(*line_xy(one(fig, f"{plot.GID_TRUE_ELLIPSE}-{k}")).T).max() for k in plot.ELLIPSE_KS}
    assert reach[2] == pytest.approx(math.sqrt(2) + 1.0, abs=1e-3) and reach[2] <= 2.5 < reach[3]


def test_disturbance_error_panels_are_the_history(rec3: dict) -> None:
    fig = plot.disturbance_figure(rec3)
    hist = rec3["estimate"]["history"]
    assert len(hist) == 25
    for gid, field in ((plot.GID_E_MU, "e_mu"), (plot.GID_E_SIGMA, "e_sigma")):
        line = one(fig, gid)
        np.testing.assert_allclose(line.get_xdata(), [h["t"] for h in hist])
        np.testing.assert_allclose(line.get_ydata(), [h[field] for h in hist])
        assert "(m/s)" in line.axes.get_ylabel()
    assert "(s)" in one(fig, plot.GID_E_MU).axes.get_xlabel()
    assert fig.axes[0].get_aspect() == 1.0
    n = rec3["estimate"]["n_reports"]
    assert n == 5 * 25  # section 5.2.3: five new measurements at each of the N = 25 stops
    assert f"({n} reports)" in " ".join(legend_texts(fig.axes[0]))


def test_disturbance_none_without_estimate(rec1: dict) -> None:
    bare = dict(rec1, estimate={**rec1["estimate"], "mu": None, "sigma": None, "history": []})
    assert plot.disturbance_figure(bare) is None
    assert plot.disturbance_figure({k: v for k, v in rec1.items() if k != "estimate"}) is None


# --- files ---------------------------------------------------------------------------


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert len(data) > 8_000, f"{path} is only {len(data)} bytes"


def test_figures_are_agg_and_not_in_pyplot(rec3_kill: dict) -> None:
    for fig in (plot.formation_figure(rec3_kill), plot.control_figure(rec3_kill),
                plot.disturbance_figure(rec3_kill), plot.trajectory_figure(rec3_kill, 2)):
        assert isinstance(fig.canvas, FigureCanvasAgg)
        assert fig.canvas.manager is None, "a pyplot-managed figure would leak until closed"


def test_plot_run_single_agent(rec1: dict, tmp_path: Path) -> None:
    paths = plot.plot_run(rec1, tmp_path / "out")
    assert [p.name for p in paths] == ["trajectory.png", "controls.png", "disturbance.png"]
    for p in paths:
        assert p.parent == tmp_path / "out"
        assert_png(p)
    w, h = png_size(paths[0])
    assert (w, h) == (13 * plot.DPI, int(6.5 * plot.DPI))  # two panels: the final approach is zoomed


def test_plot_run_dir_reads_summary_json(rec3_kill: dict, tmp_path: Path) -> None:
    (tmp_path / "summary.json").write_text(json.dumps(rec3_kill, default=str))
    paths = plot.plot_run_dir(tmp_path, dpi=60)
    assert [p.name for p in paths] == ["formation.png", "controls.png", "disturbance.png"]
    for p in paths:
        assert p.parent == tmp_path
        assert_png(p)


def test_plot_run_dir_missing_dir_or_summary(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-run"
    with pytest.raises(FileNotFoundError, match="no-such-run.*does not exist"):
        plot.plot_run_dir(missing)
    with pytest.raises(FileNotFoundError, match="summary.json"):
        plot.plot_run_dir(tmp_path)


@pytest.mark.parametrize(
    ("content", "match"),
    [("{not json", "not valid JSON"), ("[1, 2]", "JSON object"), ('{"scenario": "x"}', "'agents'")],
)
def test_plot_run_dir_invalid_summary(tmp_path: Path, content: str, match: str) -> None:
    (tmp_path / "summary.json").write_text(content)
    with pytest.raises(ValueError, match=match):
        plot.plot_run_dir(tmp_path)
    assert not list(tmp_path.glob("*.png"))


def test_a_large_fleet_shares_one_control_panel_and_one_legend_entry():
    """More than CONTROL_PANELS_MAX agents: one panel for every ||u|| (a panel each took minutes at 1000)."""
    from auvfleet.engine import run_inproc
    from bench.bench_fleet import grid_scenario

    rec = run_inproc(grid_scenario(36, dissemination="broadcast"))
    fig = plot.control_figure(rec)
    assert len(fig.axes) == 1
    assert len(by_gid(fig, plot.GID_CONTROL)) == 36
    form = plot.formation_figure(rec)
    labels = [t.get_text() for t in form.axes[0].get_legend().get_texts()]
    assert "true paths of 36 agents" in labels and len(labels) <= 5, labels
    small = plot.control_figure(run_inproc(grid_scenario(4, dissemination="broadcast")))
    assert len(small.axes) == 4  # a panel each, as before
