"""One mission's row of ``sweep.csv`` (from its run record, or from the error that ended it), and the file."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from .grid import SPECIAL_NAMES, SweepPoint, _fmt

__all__ = ["CSV_METRICS", "RADIO_METRICS", "mission_row"]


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
    "lost_rounds",
    "max_final_error",
    "mean_final_error",
    "max_error_at_tN",
    "max_u",
    "wall_s",
    "error",
    "engine",
)

#: the radio's counts of a mission (its record's ``radio``), after CSV_METRICS, in a sweep with a fading
#: radio (``radio.model`` other than disc: such points run on the event engine; empty for a batch row)
RADIO_METRICS: tuple[str, ...] = ("frames_tx", "frames_rx", "dropped_range", "dropped_fading")


def mission_row(record: dict[str, Any], *, point: SweepPoint, seed: int) -> dict[str, Any]:
    """Reduce one run record (world/record.py) to its sweep.csv row.

    An agent counts as lost if it lost any round (missed its neighbours at a stop)
    or ended with status ``lost``; ``any_lost`` is 1 if at least one agent did.
    ``missed_agents``: agents that flew their schedule to the end but ended farther
    than eps from their target (status ``missed``). ``lost_rounds``: the rounds lost,
    summed over the agents. With a fading radio the row also has :data:`RADIO_METRICS`.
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
        lost_rounds=sum(len(a["lost_rounds"]) for a in agents.values()),
        max_final_error=max(finals) if finals else None,
        mean_final_error=sum(finals) / len(finals) if finals else None,
        max_error_at_tN=max(at_n) if at_n else None,
        max_u=max((a["max_u"] for a in agents.values()), default=None),
        wall_s=record.get("wall_s"),
        error="",
        engine="event",
    )
    radio = record.get("radio", {})
    if "dropped_fading" in radio:
        row.update({k: radio[k] for k in RADIO_METRICS})
    return row


def _error_row(point: SweepPoint, seed: int, exc: BaseException, *, engine: str = "event") -> dict[str, Any]:
    row = {k: v for k, v in point.values.items() if k not in SPECIAL_NAMES}
    row.update({k: None for k in CSV_METRICS})
    row.update(seed=seed, strategy=point.strategy, dissemination=point.dissemination,
               error=f"{type(exc).__name__}: {exc}", engine=engine)
    return row


def _write_csv(path: Path, rows: list[dict[str, Any]], param_cols: list[str], *, radio: bool = False) -> None:
    cols = [*param_cols, *CSV_METRICS, *(RADIO_METRICS if radio else ())]
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in cols])
    tmp.replace(path)
