"""Disturbance reports packed as one binary table (section 4.3, eq. 4.3 per row).

A flooded report frame carries every report its sender relays this round: in a
formation of M agents that is O(M) rows per frame, and the fleet moves far more rows
than frames. Each row is therefore not a message model of its own but a fixed-size
little-endian record (origin u32, round u32, w_bar 2 x f64, dt f64: 32 bytes,
:data:`ENTRY_DTYPE`), and a whole frame's rows are validated, de-duplicated and
merged with a few array operations. In memory a table is an (n, 4) uint64 array (the
same bytes): plain integer arrays concatenate and index far faster than structured
ones. :class:`ReportEntry` stays the one-row model for building
frames by hand and for reading them (iteration yields it).
"""

from __future__ import annotations

import math
import struct
from typing import Annotated, Any, Iterable, Iterator

import numpy as np
from pydantic import Field, Strict

from .fields import AgentId, Message, Vec2

__all__ = [
    "ENTRY_DTYPE", "MAX_ENTRIES", "NO_RECEIPT", "Receipt", "ReportEntry", "Reports", "ReportsError", "fleet_index", "read_receipt",
    "receipt_bits", "receipt_keys", "report_key",
]

#: one report: agent ``origin``'s mean disturbance ``w_bar`` over dive ``round`` of length ``dt``
ENTRY_DTYPE = np.dtype([("origin", "<u4"), ("round", "<u4"), ("w_bar", "<f8", (2,)), ("dt", "<f8")])
_ROW = ENTRY_DTYPE.itemsize  # 32 bytes = 4 x u64 words: [round << 32 | origin, w_x, w_y, dt]
#: rows in one frame (1 MiB of rows)
MAX_ENTRIES = 32768
_MAX_AGENT = 1_000_000
_LOW32 = np.uint64(0xFFFFFFFF)
_ONE_ROW = struct.Struct("<IIddd")  # the layout of ENTRY_DTYPE
_ROUND_1 = np.uint64(1 << 32)  # the smallest key with round >= 1
_EMPTY: frozenset[int] = frozenset()


class ReportEntry(Message):
    """Agent ``origin``'s mean disturbance over dive ``round`` (eq. 4.3)."""

    origin: AgentId
    round: Annotated[int, Strict(), Field(ge=1, le=2**53)]
    w_bar: Vec2
    dt: Annotated[float, Strict(), Field(gt=0, allow_inf_nan=False)]


class ReportsError(ValueError):
    """Bytes or rows that are not a valid report table."""


