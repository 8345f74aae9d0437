"""Figures of a run record, after the thesis's chapter 5 (figures 5.1-5.16).

Each function takes a run record (the dict that world/record.py builds and
``summary.json`` holds) and returns a :class:`matplotlib.figure.Figure` with an
Agg canvas attached. pyplot is never imported, so no figure is registered in
pyplot's global state and nothing needs closing; callers that want a file call
``fig.savefig`` or use :func:`plot_run`.

The figures:

- :func:`trajectory_figure`: one agent's planned path (the waypoints ``W_k``),
  its true path through its stops, the disc of radius ``epsilon`` round each
  waypoint (the position uncertainty bound of eq. 2.14), and, when ``t_f > 0``,
  the disc of radius ``gamma t_f`` round the target (eq. 2.46) with a zoom on
  the final approach (figures 5.2-5.3 a-d).
- :func:`control_figure`: ``||u||`` of each dive, one panel per agent, with
  ``u_max`` and the clipped dives (figures 5.2-5.3 e-f, 5.7, 5.9, 5.11, 5.13).
- :func:`formation_figure`: every agent's true path, and at each surfacing
  instant the links in radio range drawn dashed (figures 5.6, 5.8, 5.10, 5.12,
  5.15, 5.16, section 5.2.2); lost stops and dead agents marked.
- :func:`disturbance_figure`: the true and estimated confidence ellipses
  ``E(mu, k^2 Sigma)``, ``k = 1, 2, 3`` (eq. 4.8), the disc of radius ``gamma``
  (eq. 4.11), and the estimation errors ``e^mu_k = ||mu - mu_k||`` and
  ``e^Sigma_k = sigma_1(Sigma - Sigma_k)`` of section 5.1.2 at each stop
  (figures 5.1, 5.4, 5.14).

Each figure is drawn by functions on matplotlib Axes, so a notebook composes them
(docs/api.md): :func:`formation`, :func:`controls`, :func:`trajectory`,
:func:`disturbance`, :func:`estimation_errors` and, for a sweep's DataFrame,
:func:`sweep`. Each takes a run record (a :class:`auvfleet.Record` or its dict) and
``ax=None`` (a new pyplot figure then) and returns the Axes it drew on; the
``*_figure`` functions above are those the CLI writes, made of the same calls.

Artists that tests (and anyone post-processing a figure) need to find carry a
``gid``; the constants ``GID_*`` below name them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from auvfleet.agents.disturbance_set import ellipse_boundary

__all__ = [
    "InvalidRecord",
    "DPI",
    "ELLIPSE_KS",
    "GID_PLANNED",
    "GID_TRUE",
    "GID_STOPS",
    "GID_EPS_DISC",
    "GID_FINAL_DISC",
    "GID_TARGET",
    "GID_CONTROL",
    "GID_U_MAX",
    "GID_CLIPPED",
    "GID_LINKS",
    "GID_LOST",
    "GID_DEAD",
    "GID_TRUE_ELLIPSE",
    "GID_EST_ELLIPSE",
    "GID_GAMMA_DISC",
    "GID_E_MU",
    "GID_E_SIGMA",
    "formation",
    "controls",
    "trajectory",
    "disturbance",
    "estimation_errors",
    "sweep",
    "trajectory_figure",
    "control_figure",
    "formation_figure",
    "disturbance_figure",
    "plot_run",
    "plot_run_dir",
]

#: resolution of the PNGs written by plot_run (a 9 x 7 in figure is 1350 x 1050 px)
DPI = 150
#: ellipse scales drawn by disturbance_figure (figure 5.1: k = 1, 2, 3)
ELLIPSE_KS = (1, 2, 3)

GID_PLANNED = "planned-path"
GID_TRUE = "true-path"
GID_STOPS = "stops"
GID_EPS_DISC = "eps-disc"
GID_FINAL_DISC = "final-approach-disc"
GID_TARGET = "target"
GID_CONTROL = "control-norm"
#: more agents than this share one panel of the control figure (a panel each took
#: minutes to lay out at 1000 agents, 6 s at 50)
CONTROL_PANELS_MAX = 12
#: more agents than this share one legend entry in the formation figure
LEGEND_AGENTS_MAX = 30
GID_U_MAX = "u-max"
GID_CLIPPED = "clipped"
GID_LINKS = "links"
GID_LOST = "lost-stops"
GID_DEAD = "dead"
GID_TRUE_ELLIPSE = "true-ellipse"
GID_EST_ELLIPSE = "estimate-ellipse"
GID_GAMMA_DISC = "gamma-disc"
GID_E_MU = "e-mu"
GID_E_SIGMA = "e-sigma"

_C_PLANNED = "tab:blue"
_C_TRUE = "tab:red"
_C_LINK = "0.25"
_C_LOST = "k"
_C_CLIPPED = "tab:red"


class InvalidRecord(ValueError):
    """The run record lacks a field a figure needs, or the field has the wrong shape.

    The message names the field (as a path such as ``agents.3.stops``) and what
    was found there.
    """


# --------------------------------------------------------------------- record access
def _raw(record: Any) -> Mapping[str, Any]:
    """The record's dict, of a :class:`auvfleet.Record` (``to_dict``) or a dict as it is."""
    if not isinstance(record, Mapping) and callable(getattr(record, "to_dict", None)):
        return record.to_dict()
    return record


