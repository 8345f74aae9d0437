"""Monte Carlo over a parameter grid: the engine behind ``auvfleet sweep``.

The thesis's bounds on the waypoint spacing epsilon (section 3.3.3: eq. 3.19 for
the radio range, eq. 3.22 for collisions) are sufficient, not necessary; a sweep
measures how often a formation actually loses an agent when they are broken. Each
grid point is a set of dotted scenario overrides (plus, optionally, the strategy
and the dissemination, which go to :func:`auvfleet.engine.run_inproc` rather than
to the scenario); every point is run for the same seeds.

The grid is validated in full before any mission runs. Each grid point runs on the
batch engine (auvfleet/batch: many seeds at once, vectorised) when it models the
scenario, else on the event engine (``engine="auto"``; ``"batch"`` refuses a point it
cannot run, ``"event"`` uses the event engine throughout); the ``engine`` column says
which produced each row, and both give the same row for the same point and seed
(tests/test_batch.py). Missions run in chunks of seeds in a ``spawn`` process pool
(never ``fork``: the parent may hold zenoh's threads), or on a Dask cluster
(``cluster``: auvfleet.cluster), and the rows are sorted by (grid point, seed), so
the output does not depend on the number of workers or where they run (``wall_s``
aside). Outputs, in ``out_dir``:

``sweep.csv``
    one row per mission (see :data:`CSV_METRICS`).
``sweep_summary.json``
    per grid point: runs, runs that lost at least one agent, their share and its
    95 % Wilson interval (:func:`wilson_interval`).
``sweep.png``
    for each swept parameter, that share with its interval against the value,
    one line per combination of the other swept parameters.

No CLI code here: ``auvfleet.cli`` turns ``--set``/``--seeds``/``--workers`` into a
:class:`SweepSpec`.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import multiprocessing
import os
import re
import signal
import time
import types
import typing
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from auvfleet.engine import run_inproc
from protocol.scenario import DISSEMINATIONS, STRATEGIES, Scenario, ScenarioError, load_scenario

__all__ = [
    "SweepError",
    "ENGINES",
    "SHORT_NAMES",
    "SPECIAL_NAMES",
    "CSV_METRICS",
    "parse_set",
    "percent",
    "wilson_interval",
    "SweepSpec",
    "SweepPoint",
    "SweepResult",
    "grid_points",
    "validate_grid",
    "mission_row",
    "run_sweep",
]


class SweepError(ValueError):
    """A sweep that cannot run: a malformed spec or a grid point whose scenario is invalid."""


#: short parameter names accepted by ``--set`` and the dotted scenario field each means
SHORT_NAMES: dict[str, str] = {
    "epsilon": "mission.epsilon",
    "gamma": "mission.gamma",
    "u_max": "mission.u_max",
    "t_target": "mission.t_target",
    "range": "radio.range",
    "loss": "radio.loss",
    "latency": "radio.latency",
    "listen_window": "comms.listen_window",
    "hold": "comms.hold",
}

#: parameters passed to run_inproc instead of the scenario, with their allowed values
SPECIAL_NAMES: dict[str, tuple[str, ...]] = {"strategy": STRATEGIES, "dissemination": DISSEMINATIONS}

#: the per-mission columns of sweep.csv, after the swept parameters
CSV_METRICS: tuple[str, ...] = (
    "seed",
    "strategy",
    "dissemination",
    "n_agents",
    "lost_agents",
    "lost_ids",
    "dead_agents",
    "missed_agents",
    "any_lost",
    "max_final_error",
    "mean_final_error",
    "max_error_at_tN",
    "max_u",
    "wall_s",
    "error",
    "engine",
)

#: ``SweepSpec.engine`` values: per grid point the batch engine where it models the
#: scenario ("auto"), always ("batch": a point it cannot run refuses the sweep), never ("event")
ENGINES: tuple[str, ...] = ("auto", "batch", "event")

_SEGMENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_INT = re.compile(r"^[+-]?\d+$")


# -- parsing ------------------------------------------------------------------


def _field_annotation(dotted: str) -> Any:
    """The type annotation of a dotted Scenario field, or None if it is not a model field."""
    model: Any = Scenario
    annotation: Any = None
    for part in dotted.split("."):
        if not (isinstance(model, type) and issubclass(model, BaseModel)) or part not in model.model_fields:
            return None
        annotation = model.model_fields[part].annotation
        model = _unwrap_model(annotation)
    return annotation


def _union_args(annotation: Any) -> tuple[Any, ...]:
    origin = typing.get_origin(annotation)
    if origin is typing.Union or origin is types.UnionType:
        return tuple(a for a in typing.get_args(annotation) if a is not type(None))
    if origin is typing.Annotated:
        return _union_args(typing.get_args(annotation)[0])
    return (annotation,)


def _unwrap_model(annotation: Any) -> Any:
    for a in _union_args(annotation):
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
    return None


def _parse_value(text: str, annotation: Any) -> Any:
    """One ``--set`` value: int, float, bool or str, steered by the field's type when known."""
    args = _union_args(annotation) if annotation is not None else ()
    if args and all(a is str or typing.get_origin(a) is typing.Literal for a in args):
        return text  # a string field: "1" stays "1"
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if _INT.match(text):
        value: Any = int(text)
        return float(value) if float in args and int not in args else value
    try:
        return float(text)
    except ValueError:
        return text


