"""The sweep's driver: validate the grid, run its chunks, write sweep.csv, sweep_summary.json and sweep.png."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from auvfleet.signals import interrupted_by_signals

from .chunks import _chunks
from .grid import SPECIAL_NAMES, SweepSpec, _fmt, _short, validate_grid
from .plot import _plot
from .pool import _run_pool, _run_serial
from .rows import _write_csv
from .summary import _jsonable, _summarise, percent

__all__ = ["SweepResult", "run_sweep"]


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the rows written, per-point summaries and where they went."""

    rows: list[dict[str, Any]]
    points: list[dict[str, Any]]
    csv_path: Path
    png_path: Path
    summary_path: Path
    total: int
    finished: int
    interrupted: bool
    wall_s: float
    abandoned: int = 0
    run_s: float = 0.0
    param_names: list[str] = field(default_factory=list)
    #: with --engine auto: which grid points the event engine ran because the batch engine does not model them
    engine_notes: list[str] = field(default_factory=list)

    @property
    def summary_text(self) -> str:
        """A few lines for the terminal: each point's loss and missed shares with their intervals, its mean
        final error, and where the files are."""
        lines = []
        for p in self.points:
            label = ", ".join(f"{_short(k)}={_fmt(v)}" for k, v in p["params"].items()) or "(scenario as written)"
            if p["runs"]:
                lo, hi = p["ci95"]
                mlo, mhi = p["missed_ci95"]
                err = p.get("mean_final_error")
                lines.append(
                    f"{label}: {p['any_lost']}/{p['runs']} runs lost an agent "
                    f"({percent(p['share'])} %, 95 % CI {percent(lo)}-{percent(hi)} %), "
                    f"{p['runs_with_missed']}/{p['runs']} ended an agent outside eps "
                    f"({percent(p['missed_share'])} %, 95 % CI {percent(mlo)}-{percent(mhi)} %)"
                    + (f", mean final error {err:.3g} m (worst agent {p['mean_max_final_error']:.3g} m)"
                       if err is not None else "")
                    + (f", {p['errors']} failed" if p["errors"] else "")
                )
            else:
                lines.append(f"{label}: no finished runs")
        lines.extend(self.engine_notes)
        state = "interrupted: " if self.interrupted else ""
        lines.append(f"{state}{self.finished} of {self.total} missions; wrote {self.csv_path.parent}")
        return "\n".join(lines)

    @property
    def missions_per_s(self) -> float:
        """Finished missions over the time spent running them (pool start-up included)."""
        return self.finished / self.run_s if self.run_s > 0 else 0.0


