"""The world is the vehicle: it applies the vehicle's limits to whatever dive command it is sent.

A buggy or forged ack (written here by hand, as an agent would send it) cannot move a
vehicle faster than u_max (eq. 2.9), nor make it dive into the past or past the run's
end. The agents' own dives are never changed (tests/test_processes.py and the record
comparisons: every example's record is unchanged, ``u_applied == u`` at every stop).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.codec import decode_step, encode
from auvfleet.protocol.messages import Ack, Dive
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.core import WorldCore
from auvfleet.world.record import build_record

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _start(name: str = "example3.toml") -> tuple[WorldCore, dict[int, tuple[int, float]]]:
    w = WorldCore(load_scenario(EXAMPLES / name))
    out = w.start()
    return w, {i: (decode_step(d).step, decode_step(d).events[0].t) for i, d in out}


def _ack(w: WorldCore, steps: dict[int, tuple[int, float]], actions: dict[int, list]) -> None:
    for i, (step, _) in steps.items():
        w.on_ack(i, encode(Ack(step=step, agent=i, actions=actions.get(i, []))))


def _surfaced(w: WorldCore, agent: int) -> None:
    """Advance (answering every step with nothing) until ``agent`` is back at the surface."""
    for _ in range(50):
        out = w.advance()
        _ack(w, {i: (decode_step(d).step, 0.0) for i, d in out}, {})
        if w.vehicles[agent].surfaced and w.vehicles[agent].dives:
            return
    raise AssertionError(f"agent {agent} never surfaced")


def test_a_forged_dive_at_four_times_u_max_is_saturated_by_the_world() -> None:
    w, steps = _start()
    u_max = w.scn.mission.u_max
    t_eps = w.schedule.t_eps
    v = w.vehicles[2]
    x0 = v.x.copy()
    _ack(w, steps, {2: [Dive(u=(4 * u_max, 0.0), until=steps[2][1] + t_eps)]})
    _surfaced(w, 2)
    duration = v.dive_end - v.dive_t0
    assert duration == pytest.approx(t_eps)
    w_true = v.last_w
    moved = float(np.hypot(*(v.x - x0)))
    # at most u_max for the dive's length, plus what the current carried it
    assert moved <= u_max * duration + float(np.hypot(*w_true)) * duration + 1e-9, moved
    np.testing.assert_allclose(v.x, x0 + (np.array([u_max, 0.0]) + w_true) * duration, rtol=0, atol=1e-9)
    a = build_record(w)["agents"]["2"]
    assert a["world_saturated"] == 1
    assert a["world_saturations"] == [{"t": 0.0, "u_requested": [4 * u_max, 0.0], "u_applied": [u_max, 0.0]}]
    assert v.max_u == pytest.approx(u_max)  # the world's own account of the speed it applied
    assert a["refused_dives"] == 0
    # the other agents sent no dive at all: nothing saturated, nothing refused
    assert all(w.vehicles[i].world_saturated == 0 for i in (1, 3, 4, 5))


def test_a_forged_dive_is_saturated_in_its_direction() -> None:
    w, steps = _start()
    u_max = w.scn.mission.u_max
    _ack(w, steps, {3: [Dive(u=(-30.0, 40.0), until=steps[3][1] + 2.0)]})
    sat = w.vehicles[3].world_saturations[0]
    np.testing.assert_allclose(sat["u_applied"], [-0.6 * u_max, 0.8 * u_max], rtol=0, atol=1e-12)
    assert math.hypot(*sat["u_applied"]) == pytest.approx(u_max)


@pytest.mark.parametrize(("when", "why"), [(-1.0, "not after now"), (0.0, "not after now"), (1e6, "past the run's end")])
def test_a_dive_into_the_past_or_beyond_the_mission_is_refused_and_counted(when: float, why: str) -> None:
    w, steps = _start()
    x0 = w.vehicles[4].x.copy()
    _ack(w, steps, {4: [Dive(u=(1.0, 0.0), until=steps[4][1] + when)]})
    v = w.vehicles[4]
    assert v.refused_dives == 1 and v.dives == 0
    assert v.surfaced and not v.departing
    np.testing.assert_array_equal(v.x, x0)
    assert w.rejected_world == 1 and why in w.rejections[0]["why"] and "agent 4" in w.rejections[0]["why"]
    assert build_record(w)["agents"]["4"]["refused_dives"] == 1


def test_a_dive_that_ends_within_the_run_is_flown() -> None:
    """Control for the refusals above: the same dive, to a time the run reaches, is taken."""
    w, steps = _start()
    _ack(w, steps, {4: [Dive(u=(1.0, 0.0), until=steps[4][1] + w.t_end - 1.0)]})
    v = w.vehicles[4]
    assert v.refused_dives == 0 and v.dives == 1 and v.departing


@pytest.mark.parametrize("name", ["example1.toml", "example3.toml", "example1-unicycle.toml"])
def test_the_agents_own_dives_are_applied_unchanged(name: str) -> None:
    rec = run_inproc(load_scenario(EXAMPLES / name))
    for a in rec["agents"].values():
        assert a["world_saturated"] == 0 and a["refused_dives"] == 0 and a["world_saturations"] == []
        dived = [s for s in a["stops"] if s["k"] > 0]
        assert dived and all(s["u_applied"] == s["u"] for s in dived)
    assert rec["rejected_inputs"] == 0


def test_over_zenoh_a_forged_agent_cannot_outrun_u_max(tmp_path: Path) -> None:
    """The world process, run by the launcher, gets its agent's acks from a hand-written
    agent on the bus (this test): a dive at 4 x u_max is flown at u_max."""
    import json
    import threading
    import time

    from auvfleet.launcher import LaunchOptions, launch
    from auvfleet.protocol import keys
    from auvfleet.protocol.messages import Finish, Shutdown, StopRecord
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import make_config

    from .conftest import pid_alive

    path = EXAMPLES / "example1.toml"
    scn = load_scenario(path)
    u_max, t_eps = scn.mission.u_max, WorldCore(scn).schedule.t_eps
    result: dict = {}
    opts = LaunchOptions(scenario_path=path, out_dir=tmp_path, external=[1], external_timeout=30.0)
    runner = threading.Thread(target=lambda: result.update(rec=launch(scn, opts, say=lambda s: None)), daemon=True)
    runner.start()
    deadline = time.monotonic() + 30
    while not (tmp_path / "run.json").exists():
        assert time.monotonic() < deadline, "the launcher did not start the world"
        time.sleep(0.05)
    info = json.loads((tmp_path / "run.json").read_text())
    fleet = info["fleet"]
    with Bus(make_config(mode="client", connect=[info["endpoint"]])) as bus:
        bus.subscribe(keys.step_key(fleet, 1), "step")
        bus.declare_token(keys.agent_token(fleet, 1))
        k = 0
        while time.monotonic() < deadline + 30:
            item = bus.inbox.get(timeout=1.0)
            if item is None or item.tag != "step":
                continue
            step = decode_step(item.payload)
            ev = step.events[0]
            if isinstance(ev, Shutdown):
                break
            actions: list = [StopRecord(k=k, t=ev.t, x=ev.x)]
            if k == 0:  # the forged dive
                actions.append(Dive(u=(4 * u_max, 0.0), until=ev.t + t_eps))
            else:  # surfaced after it: done
                actions.append(Finish(status="arrived"))
            k += 1
            bus.publish(keys.ack_key(fleet, 1), encode(Ack(step=step.step, agent=1, actions=actions)))
    runner.join(timeout=30)
    assert not runner.is_alive()
    rec = result["rec"]
    a = rec["agents"]["1"]
    assert a["world_saturated"] == 1
    assert a["world_saturations"][0]["u_requested"] == [4 * u_max, 0.0]
    assert a["world_saturations"][0]["u_applied"] == [u_max, 0.0]
    s0, s1 = a["stops"][0], a["stops"][1]
    assert s1["u_applied"] == [u_max, 0.0]
    moved = math.hypot(s1["x"][0] - s0["x"][0], s1["x"][1] - s0["x"][1])
    assert moved <= (u_max + math.hypot(*s1["current"])) * t_eps + 1e-9, moved
    for p in rec["processes"].values():
        assert not pid_alive(p["pid"])