class Reports:
    """An immutable table of reports; ``keys`` identify a report by (origin, round)."""

    __slots__ = ("words", "_keys")

    def __init__(self, words: np.ndarray) -> None:
        if words.dtype != np.uint64 or words.ndim != 2 or words.shape[1] != 4:
            raise ReportsError("a report table is an (n, 4) uint64 array")
        words.flags.writeable = False
        self.words = words
        self._keys: list[int] | None = None

    @classmethod
    def _of(cls, words: np.ndarray) -> "Reports":
        """A table of words this module built from valid tables ((n, 4) uint64: a row take, a tail, a concatenation)."""
        if words.flags.writeable:
            words.flags.writeable = False
        table = object.__new__(cls)
        table.words = words
        table._keys = None
        return table

    # ------------------------------------------------------------ building
    @classmethod
    def empty(cls) -> "Reports":
        return cls(np.zeros((0, 4), dtype=np.uint64))

    @classmethod
    def from_bytes(cls, data: bytes) -> "Reports":
        """Parse and validate packed rows (what travels in a frame)."""
        if len(data) % _ROW:
            raise ReportsError(f"{len(data)} bytes is not a whole number of {_ROW}-byte reports")
        data = bytes(data)
        words = np.frombuffer(data, dtype="<u8").reshape(-1, 4)
        if not (len(data) <= _FEW_ROWS * _ROW and _rows_valid(data)):
            _check(words)  # (a few rows all valid are checked row by row: no array reductions)
        return cls(words)

    @classmethod
    def from_rows(cls, rows: Iterable[Any]) -> "Reports":
        """From objects with ``origin``, ``round``, ``w_bar`` and ``dt`` (ReportEntry models)."""
        try:
            data = b"".join(_ONE_ROW.pack(r.origin, r.round, r.w_bar[0], r.w_bar[1], r.dt) for r in rows)
        except struct.error as exc:  # an origin or round beyond 32 bits
            raise ReportsError(f"a report does not fit the packed row: {exc}") from None
        return cls.from_bytes(data)

    @classmethod
    def one(cls, *, origin: int, round: int, w_bar: np.ndarray, dt: float) -> "Reports":
        """A one-row table (an agent's own report of a stop), checked like any other row."""
        wx, wy, dt = float(w_bar[0]), float(w_bar[1]), float(dt)
        origin, round = int(origin), int(round)
        if not (
            1 <= origin <= _MAX_AGENT and 1 <= round < 2**32
            and math.isfinite(wx) and math.isfinite(wy) and math.isfinite(dt) and dt > 0
        ):
            raise _row_error(0, origin, round, [wx, wy], dt)
        return cls._of(np.frombuffer(_ONE_ROW.pack(origin, round, wx, wy, dt), dtype="<u8").reshape(1, 4))

    def to_bytes(self) -> bytes:
        return self.words.tobytes()

    # ------------------------------------------------------------ columns
    @property
    def origin(self) -> np.ndarray:
        return (self.words[:, 0] & _LOW32).astype(np.int64)

    @property
    def round(self) -> np.ndarray:
        return (self.words[:, 0] >> np.uint64(32)).astype(np.int64)

    @property
    def w_bar(self) -> np.ndarray:
        """(n, 2) float64: the mean disturbances."""
        return self.words[:, 1:3].view(np.float64)

    @property
    def dt(self) -> np.ndarray:
        return self.words[:, 3].view(np.float64)

    def key_list(self) -> list[int]:
        """One int per row, round << 32 | origin: equal exactly for equal (origin, round)."""
        if self._keys is None:
            self._keys = self.words[:, 0].tolist()
        return self._keys

    # ------------------------------------------------------------ set algebra
    def not_in(
        self, known: set[int], *more: set[int], skip_origin: int | None = None, receipt: "Receipt | None" = None
    ) -> "Reports":
        """The rows whose key is in none of the ``known`` sets, each key once (the first kept).

        Rows from ``skip_origin``, and rows the leader's ``receipt`` acknowledges, are left
        out too.
        """
        keys = self.key_list()
        skip = -1 if skip_origin is None else int(skip_origin)
        # one or two sets are looked up as they are; only more than two are merged
        drop = known.union(*more) if len(more) > 1 else known
        also = more[0] if len(more) == 1 else _EMPTY
        if receipt is not None and receipt:
            # the receipt's bits: round r of the row, the bit of its origin
            first, masks, index, rounds = receipt.first, receipt.masks, receipt.index, len(receipt.masks)
        else:
            first, masks, index, rounds = 0, (), {}, 0
        keep: list[int] = []
        seen: set[int] = set()
        for n, k in enumerate(keys):
            if k in drop or k in also or k in seen:
                continue
            origin = k & 0xFFFFFFFF
            if origin == skip:
                continue
            r = (k >> 32) - first
            if 0 <= r < rounds:
                bit = index.get(origin)
                if bit is not None and (masks[r] >> bit) & 1:
                    continue
            seen.add(k)
            keep.append(n)
        if len(keep) == len(keys):
            return self
        return Reports._of(self.words.take(keep, axis=0))  # take: a third of the cost of words[keep] on small tables

    def tail(self, n: int) -> "Reports":
        return self if len(self) <= n else Reports._of(self.words[len(self) - n :])

    def __add__(self, other: "Reports") -> "Reports":
        if not len(other):
            return self
        if not len(self):
            return other
        return Reports._of(np.concatenate((self.words, other.words)))

    # ------------------------------------------------------------ container
    def __len__(self) -> int:
        return len(self.words)

    def __bool__(self) -> bool:
        return len(self.words) > 0

    def __iter__(self) -> Iterator[Any]:
        for o, r, w, dt in zip(self.origin.tolist(), self.round.tolist(), self.w_bar.tolist(), self.dt.tolist()):
            yield ReportEntry(origin=o, round=r, w_bar=(w[0], w[1]), dt=dt)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Reports):
            return NotImplemented
        return self.to_bytes() == other.to_bytes()

    def __hash__(self) -> int:
        return hash(self.to_bytes())

    def __repr__(self) -> str:
        pairs = list(zip(self.origin[:8].tolist(), self.round[:8].tolist()))
        return f"Reports({len(self)} rows: {pairs}{' ...' if len(self) > 8 else ''})"


#: up to this many rows, a table is checked row by row (:func:`_rows_valid`), cheaper than reductions
_FEW_ROWS = 16


