"""Hardware in the loop: the world core's steps for one agent played on that vehicle's devices (docs/at-sea.md).

The world core (world/core.py, unchanged) steps agent N as it steps every agent; the
bridge answers in its place, from what the agent's hardware shell does with the devices
the world plays (:class:`~.devices.VehicleDevices`):

- ``Start`` / ``Fix``: the vehicle is surfaced at the world's true position x. GPS
  sentences of x flow once the vehicle is up (after a dive: once the agent commands the
  climb, ``SET_POSITION_TARGET_LOCAL_NED`` with vz < 0), none while it is submerged.
- the answer: once the agent has left the stop (its record says ``depart``) or finished
  there (``finish``), the bridge acks with the agent's ``StopRecord`` and ``EstimateRecord``
  s and ``Finish`` as its own record (``record.jsonl``) has them, and a ``Dive`` whose
  velocity is the one the autopilot was sent over MAVLink (vx north, vy east), lasting as
  long as the real dive will: from the agent's departure to its ``until`` on its own
  clock (it left a little after the stop's instant: the fix's way through the
  telemetry and the GPS). The world's stop instants for this vehicle therefore fall
  behind the vehicle's clock by the sum of these departure latencies (listed in the
  record's ``hil.departure_latency_s``); its positions do not drift (docs/at-sea.md).
- a dive the autopilot refused (the vehicle's record says ``dive_failed`` after its retries):
  the vehicle stayed surfaced; the world core knows no surface drift of its own, so the
  bridge acks a Dive of u = 0 until the same end (the vehicle drifts with the dive's current,
  as a surfaced vehicle drifts), at once, and lists it in ``hil.dives_failed``: no wait
  for a dive that will not come.

So the world's physics (eq. 2.5, its currents, its record) drive the vehicle's sensors,
and what the agent decides reaches the world only through its devices and its own
record. A lone agent (one vehicle in the scenario) only: radio traffic between a real-time
vehicle and simulated ones is not played (docs/at-sea.md says why).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from auvfleet.protocol.codec import decode_step, encode
from auvfleet.protocol.messages import Ack, Dive, EstimateRecord, Finish, StopRecord

from .devices import VehicleDevices

__all__ = ["HilBridge", "HilError"]


class HilError(RuntimeError):
    """The agent on the bench did not answer (or died): the message says at which step and why."""


@dataclass
class HilBridge:
    """Answers the world core's steps for agent ``agent_id`` from its devices and its record."""

    devices: VehicleDevices
    agent_id: int
    record_dir: Path
    alive: Callable[[], bool] = lambda: True
    pid: int | None = None  # the agent process's, for the record
    timeout: float = 30.0  # real seconds an answer may take
    poll: float = 0.005
    x: tuple[float, float] | None = None  # the vehicle's true position while surfaced
    up: bool = False
    acks: int = 0
    latencies: list[float] = field(default_factory=list)  # per stop: its departure - its instant, on the agent's clock
    dives_failed: list[dict[str, Any]] = field(default_factory=list)  # the vehicle's dive_failed records
    _instant: float | None = None  # the stop's instant on the agent's clock: t0, then each dive's until
    _lines: list[dict[str, Any]] = field(default_factory=list)
    _pos: int = 0
    _t0_real: float | None = None

    def _read_record(self) -> None:
        path = self.record_dir / "record.jsonl"
        if not path.exists():
            return
        with path.open("rb") as fh:
            fh.seek(self._pos)
            data = fh.read()
        end = data.rfind(b"\n")
        if end < 0:
            return
        self._pos += end + 1
        self._lines += [json.loads(s) for s in data[: end + 1].splitlines() if s.strip()]

    def pump(self) -> None:
        """Serve the devices once (the vehicle at its true position when surfaced)."""
        now = time.monotonic()
        if self._t0_real is None:
            self._t0_real = now
        ap = self.devices.autopilot
        if not self.up and ap.velocity[2] < 0:
            self.up = True  # the agent commanded the climb: the world's surfacing is its surfacing
        self.devices.pump(now=now - self._t0_real, wall=time.time(), x=self.x or (0.0, 0.0))

    def answer(self, data: bytes) -> bytes:
        """The encoded Ack to the encoded Step ``data`` (blocks, serving the devices, until the agent acted)."""
        step = decode_step(data)
        t_now: float | None = None
        for ev in step.events:
            if ev.type in ("start", "fix", "resync"):
                self.x = (float(ev.x[0]), float(ev.x[1]))
                t_now = ev.t
                self.up = ev.type != "fix"  # at the start it is up; after a dive, once it climbs
        if t_now is None:  # (a lone agent gets no frames; its timers are its own; a shutdown needs nothing)
            return encode(Ack(step=step.step, agent=self.agent_id, actions=[], pid=self.pid))
        end = time.monotonic() + self.timeout
        taken: list[dict[str, Any]] = []
        while True:
            self.pump()
            self._read_record()
            while self._lines:
                line = self._lines.pop(0)
                taken.append(line)
            done = next((r for r in taken if r["kind"] in ("depart", "finish")), None)
            failed = done is not None and any(r["kind"] == "dive_failed" and r["k"] == done["k"] for r in taken)
            if done is not None and (done["kind"] == "finish" or self.devices.autopilot.submerged or failed):
                break
            if not self.alive():
                raise HilError(f"agent {self.agent_id} exited before answering step {step.step}")
            if time.monotonic() > end:
                raise HilError(f"agent {self.agent_id} did not leave its stop within {self.timeout:.0f} s "
                               f"(step {step.step}; its record says {[r['kind'] for r in taken]})")
            time.sleep(self.poll)
        actions: list = []
        for r in taken:
            if r["kind"] == "stop":
                fields = {k: r[k] for k in ("k", "t", "x", "waypoint", "drift", "u", "u_requested", "clipped", "lost",
                                            "rejoined", "alone")}
                actions.append(StopRecord(**fields, resync=bool(r.get("resync", False))))
            elif r["kind"] == "depart":
                vn, ve, _ = (0.0, 0.0, 0.0) if failed else self.devices.autopilot.velocity
                length = float(r["until"]) - float(r["t_local"])
                instant = t_now if self._instant is None else self._instant
                self.latencies.append(float(r["t_local"]) - instant)
                self._instant = float(r["until"])
                actions.append(Dive(u=(ve, vn), until=t_now + length))
            elif r["kind"] == "estimate":
                actions.append(EstimateRecord(k=r["k"], n=r["n"], mu=tuple(r["mu"]), sigma=tuple(map(tuple, r["sigma"])),
                                              gamma=r["gamma"], replanned=r["replanned"]))
            elif r["kind"] == "finish":
                actions.append(Finish(status=r["status"]))
            elif r["kind"] == "dive_failed":
                self.dives_failed.append({k: r[k] for k in ("k", "t_local", "why", "tries")})
        # the core's order: the stop, the dive, then the estimate (docs/protocol.md); finish as it came
        order = {"stop": 0, "dive": 1, "finish": 1, "estimate": 2}
        actions.sort(key=lambda a: order[a.type])
        self.acks += 1
        return encode(Ack(step=step.step, agent=self.agent_id, actions=actions, pid=self.pid))
