"""The bench's sea (world/hil/sea.py) moves a dive as the world core does, and keeps the sky and the air.

A fleet on the bench (auvfleet.hil.run_hil_fleet, tests/hardware/fleet_bench.py) is not
stepped by the world core, so its physics must be the world's own: world/physics.py is
the code both run. Each check here holds the sea's dive against the world core's record
of the same dive (run_inproc: same scenario, seed, velocity and length), for the
integrator (eq. 2.5), the unicycle (eqs. 1.14-1.19) and an agent's own current.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from auvfleet.engine import run_inproc
from auvfleet.hil import hil_refusal
from auvfleet.protocol.scenario import load_scenario
from auvfleet.shipped import resolve
from auvfleet.world.hil.sea import Sea


def _fly_like_the_world(scn, agent: int, rec) -> list[tuple[list[float], list[float]]]:
    """Every dive of ``agent`` in the world's record, flown again on the sea: (sea's end, world's end)."""
    stops = rec["agents"][str(agent)]["stops"]
    sea = Sea(scn, seed=1, acquire_s=0.0)
    out = []
    for a, b in zip(stops, stops[1:]):
        u = b["u_applied"]  # (the velocity the world applied to the dive that ended at b)
        sea.update(agent, submerged=True, velocity=(u[1], u[0]), now=a["t_depart"], t=a["t_depart"])
        sea.update(agent, submerged=False, velocity=(0.0, 0.0), now=b["t"], t=b["t"])
        out.append((list(sea.position(agent, b["t"])), b["x"]))
    return out


#: the unicycle turning slowly from a heading away from its target: its turn rate saturates, and its dives
#: end up to 72 m from where the integrator (eq. 2.5) would put them
SLOW_TURN = {"vehicle.u2_max": 0.1, "vehicle.heading": 3.0}


@pytest.mark.parametrize("name,agent,over", [("example3", 1, {}), ("example3", 5, {}),
                                             ("example1-unicycle", 1, SLOW_TURN)])
def test_the_sea_ends_every_dive_where_the_world_core_does(name, agent, over):
    scn = load_scenario(resolve(name)).with_overrides(over)
    rec = run_inproc(scn, seed=1)
    pairs = _fly_like_the_world(scn, agent, rec)
    assert len(pairs) >= 10
    for sea_x, world_x in pairs:
        assert sea_x == pytest.approx(world_x, abs=1e-9)


def test_an_agent_with_its_own_current_moves_with_it():
    data = load_scenario(resolve("example3")).model_dump()
    data["agents"][1]["current"] = {"model": "constant", "mean": [0.0, -3.0]}  # agent 2's own
    from auvfleet.protocol.scenario import Scenario

    scn = Scenario.model_validate(data)
    rec = run_inproc(scn, seed=1)
    pairs = _fly_like_the_world(scn, 2, rec)
    for sea_x, world_x in pairs:
        assert sea_x == pytest.approx(world_x, abs=1e-9)
    sea = Sea(scn, seed=1)
    assert list(sea.physics.current(2, 1)) == [0.0, -3.0]
    assert list(sea.physics.current(1, 1)) != [0.0, -3.0]


def test_a_command_beyond_u_max_is_cut_as_the_world_cuts_it():
    scn = load_scenario(resolve("example3"))
    sea = Sea(scn, seed=1)
    sea.update(1, submerged=True, velocity=(0.0, 30.0), now=0.0, t=0.0)  # 30 m/s east, u_max 15
    sea.update(1, submerged=False, velocity=(0.0, 0.0), now=2.0, t=2.0)
    w = sea.physics.current(1, 1)
    assert sea.position(1, 2.0) == pytest.approx((2.0 * (15.0 + w[0]), 2.0 * w[1]), abs=1e-12)


def test_the_gps_fixes_only_acquire_s_after_surfacing_and_the_antenna_stays_up_into_a_dive():
    scn = load_scenario(resolve("example3"))
    sea = Sea(scn, seed=1, acquire_s=0.4, antenna_s=0.5)
    assert sea.sees_sky(1, 0.0) and sea.antenna_up(1, 0.0)  # at the start: surfaced long ago
    sea.update(1, submerged=True, velocity=(0.0, 5.0), now=1.0, t=1.0)
    assert not sea.sees_sky(1, 1.0)
    assert sea.antenna_up(1, 1.49) and not sea.antenna_up(1, 1.5)
    sea.update(1, submerged=False, velocity=(0.0, 0.0), now=5.0, t=5.0)
    assert sea.antenna_up(1, 5.0) and not sea.sees_sky(1, 5.39) and sea.sees_sky(1, 5.4)
    assert sea.surfacings[1][0][0] == 5.0


def test_the_air_passes_frames_within_range_between_antennas_that_are_up():
    scn = load_scenario(resolve("example3"))  # range 90 m; a1 at (0, 0), a2 (-50, 50), a4 (-100, 100)
    sea = Sea(scn, seed=1)
    assert sorted(sea.air(1, b"f", 0.0)) == [2, 3]  # a4 and a5 are 141 m away
    sea.update(2, submerged=True, velocity=(0.0, 0.0), now=0.0, t=0.0)
    assert sorted(sea.air(1, b"f", 0.6)) == [3]  # a2's antenna went under 0.5 s into its dive
    assert sea.unheard[2] == 1 and sea.sent[1] == 2
    assert sea.air(2, b"f", 0.6) == [] and sea.sent[2] == 0  # nor does it send


def test_hil_refuses_what_the_sea_does_not_play():
    scn = load_scenario(resolve("example3"))
    assert hil_refusal(scn, 3) is None
    noisy = scn.with_overrides({"gps.noise_std": 1.0})
    assert "gps.noise_std" in hil_refusal(noisy, 3)
    lossy = scn.with_overrides({"radio.loss": 0.1})
    assert "radio.loss" in hil_refusal(lossy, 3)
    assert math.isfinite(np.hypot(*Sea(scn, seed=1).physics.current(3, 1)))