class _TqdmBar:
    """The few calls the sweep makes on a rich Progress, on a ``tqdm.auto`` bar (a widget in a notebook with ipywidgets)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.bar: Any = None

    def __enter__(self) -> "_TqdmBar":
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.bar is not None:
            self.bar.close()

    def add_task(self, description: str, *, total: int) -> int:
        try:  # a widget in a notebook needs ipywidgets; without it tqdm.auto warns and falls back to text
            import ipywidgets  # noqa: F401

            from tqdm.auto import tqdm
        except ImportError:
            from tqdm import tqdm

        self.bar = tqdm(total=total, desc=description, unit=" missions", disable=not self.enabled)
        return 0

    def advance(self, task_id: int, advance: float = 1) -> None:  # noqa: ARG002 - one task
        self.bar.update(advance)


def _progress(enabled: bool | str):
    """(console, bar): ``True`` or ``"rich"`` a rich bar on stderr, ``"tqdm"`` a tqdm.auto bar, False none."""
    if enabled == "tqdm":
        from rich.console import Console

        return Console(stderr=True), _TqdmBar(True)
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeRemainingColumn
    from rich.text import Text

    class _Rate(ProgressColumn):
        def render(self, task) -> Text:  # type: ignore[override]
            speed = task.finished_speed or task.speed
            return Text(f"{speed:.1f} missions/s" if speed else "- missions/s", style="progress.data.speed")

    console = Console(stderr=True)
    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("missions"),
        _Rate(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        disable=not enabled,
    )
    return console, bar


def run_sweep(spec: SweepSpec, *, out_dir: str | Path, progress: bool | str = True) -> SweepResult:
    """Run every grid point for every seed and write sweep.csv, sweep_summary.json, sweep.png.

    Parameters
    ----------
    spec : SweepSpec
        The grid, the seeds and the worker count.
    out_dir : str | Path
        Created if missing; the three files are (over)written there.
    progress : bool or str
        Show a progress bar (missions done / total, missions/s, ETA) on stderr;
        ``"tqdm"``: a ``tqdm.auto`` bar instead (a widget in a notebook: auvfleet.sweep(...)).

    Returns
    -------
    SweepResult
        ``interrupted`` is True if Ctrl-C stopped the sweep: pending missions were
        cancelled, running ones finished (a second Ctrl-C abandons them) and the
        files hold what finished. The caller chooses the exit status.

    Raises
    ------
    SweepError
        Before anything runs, if the spec is malformed or any grid point's
        scenario is invalid (naming the point and the field).
    """
    from auvfleet.plan import refusals

    t_start = time.perf_counter()
    validated = validate_grid(spec)
    points = [p for p, _ in validated]
    scenario_name = validated[0][1].name
    total = spec.seeds * len(validated)
    # a remote cluster's size is not known here: chunk as for many workers, so all of them get work
    remote = spec.cluster is not None and spec.cluster != "local"
    chunks = _chunks(spec, validated, workers=max(spec.worker_count(), 64) if remote else spec.worker_count())
    n_workers = min(spec.worker_count(), len(chunks))

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    console, bar = _progress(progress)
    results: list[tuple[int, int, dict[str, Any]]] = []
    interrupted, abandoned = False, 0
    failure: BaseException | None = None

    t_run = time.perf_counter()
    # SIGTERM or SIGHUP as Ctrl-C: queued missions cancelled, running ones finished (a second
    # abandons them), the files written; left to their default these ended this process
    # alone, the pool's workers went on running and nothing was written
    with interrupted_by_signals(once=False), bar:
        task_id = bar.add_task(f"sweep {scenario_name}", total=total)
        try:
            if spec.cluster is not None:
                from .cluster import run_on_cluster

                interrupted, abandoned = run_on_cluster(
                    chunks, results, bar, task_id, address=spec.cluster, workers=spec.worker_count(), console=console
                )
            elif n_workers <= 1:
                interrupted, abandoned = _run_serial(chunks, results, bar, task_id)
            else:
                interrupted, abandoned = _run_pool(chunks, results, bar, task_id, workers=n_workers, console=console)
        except BaseException as exc:  # noqa: BLE001 - write what finished, then re-raise
            failure = exc
    run_s = time.perf_counter() - t_run

    results.sort(key=lambda t: (t[0], t[1]))
    rows = [r for _, _, r in results]
    by_point: dict[int, list[dict[str, Any]]] = {}
    for idx, _, r in results:
        by_point.setdefault(idx, []).append(r)
    param_cols = [n for n, _ in spec.params if n not in SPECIAL_NAMES]
    summary = _summarise(points, by_point)
    csv_path, png_path, summary_path = out / "sweep.csv", out / "sweep.png", out / "sweep_summary.json"
    _write_csv(csv_path, rows, param_cols, radio=any(scn.radio.model != "disc" for _, scn in validated))
    notes = _engine_notes(spec, validated)
    wall = time.perf_counter() - t_start
    doc = {
        "scenario": str(spec.scenario),
        "scenario_name": scenario_name,
        "parameters": [{"name": n, "values": list(v)} for n, v in spec.params],
        "seeds": spec.seeds,
        "seed_base": spec.seed_base,
        "workers": n_workers,
        "engine": spec.engine,
        "cluster": spec.cluster,
        "rows_by_engine": {e: sum(1 for r in rows if r.get("engine") == e) for e in ("batch", "event")},
        "engine_notes": notes,
        "total_runs": total,
        "finished_runs": len(rows),
        "error_runs": sum(1 for r in rows if r["error"]),
        "interrupted": interrupted or failure is not None,
        "abandoned_runs": abandoned,
        "wall_s": wall,
        "run_s": run_s,
        "confidence": 0.95,
        "interval": "wilson",
        "points": summary,
        # grid points run although auvfleet plan refuses them (--force), and why
        "forced": [f"{p.label()}: {why}" for p, scn in validated for why in refusals(scn)] if spec.force else [],
    }
    summary_path.write_text(json.dumps(_jsonable(doc), indent=2) + "\n", encoding="utf-8")
    _plot(png_path, spec=spec, scenario_name=scenario_name, summary=summary)
    if failure is not None:
        console.print(f"sweep failed after {len(rows)} of {total} missions; wrote them to {out}", style="red",
                      markup=False)
        raise failure
    if interrupted:
        console.print(
            f"sweep interrupted: {len(rows)} of {total} missions finished"
            + (f" ({abandoned} abandoned mid-run)" if abandoned else "")
            + f"; wrote {csv_path.name}, "
            f"{summary_path.name}, {png_path.name} to {out}",
            style="yellow", markup=False,
        )
    return SweepResult(
        rows=rows,
        points=summary,
        csv_path=csv_path,
        png_path=png_path,
        summary_path=summary_path,
        total=total,
        finished=len(rows),
        interrupted=interrupted,
        abandoned=abandoned,
        wall_s=wall,
        run_s=run_s,
        param_names=[n for n, _ in spec.params],
        engine_notes=notes,
    )


def _engine_notes(spec: SweepSpec, validated: list) -> list[str]:
    """With ``--engine auto``: one line per reason the event engine ran grid points, with how many."""
    if spec.engine != "auto":
        return []
    from auvfleet.batch import unsupported

    by_reason: dict[str, int] = {}
    for _, scn in validated:
        why = unsupported(scn)
        if why:
            key = ", ".join(why)
            by_reason[key] = by_reason.get(key, 0) + 1
    return [f"event engine for {n} of {len(validated)} grid point(s): the batch engine does not model {why}"
            for why, n in by_reason.items()]
