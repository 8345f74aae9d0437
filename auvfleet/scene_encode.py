"""The Foxglove messages a scene sends most, encoded: by the SDK (the reference) or written directly (the same bytes).

:class:`auvfleet.scene.Scene` sends, for every stop and departure of every vehicle, a
``foxglove.FrameTransform`` and a ``foxglove.SceneUpdate`` (the vehicle, its waypoint
and eps disc, its track), a ``foxglove.Log`` for every action, and the radio links of
every connectivity snapshot. Built from the SDK's objects (:class:`SdkEncoder`: a
Python object for every vector, pose and colour, then protobuf) that costs about 30 ms
of CPU over example 3's 598 journal lines; a live server spends it while the fleet
runs (bench/bench_view.py). :class:`WireEncoder` writes the same protobuf bytes
itself: the parts that never change (a vehicle's body in each of its states, the
colours, the empty entities) are encoded once by the SDK and kept; what changes (times,
positions, track points) is written in protobuf's wire format, fields in number order
and zero scalars left out, as the SDK's encoder (prost) writes them.

Both take and return the same things, so the scene's logic is written once; the tests
(tests/test_scene_encode.py) feed the same journals to both and compare every message
byte for byte. Field numbers are those of Foxglove's published schemas (``foxglove/*.proto``,
the SDK's ``get_schema()``).
"""

from __future__ import annotations

import math
import struct
from typing import Any, Sequence

__all__ = ["LEVELS", "LINE_TYPES", "SdkEncoder", "WireEncoder"]

#: foxglove.Log.Level by name (the SDK's LogLevel)
LEVELS = {"Unknown": 0, "Debug": 1, "Info": 2, "Warning": 3, "Error": 4, "Fatal": 5}

#: foxglove.LinePrimitive.Type by name
LINE_TYPES = {"LineStrip": 0, "LineLoop": 1, "LineList": 2}