def parse_set(spec: str) -> tuple[str, list[Any]]:
    """Parse one ``--set NAME=V1,V2,...`` into the dotted field name and its values.

    Parameters
    ----------
    spec : str
        ``"epsilon=5,10,15,20"``. NAME is a short name (:data:`SHORT_NAMES`: the
        mission's epsilon, gamma, u_max, t_target of section 2.2; the radio's range,
        loss, latency; the comms listen_window, hold), ``strategy`` or
        ``dissemination`` (:data:`SPECIAL_NAMES`), or any dotted scenario path
        (``current.mean`` is not scalar; ``estimation.adaptive=true,false`` is).

    Returns
    -------
    tuple[str, list]
        ``("mission.epsilon", [5.0, 10.0, 15.0, 20.0])``. Values parse as int,
        float, bool (``true``/``false``) or str; an integer given for a float field
        of the scenario becomes a float. Strategy and dissemination values stay
        strings and must be among the allowed ones.

    Raises
    ------
    SweepError
        No ``=``, an empty or unknown name, an empty or repeated value, or a
        strategy/dissemination the engine does not know.
    """
    if not isinstance(spec, str) or "=" not in spec:
        raise SweepError(f"--set {spec!r}: expected NAME=V1,V2,... (e.g. epsilon=5,10,15)")
    raw_name, _, raw_values = spec.partition("=")
    name = raw_name.strip()
    if not name:
        raise SweepError(f"--set {spec!r}: the parameter name before '=' is empty")
    items = [v.strip() for v in raw_values.split(",")]
    if not raw_values.strip():
        raise SweepError(f"--set {spec!r}: no values after '='")
    if any(not v for v in items):
        raise SweepError(f"--set {spec!r}: empty value in the list (check for a stray comma)")
    if name in SPECIAL_NAMES:
        allowed = SPECIAL_NAMES[name]
        bad = [v for v in items if v not in allowed]
        if bad:
            raise SweepError(f"--set {spec!r}: unknown {name} {bad}; choose from {list(allowed)}")
        dotted, values = name, list(items)
    else:
        if "." in name:
            dotted = name
            if not all(_SEGMENT.match(p) for p in dotted.split(".")):
                raise SweepError(f"--set {spec!r}: {name!r} is not a dotted field path like mission.epsilon")
        elif name in SHORT_NAMES:
            dotted = SHORT_NAMES[name]
        else:
            known = sorted([*SHORT_NAMES, *SPECIAL_NAMES])
            raise SweepError(f"--set {spec!r}: unknown parameter {name!r}; use one of {known} or a dotted path")
        annotation = _field_annotation(dotted)
        values = [_parse_value(v, annotation) for v in items]
    seen: list[Any] = []
    for v in values:
        if any(type(v) is type(s) and v == s for s in seen):
            raise SweepError(f"--set {spec!r}: value {v!r} is repeated")
        seen.append(v)
    return dotted, values


# -- statistics ---------------------------------------------------------------


