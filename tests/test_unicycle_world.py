"""The unicycle model as a world-side option: same agent, same stops within the limits."""

from __future__ import annotations

import numpy as np

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario

from .conftest import EXAMPLES

#: stated tolerance: within the limits the controlled point obeys x' = u + w exactly,
#: so the stops match the integrator's up to floating-point rounding
TOL = 1e-9


def _stops(rec):
    return [np.array(s["x"]) for s in rec["agents"]["1"]["stops"]]


def test_within_limits_stops_match_the_integrator():
    uni = run_inproc(load_scenario(EXAMPLES / "example1-unicycle.toml"))
    integ = run_inproc(load_scenario(EXAMPLES / "example1.toml"))
    assert uni["mission"]["vehicle"] == "unicycle"
    a, b = _stops(uni), _stops(integ)
    assert len(a) == len(b) == 19
    assert max(np.linalg.norm(x - y) for x, y in zip(a, b)) < TOL
    assert uni["agents"]["1"]["saturations"] == 0
    assert all(s["unicycle"]["steps"] > 0 for s in uni["agents"]["1"]["stops"][1:])


def test_saturation_is_recorded_and_changes_the_stops():
    tight = run_inproc(load_scenario(EXAMPLES / "example1-unicycle.toml",
                                     overrides={"vehicle.u2_max": 0.02, "vehicle.heading": 3.0}))
    integ = run_inproc(load_scenario(EXAMPLES / "example1.toml"))
    stops = tight["agents"]["1"]["stops"][1:]
    assert tight["agents"]["1"]["saturations"] == sum(
        s["unicycle"]["saturated_u1"] + s["unicycle"]["saturated_u2"] for s in stops) > 0
    assert all(s["unicycle"]["max_abs_u2"] <= 0.02 + 1e-12 for s in stops)
    d = max(np.linalg.norm(x - y) for x, y in zip(_stops(tight), _stops(integ)))
    assert d > 1.0