def sdk_timestamp(m: Any, ns: int) -> Any:
    """``foxglove.Timestamp`` of ``ns`` after the epoch, as the SDK's object (``m``: ``foxglove.messages``)."""
    return m.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def sdk_pose(m: Any, x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> Any:
    """``foxglove.Pose`` at (x, y, z), turned ``yaw`` (rad) about z, as the SDK's object."""
    return m.Pose(position=m.Vector3(x=float(x), y=float(y), z=float(z)),
                  orientation=m.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def sdk_color(m: Any, rgba: Sequence[float]) -> Any:
    """``foxglove.Color`` (r, g, b, a in [0, 1]) as the SDK's object."""
    r, g, b, a = rgba
    return m.Color(r=r, g=g, b=b, a=a)


class SdkEncoder:
    """The reference: every message built from the Foxglove SDK's objects (``foxglove.messages``) and encoded by it."""

    def __init__(self) -> None:
        from foxglove import messages as m

        self._m = m

    def _ts(self, ns: int | None) -> Any:
        return None if ns is None else sdk_timestamp(self._m, ns)

    def _pose(self, x: float, y: float, z: float = 0.0) -> Any:
        return sdk_pose(self._m, x, y, z)

    def _color(self, rgba: Sequence[float]) -> Any:
        return sdk_color(self._m, rgba)

    def frame_transform(self, ns: int, child: str, x: float, y: float) -> bytes:
        """``foxglove.FrameTransform`` world -> ``child`` at (x, y, 0), no rotation."""
        m = self._m
        return m.FrameTransform(timestamp=self._ts(ns), parent_frame_id="world", child_frame_id=child,
                                translation=m.Vector3(x=float(x), y=float(y), z=0.0),
                                rotation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)).encode()

    def log(self, ns: int, level: str, text: str, name: str) -> bytes:
        """``foxglove.Log``; ``level`` a name of :data:`LEVELS`."""
        m = self._m
        return m.Log(timestamp=self._ts(ns), level=getattr(m.LogLevel, level), message=text, name=name).encode()

    def update(self, entities: Sequence[Any]) -> bytes:
        """``foxglove.SceneUpdate`` of these entities (as the methods below return them)."""
        return self._m.SceneUpdate(entities=list(entities)).encode()

    def vehicle(self, ns: int | None, aid: int, size: float, color: Sequence[float], words: Sequence[str],
                ring: bool) -> Any:
        """The vehicle, locked to its frame ``a<id>``: a sphere of ``size``, a white ring on the surface if ``ring``,
        its words as a label and (but the first) as its ``state``."""
        m = self._m
        cylinders = []
        if ring:
            cylinders.append(m.CylinderPrimitive(pose=self._pose(0, 0, 0), size=m.Vector3(x=2 * size, y=2 * size, z=0.2),
                                                 bottom_scale=1.0, top_scale=1.0, color=self._color(_SURFACED)))
        return m.SceneEntity(
            timestamp=self._ts(ns), frame_id=f"a{aid}", id=f"a{aid}", frame_locked=True,
            spheres=[m.SpherePrimitive(pose=self._pose(0, 0), size=m.Vector3(x=size, y=size, z=size),
                                       color=self._color(color))],
            cylinders=cylinders, metadata=[m.KeyValuePair(key="state", value=" ".join(words[1:]))],
            texts=[m.TextPrimitive(pose=self._pose(0, 0, size), billboard=True, font_size=12.0, scale_invariant=True,
                                   color=self._color(color), text=" ".join(words))])

    def empty(self, ns: int, frame: str, eid: str) -> Any:
        """An entity with nothing drawn (what it showed is gone)."""
        return self._m.SceneEntity(timestamp=self._ts(ns), frame_id=frame, id=eid)

    def waypoint(self, ns: int, aid: int, w: Sequence[float], d: float) -> Any:
        """The waypoint ``w``: a dot and the eps disc of diameter ``d`` about it."""
        m = self._m
        return m.SceneEntity(timestamp=self._ts(ns), frame_id="world", id=f"a{aid}/waypoint", cylinders=[
            m.CylinderPrimitive(pose=self._pose(w[0], w[1], 0.0), size=m.Vector3(x=d, y=d, z=0.1), bottom_scale=1.0,
                                top_scale=1.0, color=self._color(_DISC))],
            spheres=[m.SpherePrimitive(pose=self._pose(w[0], w[1], 0.0), size=m.Vector3(x=1.0, y=1.0, z=1.0),
                                       color=self._color(_TARGET))])

    def point(self, x: float, y: float) -> Any:
        """A point (x, y, 0) of a line."""
        return self._m.Point3(x=float(x), y=float(y), z=0.0)

    def lines(self, ns: int, eid: str, kind: str, thickness: float, points: Sequence[Any],
              color: Sequence[float]) -> Any:
        """An entity in the world frame with one line through ``points`` (:meth:`point`), or none if they are empty;
        ``kind`` a name of :data:`LINE_TYPES`."""
        m = self._m
        lines = [m.LinePrimitive(type=getattr(m.LinePrimitiveLineType, kind), pose=self._pose(0, 0), thickness=thickness,
                                 scale_invariant=True, points=list(points), color=self._color(color))] if points else []
        return m.SceneEntity(timestamp=self._ts(ns), frame_id="world", id=eid, lines=lines)


# ---- protobuf's wire format (https://protobuf.dev/programming-guides/encoding/), fields numbered below 16

_double = struct.Struct("<d").pack
_two_doubles = struct.Struct("<BdBd").pack  # (key, value, key, value): x (1) and y (2) of a vector at once


def _varint(n: int) -> bytes:
    """A non-negative integer as a varint (unrolled to 5 bytes: a Timestamp's nanos, a length)."""
    if n < 0x80:
        return bytes((n,))
    if n < 0x4000:
        return bytes((n & 0x7F | 0x80, n >> 7))
    if n < 0x200000:
        return bytes((n & 0x7F | 0x80, n >> 7 & 0x7F | 0x80, n >> 14))
    if n < 0x10000000:
        return bytes((n & 0x7F | 0x80, n >> 7 & 0x7F | 0x80, n >> 14 & 0x7F | 0x80, n >> 21))
    if n < 0x800000000:
        return bytes((n & 0x7F | 0x80, n >> 7 & 0x7F | 0x80, n >> 14 & 0x7F | 0x80, n >> 21 & 0x7F | 0x80, n >> 28))
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _len(field: int, body: bytes) -> bytes:
    """A length-delimited field (a message or text), present even when empty."""
    n = len(body)
    return bytes((field << 3 | 2, n)) + body if n < 0x80 else bytes((field << 3 | 2,)) + _varint(n) + body


def _d(field: int, v: float) -> bytes:
    """A double, left out when 0 (proto3)."""
    return bytes((field << 3 | 1,)) + _double(v) if v != 0.0 else b""


def _text(field: int, s: str) -> bytes:
    return _len(field, s.encode("utf-8")) if s else b""


_seconds: dict[int, bytes] = {}  # the seconds field of the last whole seconds seen (a run's times share them)


def _timestamp(ns: int) -> bytes:
    """google.protobuf.Timestamp: seconds (1), nanos (2), as varints left out when 0."""
    s, n = divmod(ns, 1_000_000_000)
    head = _seconds.get(s)
    if head is None:
        if len(_seconds) > 4096:
            _seconds.clear()
        head = _seconds[s] = b"\x08" + _varint(s) if s else b""
    return head + b"\x10" + _varint(n) if n else head


def _vector3(x: float, y: float, z: float = 0.0) -> bytes:
    """foxglove.Vector3 / foxglove.Point3: x (1), y (2), z (3)."""
    xy = _two_doubles(0x09, x, 0x11, y) if x != 0.0 and y != 0.0 else _d(1, x) + _d(2, y)
    return xy + _d(3, z) if z != 0.0 else xy


_IDENTITY = _d(4, 1.0)  # foxglove.Quaternion (0, 0, 0, 1): w (4)
_NO_POSE = _len(1, b"") + _len(2, _IDENTITY)  # foxglove.Pose at the origin: position (1), orientation (2)


def _pose(x: float, y: float) -> bytes:
    return _len(1, _vector3(float(x), float(y))) + _len(2, _IDENTITY)


def _color(rgba: Sequence[float]) -> bytes:
    return _d(1, rgba[0]) + _d(2, rgba[1]) + _d(3, rgba[2]) + _d(4, rgba[3])


class WireEncoder:
    """:class:`SdkEncoder`'s bytes, written directly: constant parts encoded once by the SDK and kept.

    An entity is kept as its bytes without the timestamp (SceneEntity field 1, the first
    written) and sent as the timestamp's field followed by them.
    """

    def __init__(self) -> None:
        self._sdk = SdkEncoder()
        self._kept: dict[tuple[Any, ...], bytes] = {}  # an entity's bytes but its timestamp
        self._parts: dict[tuple[Any, ...], tuple[bytes, ...]] = {}  # the constant pieces of an entity that changes
        self._children: dict[str, bytes] = {}
        self._stamped, self._stamp_field = -1, b""

    def frame_transform(self, ns: int, child: str, x: float, y: float) -> bytes:
        # timestamp (1), parent_frame_id (2), child_frame_id (3), translation (4), rotation (5)
        head = self._children.get(child)
        if head is None:
            head = self._children[child] = _text(2, "world") + _text(3, child)
        return self._stamp(ns) + head + _len(4, _vector3(float(x), float(y))) + _ROTATION

    def log(self, ns: int, level: str, text: str, name: str) -> bytes:
        return self._sdk.log(ns, level, text, name)  # (the SDK's own: no part of it is constant, and it is quicker)

    def update(self, entities: Sequence[bytes]) -> bytes:
        # entities (2)
        return b"".join(_len(2, e) for e in entities)

    def _stamp(self, ns: int) -> bytes:
        """The timestamp field (1) of a message at ``ns`` (the last kept: an entry's messages share their time)."""
        if ns != self._stamped:
            self._stamped, self._stamp_field = ns, _len(1, _timestamp(ns))
        return self._stamp_field

    def _entity(self, ns: int, rest: bytes) -> bytes:
        return self._stamp(ns) + rest

    def vehicle(self, ns: int | None, aid: int, size: float, color: Sequence[float], words: Sequence[str],
                ring: bool) -> bytes:
        key = ("vehicle", aid, size, tuple(color), tuple(words), ring)
        rest = self._kept.get(key)
        if rest is None:
            rest = self._kept[key] = self._sdk.vehicle(None, aid, size, color, words, ring).encode()  # (the SDK's)
        return self._entity(ns, rest)

    def empty(self, ns: int, frame: str, eid: str) -> bytes:
        # frame_id (2), id (3)
        key = ("empty", frame, eid)
        rest = self._kept.get(key)
        if rest is None:
            rest = self._kept[key] = _text(2, frame) + _text(3, eid)
        return self._entity(ns, rest)

    def waypoint(self, ns: int, aid: int, w: Sequence[float], d: float) -> bytes:
        # frame_id (2), id (3), spheres (9), cylinders (10); a primitive: pose (1), size (2), ..., color
        key = ("waypoint", aid, d)
        parts = self._parts.get(key)
        if parts is None:
            parts = self._parts[key] = (
                _text(2, "world") + _text(3, f"a{aid}/waypoint"),
                _len(2, _vector3(1.0, 1.0, 1.0)) + _len(3, _color(_TARGET)),  # the dot: size, color
                _len(2, _vector3(d, d, 0.1)) + _d(3, 1.0) + _d(4, 1.0) + _len(5, _color(_DISC)))  # the disc
        head, dot, disc = parts
        pose = _len(1, _pose(w[0], w[1]))
        return self._entity(ns, head + _len(9, pose + dot) + _len(10, pose + disc))

    def point(self, x: float, y: float) -> bytes:
        # foxglove.LinePrimitive points (5), each a Point3
        return _len(5, _vector3(float(x), float(y)))

    def lines(self, ns: int, eid: str, kind: str, thickness: float, points: Sequence[bytes],
              color: Sequence[float]) -> bytes:
        # frame_id (2), id (3), lines (11): type (1), pose (2), thickness (3), scale_invariant (4), points (5), color (6)
        key = ("lines", eid, kind, thickness, tuple(color))
        parts = self._parts.get(key)
        if parts is None:
            lt = LINE_TYPES[kind]
            parts = self._parts[key] = (
                _text(2, "world") + _text(3, eid),
                (bytes((0x08, lt)) if lt else b"") + _len(2, _NO_POSE) + _d(3, thickness) + b"\x20\x01",
                _len(6, _color(color)))
        head, style, tail = parts
        if not points:
            return self._entity(ns, head)
        return self._entity(ns, head + _len(11, style + b"".join(points) + tail))


_ROTATION = _len(5, _IDENTITY)

# colours (r, g, b, a) as the browser view draws them (auvfleet/scene.py has the others)
_SURFACED = (1.0, 1.0, 1.0, 1.0)
_DISC = (0.6, 0.8, 0.6, 0.25)
_TARGET = (0.0, 0.6, 0.0, 1.0)