def _axes(ax: Any, *, figsize: tuple[float, float]) -> Any:
    """``ax``, or the Axes of a new pyplot figure (shown in a notebook) when it is None."""
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    return plt.figure(figsize=figsize).add_subplot()


def _get(obj: Any, key: str, where: str) -> Any:
    if not isinstance(obj, Mapping):
        raise InvalidRecord(f"{where or 'record'} must be an object, got {type(obj).__name__}")
    if key not in obj:
        raise InvalidRecord(f"run record has no field {(where + '.' if where else '') + key!r}")
    return obj[key]


def _agents(record: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    agents = _get(record, "agents", "")
    if not isinstance(agents, Mapping) or not agents:
        raise InvalidRecord(f"run record field 'agents' must be a non-empty object, got {agents!r:.80}")
    return dict(sorted(agents.items(), key=lambda kv: _id_key(kv[0])))


def _id_key(agent_id: str) -> tuple[int, str]:
    return (int(agent_id), "") if str(agent_id).isdigit() else (1 << 30, str(agent_id))


def _agent(record: Mapping[str, Any], agent_id: int | str) -> Mapping[str, Any]:
    agents = _agents(record)
    key = str(agent_id)
    if key not in agents:
        raise InvalidRecord(f"run record has no agent {key!r} (agents: {', '.join(agents)})")
    return agents[key]


def _stops(agent: Mapping[str, Any], agent_id: str) -> list[Mapping[str, Any]]:
    stops = _get(agent, "stops", f"agents.{agent_id}")
    if not isinstance(stops, list):
        raise InvalidRecord(f"run record field 'agents.{agent_id}.stops' must be a list, got {type(stops).__name__}")
    for n, s in enumerate(stops):
        for key in ("k", "t", "x"):
            _get(s, key, f"agents.{agent_id}.stops.{n}")
    return stops


def _xy(stops: list[Mapping[str, Any]], key: str = "x") -> np.ndarray:
    pts = [s[key] for s in stops if s.get(key) is not None]
    return np.asarray(pts, dtype=float).reshape(-1, 2)


def _mission(record: Mapping[str, Any]) -> tuple[float, float, float | None]:
    """``(epsilon, gamma, u_max)`` of the plan."""
    m = _get(record, "mission", "")
    u_max = m.get("u_max") if isinstance(m, Mapping) else None
    return float(_get(m, "epsilon", "mission")), float(_get(m, "gamma", "mission")), (
        None if u_max is None or not math.isfinite(float(u_max)) else float(u_max)
    )


def _schedule(record: Mapping[str, Any]) -> tuple[int, float]:
    """``(N, t_f)`` of the schedule."""
    s = _get(record, "schedule", "")
    return int(_get(s, "n_waypoints", "schedule")), float(_get(s, "t_f", "schedule"))


def _title(record: Mapping[str, Any], what: str) -> str:
    bits = [str(record.get("scenario", "?"))]
    if record.get("strategy"):
        bits.append(f"strategy {record['strategy']}")
    if record.get("seed") is not None:
        bits.append(f"seed {record['seed']}")
    return f"{what}: " + ", ".join(bits)


def _label(agent_id: str, agent: Mapping[str, Any]) -> str:
    role = agent.get("role")
    return f"a{agent_id}" + (" (leader)" if role == "leader" else "")


def _new_figure(
    *, width: float, height: float, left: float = 0.85, right: float = 0.2, bottom: float = 0.6,
    top: float = 0.75, wspace: float = 0.2, hspace: float = 0.2,
) -> Figure:
    """A figure with an Agg canvas of its own (no pyplot, no global backend) and margins in inches.

    Fixed margins instead of constrained layout: the layout solver doubled the
    time of a savefig.
    """
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=left / width, right=1.0 - right / width, bottom=bottom / height,
                        top=1.0 - top / height, wspace=wspace, hspace=hspace)
    return fig