def wilson_interval(k: int, n: int, *, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval for a binomial proportion k/n (Wilson, 1927), from scipy.stats.

    The set of p with ``(k/n - p)^2 <= z^2 p (1 - p) / n`` for the normal quantile z of
    ``confidence`` (two-sided): ``binomtest(k, n).proportion_ci(method="wilson")``.
    Unlike the normal (Wald) interval it stays in [0, 1] and is not empty at k = 0
    or k = n, which is where a sweep of safe epsilons lives. Not from the thesis.

    Parameters
    ----------
    k : int
        Successes (here: runs that lost at least one agent), 0 <= k <= n.
    n : int
        Trials (runs), n >= 1.
    confidence : float
        The confidence level, in (0, 1); 0.95 by default.

    Returns
    -------
    tuple[float, float]
        (lo, hi), with lo = 0 exactly when k = 0 and hi = 1 exactly when k = n.
    """
    if isinstance(k, bool) or isinstance(n, bool) or int(k) != k or int(n) != n:
        raise ValueError(f"wilson_interval: k and n must be integers, got k={k!r}, n={n!r}")
    if n < 1:
        raise ValueError(f"wilson_interval: n must be >= 1, got {n}")
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k={k}, n={n}")
    if not 0 < confidence < 1:
        raise ValueError(f"wilson_interval: confidence must be in (0, 1), got {confidence}")
    from scipy.stats import binomtest  # (only the sweep's parent process needs it)

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    lo = 0.0 if k == 0 else max(0.0, float(ci.low))
    hi = 1.0 if k == n else min(1.0, float(ci.high))
    return lo, hi


def percent(x: float) -> str:
    """x as a percentage with enough digits to be true: two significant figures of x, and of 1 - x.

    0.0011 is "0.11", 0.000614 "0.061", 0.45 "45", 0.9989 "99.89"; 0 and 1 are "0" and "100".
    """
    v = 100.0 * x
    if v <= 0.0 or v >= 100.0:
        return f"{v:.0f}"
    digits = max(max(0, 1 - math.floor(math.log10(d))) for d in (v, 100.0 - v))
    return f"{v:.{min(digits, 6)}f}"


# -- the grid -------------------------------------------------------------------


@dataclass
class SweepSpec:
    """What to sweep.

    Attributes
    ----------
    scenario : str | Path
        The TOML scenario file.
    params : list[tuple[str, list]]
        (name, values) pairs as returned by :func:`parse_set`; the grid is their
        Cartesian product. Empty: one point, the scenario as written.
    seeds : int
        Runs per grid point, with seeds ``seed_base .. seed_base + seeds - 1``.
    seed_base : int
        The first seed.
    strategy, dissemination : str | None
        Defaults for points that do not sweep them; None means the scenario's own.
    workers : int | None
        Worker processes (1 runs in this process); None or omitted: ``os.cpu_count()``.
    force : bool
        Run grid points whose mission ``auvfleet plan`` refuses (auvfleet.plan.refusals:
        an unreachable target); without it such a point refuses the whole sweep.
    engine : str
        ``auto``, ``batch`` or ``event`` (:data:`ENGINES`).
    cluster : str | None
        A ``dask.distributed`` scheduler address (``tcp://host:8786``), or ``local``
        for a LocalCluster of ``workers`` processes; None: the local process pool.
    """

    scenario: str | Path
    params: list[tuple[str, list[Any]]] = field(default_factory=list)
    seeds: int = 1
    seed_base: int = 0
    strategy: str | None = None
    dissemination: str | None = None
    workers: int | None = field(default_factory=lambda: os.cpu_count() or 1)
    force: bool = False
    engine: str = "auto"
    cluster: str | None = None

    def worker_count(self) -> int:
        """``workers``, with None meaning every core."""
        return (os.cpu_count() or 1) if self.workers is None else self.workers


@dataclass(frozen=True)
class SweepPoint:
    """One grid point: the swept values, the scenario overrides they make, strategy and dissemination."""

    index: int
    values: dict[str, Any]
    overrides: dict[str, Any]
    strategy: str
    dissemination: str

    def label(self) -> str:
        return ", ".join(f"{k}={_fmt(v)}" for k, v in self.values.items()) or "(scenario as written)"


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

    @property
    def summary_text(self) -> str:
        """A few lines for the terminal: each point's loss share and interval, and where the files are."""
        lines = []
        for p in self.points:
            label = ", ".join(f"{_short(k)}={_fmt(v)}" for k, v in p["params"].items()) or "(scenario as written)"
            if p["runs"]:
                lo, hi = p["ci95"]
                lines.append(
                    f"{label}: {p['any_lost']}/{p['runs']} runs lost an agent "
                    f"({percent(p['share'])} %, 95 % CI {percent(lo)}-{percent(hi)} %)"
                    + (f", {p['runs_with_missed']} ended an agent outside eps" if p.get("runs_with_missed") else "")
                    + (f", {p['errors']} failed" if p["errors"] else "")
                )
            else:
                lines.append(f"{label}: no finished runs")
        state = "interrupted: " if self.interrupted else ""
        lines.append(f"{state}{self.finished} of {self.total} missions; wrote {self.csv_path.parent}")
        return "\n".join(lines)

    @property
    def missions_per_s(self) -> float:
        """Finished missions over the time spent running them (pool start-up included)."""
        return self.finished / self.run_s if self.run_s > 0 else 0.0


def _check_spec(spec: SweepSpec) -> None:
    names = [n for n, _ in spec.params]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SweepError(f"sweep: parameter(s) {dup} given more than once; put all values in one --set")
    for name, values in spec.params:
        if not isinstance(values, (list, tuple)) or not values:
            raise SweepError(f"sweep: parameter {name!r} has no values")
        if name in SPECIAL_NAMES:
            bad = [v for v in values if v not in SPECIAL_NAMES[name]]
            if bad:
                raise SweepError(f"sweep: unknown {name} {bad}; choose from {list(SPECIAL_NAMES[name])}")
    if isinstance(spec.seeds, bool) or not isinstance(spec.seeds, int) or spec.seeds < 1:
        raise SweepError(f"sweep: seeds must be a positive integer count, got {spec.seeds!r}")
    if isinstance(spec.seed_base, bool) or not isinstance(spec.seed_base, int) or spec.seed_base < 0:
        raise SweepError(f"sweep: seed_base must be a non-negative integer, got {spec.seed_base!r}")
    if spec.workers is not None and (isinstance(spec.workers, bool) or not isinstance(spec.workers, int) or spec.workers < 1):
        raise SweepError(f"sweep: workers must be an integer >= 1, got {spec.workers!r}")
    if spec.engine not in ENGINES:
        raise SweepError(f"sweep: unknown engine {spec.engine!r}; choose from {list(ENGINES)}")
    if spec.cluster is not None and (not isinstance(spec.cluster, str) or not spec.cluster.strip()):
        raise SweepError(f"sweep: cluster must be a scheduler address or 'local', got {spec.cluster!r}")
    for name in SPECIAL_NAMES:
        default = getattr(spec, name)
        if default is not None and default not in SPECIAL_NAMES[name]:
            raise SweepError(f"sweep: unknown {name} {default!r}; choose from {list(SPECIAL_NAMES[name])}")


def grid_points(spec: SweepSpec, *, base: Scenario) -> list[SweepPoint]:
    """The Cartesian product of the swept values, in the order given (the last varies fastest)."""
    names = [n for n, _ in spec.params]
    points = []
    for index, combo in enumerate(itertools.product(*(list(v) for _, v in spec.params))):
        values = dict(zip(names, combo))
        overrides = {k: v for k, v in values.items() if k not in SPECIAL_NAMES}
        points.append(
            SweepPoint(
                index=index,
                values=values,
                overrides=overrides,
                strategy=values.get("strategy", spec.strategy or base.strategy),
                dissemination=values.get("dissemination", spec.dissemination or base.dissemination),
            )
        )
    return points


def validate_grid(spec: SweepSpec) -> list[tuple[SweepPoint, Scenario]]:
    """Build and validate every grid point's scenario; refuse the sweep at the first bad one.

    Raises
    ------
    SweepError
        Naming the grid point (its swept values) and, through the scenario's own
        :class:`~protocol.scenario.ScenarioError`, the file and the field; or a point
        whose mission cannot be flown (auvfleet.plan.refusals) unless ``spec.force``.
    """
    from auvfleet.plan import refusals

    _check_spec(spec)
    try:
        base = load_scenario(spec.scenario)
    except ScenarioError as exc:
        raise SweepError(f"sweep: the base scenario is invalid: {exc}") from None
    points = grid_points(spec, base=base)
    out = []
    for p in points:
        try:
            scn = load_scenario(spec.scenario, overrides=p.overrides)
        except ScenarioError as exc:
            raise SweepError(f"sweep: grid point {p.index + 1}/{len(points)} ({p.label()}) is invalid: {exc}") from None
        why = refusals(scn)
        if why and not spec.force:
            raise SweepError(
                f"sweep: grid point {p.index + 1}/{len(points)} ({p.label()}): {'; '.join(why)} (--force runs it anyway)"
            )
        if spec.engine == "batch":
            from auvfleet.batch import unsupported

            missing = unsupported(scn)
            if missing:
                raise SweepError(
                    f"sweep: grid point {p.index + 1}/{len(points)} ({p.label()}): the batch engine does not model "
                    f"{', '.join(missing)} (--engine auto runs it on the event engine)"
                )
        out.append((p, scn))
    return out


def point_engine(spec: SweepSpec, scenario: Scenario) -> str:
    """The engine that runs a grid point: "batch" or "event" (see :data:`ENGINES`)."""
    if spec.engine == "event":
        return "event"
    from auvfleet.batch import unsupported

    return "batch" if not unsupported(scenario) else "event"


# -- one mission ------------------------------------------------------------------


def mission_row(record: dict[str, Any], *, point: SweepPoint, seed: int) -> dict[str, Any]:
    """Reduce one run record (world/record.py) to its sweep.csv row.

    An agent counts as lost if it lost any round (missed its neighbours at a stop)
    or ended with status ``lost``; ``any_lost`` is 1 if at least one agent did.
    ``missed_agents``: agents that flew their schedule to the end but ended farther
    than eps from their target (status ``missed``).
    """
    agents = record["agents"]
    lost = sorted(int(i) for i, a in agents.items() if a["lost_rounds"] or a["status"] == "lost")
    finals = [a["final_error"] for a in agents.values() if a["final_error"] is not None]
    at_n = [a["error_at_tN"] for a in agents.values() if a["error_at_tN"] is not None]
    row = {k: v for k, v in point.values.items() if k not in SPECIAL_NAMES}
    row.update(
        seed=seed,
        strategy=point.strategy,
        dissemination=point.dissemination,
        n_agents=len(agents),
        lost_agents=len(lost),
        lost_ids=";".join(str(i) for i in lost),
        dead_agents=sum(1 for a in agents.values() if a["status"] == "dead"),
        missed_agents=sum(1 for a in agents.values() if a["status"] == "missed"),
        any_lost=int(bool(lost)),
        max_final_error=max(finals) if finals else None,
        mean_final_error=sum(finals) / len(finals) if finals else None,
        max_error_at_tN=max(at_n) if at_n else None,
        max_u=max((a["max_u"] for a in agents.values()), default=None),
        wall_s=record.get("wall_s"),
        error="",
        engine="event",
    )
    return row


def _error_row(point: SweepPoint, seed: int, exc: BaseException, *, engine: str = "event") -> dict[str, Any]:
    row = {k: v for k, v in point.values.items() if k not in SPECIAL_NAMES}
    row.update({k: None for k in CSV_METRICS})
    row.update(seed=seed, strategy=point.strategy, dissemination=point.dissemination,
               error=f"{type(exc).__name__}: {exc}", engine=engine)
    return row


_Task = tuple[SweepPoint, Scenario, int]
#: a unit of work: a grid point, its scenario, some of its seeds, and the engine to run them on
_Chunk = tuple[SweepPoint, Scenario, tuple[int, ...], str]


def _run_one(point: SweepPoint, scenario: Scenario, seed: int) -> dict[str, Any]:
    # One broken mission (an engine bug) must not throw away a long sweep: it becomes a row.
    try:
        record = run_inproc(scenario, seed=seed, strategy=point.strategy, dissemination=point.dissemination)
    except Exception as exc:  # noqa: BLE001 - reported in the row's error column
        return _error_row(point, seed, exc)
    return mission_row(record, point=point, seed=seed)


def _run_batch(point: SweepPoint, scenario: Scenario, seeds: tuple[int, ...]) -> list[dict[str, Any]]:
    """Rows of these seeds from the batch engine; the seeds it leaves (irregular) from the event engine."""
    from auvfleet.batch import mission_metrics, run_batch

    t0 = time.perf_counter()
    try:
        run = run_batch(scenario, seeds, strategy=point.strategy, dissemination=point.dissemination)
        metrics = mission_metrics(run)
    except Exception as exc:  # noqa: BLE001 - an engine bug: reported in the rows' error column
        return [_error_row(point, seed, exc, engine="batch") for seed in seeds]
    wall = (time.perf_counter() - t0) / max(1, len(seeds))
    rows = []
    base = {k: v for k, v in point.values.items() if k not in SPECIAL_NAMES}
    for n, seed in enumerate(seeds):
        if run.irregular[n]:
            rows.append(_run_one(point, scenario, seed))
            continue
        row = dict(base)
        row.update(seed=seed, strategy=point.strategy, dissemination=point.dissemination, **metrics[n],
                   wall_s=wall, error="", engine="batch")
        rows.append(row)
    return rows


def _run_chunk(chunk: _Chunk) -> list[tuple[int, int, dict[str, Any]]]:
    """Worker entry point: run a chunk of missions, return (point index, seed, row) each."""
    p, scn, seeds, engine = chunk
    if engine == "batch":
        return [(p.index, seed, row) for seed, row in zip(seeds, _run_batch(p, scn, seeds))]
    return [(p.index, seed, _run_one(p, scn, seed)) for seed in seeds]


def _size(chunk: _Chunk) -> int:
    return len(chunk[2])


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group; only the parent decides what to do about it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# -- outputs ------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # round-trips exactly
    return str(v)


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def _write_csv(path: Path, rows: list[dict[str, Any]], param_cols: list[str]) -> None:
    cols = [*param_cols, *CSV_METRICS]
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in cols])
    tmp.replace(path)


