"""What a sweep sweeps: the spec, its grid points and their validated scenarios, and which engine runs each."""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from auvfleet.protocol.scenario import DISSEMINATIONS, SHORT_NAMES, STRATEGIES, Scenario, ScenarioError, load_scenario

__all__ = ["SweepError", "ENGINES", "SHORT_NAMES", "SPECIAL_NAMES", "SweepSpec", "SweepPoint", "grid_points", "validate_grid", "point_engine"]


class SweepError(ValueError):
    """A sweep that cannot run: a malformed spec or a grid point whose scenario is invalid."""


#: parameters passed to run_inproc instead of the scenario, with their allowed values
SPECIAL_NAMES: dict[str, tuple[str, ...]] = {"strategy": STRATEGIES, "dissemination": DISSEMINATIONS}


#: ``SweepSpec.engine`` values: per grid point the batch engine where it models the
#: scenario ("auto"), always ("batch": a point it cannot run refuses the sweep), never ("event")
ENGINES: tuple[str, ...] = ("auto", "batch", "event")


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
        if scn.current.model == "field":  # its file read and checked for this point (world/field_io.py)
            from auvfleet.world.field_io import check_field

            try:
                check_field(scn)
            except ValueError as exc:
                raise SweepError(f"sweep: grid point {p.index + 1}/{len(points)} ({p.label()}): {exc}") from None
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


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # round-trips exactly
    return str(v)


def _short(dotted: str) -> str:
    inverse = {v: k for k, v in SHORT_NAMES.items()}
    return inverse.get(dotted, dotted)