def _color(n: int) -> str:
    return f"C{n % 10}"


# --------------------------------------------------------------------- trajectory
def _draw_trajectory(
    ax: Any, *, stops: list[Mapping[str, Any]], target: np.ndarray, n_waypoints: int,
    epsilon: float, radius_f: float, legend: bool,
) -> None:
    x_true = _xy(stops)
    aimed = [s for s in stops if s["k"] >= 1 and s.get("waypoint") is not None]
    planned = np.vstack([x_true[:1], _xy(aimed, "waypoint")]) if len(x_true) else _xy(aimed, "waypoint")
    for n, s in enumerate(s for s in aimed if s["k"] <= n_waypoints):
        ax.add_patch(Circle(
            tuple(s["waypoint"]), epsilon, fill=False, edgecolor=_C_PLANNED, alpha=0.45, lw=0.9,
            gid=GID_EPS_DISC, label=f"eps = {epsilon:g} m disc round W_k" if n == 0 else None,
        ))
    if radius_f > 0:
        ax.add_patch(Circle(
            tuple(target), radius_f, fill=False, edgecolor="tab:green", lw=1.4, gid=GID_FINAL_DISC,
            label=f"final approach: gamma t_f = {radius_f:g} m",
        ))
    ax.plot(planned[:, 0], planned[:, 1], "-", color=_C_PLANNED, lw=1.2, marker="+", ms=6,
            gid=GID_PLANNED, label="planned path (waypoints W_k)")
    ax.plot(x_true[:, 0], x_true[:, 1], "-", color=_C_TRUE, lw=1.2, gid=GID_TRUE, label="true path")
    ax.plot(x_true[:, 0], x_true[:, 1], "o", color="k", ms=3, ls="none", gid=GID_STOPS, label="stops x_k")
    lost = _xy([s for s in stops if s.get("lost")])
    if len(lost):
        ax.plot(lost[:, 0], lost[:, 1], "o", mfc="none", mec=_C_LOST, mew=1.5, ms=9, ls="none",
                gid=GID_LOST, label="lost (no waypoint received)")
    ax.plot([target[0]], [target[1]], "*", color="k", ms=12, ls="none", gid=GID_TARGET, label="target")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    if legend:
        ax.legend(loc="best", fontsize=8)


def trajectory(record: Any, agent_id: int | str, ax: Any = None, *, legend: bool = True, zoom: bool = False) -> Any:
    """One agent's planned and true paths on ``ax`` (thesis figures 5.2 and 5.3, panels a-d).

    The planned path through the waypoints ``W_1 .. W_N``, the true path through the
    stops ``x_k``, a disc of radius ``epsilon`` round each ``W_k`` (the bound
    ``||x_k - W_k|| <= epsilon`` of eq. 2.14), lost stops, the target, and when
    ``t_f > 0`` the disc of radius ``gamma t_f`` round the target (eq. 2.46). Axes in m.

    Parameters
    ----------
    record : Record or mapping
        The run record.
    agent_id : int or str
        The agent to draw.
    ax : matplotlib Axes, optional
        Where to draw; None: a new pyplot figure.
    legend : bool
        Draw the legend.
    zoom : bool
        Limit the view to the final approach round the target (panels c-d).

    Returns
    -------
    matplotlib.axes.Axes

    Raises
    ------
    InvalidRecord
        The record has no such agent, no stops for it, or lacks a field.
    """
    record = _raw(record)
    key = str(agent_id)
    agent = _agent(record, key)
    stops = _stops(agent, key)
    if not stops:
        raise InvalidRecord(f"run record field 'agents.{key}.stops' is empty: nothing to draw for agent {key}")
    epsilon, gamma, _ = _mission(record)
    n_waypoints, t_f = _schedule(record)
    target = np.asarray(_get(agent, "target", f"agents.{key}"), dtype=float)
    radius_f = gamma * t_f if t_f > 0 else 0.0
    ax = _axes(ax, figsize=(8.0, 6.5))
    _draw_trajectory(ax, stops=stops, target=target, n_waypoints=n_waypoints, epsilon=epsilon, radius_f=radius_f,
                     legend=legend)
    if zoom:
        last = _xy([s for s in stops if s["k"] >= n_waypoints])
        far = float(np.max(np.hypot(*(last - target).T))) if len(last) else 0.0
        half = 1.15 * max(radius_f, far, epsilon)  # W_N = target: its eps disc shows too
        ax.set_xlim(target[0] - half, target[0] + half)
        ax.set_ylim(target[1] - half, target[1] + half)
        ax.set_aspect("equal", adjustable="box")
    return ax


