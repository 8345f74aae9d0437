"""``auvfleet export RUN_DIR --mcap FILE``: a run's journal as an MCAP file (Foxglove and other log tools).

Every journal entry (world/journal.py) becomes one JSON-encoded message, stamped with
the run's true (virtual) time in nanoseconds, on the channel of its kind and agent:
``/agent/<id>/<kind>`` for the facts about one agent (``stop``, ``depart``,
``vehicle``, ``actions``, ``leadership`` by the agent that changed), ``/world/<kind>``
for the others (``header``, ``connectivity``, ``estimate``, ``totals``, ``rejection``,
``end``). Each channel has a JSON Schema (:data:`SCHEMAS`). The header also goes into
the file's metadata (``auvfleet``: scenario name, seed, strategy, dissemination, start).

Beside them, the same journal as Foxglove's well-known messages (auvfleet/scene.py:
poses, scenes, location fixes, logs) for the 3D, Map and Log panels. Every message is
stamped with the scenario's start time plus its true time (``start`` in the metadata).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, NamedTuple

from .scene import FOXGLOVE_SCHEMAS as _FOXGLOVE_SCHEMAS
from .scene import log_time_ns

__all__ = ["SCHEMAS", "Message", "Messages", "export_mcap", "topic_of", "log_time_ns"]

_NUM = {"type": "number"}
_VEC = {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2}
_OPT_VEC = {"anyOf": [_VEC, {"type": "null"}]}


def _obj(props: dict[str, Any], required: Iterable[str] = ()) -> dict[str, Any]:
    return {"type": "object", "properties": {"kind": {"type": "string"}, **props}, "required": ["kind", *required]}


#: a JSON Schema for each kind of entry (the fields docs/guide.md, "Run record", documents)
SCHEMAS: dict[str, dict[str, Any]] = {
    "header": _obj({"version": {"type": "integer"}, "scenario": {"type": "object"}, "seed": {"type": "integer"},
                    "strategy": {"type": "string"}, "dissemination": {"type": "string"},
                    "schedule": {"type": "object"}}, ["scenario", "schedule"]),
    "stop": _obj({"agent": {"type": "integer"}, "stop": {"type": "object", "properties": {
        "k": {"type": "integer"}, "t": _NUM, "x": _VEC, "waypoint": _OPT_VEC, "u": _OPT_VEC, "drift": _OPT_VEC,
        "lost": {"type": "boolean"}, "rejoined": {"type": "boolean"}, "alone": {"type": "boolean"},
        "neighbors": {"type": "array", "items": {"type": "integer"}}}, "required": ["k", "t", "x"]}},
        ["agent", "stop"]),
    "depart": _obj({"agent": {"type": "integer"}, "t": _NUM}, ["agent", "t"]),
    "vehicle": _obj({"agent": {"type": "integer"}, "t": _NUM, "status": {"type": "string"}}, ["agent", "t"]),
    "actions": _obj({"agent": {"type": "integer"}, "t": _NUM, "out": {"type": "array", "items": {"type": "string"}}},
                    ["agent", "t", "out"]),
    "leadership": _obj({"change": {"type": "object", "properties": {
        "k": {"type": "integer"}, "t": _NUM, "agent": {"type": "integer"},
        "leader": {"anyOf": [{"type": "integer"}, {"type": "null"}]}, "reason": {"type": "string"}}}}, ["change"]),
    "connectivity": _obj({"snapshot": {"type": "object", "properties": {
        "t": _NUM, "surfaced": {"type": "array", "items": {"type": "integer"}},
        "edges": {"type": "array", "items": {"type": "array", "items": {"type": "integer"}}},
        "positions": {"type": "object", "additionalProperties": _VEC}}}}, ["snapshot"]),
    "estimate": _obj({"estimate": {"type": "object", "properties": {
        "k": {"type": "integer"}, "t": _NUM, "n": {"type": "integer"}, "mu": _VEC,
        "sigma": {"type": "array", "items": _VEC}, "gamma": _NUM, "agent": {"type": "integer"}}}}, ["estimate"]),
    "rejection": _obj({"rejection": {"type": "object"}}, ["rejection"]),
    "totals": _obj({"t": _NUM, "steps": {"type": "integer"}, "batches": {"type": "integer"},
                    "rejected_world": {"type": "integer"}, "radio": {"type": "object"}}, ["t"]),
    "end": _obj({"aborted": {"anyOf": [{"type": "string"}, {"type": "null"}]}, "t": _NUM}, ["t"]),
}
_ANY = _obj({})


def topic_of(entry: dict[str, Any]) -> str:
    """The channel of one journal entry: ``/agent/<id>/<kind>`` or ``/world/<kind>``."""
    kind = entry["kind"]
    agent = entry.get("agent")
    if agent is None and kind == "leadership":
        agent = entry["change"].get("agent")
    return f"/agent/{int(agent)}/{kind}" if agent is not None else f"/world/{kind}"


class Message(NamedTuple):
    """One message of the file (and of the live server): its channel, schema, bytes and log time (ns)."""

    topic: str
    schema: str  # the schema's name: auvfleet.<kind> or foxglove.<Message>
    schema_encoding: str  # jsonschema or protobuf
    schema_data: bytes
    encoding: str  # json or protobuf
    data: bytes
    log_time: int
    latch: str | None = None  # (auvfleet.scene.Out.latch; the header's too)


class Messages:
    """Journal entries in, in order; every message they make out (:meth:`feed`): the MCAP file's and the live server's."""

    def __init__(self, *, to_latlon: Any = None, start: int | None = None, draw_field: bool = True) -> None:
        from .scene import Scene

        # draw_field: a field scenario's current as arrows on /world/scene (read from its file: auvfleet/current_grid.py)
        current = None
        if draw_field:
            from .current_grid import grid_for_header as current
        self.scene = Scene(to_latlon=to_latlon, start=start, current=current)
        self._last = 0
        self._schemas: dict[str, bytes] = {}

    @property
    def start(self) -> int | None:
        """The epoch of t = 0 (ns), known once the header is fed."""
        return self.scene.start

    def channels(self) -> list[tuple[str, str, str, bytes, str]]:
        """Once the header is fed: (topic, schema, schema encoding, schema data, encoding) of every channel the run
        can have (a live server advertises them at once: a client subscribed before their first message gets it)."""
        from .scene import FOXGLOVE_SCHEMAS

        out = []
        for aid in sorted(self.scene.agents):
            for kind in ("stop", "depart", "vehicle", "actions", "leadership"):
                out.append((f"/agent/{aid}/{kind}", f"auvfleet.{kind}"))
            out += [(f"/agent/{aid}/pose", "foxglove.FrameTransform"), (f"/agent/{aid}/scene", "foxglove.SceneUpdate")]
            if self.scene.to_latlon is not None:
                out.append((f"/agent/{aid}/fix", "foxglove.LocationFix"))
        out += [(f"/world/{kind}", f"auvfleet.{kind}") for kind in ("header", "connectivity", "estimate", "totals",
                                                                   "rejection", "end")]
        out += [("/world/scene", "foxglove.SceneUpdate"), ("/log", "foxglove.Log")]
        full = []
        for topic, schema in out:
            if schema.startswith("auvfleet."):
                kind = schema.split(".", 1)[1]
                full.append((topic, schema, "jsonschema", json.dumps(SCHEMAS.get(kind, _ANY)).encode("utf-8"), "json"))
            else:
                fs = FOXGLOVE_SCHEMAS[schema]
                full.append((topic, fs.name, fs.encoding, fs.data, fs.encoding))
        return full

    def feed(self, entry: dict[str, Any], line: bytes | None = None) -> list[Message]:
        """The messages of one journal entry: itself as JSON on its ``auvfleet.<kind>`` channel, then the scene's.

        ``line``: the journal's own line of it (UTF-8 JSON, sent as it is); None: the entry
        encoded as the world writes its lines (orjson: compact; the same bytes).
        """
        own, outs = self.feed_parts(entry, line)
        msgs = [own]
        for o in outs:
            fs = _FOXGLOVE_SCHEMAS[o.schema]
            msgs.append(Message(o.topic, fs.name, fs.encoding, fs.data, fs.encoding, o.data, o.log_time, o.latch))
        return msgs

    def feed_parts(self, entry: dict[str, Any], line: bytes | None = None) -> tuple[Message, list[Any]]:
        """:meth:`feed`'s messages as made: the entry's own, and the scene's (:class:`auvfleet.scene.Out`: topic,
        schema name, bytes, log time, latch; the schema's encoding and data are ``FOXGLOVE_SCHEMAS[schema]``'s)."""
        outs = self.scene.feed(entry)  # (first: the header sets the start)
        kind = entry["kind"]
        if kind not in self._schemas:
            self._schemas[kind] = json.dumps(SCHEMAS.get(kind, _ANY)).encode("utf-8")
        self._last = self.scene.last if self.scene.header_seen else log_time_ns(entry, self._last)
        own = Message(topic_of(entry), f"auvfleet.{kind}", "jsonschema", self._schemas[kind], "json",
                      _json(entry) if line is None else line.rstrip(b"\n"), (self.scene.start or 0) + self._last,
                      "header" if kind == "header" else None)
        return own, outs


def _json(entry: dict[str, Any]) -> bytes:
    """``entry`` as the world's journal writes it (:func:`auvfleet.world.events.encode_lines`, less its newline)."""
    from auvfleet.world.events import encode_lines

    return encode_lines([entry])[:-1]


