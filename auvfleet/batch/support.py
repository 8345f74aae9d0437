"""Which scenarios the batch engine runs: the features it vectorises, and why not otherwise.

The batch engine (:mod:`auvfleet.batch.engine`) assumes synchronous rounds: every
running agent surfaces at the same true instant t_k (eq. 2.23) and hears all radio
of that instant at once. That holds for integrator dynamics (eq. 2.5), perfect
clocks (section 2.4 with offset = skew = tau = 0), exact GPS fixes, a disc radio with no
loss, latency, bitrate, frame limit, rate limit or outage, no hold at the surface,
no leadership succession, and adaptive gamma only for a lone vehicle (its
estimate must be folded in the leader's order of arrival). Anything else runs on the event engine
(:func:`auvfleet.engine.run_inproc`); :func:`unsupported` says why.
"""

from __future__ import annotations

from auvfleet.protocol.scenario import Scenario

from auvfleet.mission.schedule import waypoint_schedule

__all__ = ["unsupported", "MIN_WINDOW"]

#: shortest listen window the batch engine takes (the world treats a timer this close
#: to now as an end-of-instant timer)
MIN_WINDOW = 1e-6


def unsupported(scenario: Scenario) -> list[str]:
    """The features of ``scenario`` the batch engine does not model (empty: it runs it)."""
    why: list[str] = []
    if scenario.vehicle.model != "integrator":
        why.append(f"vehicle.model = {scenario.vehicle.model}")
    for a in scenario.agents:
        c = a.clock
        if c.offset or c.skew or c.tau or c.tau_std:
            why.append(f"agent {a.id} clock drift")
            break
    if scenario.gps.noise_std > 0:
        why.append("gps.noise_std > 0")
    r = scenario.radio
    for name in ("loss", "latency", "bitrate", "max_frame_bytes", "min_interval"):
        if getattr(r, name):
            why.append(f"radio.{name} = {getattr(r, name)}")
    if r.outages:
        why.append("radio.outages")
    if r.model != "disc":
        # each delivery is drawn per (frame, receiver) keyed by the sender's tx index
        # (world/relay.py): the batch engine has rounds, not frames, so it cannot make the same draws
        why.append(f"radio.model = {r.model}")
    if scenario.comms.hold > 0:
        why.append(f"comms.hold = {scenario.comms.hold}")
    m = scenario.mission
    t_eps = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma).t_eps
    lw = scenario.comms.listen_window
    if not MIN_WINDOW < lw < t_eps - MIN_WINDOW:
        why.append(f"comms.listen_window = {lw} (the batch engine needs 0 < window < t_eps = {t_eps:g} s)")
    if scenario.estimation.adaptive and len(scenario.agents) > 1:
        # gamma^k (eq. 4.13) of an estimate folded in the leader's order of arrival:
        # another order changes it by a rounding, and the schedule (eq. 2.21's floor) with it
        why.append("estimation.adaptive with more than one agent")
    if scenario.leadership is not None:
        why.append("[leadership] succession")
    if scenario.current.model == "field":  # a dive's drift is integrated through the field (world/ocean.py)
        why.append("current.model = field")
    return why