def trajectory_figure(record: Mapping[str, Any], agent_id: int | str) -> Figure:
    """One agent's planned and true paths (thesis figures 5.2 and 5.3, panels a-d): :func:`trajectory`.

    When ``t_f > 0`` a second panel zooms on the final approach (panels c-d).

    Parameters
    ----------
    record : mapping
        The run record (summary.json).
    agent_id : int or str
        The agent to draw.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    InvalidRecord
        The record has no such agent or lacks a field.
    """
    record = _raw(record)
    key = str(agent_id)
    agent = _agent(record, key)
    _, gamma, _ = _mission(record)
    _, t_f = _schedule(record)
    zoom = t_f > 0 and gamma * t_f > 0
    fig = _new_figure(width=13.0 if zoom else 8.0, height=6.5, wspace=0.15)
    axes = fig.subplots(1, 2, width_ratios=[1.6, 1]) if zoom else [fig.subplots()]
    trajectory(record, key, axes[0], legend=True)
    status = agent.get("status", "?")
    axes[0].set_title(f"agent {_label(key, agent)}, {status}: paths and eps discs", fontsize=10)
    if zoom:
        trajectory(record, key, axes[1], legend=False, zoom=True)
        axes[1].set_title(f"final approach (t_f = {t_f:g} s)", fontsize=10)
    fig.suptitle(_title(record, f"Trajectory of a{key}"))
    return fig


# --------------------------------------------------------------------- control norms
def controls(record: Any, ax: Any = None, *, agents: Any = None) -> Any:
    """``||u||`` (m/s) of each dive against the stop time t_k (s), for some agents, on ``ax``.

    Stop ``k >= 1`` records the control of the dive that ended there; its norm is
    drawn at the stop time ``t_k`` (figures 5.2e-f, 5.3e-f, 5.7, 5.9). The dashed
    line is ``u_max``; dives whose requested control was clipped to it are crossed,
    lost stops ringed. One agent is drawn as a line with its dives as dots; several
    share the Axes as thin lines (the control figure of a large fleet).

    Parameters
    ----------
    record : Record or mapping
        The run record.
    ax : matplotlib Axes, optional
        Where to draw; None: a new pyplot figure.
    agents : iterable of int or str, optional
        The agents to draw; None: every agent.

    Returns
    -------
    matplotlib.axes.Axes
    """
    record = _raw(record)
    every = _agents(record)
    keys = list(every) if agents is None else [str(a) for a in agents]
    for key in keys:
        if key not in every:
            raise InvalidRecord(f"run record has no agent {key!r} (agents: {', '.join(every)})")
    _, _, u_max = _mission(record)
    ax = _axes(ax, figsize=(9.0, 4.5))
    single = len(keys) == 1
    top, clipped, lost = 0.0, [], []
    rows = {key: n for n, key in enumerate(every)}
    for key in keys:
        dives = [s for s in _stops(every[key], key) if s["k"] >= 1 and s.get("u") is not None]
        t = np.array([s["t"] for s in dives], dtype=float)
        norm = np.array([math.hypot(*s["u"]) for s in dives], dtype=float)
        if single:
            ax.plot(t, norm, "-o", color=_color(rows[key]), ms=3, lw=1.2, gid=GID_CONTROL,
                    label="||u|| of the dive ending at stop k")
        else:
            ax.plot(t, norm, "-", color=_color(rows[key]), lw=0.6, alpha=0.5, gid=GID_CONTROL,
                    label=f"||u|| of the dive ending at stop k ({len(keys)} agents)" if key == keys[0] else None)
        top = max(top, *norm, 0.0)
        clipped += [(s["t"], math.hypot(*s["u"])) for s in dives if s.get("clipped")]
        lost += [(s["t"], math.hypot(*s["u"])) for s in dives if s.get("lost")]
        if single and not dives:
            ax.text(0.5, 0.5, "no dives recorded", transform=ax.transAxes, ha="center", va="center")
    if u_max is not None:
        ax.axhline(u_max, ls="--", color="k", lw=1.0, gid=GID_U_MAX, label=f"u_max = {u_max:g} m/s")
    if clipped:
        c = np.asarray(clipped)
        ax.plot(c[:, 0], c[:, 1], "x", color=_C_CLIPPED, ms=9 if single else 7, mew=2 if single else 1.5, ls="none",
                gid=GID_CLIPPED, label="clipped to u_max")
    if lost:
        c = np.asarray(lost)
        ax.plot(c[:, 0], c[:, 1], "o", mfc="none", mec=_C_LOST, ms=8 if single else 6, mew=1.5 if single else 1.2,
                ls="none", gid=GID_LOST, label="lost stop")
    ax.set_ylim(0.0, 1.08 * max(u_max or 0.0, top, 1e-9))
    ax.set_xlabel("stop time t_k (s)")
    ax.set_ylabel("||u|| (m/s)")
    ax.grid(True, alpha=0.3)
    return ax


