"""Radio frames over a serial radio modem: COBS framing with a length and a CRC, sans-IO.

A serial radio modem (a transparent 3DR/SiK-style link, or any byte pipe) carries
bytes, not frames: bytes can be lost, corrupted or cut mid-frame, and the line can
carry noise. Each frame the agent transmits (a ``Tx``'s data, a msgpack frame of
docs/protocol.md) goes on the air as::

    0x00 COBS( version u8 | src u32 | dst u32 | length u16 | payload | crc32 u32 ) 0x00

little-endian; ``dst`` 0 is a broadcast; ``crc32`` (zlib's, IEEE 802.3) covers every
byte before it. Consistent Overhead Byte Stuffing (Cheshire and Baker, IEEE/ACM Trans.
Networking 7(2), 1999) removes every 0x00 from the frame, so 0x00 alone delimits frames
and a receiver that starts mid-stream, or after garbage, finds the next frame at the
next 0x00 (each frame starts with one too, so noise on an idle line spoils no frame). The ``cobs`` package does the stuffing.

:class:`FrameDecoder` takes the bytes as they come and yields the frames that pass
every check; what does not (not COBS, too short, the length field disagreeing, a bad
CRC, a frame above the bound, another version) is dropped and counted by reason.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

from cobs import cobs

__all__ = ["RadioFrame", "FrameDecoder", "FramingError", "encode_frame", "VERSION", "OVERHEAD"]

VERSION = 1
_HEAD = struct.Struct("<BIIH")
_CRC = struct.Struct("<I")
#: bytes a frame adds to its payload before stuffing (header and CRC)
OVERHEAD = _HEAD.size + _CRC.size
#: the largest payload the length field can say
MAX_PAYLOAD = 0xFFFF


class FramingError(ValueError):
    """A frame that cannot be sent: too large for the bound, or an id out of range."""


@dataclass(frozen=True)
class RadioFrame:
    """One frame heard: who sent it, to whom (None: everyone), and the agent's bytes."""

    src: int
    dst: int | None
    payload: bytes


def encode_frame(payload: bytes, *, src: int, dst: int | None = None, max_payload: int = MAX_PAYLOAD) -> bytes:
    """The bytes to write to the modem for one frame (delimiter included).

    Raises :class:`FramingError` when ``payload`` is above ``max_payload`` (the scenario's
    ``radio.max_frame_bytes``, or the length field's 65535) or an id is out of range.
    """
    limit = min(max_payload, MAX_PAYLOAD)
    if len(payload) > limit:
        raise FramingError(f"radio frame of {len(payload)} bytes is above the bound of {limit} bytes")
    if not 1 <= src <= 0xFFFFFFFF or not (dst is None or 1 <= dst <= 0xFFFFFFFF):
        raise FramingError(f"radio frame ids out of range: src {src}, dst {dst}")
    body = _HEAD.pack(VERSION, src, 0 if dst is None else dst, len(payload)) + payload
    return b"\x00" + cobs.encode(body + _CRC.pack(zlib.crc32(body))) + b"\x00"


@dataclass
class FrameDecoder:
    """Frames out of a serial byte stream; everything else counted and dropped.

    ``max_payload`` bounds a frame's payload (and so the bytes held while a frame is
    incomplete: a run of bytes without a delimiter longer than any valid frame can be
    is dropped as ``too large``, so noise cannot fill the memory).
    """

    max_payload: int = MAX_PAYLOAD
    frames: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    _buf: bytearray = field(default_factory=bytearray)
    _skipping: bool = False  # inside an overrun: drop up to the next delimiter

    @property
    def max_encoded(self) -> int:
        """The longest stuffed frame (without its delimiters): COBS adds one byte per 254."""
        n = min(self.max_payload, MAX_PAYLOAD) + OVERHEAD
        return n + n // 254 + 1

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def _drop(self, why: str) -> None:
        self.dropped[why] = self.dropped.get(why, 0) + 1

    def feed(self, data: bytes) -> list[RadioFrame]:
        """Take bytes from the modem; return the complete, valid frames among them, in order."""
        out: list[RadioFrame] = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                break
            chunk = data[start:end]
            start = end + 1
            if self._skipping:
                self._skipping = False
                self._buf.clear()
                continue
            self._buf += chunk
            if self._buf:
                frame = self._frame(bytes(self._buf))
                if frame is not None:
                    out.append(frame)
            self._buf.clear()
        rest = data[start:]
        if rest and not self._skipping:
            self._buf += rest
            if len(self._buf) > self.max_encoded:
                self._drop("too large")
                self._buf.clear()
                self._skipping = True
        return out

    def pending(self) -> int:
        """Bytes held of a frame not yet complete (a partial frame so far)."""
        return len(self._buf)

    def flush_partial(self) -> None:
        """Drop a partial frame held too long (the line went quiet mid-frame); counted ``partial``."""
        if self._buf:
            self._drop("partial")
            self._buf.clear()

    def _frame(self, stuffed: bytes) -> RadioFrame | None:
        if len(stuffed) > self.max_encoded:
            self._drop("too large")
            return None
        try:
            raw = cobs.decode(stuffed)
        except cobs.DecodeError:
            self._drop("not cobs")
            return None
        if len(raw) < OVERHEAD:
            self._drop("partial")
            return None
        version, src, dst, length = _HEAD.unpack_from(raw)
        if len(raw) != OVERHEAD + length:
            self._drop("partial" if len(raw) < OVERHEAD + length else "length")
            return None
        (crc,) = _CRC.unpack_from(raw, len(raw) - _CRC.size)
        if crc != zlib.crc32(raw[: -_CRC.size]):
            self._drop("crc")
            return None
        if version != VERSION:
            self._drop("version")
            return None
        if length > self.max_payload:
            self._drop("too large")
            return None
        if src == 0:
            self._drop("src")
            return None
        self.frames += 1
        return RadioFrame(src=src, dst=None if dst == 0 else dst, payload=raw[_HEAD.size : -_CRC.size])
