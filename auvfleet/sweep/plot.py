"""``sweep.png``: per swept parameter, the shares of runs that lost an agent and that missed, and the final errors.

One column of panels per swept parameter: on top the share of runs (%) that lost an
agent and the share that ended an agent outside eps of its target (``missed``), each
with its 95 % Wilson interval; below, the mean final error (m) of the agents and of
the worst agent. :func:`draw_sweep` draws one panel on any Axes
(``auvfleet.plot.sweep``); the CLI's figure is made of it.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

from .grid import SPECIAL_NAMES, SweepSpec, _fmt, _short
from .rows import CSV_METRICS

__all__ = ["UNITS", "axis_label", "draw_sweep", "frame_points", "sweep_figure"]

#: the unit of each scenario field a sweep is likely to sweep (the x axis says it)
UNITS: dict[str, str] = {
    "mission.epsilon": "m", "mission.gamma": "m/s", "mission.u_max": "m/s", "mission.t_target": "s",
    "mission.t0": "s", "radio.range": "m", "radio.loss": "probability a frame is lost",
    "radio.latency": "s", "radio.bitrate": "bit/s", "radio.min_interval": "s", "radio.max_frame_bytes": "bytes",
    "comms.listen_window": "s", "comms.hold": "s", "comms.resend_interval": "s", "gps.noise_std": "m",
    "vehicle.l": "m", "vehicle.u2_max": "rad/s", "vehicle.u1_max": "m/s", "vehicle.dt": "s",
}

GID_LOST_SHARE = "sweep-lost"
GID_MISSED_SHARE = "sweep-missed"
GID_MEAN_ERROR = "sweep-mean-final-error"
GID_MAX_ERROR = "sweep-max-final-error"
METRICS = ("shares", "final_error")


def axis_label(name: str) -> str:
    """``epsilon (m)``: the short name of a swept field and its unit, where it has one."""
    unit = UNITS.get(name)
    return f"{_short(name)} ({unit})" if unit else _short(name)


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values)


def _wanted(point: dict[str, Any], want: dict[str, Any]) -> bool:
    return all(point["params"].get(a) == b for a, b in want.items())


def draw_sweep(ax: Any, *, params: list[tuple[str, list[Any]]], points: list[dict[str, Any]], name: str,
               metric: str = "shares") -> Any:
    """One panel: ``metric`` of every grid point against the swept parameter ``name``, a line per other combination.

    ``points`` are sweep_summary.json's (:func:`auvfleet.sweep.summary.point_stats` with
    ``params``). ``"shares"``: the loss share (solid, gid ``sweep-lost``) and the
    missed share (dashed, ``sweep-missed``) in %, with 95 % Wilson intervals;
    ``"final_error"``: the mean final error (solid, ``sweep-mean-final-error``) and the
    worst agent's (dashed, ``sweep-max-final-error``) in m.
    """
    if metric not in METRICS:
        raise ValueError(f"sweep figure: metric {metric!r}; choose from {list(METRICS)}")
    swept = dict(params) if params else {"scenario": ["as written"]}
    values = list(swept[name])
    others = [(n, v) for n, v in params if n != name]
    combos = list(itertools.product(*(v for _, v in others))) or [()]
    numeric = _numeric(values)
    xs_base = [float(v) for v in values] if numeric else list(range(len(values)))
    span = (max(xs_base) - min(xs_base)) if len(xs_base) > 1 else 1.0
    # Nudge the lines apart so that their error bars do not hide each other.
    series = 2 * len(combos)
    step = 0.012 * span if series > 1 else 0.0
    if metric == "shares":
        kinds = [("share", "ci95", GID_LOST_SHARE, "-", "o", "lost an agent"),
                 ("missed_share", "missed_ci95", GID_MISSED_SHARE, "--", "s", "ended an agent outside eps")]
    else:
        kinds = [("mean_final_error", None, GID_MEAN_ERROR, "-", "o", "mean over agents"),
                 ("mean_max_final_error", None, GID_MAX_ERROR, "--", "s", "worst agent")]
    for j, combo in enumerate(combos):
        fixed = dict(zip((n for n, _ in others), combo))
        color = f"C{j % 10}"
        where = ", ".join(f"{_short(n)}={_fmt(v)}" for n, v in fixed.items())
        for m, (key, ci, gid, ls, marker, what) in enumerate(kinds):
            xs, ys, lo, hi = [], [], [], []
            for x, v in zip(xs_base, values):
                want = {**fixed, name: v} if name != "scenario" else {}
                pt = next((s for s in points if _wanted(s, want)), None)
                if pt is None or not pt["runs"] or pt.get(key) is None:
                    continue
                xs.append(x + (2 * j + m - (series - 1) / 2) * step)
                scale = 100.0 if ci else 1.0
                ys.append(scale * pt[key])
                if ci:
                    lo.append(scale * (pt[key] - pt[ci][0]))
                    hi.append(scale * (pt[ci][1] - pt[key]))
            label = what + (f" ({where})" if where else "")
            if ci:
                bars = ax.errorbar(xs, ys, yerr=[lo, hi], marker=marker, ls=ls, capsize=4, color=color, label=label)
                bars.lines[0].set_gid(gid)
            else:
                ax.plot(xs, ys, marker=marker, ls=ls, color=color, label=label, gid=gid)
    ax.set_xlabel(axis_label(name))
    if not numeric:
        ax.set_xticks(xs_base, [_fmt(v) for v in values])
        ax.set_xlim(-0.5, len(values) - 0.5)
    if metric == "shares":
        ax.set_ylim(-3, 103)
        ax.set_ylabel("share of runs (%), 95 % Wilson interval")
    else:
        ax.set_ylim(bottom=0.0)
        ax.set_ylabel("final error, mean over runs (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def frame_points(frame: Any) -> tuple[list[tuple[str, list[Any]]], list[dict[str, Any]]]:
    """The swept parameters (name, values in grid order) and per-point summaries of a sweep's DataFrame.

    The columns before ``seed`` are the swept scenario fields; ``strategy`` and
    ``dissemination`` count as swept where they take more than one value. The
    summaries are :func:`~auvfleet.sweep.summary.point_stats` of each point's rows,
    as sweep_summary.json holds them.
    """
    from .summary import point_stats

    cols = list(frame.columns)
    if "seed" not in cols or not set(CSV_METRICS) <= set(cols):
        missing = sorted(set(CSV_METRICS) - set(cols))
        raise ValueError(f"not a sweep's rows (sweep.csv, auvfleet.sweep): no column(s) {missing}")
    names = cols[:cols.index("seed")] + [n for n in SPECIAL_NAMES if frame[n].nunique() > 1]
    rows = []
    for rec in frame.to_dict("records"):
        rows.append({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in rec.items()})
    for r in rows:
        r["error"] = r.get("error") or ""
    params = [(n, list(dict.fromkeys(r[n] for r in rows))) for n in names]
    points = []
    for index, combo in enumerate(itertools.product(*(v for _, v in params))):
        want = dict(zip(names, combo))
        mine = [r for r in rows if all(r[n] == v for n, v in want.items())]
        if mine:
            points.append({"index": index, "params": want, **point_stats(mine)})
    return params, points


def sweep_figure(*, params: list[tuple[str, list[Any]]], points: list[dict[str, Any]], title: str) -> Any:
    """sweep.png's figure: per swept parameter a column, the shares on top and the final errors below."""
    # The object-oriented API with the Agg canvas: no pyplot, no global backend state.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = [n for n, _ in params] or ["scenario"]
    fig = Figure(figsize=(5.2 * len(names), 7.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(names), squeeze=False)
    for col, name in enumerate(names):
        draw_sweep(axes[0][col], params=params, points=points, name=name, metric="shares")
        draw_sweep(axes[1][col], params=params, points=points, name=name, metric="final_error")
    fig.suptitle(title)
    return fig


def _plot(path: Path, *, spec: SweepSpec, scenario_name: str, summary: list[dict[str, Any]]) -> None:
    fig = sweep_figure(params=[(n, list(v)) for n, v in spec.params], points=summary,
                       title=f"{scenario_name}: {spec.seeds} seeds per point, 95 % Wilson intervals")
    fig.savefig(path, dpi=110)