def control_figure(record: Mapping[str, Any]) -> Figure:
    """``||u||`` of each dive, one panel per agent (figures 5.2e-f, 5.3e-f, 5.7, 5.9): :func:`controls` each.

    More than :data:`CONTROL_PANELS_MAX` agents share one panel.

    Parameters
    ----------
    record : mapping
        The run record (summary.json).

    Returns
    -------
    matplotlib.figure.Figure
    """
    record = _raw(record)
    agents = _agents(record)
    n = len(agents)
    if n > CONTROL_PANELS_MAX:
        fig = _new_figure(width=9.0, height=5.0)
        ax = controls(record, fig.subplots())
        ax.legend(loc="best", fontsize=7)
        ax.set_title(f"all {n} agents in one panel (a panel each up to {CONTROL_PANELS_MAX})", fontsize=9, loc="left")
        fig.suptitle(_title(record, "Control signal norms"))
        return fig
    fig = _new_figure(width=9.0, height=min(2.0 + 1.7 * n, 12.0) if n > 1 else 4.5, hspace=0.4)
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True, sharey=True, squeeze=False)[:, 0])
    top = 0.0
    for row, ((key, agent), ax) in enumerate(zip(agents.items(), axes)):
        controls(record, ax, agents=[key])
        top = max(top, ax.get_ylim()[1])
        status = agent.get("status", "?")
        ax.set_title(f"{_label(key, agent)}: {status}", fontsize=9, loc="left")
        if row < n - 1:
            ax.set_xlabel("")
        marks = any(line.get_gid() in (GID_CLIPPED, GID_LOST) for line in ax.get_lines())
        if row == 0 or marks:
            ax.legend(loc="best", fontsize=7)
    axes[-1].set_ylim(0.0, top)  # (shared: the highest panel's)
    fig.suptitle(_title(record, "Control signal norms"))
    return fig


