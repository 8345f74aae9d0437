"""``auvfleet plan`` for a current field: the field's speeds over the mission's box and time against gamma.

The thesis's guarantee (the agents stay within eps of their waypoints, chapter 2)
assumes |w| <= gamma for every dive. Under a field that is a property of the field:
:func:`field_report` takes every grid node of the cells the mission's box and time
window touch (what the world read, world/field_io.py) and gives the speeds' maximum
and 95th percentile. Linear interpolation never exceeds its nodes' values, so the
maximum bounds |w| anywhere in the box and window; the guarantee does not hold when it
is above gamma (a dive's mean current may still be below: the report says so).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from auvfleet.protocol.scenario import Scenario

__all__ = ["field_report", "field_warnings", "engine_note"]


def field_report(scenario: Scenario, field: Any = None) -> dict[str, Any]:
    """Speeds of the scenario's current field over its mission's box and time window (m/s)."""
    from auvfleet.world.field_io import check_field, mission_box

    field = field if field is not None else check_field(scenario)
    s = field.speeds()
    finite = s[np.isfinite(s)]
    gamma = scenario.mission.gamma
    c = scenario.current
    residual = bool(any(c.mean) or any(any(r) for r in c.cov))
    out = {
        "source": field.name,
        "geographic": field.geographic,
        "box_m": list(mission_box(scenario)),
        "extent": list(field.extent()),
        "nodes": int(s.size),
        "missing": int(s.size - finite.size),
        "time_steps": 1 if field.steady else len(field.t),
        "max": float(finite.max()) if finite.size else math.nan,
        "p95": float(np.percentile(finite, 95)) if finite.size else math.nan,
        "mean": float(finite.mean()) if finite.size else math.nan,
        "share_above_gamma": float((finite > gamma).mean()) if finite.size else math.nan,
        "gamma": gamma,
        "residual": residual,
    }
    out["holds"] = bool(out["max"] <= gamma) and not residual
    return out


def field_warnings(report: dict[str, Any]) -> list[str]:
    """What plan says about the field: plainly, when |w| <= gamma does not hold."""
    r = report
    if r["max"] <= r["gamma"] and not r["residual"]:
        return []
    if r["residual"] and r["max"] <= r["gamma"]:
        return [f"the current field's speed over the mission's box and time is at most {r['max']:.3g} m/s <= gamma = "
                f"{r['gamma']:g}, but the residual (current.mean/cov) is unbounded: |w| <= gamma is not guaranteed"]
    return [
        f"the thesis's guarantee does not hold: the current field reaches |w| = {r['max']:.3g} m/s over the mission's "
        f"box and time (95th percentile {r['p95']:.3g} m/s, {100 * r['share_above_gamma']:.1f} % of the grid nodes) "
        f"> gamma = {r['gamma']:g} m/s; agents may end farther than eps from their waypoints"
    ]


def engine_note(scenario: Scenario, engine: str) -> str | None:
    """What ``sweep --engine auto`` says about a field scenario: it runs on the event engine, and why."""
    if engine != "auto" or scenario.current.model != "field":
        return None
    return ("current.model = field: the batch engine does not integrate a current field; --engine auto runs every "
            "point on the event engine (the same world as auvfleet run)")
