"""A run's journal as Foxglove's well-known messages: what the 3D, Map and Log panels draw.

:class:`Scene` reduces journal entries (world/journal.py), in order, to messages in
Foxglove's published schemas, encoded by Foxglove's own SDK (``foxglove.messages``,
protobuf; the schema of each is the SDK's ``get_schema()``). The MCAP export
(auvfleet/export.py) and the live server (auvfleet/live_foxglove.py) both send what it
returns, so a recording and a live session carry the same channels and bytes:

- ``/agent/<id>/pose``: ``foxglove.FrameTransform`` world -> ``a<id>`` at every true
  position known (a stop, a departure, a connectivity snapshot); a dive is straight
  (eq. 2.9), so the 3D panel's interpolation between two transforms is the dive;
- ``/agent/<id>/scene``: ``foxglove.SceneUpdate`` with the vehicle (its colour: diving,
  surfaced, leader, lost, dead), its waypoint and eps disc, its track so far, the radio
  links in range at the last surfacing (each edge drawn by its lower id; an agent with no
  link before and none now is sent nothing), and the
  disturbance estimate's confidence ellipse over one dive (eqs. 4.6, 4.7) by the agent
  that made it;
- ``/world/scene``: the target; a field scenario's current (``current.model = "field"``)
  as arrows on a grid over the mission's box (entity ``current-field``: omega(x, t)
  from :mod:`auvfleet.current_grid`, the world's own sampling), at t0 and again every
  dive (t_eps) of true time while the field changes in time;
- ``/agent/<id>/fix``: ``foxglove.LocationFix`` at each surfacing, only where the scenario is
  geo-referenced (a ``to_latlon`` callable, or a ``frame.origin`` in the scenario);
- ``/log``: ``foxglove.Log``, the agents' actions and the run's events.

Times: every message is stamped ``start + t`` in ns, ``start`` the scenario's start time
(``mission.start_time`` where the scenario has one) or else :data:`DEFAULT_START`.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from typing import Any, Callable, NamedTuple

from .scene_encode import _TARGET, SdkEncoder, WireEncoder, sdk_color, sdk_pose, sdk_timestamp

__all__ = ["DEFAULT_START", "FOXGLOVE_SCHEMAS", "Out", "Scene", "flat_latlon", "frame_latlon", "log_time_ns", "origin_of",
           "start_ns"]

#: the epoch of a scenario without a start time: 1 August 2009, 00:00 UTC (the thesis's month)
DEFAULT_START = datetime(2009, 8, 1, tzinfo=timezone.utc)

#: mean Earth radius (m) of the flat local frame (:func:`flat_latlon`)
EARTH_RADIUS_M = 6_371_008.8

LatLon = Callable[[float, float], "tuple[float, float]"]

# colours (r, g, b, a) as the browser view draws them
_DIVING = (0.0, 0.2, 0.4, 1.0)
_LEADER = (0.85, 0.6, 0.0, 1.0)
_LOST = (0.8, 0.4, 0.0, 1.0)
_DEAD = (0.8, 0.0, 0.0, 1.0)
_TRACK = (0.53, 0.53, 0.53, 1.0)
_LINK = (0.2, 0.4, 0.8, 1.0)
_ESTIMATE = (0.67, 0.2, 0.67, 0.35)
_FIELD = (0.35, 0.6, 0.67, 0.9)


class Out(NamedTuple):
    """One message: its topic, schema name (a key of :data:`FOXGLOVE_SCHEMAS`), encoded bytes, time in ns."""

    topic: str
    schema: str
    data: bytes
    log_time: int
    latch: str | None = None  # what a live client joining later is sent again (the last of each topic and latch)


def _schemas() -> dict[str, Any]:
    from foxglove.messages import FrameTransform, LocationFix, Log, SceneUpdate

    return {f"foxglove.{c.__name__}": c.get_schema() for c in (FrameTransform, SceneUpdate, LocationFix, Log)}


class _Lazy(dict):
    def __missing__(self, key: str) -> Any:
        self.update(_schemas())
        return dict.__getitem__(self, key)


#: the SDK's schema (name, encoding "protobuf", a FileDescriptorSet) of each message kind sent
FOXGLOVE_SCHEMAS: dict[str, Any] = _Lazy()


def log_time_ns(entry: dict[str, Any], last: int) -> int:
    """The entry's true time in ns (the time of what it tells), or ``last`` if it carries none."""
    t = entry.get("t")
    if not isinstance(t, (int, float)):
        for part in _TIMED:
            where = entry.get(part)
            if isinstance(where, dict) and isinstance(t := where.get("t"), (int, float)):
                break
        else:
            return last
    return max(0, round(t * 1e9))