# --------------------------------------------------------------------- formation
def formation(record: Any, ax: Any = None, *, legend: bool = True) -> Any:
    """Every agent's true path and the radio links at each surfacing on ``ax`` (figures 5.6-5.16). Axes in m.

    One line per agent through its stops (gid ``true-path-<id>``, label ``a<id>, status``).
    At each surfacing instant in ``record["connectivity"]``, every pair of surfaced
    agents within radio range is joined by a dashed segment between their positions
    then, so one sees how the network graph evolves (section 5.2.2). Lost stops are
    rings, a dead agent a cross at its last stop, targets stars.

    Parameters
    ----------
    record : Record or mapping
        The run record.
    ax : matplotlib Axes, optional
        Where to draw; None: a new pyplot figure.
    legend : bool
        Draw the legend (right of the map).

    Returns
    -------
    matplotlib.axes.Axes
    """
    record = _raw(record)
    agents = _agents(record)
    conn = record.get("connectivity") or []
    ax = _axes(ax, figsize=(12.0, 7.0))
    segments = []
    for n, snap in enumerate(conn):
        pos = _get(snap, "positions", f"connectivity.{n}")
        for i, j in _get(snap, "edges", f"connectivity.{n}"):
            try:
                segments.append([pos[str(i)], pos[str(j)]])
            except KeyError as exc:
                raise InvalidRecord(f"run record field 'connectivity.{n}.positions' lacks agent {exc.args[0]}") from None
    if segments:
        ax.add_collection(LineCollection(
            np.asarray(segments, dtype=float), colors=_C_LINK, linestyles="--", linewidths=0.6, alpha=0.6,
            gid=GID_LINKS, label="link in range at a surfacing",
        ))
    lost_pts, dead_pts, targets = [], [], []
    for row, (key, agent) in enumerate(agents.items()):
        stops = _stops(agent, key)
        x = _xy(stops)
        color = _color(row)
        if len(x):
            many = len(agents) > LEGEND_AGENTS_MAX  # (a legend of 1000 entries took seconds and said nothing)
            ax.plot(x[:, 0], x[:, 1], "-o", color=color, ms=2.5, lw=1.3, gid=f"{GID_TRUE}-{key}",
                    label=(f"{_label(key, agent)}, {agent.get('status', '?')}" if not many
                           else f"true paths of {len(agents)} agents" if row == 0 else None))
            if not many or row == 0:
                ax.annotate(f"a{key}", x[0], xytext=(-4, 4), textcoords="offset points", ha="right",
                            fontsize=9, color=color, fontweight="bold")
        lost_pts += [s["x"] for s in stops if s.get("lost")]
        if agent.get("status") == "dead" and len(x):
            dead_pts.append(x[-1])
        if agent.get("target") is not None:
            targets.append((agent["target"], color))
    if lost_pts:
        p = np.asarray(lost_pts, dtype=float)
        ax.plot(p[:, 0], p[:, 1], "o", mfc="none", mec=_C_LOST, mew=1.5, ms=8, ls="none",
                gid=GID_LOST, label="lost stop (no waypoint)")
    if dead_pts:
        p = np.asarray(dead_pts, dtype=float)
        ax.plot(p[:, 0], p[:, 1], "X", color="k", ms=13, ls="none", gid=GID_DEAD, label="dead (last stop)")
    if targets:
        p = np.asarray([xy for xy, _ in targets], dtype=float)
        ax.scatter(p[:, 0], p[:, 1], s=160, marker="*", c=[c for _, c in targets], edgecolors="k",
                   linewidths=0.8, zorder=3, gid=GID_TARGET, label="targets")
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    if legend:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)
    rng = (record.get("mission") or {}).get("radio_range")
    ax.set_title(f"true paths; dashed: links within radio range {'' if rng is None else f'{rng:g} m '}"
                 f"at each of {len(conn)} surfacings", fontsize=10)
    if record.get("current_field"):  # a current field: drawn under the tracks (auvfleet/field_plot.py)
        from auvfleet.field_plot import draw_record_field

        draw_record_field(ax, record)
    return ax


def formation_figure(record: Mapping[str, Any]) -> Figure:
    """Every agent's true path and the radio links at each surfacing (figures 5.6-5.16): :func:`formation`.

    Parameters
    ----------
    record : mapping
        The run record (summary.json).

    Returns
    -------
    matplotlib.figure.Figure
    """
    record = _raw(record)
    fig = _new_figure(width=12.0, height=7.0, right=2.6)  # the legend sits right of the map
    formation(record, fig.subplots())
    fig.suptitle(_title(record, "Formation trajectory"))
    return fig


# --------------------------------------------------------------------- disturbance
def _estimate(record: Mapping[str, Any]) -> Mapping[str, Any] | None:
    est = record.get("estimate")
    if not isinstance(est, Mapping) or est.get("mu") is None or est.get("sigma") is None:
        return None
    return est


