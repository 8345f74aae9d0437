"""msgpack codec for :mod:`auvfleet.protocol.messages`, validating on decode.

``encode`` turns a message model into bytes; ``decode_step``, ``decode_ack``,
``decode_frame`` and ``decode_progress`` turn bytes back into a validated model or
raise :class:`DecodeError` (a ``ValueError``) that says why. Nothing malformed gets
past decode: unparseable bytes, wrong types, NaN/inf, out-of-range ids, unknown
fields.
"""

from __future__ import annotations

from typing import Any, TypeVar

import msgpack
from pydantic import BaseModel, TypeAdapter, ValidationError

from .messages import (
    Ack, CancelTimer, Dive, EstimateRecord, Finish, Fix, Frame, Lead, Listen, Progress, ReportFrame, Resync, Rx,
    SetTimer, Shutdown, Start, Step, StopRecord, Timer, Tx, WaypointFrame,
)
from .reports import Reports

__all__ = ["DecodeError", "encode", "decode_step", "decode_ack", "decode_frame", "decode_progress", "peek_frame_kind"]

MAX_MESSAGE_BYTES = 4 * 1024 * 1024
_KIND_KEY = b"\xa4kind"  # msgpack fixstr "kind"

T = TypeVar("T")


class DecodeError(ValueError):
    """Bytes that are not a valid message of the expected kind."""


def encode(message: BaseModel) -> bytes:
    """Serialise a message model to msgpack bytes.

    A waypoint frame leaves out its optional fields left None (the estimate it carries
    only with leadership succession), so a frame without them keeps its size.

    The messages of the hot path (steps, acks, radio frames) are laid out from their
    fields directly (:func:`_plain`): the same dict ``model_dump`` gives, so the same
    bytes, for a fraction of the cost; anything else goes through ``model_dump``.
    """
    plain = _plain(message)
    if plain is None:
        plain = message.model_dump(mode="python", exclude_none=isinstance(message, WaypointFrame))
    return msgpack.packb(plain, use_bin_type=True)


#: messages whose fields are all plain values (numbers, str, bytes, tuples and lists of them):
#: their field dict is what model_dump gives, key for key in field order; the number of fields
_FLAT: dict[type, int] = {
    cls: len(cls.model_fields)
    for cls in (Start, Fix, Rx, Timer, Shutdown, Resync, Tx, Dive, SetTimer, CancelTimer, Listen, StopRecord,
                EstimateRecord, Lead, Finish, Progress)
}
_N_STEP, _N_ACK = len(Step.model_fields), len(Ack.model_fields)
_N_WAYPOINT, _N_REPORT = len(WaypointFrame.model_fields), len(ReportFrame.model_fields)


def _flat_list(items: Any) -> list[dict[str, Any]] | None:
    """The field dicts of a list of flat messages (None if one is not: model_dump decides)."""
    if type(items) is not list:
        return None
    out = []
    for m in items:
        fields = m.__dict__ if _FLAT.get(type(m)) is not None else None
        if fields is None or len(fields) != _FLAT[type(m)]:
            return None
        out.append(fields)
    return out


def _plain(message: BaseModel) -> dict[str, Any] | None:
    """``message.model_dump(mode="python", exclude_none=<a waypoint frame>)`` for the messages of the hot path.

    Read from the model's own field dict (validated values, in field order; a frozen
    model's are never changed). None for any other message, or one that is not whole
    (it goes through ``model_dump``).
    """
    cls = type(message)
    fields = message.__dict__
    if cls is Step:
        events = _flat_list(fields.get("events"))
        if events is None or len(fields) != _N_STEP:
            return None
        return {**fields, "events": events}
    if cls is Ack:
        actions = _flat_list(fields.get("actions"))
        if actions is None or len(fields) != _N_ACK:
            return None
        return {**fields, "actions": actions}
    if cls is WaypointFrame:
        if len(fields) != _N_WAYPOINT:
            return None
        return {k: v for k, v in fields.items() if v is not None}
    if cls is ReportFrame:
        entries = fields.get("entries")
        if type(entries) is not Reports or len(fields) != _N_REPORT:
            return None
        return {**fields, "entries": entries.to_bytes()}
    n = _FLAT.get(cls)
    if n is not None and len(fields) == n:
        return fields
    return None


def _unpack(data: bytes) -> Any:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError(f"expected bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise DecodeError(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    try:
        return msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, max_bin_len=MAX_MESSAGE_BYTES)
    except Exception as exc:  # msgpack raises several unrelated types
        raise DecodeError(f"not msgpack: {type(exc).__name__}: {exc}") from None


def _validate(adapter: TypeAdapter[T], obj: Any, what: str) -> T:
    try:
        return adapter.validator.validate_python(obj)  # (what adapter.validate_python calls, with its defaults)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "<root>"
        raise DecodeError(f"invalid {what}: {where}: {first.get('msg')}") from None
    except (TypeError, ValueError) as exc:
        raise DecodeError(f"invalid {what}: {exc}") from None


_STEP = TypeAdapter(Step)
_ACK = TypeAdapter(Ack)
_FRAME: TypeAdapter[Any] = TypeAdapter(Frame)
_PROGRESS = TypeAdapter(Progress)


def decode_step(data: bytes) -> Step:
    return _validate(_STEP, _unpack(data), "step")


def decode_ack(data: bytes) -> Ack:
    return _validate(_ACK, _unpack(data), "ack")


def decode_frame(data: bytes) -> Any:
    """Decode a radio frame: a :class:`WaypointFrame` or a :class:`ReportFrame`."""
    return _validate(_FRAME, _unpack(data), "frame")


def decode_progress(data: bytes) -> Progress:
    return _validate(_PROGRESS, _unpack(data), "progress")


def peek_frame_kind(data: bytes) -> str | None:
    """The ``kind`` of a radio frame, read without decoding the rest (None if not found).

    Lets an agent skip frames it has no use for (a report flowing away from the
    leader) without paying for the full validation. Anything it does use is still
    fully decoded with :func:`decode_frame`.
    """
    # fast path: a map whose first key is "kind" with a short str value, as encode writes
    # every frame (fixmap header, fixstr "kind", fixstr value): no Unpacker to build
    if len(data) > 7 and 0x80 <= data[0] <= 0x8F and data[1:6] == _KIND_KEY and 0xA0 <= data[6] <= 0xBF:
        end = 7 + (data[6] & 0x1F)
        if len(data) >= end:
            try:
                return bytes(data[7:end]).decode("utf-8")
            except UnicodeDecodeError:
                return None
    return _peek_unpacked(data)


def _peek_unpacked(data: bytes) -> str | None:
    """peek_frame_kind by a msgpack Unpacker: "kind" among the first 8 keys of a map."""
    try:
        unpacker = msgpack.Unpacker(raw=False, max_buffer_size=MAX_MESSAGE_BYTES)
        unpacker.feed(bytes(data))
        n = unpacker.read_map_header()
        for _ in range(min(n, 8)):
            key = unpacker.unpack()
            if key == "kind":
                value = unpacker.unpack()
                return value if isinstance(value, str) else None
            unpacker.skip()
    except Exception:
        return None
    return None
