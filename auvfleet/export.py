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
from typing import Any, Iterable

from .scene import log_time_ns

__all__ = ["SCHEMAS", "export_mcap", "topic_of", "log_time_ns"]

_NUM = {"type": "number"}
_VEC = {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2}
_OPT_VEC = {"anyOf": [_VEC, {"type": "null"}]}


def _obj(props: dict[str, Any], required: Iterable[str] = ()) -> dict[str, Any]:
    return {"type": "object", "properties": {"kind": {"type": "string"}, **props}, "required": ["kind", *required]}


#: a JSON Schema for each kind of entry (the fields the record's DESIGN.md documents)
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


def export_mcap(run_dir: Path, path: Path, *, to_latlon: Any = None, start: int | None = None) -> dict[str, int]:
    """Write ``run_dir``'s events.jsonl to ``path`` as MCAP; returns the messages written by topic.

    ``to_latlon``, ``start``: as :class:`auvfleet.scene.Scene` takes them (None: from the scenario).
    """
    from mcap.writer import CompressionType, Writer

    from auvfleet.world.events import EVENTS_FILE, read_events

    from .scene import FOXGLOVE_SCHEMAS, Scene

    entries, _cut = read_events(run_dir / EVENTS_FILE)
    if not entries or entries[0].get("kind") != "header":
        raise ValueError(f"{run_dir / EVENTS_FILE}: does not start with the journal's header")
    scene = Scene(to_latlon=to_latlon, start=start)
    counts: dict[str, int] = {}
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD if _has_zstd() else CompressionType.NONE)
        writer.start(profile="", library="auvfleet")
        h = entries[0]
        first = scene.feed(h)  # (the header sets the scene's start)
        writer.add_metadata("auvfleet", {"scenario": str(h["scenario"].get("name")), "seed": str(h.get("seed")),
                                         "strategy": str(h.get("strategy")),
                                         "dissemination": str(h.get("dissemination")),
                                         "start": str(scene.start)})
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        last = 0

        def foxglove(out: list[Any]) -> None:
            for o in out:
                if o.schema not in schemas:
                    fs = FOXGLOVE_SCHEMAS[o.schema]
                    schemas[o.schema] = writer.register_schema(name=fs.name, encoding=fs.encoding, data=fs.data)
                if o.topic not in channels:
                    channels[o.topic] = writer.register_channel(topic=o.topic, message_encoding=FOXGLOVE_SCHEMAS[
                        o.schema].encoding, schema_id=schemas[o.schema])
                writer.add_message(channel_id=channels[o.topic], log_time=o.log_time, publish_time=o.log_time,
                                   sequence=counts.get(o.topic, 0), data=o.data)
                counts[o.topic] = counts.get(o.topic, 0) + 1

        for n, entry in enumerate(entries):
            kind = entry["kind"]
            if kind not in schemas:
                schemas[kind] = writer.register_schema(
                    name=f"auvfleet.{kind}", encoding="jsonschema",
                    data=json.dumps(SCHEMAS.get(kind, _ANY)).encode("utf-8"))
            topic = topic_of(entry)
            if topic not in channels:
                channels[topic] = writer.register_channel(topic=topic, message_encoding="json",
                                                          schema_id=schemas[kind])
            last = log_time_ns(entry, last)
            stamp = scene.start + last
            writer.add_message(channel_id=channels[topic], log_time=stamp, publish_time=stamp,
                               sequence=counts.get(topic, 0), data=json.dumps(entry, allow_nan=False).encode("utf-8"))
            counts[topic] = counts.get(topic, 0) + 1
            foxglove(first if n == 0 else scene.feed(entry))
        writer.finish()
    return counts


def _has_zstd() -> bool:
    try:
        import zstandard  # noqa: F401
    except ImportError:
        return False
    return True