def disturbance(record: Any, ax: Any = None, *, legend: bool = True) -> Any:
    """The true and estimated disturbance sets on ``ax`` (figures 5.1, 5.4, 5.14), axes w_x, w_y in m/s.

    The ellipses ``E(mu, k^2 Sigma)`` (eq. 4.8) of the true disturbance (blue) and of
    the final estimate ``(mu_N, Sigma_N)`` (red) for ``k = 1, 2, 3``, which hold 39 %,
    86 % and 99 % of the disturbances (table 4.1), and the origin-centred disc of
    radius ``gamma``, the over-approximating set of eq. 4.11.

    Parameters
    ----------
    record : Record or mapping
        The run record.
    ax : matplotlib Axes, optional
        Where to draw; None: a new pyplot figure.
    legend : bool
        Draw the legend (below the map).

    Returns
    -------
    matplotlib.axes.Axes

    Raises
    ------
    InvalidRecord
        The record holds no disturbance estimate (a run without reports).
    """
    record = _raw(record)
    est = _estimate(record)
    if est is None:
        raise InvalidRecord("run record field 'estimate' holds no estimate (mu, sigma): nothing to draw")
    true = _get(est, "true", "estimate")
    mu_t = np.asarray(_get(true, "mu", "estimate.true"), dtype=float)
    sig_t = np.asarray(_get(true, "sigma", "estimate.true"), dtype=float)
    mu_e = np.asarray(est["mu"], dtype=float)
    sig_e = np.asarray(est["sigma"], dtype=float)
    _, gamma, _ = _mission(record)
    ax = _axes(ax, figsize=(7.0, 7.0))
    ax.add_patch(Circle((0.0, 0.0), gamma, fill=True, facecolor="0.92", edgecolor="k", lw=1.0, ls="--",
                        gid=GID_GAMMA_DISC, label=f"over-approximation: ||w|| <= gamma = {gamma:g} m/s"))
    for kk in ELLIPSE_KS:
        for mu, sig, color, gid, who in ((mu_t, sig_t, _C_PLANNED, GID_TRUE_ELLIPSE, "true"),
                                          (mu_e, sig_e, _C_TRUE, GID_EST_ELLIPSE, "estimate")):
            b = ellipse_boundary(mu=mu, sigma=sig, k=kk, n_points=181)
            ax.plot(b[:, 0], b[:, 1], "-", color=color, lw=0.8 + 0.4 * kk, gid=f"{gid}-{kk}",
                    label=f"{who} E(mu, k^2 Sigma), k = 1, 2, 3" if kk == 1 else None)
    ax.plot([mu_t[0]], [mu_t[1]], "+", color=_C_PLANNED, ms=10, mew=2, ls="none", label="true mu")
    ax.plot([mu_e[0]], [mu_e[1]], "x", color=_C_TRUE, ms=8, mew=2, ls="none",
            label=f"estimate mu_N ({est.get('n_reports', '?')} reports)")
    ax.axhline(0.0, color="0.6", lw=0.5)
    ax.axvline(0.0, color="0.6", lw=0.5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("w_x (m/s)")
    ax.set_ylabel("w_y (m/s)")
    ax.set_title("disturbance set at the end of the trajectory", fontsize=10)
    ax.grid(True, alpha=0.3)
    if legend:
        ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.09), fontsize=8, ncol=2)
    return ax


def estimation_errors(record: Any, axes: Any = None) -> tuple[Any, Any]:
    """The estimation errors of section 5.1.2 at each stop, on two Axes (figures 5.1, 5.4, 5.14, right).

    ``e^Sigma_k = sigma_1(Sigma - Sigma_k)`` in (m/s)^2 on the first, ``e^mu_k =
    ||mu - mu_k||`` in m/s on the second, against the stop time t_k (s).

    Parameters
    ----------
    record : Record or mapping
        The run record.
    axes : pair of matplotlib Axes, optional
        Where to draw; None: a new pyplot figure with two rows.

    Returns
    -------
    tuple of two matplotlib.axes.Axes
    """
    record = _raw(record)
    est = record.get("estimate") if isinstance(record.get("estimate"), Mapping) else {}
    history = est.get("history") or []
    if axes is None:
        import matplotlib.pyplot as plt

        axes = plt.figure(figsize=(7.0, 6.0), layout="constrained").subplots(2, 1)
    t = np.array([h["t"] for h in history], dtype=float)
    for r, ((field, gid, ylabel, title), axe) in enumerate(zip((
        ("e_sigma", GID_E_SIGMA, "e^Sigma_k ((m/s)^2)", "covariance error sigma_1(Sigma - Sigma_k)"),
        ("e_mu", GID_E_MU, "e^mu_k (m/s)", "mean error ||mu - mu_k||"),
    ), axes)):
        y = np.array([np.nan if h.get(field) is None else h[field] for h in history], dtype=float)
        axe.plot(t, y, "-o", ms=3, color="k", gid=gid)
        axe.set_ylabel(ylabel)
        axe.set_title(title, fontsize=10)
        axe.grid(True, alpha=0.3)
        axe.set_ylim(bottom=0.0)
        axe.set_xlabel("stop time t_k (s)" if r == 1 else "")
    return axes[0], axes[1]


def disturbance_figure(record: Mapping[str, Any]) -> Figure | None:
    """:func:`disturbance` and :func:`estimation_errors` side by side (figures 5.1, 5.4, 5.14).

    Parameters
    ----------
    record : mapping
        The run record (summary.json).

    Returns
    -------
    matplotlib.figure.Figure or None
        None when the record holds no disturbance estimate.
    """
    record = _raw(record)
    if _estimate(record) is None:
        return None
    width, height = 12.0, 6.5
    fig = _new_figure(width=width, height=height)
    # two grids: the ellipse map keeps room below for its legend, the error panels do not
    map_grid = fig.add_gridspec(1, 1, left=0.8 / width, right=0.52, bottom=1.5 / height, top=1 - 0.75 / height)
    err_grid = fig.add_gridspec(2, 1, left=0.62, right=1 - 0.2 / width, bottom=0.6 / height,
                                top=1 - 0.75 / height, hspace=0.35)
    disturbance(record, fig.add_subplot(map_grid[0, 0]))
    estimation_errors(record, (fig.add_subplot(err_grid[0, 0]), fig.add_subplot(err_grid[1, 0])))
    fig.suptitle(_title(record, "Disturbance set estimation"))
    return fig