def _summarise(points: list[SweepPoint], by_point: dict[int, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per grid point: runs, runs losing >= 1 agent, their share and its Wilson interval."""
    out = []
    for p in points:
        runs = by_point.get(p.index, [])
        ok = [r for r in runs if not r["error"]]
        n, k = len(ok), sum(r["any_lost"] for r in ok)
        lo_hi = wilson_interval(k, n) if n else None
        out.append(
            {
                "index": p.index,
                "params": dict(p.values),
                "strategy": p.strategy,
                "dissemination": p.dissemination,
                "runs": n,
                "errors": len(runs) - n,
                "any_lost": k,
                "share": k / n if n else None,
                "ci95": list(lo_hi) if lo_hi else None,
                "mean_lost_agents": sum(r["lost_agents"] for r in ok) / n if n else None,
                "runs_with_dead": sum(1 for r in ok if r["dead_agents"]),
                "runs_with_missed": sum(1 for r in ok if r["missed_agents"]),
                "mean_max_final_error": _mean([r["max_final_error"] for r in ok]),
                "mean_max_error_at_tN": _mean([r["max_error_at_tN"] for r in ok]),
            }
        )
    return out


def _mean(xs: list[Any]) -> float | None:
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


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


def _short(dotted: str) -> str:
    inverse = {v: k for k, v in SHORT_NAMES.items()}
    return inverse.get(dotted, dotted)


# -- the driver ---------------------------------------------------------------------


def _chunks(spec: SweepSpec, validated: list[tuple[SweepPoint, Scenario]], *, workers: int) -> list[_Chunk]:
    """Seed-major chunks (an interrupted sweep has about as many runs at every point).

    A batch chunk holds many seeds of one point (the engine's cost per round is paid
    once for all of them); an event chunk a few: little queued work to drain on
    Ctrl-C, while pickling one is ~1 ms next to a ~0.1 s mission.
    """
    seeds = list(range(spec.seed_base, spec.seed_base + spec.seeds))
    engines = [point_engine(spec, scn) for _, scn in validated]
    total = len(seeds) * len(validated)
    event_size = max(1, min(4, total // (workers * 8)))
    # ~2 batch chunks per worker, each of 64..2000 seeds: a chunk's rounds cost ~10 ms
    # whatever its size, ~0.2 ms a seed on top
    block = max(64, min(2000, -(-len(seeds) // (2 * workers))))
    out: list[_Chunk] = []
    for b in range(0, len(seeds), block):
        part = tuple(seeds[b : b + block])
        for (p, scn), engine in zip(validated, engines):
            if engine == "batch":
                out.append((p, scn, part, "batch"))
            else:
                out.extend((p, scn, part[i : i + event_size], "event") for i in range(0, len(part), event_size))
    return out


def _progress(enabled: bool):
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


def run_sweep(spec: SweepSpec, *, out_dir: str | Path, progress: bool = True) -> SweepResult:
    """Run every grid point for every seed and write sweep.csv, sweep_summary.json, sweep.png.

    Parameters
    ----------
    spec : SweepSpec
        The grid, the seeds and the worker count.
    out_dir : str | Path
        Created if missing; the three files are (over)written there.
    progress : bool
        Show a progress bar (missions done / total, missions/s, ETA) on stderr.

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
    with bar:
        task_id = bar.add_task(f"sweep {scenario_name}", total=total)
        try:
            if spec.cluster is not None:
                from auvfleet.cluster import run_on_cluster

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
    _write_csv(csv_path, rows, param_cols)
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
        console.print(f"sweep failed after {len(rows)} of {total} missions; wrote them to {out}", style="red")
        raise failure
    if interrupted:
        console.print(
            f"sweep interrupted: {len(rows)} of {total} missions finished"
            + (f" ({abandoned} abandoned mid-run)" if abandoned else "")
            + f"; wrote {csv_path.name}, "
            f"{summary_path.name}, {png_path.name} to {out}",
            style="yellow",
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
    )


def _run_serial(chunks: list[_Chunk], results: list, bar, task_id) -> tuple[bool, int]:
    """Run in this process; return (interrupted, missions abandoned mid-run)."""
    for chunk in chunks:
        p, scn, seeds, engine = chunk
        try:
            if engine == "batch":
                results.extend(_run_chunk(chunk))
                bar.advance(task_id, len(seeds))
                continue
            for n, seed in enumerate(seeds):
                results.append((p.index, seed, _run_one(p, scn, seed)))
                bar.advance(task_id)
        except KeyboardInterrupt:
            return True, 1 if engine == "event" else len(seeds)  # the missions that were running are dropped
    return False, 0


def _submit(pool: ProcessPoolExecutor, chunk: _Chunk, *, workers: int) -> Future:
    """Submit a chunk; while the pool may still start a worker, with SIGINT ignored.

    A spawned worker inherits an ignored SIGINT through exec, so a Ctrl-C sent to the
    process group while it is still importing cannot kill it (which would break the
    pool); :func:`_worker_init` keeps it ignored. The parent misses a Ctrl-C only if
    one lands in those few milliseconds.
    """
    starting = len(getattr(pool, "_processes", None) or {}) < workers
    if not starting:
        return pool.submit(_run_chunk, chunk)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return pool.submit(_run_chunk, chunk)
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_pool(chunks: list[_Chunk], results: list, bar, task_id, *, workers: int, console) -> tuple[bool, int]:
    """Run in a spawn pool; return (interrupted, missions abandoned mid-run)."""
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
    # Keep two chunks per worker in flight: one running, one queued, so no worker idles
    # while the parent collects, and a Ctrl-C has little queued work to cancel.
    window = 2 * workers
    pending = iter(chunks)
    inflight: dict[Future, int] = {}  # submitted and not yet collected -> missions in it
    lost = 0
    abandon = False

    def collect(f: Future, *, draining: bool) -> None:
        nonlocal lost
        if f not in inflight:
            return
        try:
            rows = f.result()
        except (CancelledError, BrokenProcessPool):
            if not draining:
                raise
            lost += inflight.pop(f)
            return
        del inflight[f]
        results.extend(rows)
        bar.advance(task_id, len(rows))

    try:
        try:
            while True:
                while len(inflight) < window and (chunk := next(pending, None)) is not None:
                    inflight[_submit(pool, chunk, workers=workers)] = _size(chunk)
                if not inflight:
                    return False, 0
                # A timeout so that Ctrl-C is seen promptly while waiting.
                done, _ = wait(list(inflight), timeout=0.25, return_when=FIRST_COMPLETED)
                for f in done:
                    collect(f, draining=False)
        except KeyboardInterrupt:
            for f in list(inflight):
                if f.cancel():
                    del inflight[f]
            console.print(
                f"interrupted: cancelled queued missions; finishing the {sum(inflight.values())} "
                "already handed to workers (Ctrl-C again to abandon them)",
                style="yellow",
            )
            try:
                while inflight:
                    done, _ = wait(list(inflight), timeout=0.25, return_when=FIRST_COMPLETED)
                    for f in done:
                        collect(f, draining=True)
            except KeyboardInterrupt:
                abandon = True
                for f in [f for f in inflight if f.done()]:
                    collect(f, draining=True)
            return True, lost + sum(inflight.values())
    finally:
        if abandon:
            # Private, but the only handle on the workers; they are ours and mid-mission.
            procs = list((getattr(pool, "_processes", None) or {}).values())
            for proc in procs:
                proc.terminate()
            for proc in procs:
                proc.join(timeout=2.0)
        pool.shutdown(wait=not abandon, cancel_futures=True)
