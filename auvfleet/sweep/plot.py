"""``sweep.png``: for each swept parameter, the loss share with its interval against the value."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

from .grid import SweepSpec, _fmt, _short

__all__ = []


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values)


def _plot(path: Path, *, spec: SweepSpec, scenario_name: str, summary: list[dict[str, Any]]) -> None:
    # The object-oriented API with the Agg canvas: no pyplot, no global backend state.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    swept = [(n, list(v)) for n, v in spec.params] or [("scenario", ["as written"])]
    fig = Figure(figsize=(5.2 * len(swept), 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(swept), squeeze=False)[0]
    for ax, (name, values) in zip(axes, swept):
        others = [(n, v) for n, v in spec.params if n != name]
        combos = list(itertools.product(*(v for _, v in others))) or [()]
        numeric = _numeric(values)
        xs_base = [float(v) for v in values] if numeric else list(range(len(values)))
        span = (max(xs_base) - min(xs_base)) if len(xs_base) > 1 else 1.0
        # Nudge the lines apart so that their error bars do not hide each other.
        step = 0.012 * span if len(combos) > 1 else 0.0
        for j, combo in enumerate(combos):
            fixed = dict(zip((n for n, _ in others), combo))
            xs, ys, lo, hi = [], [], [], []
            for x, v in zip(xs_base, values):
                want = {**fixed, name: v} if name != "scenario" else {}
                pt = next((s for s in summary if all(s["params"].get(a) == b for a, b in want.items())), None)
                if pt is None or not pt["runs"]:
                    continue
                xs.append(x + (j - (len(combos) - 1) / 2) * step)
                ys.append(pt["share"])
                lo.append(pt["share"] - pt["ci95"][0])
                hi.append(pt["ci95"][1] - pt["share"])
            label = ", ".join(f"{_short(n)}={_fmt(v)}" for n, v in fixed.items()) or None
            ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=4, label=label)
        ax.set_xlabel(_short(name))
        if not numeric:
            ax.set_xticks(xs_base, [_fmt(v) for v in values])
            ax.set_xlim(-0.5, len(values) - 0.5)
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel("share of runs losing >= 1 agent")
        ax.grid(True, alpha=0.3)
        if len(combos) > 1:
            ax.legend(fontsize="small")
    fig.suptitle(f"{scenario_name}: {spec.seeds} seeds per point, 95 % Wilson intervals")
    fig.savefig(path, dpi=110)