# --------------------------------------------------------------------- sweeps
def sweep(frame: Any, ax: Any = None, *, x: str | None = None, metric: str = "shares") -> Any:
    """A sweep's outcome against one swept parameter, on ``ax``, from :func:`auvfleet.sweep`'s DataFrame.

    Parameters
    ----------
    frame : pandas.DataFrame
        The rows of a sweep (``auvfleet.sweep(...)``, or ``pandas.read_csv("sweep.csv")``).
    ax : matplotlib Axes, optional
        Where to draw; None: a new pyplot figure.
    x : str, optional
        The swept parameter on the x axis (a column, e.g. ``"mission.epsilon"``, or
        ``"strategy"``); None: the first swept one. One line per combination of the others.
    metric : str
        ``"shares"``: the share of runs (%) that lost an agent (solid) and that ended
        an agent outside eps (``missed``, dashed), with their 95 % Wilson intervals;
        ``"final_error"``: the mean over runs of the agents' mean final error (solid)
        and of the worst agent's (dashed), m.

    Returns
    -------
    matplotlib.axes.Axes
        The lines carry gids ``sweep-lost``, ``sweep-missed``, ``sweep-mean-final-error``
        and ``sweep-max-final-error``.
    """
    from auvfleet.sweep.plot import draw_sweep, frame_points

    params, points = frame_points(frame)
    ax = _axes(ax, figsize=(6.0, 4.5))
    names = [n for n, _ in params] or ["scenario"]
    if x is not None and x not in names:
        raise ValueError(f"plot.sweep: x={x!r} is not a swept parameter of this sweep; choose from {names}")
    draw_sweep(ax, params=params, points=points, name=x or names[0], metric=metric)
    return ax


# --------------------------------------------------------------------- files
def plot_run(record: Mapping[str, Any], out_dir: str | Path, *, dpi: int = DPI) -> list[Path]:
    """Write the figures of a run as PNGs in ``out_dir`` and return their paths.

    ``trajectory.png`` for a single agent or ``formation.png`` for several,
    ``controls.png``, and ``disturbance.png`` when the record holds an estimate.

    Parameters
    ----------
    record : mapping
        The run record (summary.json).
    out_dir : str or Path
        Created if missing.
    dpi : int, optional
        Resolution of the PNGs.

    Returns
    -------
    list of Path
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    agents = _agents(record)
    figures: list[tuple[str, Figure | None]] = []
    if len(agents) == 1:
        figures.append(("trajectory.png", trajectory_figure(record, next(iter(agents)))))
    else:
        figures.append(("formation.png", formation_figure(record)))
    figures.append(("controls.png", control_figure(record)))
    figures.append(("disturbance.png", disturbance_figure(record)))
    written = []
    for name, fig in figures:
        if fig is None:
            continue
        path = out / name
        fig.savefig(path, dpi=dpi, pil_kwargs={"compress_level": 3})  # zlib 3: ~as small, much faster
        written.append(path)
    return written


def plot_run_dir(run_dir: str | Path, *, dpi: int = DPI) -> list[Path]:
    """Read ``run_dir/summary.json`` and write its figures beside it (``auvfleet plot RUN_DIR``).

    Raises
    ------
    FileNotFoundError
        ``run_dir`` or its summary.json does not exist.
    InvalidRecord
        summary.json is not valid JSON or not a run record (a ValueError).
    """
    d = Path(run_dir)
    if not d.is_dir():
        raise FileNotFoundError(f"run directory {str(d)!r} does not exist (give the --out DIR of `auvfleet run`)")
    path = d / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"{str(path)!r} not found: {str(d)!r} does not look like a run directory")
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InvalidRecord(f"{str(path)!r} is not valid JSON: {exc}") from exc
    if not isinstance(record, dict):
        raise InvalidRecord(f"{str(path)!r} must hold a JSON object (a run record), got {type(record).__name__}")
    try:
        return plot_run(record, d, dpi=dpi)
    except InvalidRecord as exc:
        raise InvalidRecord(f"{str(path)!r}: {exc}") from exc