#: the parts of an entry that carry its time when it has no ``t`` of its own
_TIMED = ("stop", "snapshot", "estimate", "change", "rejection")


def start_ns(scenario: Any) -> int:
    """The run's epoch in ns: ``mission.start_time`` (ISO 8601 text, a datetime, or s since 1970) or DEFAULT_START.

    ``scenario``: the journal header's scenario (a dict) or a loaded scenario object.
    ValueError naming the field if the start time is not a time.
    """
    mission = _get(scenario, "mission")
    value = _get(mission, "start_time") if mission is not None else None
    if value is None:
        return int(DEFAULT_START.timestamp()) * 1_000_000_000
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return round(value * 1e9)
    if isinstance(value, str):
        try:
            value = datetime.fromisoformat(value.replace("Z", "+00:00"))
        except ValueError:
            raise ValueError(f"mission.start_time: {value!r} is not an ISO 8601 time") from None
    if isinstance(value, datetime):
        if value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        delta = value - datetime(1970, 1, 1, tzinfo=timezone.utc)
        return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1_000
    raise ValueError(f"mission.start_time: {value!r} is not a time")


def origin_of(scenario: Any) -> tuple[float, float] | None:
    """The scenario's geographic origin (lat, lon) in degrees from ``frame.origin``, or None if it has none."""
    frame = _get(scenario, "frame")
    origin = _get(frame, "origin") if frame is not None else None
    if origin is None:
        return None
    if isinstance(origin, (list, tuple)):
        lat, lon = origin
    else:
        lat, lon = _get(origin, "lat"), _get(origin, "lon")
    return float(lat), float(lon)


def flat_latlon(origin: tuple[float, float]) -> LatLon:
    """x east, y north (m) of ``origin`` -> (lat, lon) degrees on a sphere's local tangent plane.

    lat = lat0 + y / R, lon = lon0 + x / (R cos lat0) (R = :data:`EARTH_RADIUS_M`): within
    a few metres over a mission's few km. A scenario's own projection replaces it where it has one.
    """
    lat0, lon0 = origin
    k_lat = 180.0 / (math.pi * EARTH_RADIUS_M)
    k_lon = k_lat / math.cos(math.radians(lat0))

    def to_latlon(x: float, y: float) -> tuple[float, float]:
        return lat0 + y * k_lat, lon0 + x * k_lon

    return to_latlon


def frame_latlon(scenario: Any) -> LatLon | None:
    """The scenario's (x, y) -> (lat, lon): its frame's own projection where it has one, else :func:`flat_latlon`.

    ``scenario.frame``: a loaded frame with a ``to_latlon`` method, or its dict
    (``{origin: {lat, lon}, ...}``) made one by ``auvfleet.protocol.ocean.Frame`` where
    that module is installed (a local azimuthal-equidistant projection, pyproj); without
    it (or without pyproj) the flat local frame about the same origin. None: no frame.
    """
    frame = _get(scenario, "frame")
    origin = origin_of(scenario)
    if frame is None or origin is None:
        return None
    own = getattr(frame, "to_latlon", None)
    if own is None and isinstance(frame, dict):
        try:
            from auvfleet.protocol.ocean import Frame  # type: ignore[import-not-found]

            own = Frame.model_validate({k: v for k, v in frame.items() if k in ("origin", "projection")}).to_latlon
        except (ImportError, ValueError):
            own = None
    if own is not None:
        try:
            own(0.0, 0.0)  # (pyproj may be missing: the frame says so when first used)
            return own
        except (ImportError, ValueError):
            pass
    return flat_latlon(origin)


def _get(obj: Any, name: str) -> Any:
    if obj is None:
        return None
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name, None)


class _Agent:
    __slots__ = ("id", "samples", "points", "stop", "status", "surfaced", "lost", "links", "links_sent", "estimate")

    def __init__(self, aid: int) -> None:
        self.id = aid
        self.samples: list[tuple[float, float, float]] = []  # (t, x, y) true positions known
        self.points: list[Any] = []  # the same as points of its track (the encoder's)
        self.stop: dict[str, Any] | None = None
        self.status = "alive"
        self.surfaced = False
        self.lost = False
        self.links: list[tuple[list[float], list[float]]] = []
        self.links_sent = False  # (its links entity sent once: an empty one is sent again only after links)
        self.estimate: dict[str, Any] | None = None