def _rows_valid(data: bytes) -> bool:
    """Every packed row valid, as :func:`_check` has it (origin 1.._MAX_AGENT, round >= 1, finite, dt > 0)?

    False says only that some row is not: :func:`_check` then names it.
    """
    isfinite = math.isfinite
    for origin, rnd, wx, wy, dt in _ONE_ROW.iter_unpack(data):
        if not (1 <= origin <= _MAX_AGENT and rnd >= 1 and dt > 0 and isfinite(wx) and isfinite(wy) and isfinite(dt)):
            return False
    return True


def _check(words: np.ndarray) -> None:
    """Every row valid, or ReportsError naming the first bad one (a few reductions when all are)."""
    n = len(words)
    if n > MAX_ENTRIES:
        raise ReportsError(f"{n} reports in one table (at most {MAX_ENTRIES})")
    if not n:
        return
    key = words[:, 0]
    origin = key & _LOW32
    floats = words[:, 1:].view(np.float64)  # w_x, w_y, dt
    if (
        key.min() >= _ROUND_1 and 1 <= origin.min() and origin.max() <= _MAX_AGENT
        and floats[:, 2].min() > 0 and np.isfinite(floats).all()
    ):
        return
    rnd = key >> np.uint64(32)
    bad = (
        (origin < 1) | (origin > _MAX_AGENT) | (rnd < 1)
        | ~np.isfinite(floats).all(axis=1) | ~(floats[:, 2] > 0)
    )
    i = int(np.argmax(bad))
    raise _row_error(i, int(origin[i]), int(rnd[i]), floats[i, :2].tolist(), float(floats[i, 2]))


def _row_error(n: int, origin: int, rnd: int, w_bar: list[float], dt: float) -> ReportsError:
    return ReportsError(
        f"report {n}: origin {origin}, round {rnd}, w_bar {w_bar}, dt {dt} "
        f"(origin 1..{_MAX_AGENT}, round >= 1, finite w_bar, dt > 0 and finite)"
    )


def report_key(origin: int, round: int) -> int:
    """The key of report (origin, round), as in :meth:`Reports.key_list`."""
    return (int(round) << 32) | int(origin)


def receipt_bits(ids: tuple[int, ...], have: set[int], rounds: range) -> list[bytes]:
    """One bitmap per round over the sorted ``ids``: bit n set when (ids[n], round) is in ``have``."""
    out = []
    size = (len(ids) + 7) // 8  # the bytes np.packbits(bitorder="little") gives for len(ids) bits
    for r in rounds:
        base = int(r) << 32  # report_key(i, r) = base | i
        mask = 0
        for n, i in enumerate(ids):
            if base | int(i) in have:
                mask |= 1 << n
        out.append(mask.to_bytes(size, "little"))
    return out


class Receipt:
    """The leader's receipt as a follower holds it: one bitmap (a Python int) per round.

    Reading it costs an ``int.from_bytes`` per round and each lookup (in
    :meth:`Reports.not_in`) a shift, so a follower pays for the rows it checks rather
    than for a set of every acknowledged key.
    """

    __slots__ = ("index", "first", "masks")

    def __init__(self, index: dict[int, int], first: int, masks: list[int]) -> None:
        self.index = index  # agent id -> its bit (the sorted fleet's order)
        self.first = first  # the round of masks[0]
        self.masks = masks

    def __bool__(self) -> bool:
        return any(self.masks)


def fleet_index(ids: tuple[int, ...]) -> dict[int, int]:
    """Agent id -> bit of the receipts, for the sorted fleet ``ids``."""
    return {i: n for n, i in enumerate(ids)}


def read_receipt(index: dict[int, int], acked_to: int, acked: list[bytes]) -> Receipt:
    """The receipt of a waypoint frame (bits beyond the fleet are never looked up; rounds < 1 are ignored)."""
    first = acked_to - len(acked) + 1
    masks = [int.from_bytes(m, "little") if first + n >= 1 else 0 for n, m in enumerate(acked)]
    return Receipt(index, first, masks)


NO_RECEIPT = Receipt({}, 1, [])


def receipt_keys(ids: tuple[int, ...], acked_to: int, acked: list[bytes]) -> set[int]:
    """The report keys a receipt acknowledges (bits beyond the fleet, or short maps, are ignored)."""
    rec = read_receipt(fleet_index(ids), acked_to, acked)
    return {report_key(i, rec.first + r) for r, mask in enumerate(rec.masks) for n, i in enumerate(ids) if mask >> n & 1}
