"""``auvfleet.sweep(...)``: the sweep of ``auvfleet sweep`` from Python, its rows as a pandas DataFrame."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .grid import SPECIAL_NAMES, SweepError, SweepSpec
from .overrides import grid_param
from .rows import CSV_METRICS

if TYPE_CHECKING:  # pragma: no cover
    import pandas

    from auvfleet.protocol.scenario import Scenario

__all__ = ["SweepInterrupted", "sweep", "rows_frame"]


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped :func:`sweep`; ``frame`` holds the rows of the missions that finished."""

    def __init__(self, frame: "pandas.DataFrame") -> None:
        self.frame = frame
        super().__init__(f"sweep interrupted: {len(frame)} missions finished")


def rows_frame(rows: list[dict[str, Any]], param_cols: list[str]) -> "pandas.DataFrame":
    """sweep.csv's rows and columns (the swept scenario fields, then :data:`CSV_METRICS`) as a DataFrame."""
    import pandas as pd

    cols = [*param_cols, *CSV_METRICS]
    return pd.DataFrame([[r.get(c) for c in cols] for r in rows], columns=cols)


def sweep(
    scenario: "Scenario | str | os.PathLike[str] | Mapping[str, Any]",
    grid: Mapping[str, list[Any]] | None = None,
    seeds: int = 20,
    engine: str = "auto",
    cluster: str | None = None,
    out: str | os.PathLike[str] | None = None,
    progress: bool = True,
    *,
    seed_base: int = 0,
    strategy: str | None = None,
    dissemination: str | None = None,
    workers: int | None = None,
    force: bool = False,
) -> "pandas.DataFrame":
    """Run a Monte Carlo sweep over a grid of scenario values; one row per mission.

    The sweep of ``auvfleet sweep`` (the same grid, engines, pool, cluster and files):
    ``auvfleet.sweep("examples/example5.toml", grid={"epsilon": [5, 10]}, seeds=200)``
    is ``auvfleet sweep examples/example5.toml --set epsilon=5,10 --seeds 200``.

    Parameters
    ----------
    scenario : Scenario, path, name, dict or TOML text
        What :func:`auvfleet.load_scenario` takes.
    grid : dict, optional
        Parameter name -> its values; the grid is their Cartesian product (the last
        name varies fastest). Names as ``--set`` takes them: a dotted scenario field
        (``"mission.epsilon"``, ``"radio.range"``), a short name (``"epsilon"``) or
        ``"strategy"`` / ``"dissemination"``. None or empty: the scenario as it is.
    seeds : int
        Missions per grid point, with seeds ``seed_base .. seed_base + seeds - 1``.
    engine : str
        ``"auto"`` (the batch engine where it models the point, else the event
        engine), ``"batch"`` or ``"event"``; both give the same row for a point and seed.
    cluster : str, optional
        A ``dask.distributed`` scheduler address, or ``"local"``; None: a local process pool.
    out : path, optional
        A directory for sweep.csv, sweep_summary.json and sweep.png (and the
        scenario.toml swept); None: a temporary one, removed after.
    progress : bool
        Show a ``tqdm`` progress bar: a widget in a notebook where ipywidgets is
        installed, else a line of text (a terminal's, or a notebook's stderr).
    seed_base, strategy, dissemination, workers, force
        As ``--seed-base``, ``--strategy``, ``--dissemination``, ``--workers`` (None:
        every core; 1: in this process) and ``--force``.

    Returns
    -------
    pandas.DataFrame
        Exactly sweep.csv's rows and columns: the swept scenario fields (dotted
        names), then ``seed, strategy, dissemination, n_agents, lost_agents, lost_ids,
        dead_agents, missed_agents, any_lost, max_final_error`` (m), ``mean_final_error``
        (m), ``max_error_at_tN`` (m), ``max_u`` (m/s), ``wall_s`` (s), ``error``,
        ``engine``; sorted by grid point, then seed. ``frame.attrs["summary"]`` holds
        sweep_summary.json's ``points`` (per grid point: loss and missed shares with
        their 95 % Wilson intervals, mean final errors).

    Raises
    ------
    SweepError
        A malformed grid or a grid point whose scenario is invalid, before anything runs.
    SweepInterrupted
        Ctrl-C: a KeyboardInterrupt whose ``frame`` holds what finished.
    """
    from auvfleet.scenarios import load_scenario

    from .run import run_sweep

    scn = load_scenario(scenario)
    params = [grid_param(name, values) for name, values in (grid or {}).items()]
    spec_args = dict(params=params, seeds=seeds, seed_base=seed_base, strategy=strategy, dissemination=dissemination,
                     workers=workers, force=force, engine=engine, cluster=cluster)

    def run(out_dir: Path) -> "pandas.DataFrame":
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / "scenario.toml"
        path.write_text(scn.to_toml(), encoding="utf-8")
        try:
            result = run_sweep(SweepSpec(scenario=path, **spec_args), out_dir=out_dir,
                               progress="tqdm" if progress else False)
        except SweepError as exc:  # (name the scenario, not the file written for it)
            raise SweepError(str(exc).replace(str(path), f"scenario {scn.name}")) from None
        frame = rows_frame(result.rows, [n for n, _ in params if n not in SPECIAL_NAMES])
        frame.attrs["summary"] = result.points
        if result.interrupted:
            raise SweepInterrupted(frame)
        return frame

    if out is not None:
        return run(Path(out))
    with tempfile.TemporaryDirectory(prefix="auvfleet-sweep-") as tmp:
        return run(Path(tmp))