class Scene:
    """Journal entries in, Foxglove messages out (:meth:`feed`); no I/O.

    Parameters
    ----------
    to_latlon
        (x, y) metres -> (lat, lon) degrees; None: the header's frame (:func:`frame_latlon`)
        if it has one, else no LocationFix is sent.
    start
        The epoch (ns) of t = 0; None: :func:`start_ns` of the header's scenario.
    current
        header entry -> a grid of the scenario's current field with an ``at(t)`` method
        (:func:`auvfleet.current_grid.grid_for_header`; it reads the field file), or None
        where the scenario has no field; its ValueError is sent as a warning on ``/log``.
        None (the default): no field drawn.
    sdk
        Build the frequent messages from the SDK's objects (:class:`auvfleet.scene_encode.SdkEncoder`,
        the reference) rather than write the same bytes directly (``WireEncoder``, the default: cheaper).
    """

    def __init__(self, *, to_latlon: LatLon | None = None, start: int | None = None,
                 current: Callable[[dict[str, Any]], Any] | None = None, sdk: bool = False) -> None:
        from foxglove import messages as m

        self._m = m
        self._enc = SdkEncoder() if sdk else WireEncoder()
        self.to_latlon = to_latlon
        self.start = start
        self.agents: dict[int, _Agent] = {}
        self.leaders: set[int] = set()
        self.follows: dict[int, int | None] = {}
        self.eps = 0.0
        self.t_eps = 0.0
        self.last = 0  # the last entry's time (ns after start)
        self._header = False
        self._current = current
        self.field: Any = None  # the scenario's current field on a grid (``current(header)``)
        self._field_next = math.inf  # the true time of its next drawing
        self._timed, self._timed_ns = math.nan, 0  # (time_ns's last: nan equals nothing)

    # ---- the reducer

    def feed(self, entry: dict[str, Any]) -> list[Out]:
        """The messages one journal entry makes (in the order they are meant)."""
        kind = entry.get("kind")
        handler = getattr(self, f"_on_{kind}", None)
        if kind != "header" and not self._header:
            return []
        self.last = log_time_ns(entry, self.last)
        out = handler(entry) if handler is not None else []
        if self.last >= self._field_next * 1e9:  # (a dive's worth of true time passed: the field as it is now)
            out.append(self._field_update(self.last / 1e9))
        return out

    @property
    def header_seen(self) -> bool:
        """The header was fed (:attr:`last` is then the last entry's time)."""
        return self._header

    def time_ns(self, t: float) -> int:
        """The log time of true time ``t`` (s)."""
        if t != self._timed:  # (the last one kept: an entry's messages share their time)
            self._timed, self._timed_ns = t, (self.start or 0) + max(0, round(t * 1e9))
        return self._timed_ns

    def _agent(self, aid: int) -> _Agent:
        a = self.agents.get(aid)
        if a is None:
            a = self.agents[aid] = _Agent(aid)
        return a

    def _on_header(self, e: dict[str, Any]) -> list[Out]:
        self._header = True
        sc = e["scenario"]
        if self.start is None:
            self.start = start_ns(sc)
        if self.to_latlon is None:
            self.to_latlon = frame_latlon(sc)
        mission = sc.get("mission", {})
        self.eps = float(mission.get("epsilon", 0.0))
        self.t_eps = float(e.get("schedule", {}).get("t_eps", 0.0))
        leader0 = None
        for spec in sc.get("agents", []):
            self._agent(int(spec["id"]))
            if spec.get("role") == "leader" and leader0 is None:
                leader0 = int(spec["id"])
        if leader0 is None and self.agents:
            leader0 = min(self.agents)
        self.follows = {aid: leader0 for aid in self.agents}
        self._leaders()
        out = [self._log(0.0, "world", "Info", f"{sc.get('name')}: seed {e.get('seed')}, {e.get('strategy')}, "
                                                 f"{e.get('dissemination')}, {len(self.agents)} agents")]
        target = mission.get("target")
        if target is not None:
            m = self._m
            size = max(self.eps, 2.0)
            ent = m.SceneEntity(timestamp=self._ts(0.0), frame_id="world", id="target", texts=[
                m.TextPrimitive(pose=self._pose(target[0], target[1], size), billboard=True, font_size=14.0,
                                scale_invariant=True, color=self._color(_TARGET), text="target")],
                cylinders=[m.CylinderPrimitive(pose=self._pose(target[0], target[1], 0.0),
                                               size=m.Vector3(x=size, y=size, z=0.5), bottom_scale=1.0,
                                               top_scale=1.0, color=self._color(_TARGET))])
            out.append(Out("/world/scene", "foxglove.SceneUpdate", m.SceneUpdate(entities=[ent]).encode(),
                           self.time_ns(0.0), "target"))
        if self._current is not None:
            try:
                self.field = self._current(e)
            except ValueError as exc:
                out.append(self._log(0.0, "world", "Warning", f"the current field is not drawn: {exc}"))
            if self.field is not None:
                self._field_step = self.t_eps if self.t_eps > 0 else 10.0
                out.append(self._field_update(float(mission.get("t0", 0.0))))
        return out

    def _field_update(self, t: float) -> Out:
        """The current field at true time ``t``: an arrow at each node along omega, the fastest 0.8 of a grid step."""
        m = self._m
        g = self.field.at(t)
        ws = [(x, y, u, v) for j, y in enumerate(g["y"]) for i, x in enumerate(g["x"])
              if (u := g["u"][j][i]) is not None and (v := g["v"][j][i]) is not None]
        fastest = max((math.hypot(u, v) for _, _, u, v in ws), default=0.0)
        cell = min(g["x"][1] - g["x"][0], g["y"][1] - g["y"][0])
        k = 0.8 * cell / fastest if fastest > 0 else 0.0
        arrows = []
        for x, y, u, v in ws:
            n = math.hypot(u, v) * k
            if n <= 0:
                continue
            arrows.append(m.ArrowPrimitive(pose=self._pose(x, y, 0.0, math.atan2(v, u)), shaft_length=0.8 * n,
                                           shaft_diameter=0.02 * cell, head_length=0.2 * n, head_diameter=0.08 * cell,
                                           color=self._color(_FIELD)))
        ent = m.SceneEntity(timestamp=self._ts(t), frame_id="world", id="current-field", arrows=arrows,
                            metadata=[m.KeyValuePair(key="fastest_m_s", value=f"{fastest:.3f}"),
                                      m.KeyValuePair(key="t", value=f"{g['t']:g}"),
                                      m.KeyValuePair(key="source", value=str(g.get("source", "")))])
        self._field_next = math.inf if self.field.steady else t + self._field_step
        return Out("/world/scene", "foxglove.SceneUpdate", m.SceneUpdate(entities=[ent]).encode(), self.time_ns(t),
                   "field")

    def _on_stop(self, e: dict[str, Any]) -> list[Out]:
        a = self._agent(int(e["agent"]))
        st = e["stop"]
        t = float(st["t"])
        was_lost = a.lost
        a.stop, a.surfaced = st, True
        a.lost = bool(st.get("lost") or st.get("alone"))
        out = self._sample(a, t, st["x"])
        if self.to_latlon is not None:
            out.append(self._fix(a, t, st["x"]))
        out.append(self._vehicle_update(a, t, full=True))
        if st.get("lost") and not was_lost:
            out.append(self._log(t, f"a{a.id}", "Warning", f"a{a.id} lost (k={st.get('k')})"))
        if st.get("rejoined") or st.get("resync"):
            word = "resynced" if st.get("resync") else "rejoined"
            out.append(self._log(t, f"a{a.id}", "Info", f"a{a.id} {word} (k={st.get('k')})"))
        return out

    def _on_depart(self, e: dict[str, Any]) -> list[Out]:
        a = self._agent(int(e["agent"]))
        t = float(e["t"])
        a.surfaced = False
        out = self._sample(a, t, a.stop["x"]) if a.stop is not None else []
        out.append(self._vehicle_update(a, t))
        return out

    def _on_connectivity(self, e: dict[str, Any]) -> list[Out]:
        snap = e["snapshot"]
        t = float(snap["t"])
        pos = {int(k): v for k, v in snap.get("positions", {}).items()}
        out: list[Out] = []
        for aid, x in sorted(pos.items()):
            out.extend(self._sample(self._agent(aid), t, x))
        for a in self.agents.values():
            links = [(pos[p], pos[q]) for p, q in snap.get("edges", []) if p == a.id and p in pos and q in pos]
            if links or a.links or not a.links_sent:  # (an agent with no link before and none now: nothing to send)
                a.links, a.links_sent = links, True
                out.append(self._links_update(a, t))
        return out

    def _on_estimate(self, e: dict[str, Any]) -> list[Out]:
        est = e["estimate"]
        aid = est.get("agent")
        if aid is None:
            return []
        a = self._agent(int(aid))
        a.estimate = est
        return [self._estimate_update(a, float(est["t"]))]

    def _on_vehicle(self, e: dict[str, Any]) -> list[Out]:
        a = self._agent(int(e["agent"]))
        t = float(e["t"])
        out = []
        if "status" in e:
            a.status = str(e["status"])
            out.append(self._vehicle_update(a, t, full=True))
        said = [f"fault {e['fault'].get('kind')}" if k == "fault" and isinstance(e[k], dict) else f"{k} {e[k]}"
                for k in e if k not in ("kind", "t", "agent", "pid")]
        if said:
            level = "Error" if a.status == "dead" or "fault" in e else "Info"
            out.append(self._log(t, f"a{a.id}", level, f"a{a.id}: {', '.join(said)}"))
        return out

    def _on_leadership(self, e: dict[str, Any]) -> list[Out]:
        c = e["change"]
        t = float(c["t"])
        aid, leader = int(c["agent"]), c.get("leader")
        self.follows[aid] = None if leader is None else int(leader)
        before = set(self.leaders)
        self._leaders()
        text = (f"k={c.get('k')} a{aid}: leader dead" if leader is None else
                f"k={c.get('k')} a{aid} took over as leader" if leader == aid else f"k={c.get('k')} a{aid} follows a{leader}")
        out = [self._log(t, f"a{aid}", "Warning" if leader is None else "Info", text)]
        for changed in sorted(before ^ self.leaders):
            if changed in self.agents:
                out.append(self._vehicle_update(self.agents[changed], t))
        return out

    def _on_actions(self, e: dict[str, Any]) -> list[Out]:
        return [self._log(float(e["t"]), f"a{int(e['agent'])}", "Debug", " ".join(map(str, e.get("out", []))))]

    def _on_rejection(self, e: dict[str, Any]) -> list[Out]:
        r = e.get("rejection", {})
        t = float(r["t"]) if isinstance(r.get("t"), (int, float)) else self.last / 1e9
        return [self._log(t, "world", "Warning", f"rejected: {r}")]

    def _on_end(self, e: dict[str, Any]) -> list[Out]:
        t = float(e["t"])
        text = f"aborted: {e['aborted']}" if e.get("aborted") else "mission complete"
        return [self._log(t, "world", "Error" if e.get("aborted") else "Info", text)]

    def _leaders(self) -> None:
        self.leaders = {aid for aid, lead in self.follows.items() if lead == aid}

    # ---- the messages

    def _ts(self, t: float) -> Any:
        return sdk_timestamp(self._m, self.time_ns(t))

    def _pose(self, x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> Any:
        return sdk_pose(self._m, x, y, z, yaw)

    def _color(self, rgba: tuple[float, float, float, float]) -> Any:
        return sdk_color(self._m, rgba)

    def _sample(self, a: _Agent, t: float, x: list[float]) -> list[Out]:
        """A true position: kept for the track, and sent as the vehicle's frame (unless already known)."""
        p = (t, float(x[0]), float(x[1]))
        if a.samples and a.samples[-1] == p:
            return []
        if a.samples and a.samples[-1][0] == t:
            a.samples[-1], a.points[-1] = p, self._enc.point(p[1], p[2])
        else:
            a.samples.append(p)
            a.points.append(self._enc.point(p[1], p[2]))
        ns = self.time_ns(t)
        return [Out(f"/agent/{a.id}/pose", "foxglove.FrameTransform", self._enc.frame_transform(ns, f"a{a.id}", p[1], p[2]),
                    ns, "pose")]

    def _fix(self, a: _Agent, t: float, x: list[float]) -> Out:
        lat, lon = self.to_latlon(float(x[0]), float(x[1]))
        m = self._m
        fix = m.LocationFix(timestamp=self._ts(t), frame_id=f"a{a.id}", latitude=float(lat), longitude=float(lon),
                            altitude=0.0, position_covariance=[0.0] * 9,
                            position_covariance_type=m.LocationFixPositionCovarianceType.Unknown,
                            color=self._color(self._body_color(a)))
        return Out(f"/agent/{a.id}/fix", "foxglove.LocationFix", fix.encode(), self.time_ns(t), "fix")

    def _log(self, t: float, name: str, level: str, text: str) -> Out:
        ns = self.time_ns(t)
        return Out("/log", "foxglove.Log", self._enc.log(ns, level, text, name), ns)

    def _body_color(self, a: _Agent) -> tuple[float, float, float, float]:
        if a.status == "dead":
            return _DEAD
        if a.id in self.leaders:
            return _LEADER
        return _LOST if a.lost else _DIVING

    def _vehicle_entities(self, a: _Agent, t: float) -> list[Any]:
        size = max(self.eps * 0.6, 3.0)
        state = "dead" if a.status == "dead" else "surfaced" if a.surfaced else "diving"
        words = [f"a{a.id}", state] + (["leader"] if a.id in self.leaders and a.status != "dead" else []) + \
            (["lost"] if a.lost and a.status != "dead" else [])
        return [self._enc.vehicle(self.time_ns(t), a.id, size, self._body_color(a), words,
                                  a.surfaced and a.status != "dead")]  # (surfaced: a white ring around it)

    def _waypoint_entity(self, a: _Agent, t: float) -> Any:
        w = a.stop.get("waypoint") if a.stop else None
        if not w or a.status == "dead":
            return self._enc.empty(self.time_ns(t), "world", f"a{a.id}/waypoint")
        return self._enc.waypoint(self.time_ns(t), a.id, w, 2 * self.eps)

    def _track_entity(self, a: _Agent, t: float) -> Any:
        return self._enc.lines(self.time_ns(t), f"a{a.id}/track", "LineStrip", 1.5,
                               a.points if len(a.points) > 1 else [], _TRACK)

    def _vehicle_update(self, a: _Agent, t: float, *, full: bool = False) -> Out:
        ents = self._vehicle_entities(a, t)
        if full:
            ents += [self._waypoint_entity(a, t), self._track_entity(a, t)]
        return Out(f"/agent/{a.id}/scene", "foxglove.SceneUpdate", self._enc.update(ents), self.time_ns(t),
                   "full" if full else "vehicle")

    def _links_update(self, a: _Agent, t: float) -> Out:
        pts = [self._enc.point(p[0], p[1]) for link in a.links for p in link]
        ent = self._enc.lines(self.time_ns(t), f"a{a.id}/links", "LineList", 1.0, pts, _LINK)
        return Out(f"/agent/{a.id}/scene", "foxglove.SceneUpdate", self._enc.update([ent]), self.time_ns(t), "links")

    def _estimate_update(self, a: _Agent, t: float) -> Out:
        """The estimate N(mu, Sigma) (eqs. 4.6, 4.7) as the drift over one dive: centre x + mu t_eps, semi-axes gamma sqrt(l_i) t_eps."""
        m = self._m
        est = a.estimate
        at = a.samples[-1][1:] if a.samples else None
        cyl = []
        if est is not None and at is not None and self.t_eps > 0:
            (sa, sb), (_, sc) = est["sigma"]
            h, r = (sa + sc) / 2, math.sqrt(((sa - sc) / 2) ** 2 + sb * sb)
            l1, l2 = max(h + r, 0.0), max(h - r, 0.0)
            ang = 0.5 * math.atan2(2 * sb, sa - sc)
            g = est.get("gamma") or 1.0
            cx, cy = at[0] + est["mu"][0] * self.t_eps, at[1] + est["mu"][1] * self.t_eps
            cyl = [m.CylinderPrimitive(pose=self._pose(cx, cy, 0.0, ang),
                                       size=m.Vector3(x=2 * g * math.sqrt(l1) * self.t_eps,
                                                      y=2 * g * math.sqrt(l2) * self.t_eps, z=0.05),
                                       bottom_scale=1.0, top_scale=1.0, color=self._color(_ESTIMATE))]
        ent = m.SceneEntity(timestamp=self._ts(t), frame_id="world", id=f"a{a.id}/estimate", cylinders=cyl)
        return Out(f"/agent/{a.id}/scene", "foxglove.SceneUpdate", m.SceneUpdate(entities=[ent]).encode(),
                   self.time_ns(t), "estimate")