def export_mcap(run_dir: Path, path: Path, *, to_latlon: Any = None, start: int | None = None) -> dict[str, int]:
    """Write ``run_dir``'s events.jsonl to ``path`` as MCAP; returns the messages written by topic.

    ``to_latlon``, ``start``: as :class:`auvfleet.scene.Scene` takes them (None: from the scenario).
    """
    from mcap.writer import CompressionType, Writer

    from auvfleet.world.events import EVENTS_FILE, read_events

    entries, _cut = read_events(run_dir / EVENTS_FILE)
    if not entries or entries[0].get("kind") != "header":
        raise ValueError(f"{run_dir / EVENTS_FILE}: does not start with the journal's header")
    messages = Messages(to_latlon=to_latlon, start=start)
    counts: dict[str, int] = {}
    if not path.parent.is_dir():  # (never a folder nobody asked for)
        raise FileNotFoundError(2, f"{path.parent} does not exist", str(path.parent))
    with open(path, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD if _has_zstd() else CompressionType.NONE)
        writer.start(profile="", library="auvfleet")
        h = entries[0]
        first = messages.feed(h)  # (the header sets the start)
        writer.add_metadata("auvfleet", {"scenario": str(h["scenario"].get("name")), "seed": str(h.get("seed")),
                                         "strategy": str(h.get("strategy")),
                                         "dissemination": str(h.get("dissemination")),
                                         "start": str(messages.start)})
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for n, entry in enumerate(entries):
            for m in first if n == 0 else messages.feed(entry):
                if m.schema not in schemas:
                    schemas[m.schema] = writer.register_schema(name=m.schema, encoding=m.schema_encoding,
                                                               data=m.schema_data)
                if m.topic not in channels:
                    channels[m.topic] = writer.register_channel(topic=m.topic, message_encoding=m.encoding,
                                                                schema_id=schemas[m.schema])
                writer.add_message(channel_id=channels[m.topic], log_time=m.log_time, publish_time=m.log_time,
                                   sequence=counts.get(m.topic, 0), data=m.data)
                counts[m.topic] = counts.get(m.topic, 0) + 1
        writer.finish()
    return counts


def _has_zstd() -> bool:
    try:
        import zstandard  # noqa: F401
    except ImportError:
        return False
    return True
