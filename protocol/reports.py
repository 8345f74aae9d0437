"""Disturbance reports packed as one binary table (section 4.3, eq. 4.3 per row).

A flooded report frame carries every report its sender relays this round: in a
formation of M agents that is O(M) rows per frame, and the fleet moves far more rows
than frames. Each row is therefore not a message model of its own but a fixed-size
little-endian record (origin u32, round u32, w_bar 2 x f64, dt f64: 32 bytes), and a
whole frame's rows are validated, de-duplicated and merged with numpy in a handful of
vectorised operations. :class:`~protocol.messages.ReportEntry` stays the one-row
model for building frames by hand and for reading them (iteration yields it).
"""

from __future__ import annotations

from typing import Any, Iterable, Iterator

import numpy as np

__all__ = ["ENTRY_DTYPE", "MAX_ENTRIES", "Reports", "ReportsError"]

#: one report: agent ``origin``'s mean disturbance ``w_bar`` over dive ``round`` of length ``dt``
ENTRY_DTYPE = np.dtype([("origin", "<u4"), ("round", "<u4"), ("w_bar", "<f8", (2,)), ("dt", "<f8")])
#: rows in one frame (1 MiB of rows)
MAX_ENTRIES = 32768
_MAX_AGENT = 1_000_000


class ReportsError(ValueError):
    """Bytes or rows that are not a valid report table."""


class Reports:
    """An immutable table of reports; ``keys`` identify a report by (origin, round)."""

    __slots__ = ("table", "_keys")

    def __init__(self, table: np.ndarray) -> None:
        if table.dtype != ENTRY_DTYPE or table.ndim != 1:
            raise ReportsError("a report table is a 1-d array of ENTRY_DTYPE")
        table.flags.writeable = False
        self.table = table
        self._keys: np.ndarray | None = None

    # ------------------------------------------------------------ building
    @classmethod
    def empty(cls) -> "Reports":
        return cls(np.zeros(0, dtype=ENTRY_DTYPE))

    @classmethod
    def from_bytes(cls, data: bytes) -> "Reports":
        """Parse and validate packed rows (what travels in a frame)."""
        if len(data) % ENTRY_DTYPE.itemsize:
            raise ReportsError(f"{len(data)} bytes is not a whole number of {ENTRY_DTYPE.itemsize}-byte reports")
        table = np.frombuffer(bytes(data), dtype=ENTRY_DTYPE)
        _check(table)
        return cls(table)

    @classmethod
    def from_rows(cls, rows: Iterable[Any]) -> "Reports":
        """From objects with ``origin``, ``round``, ``w_bar`` and ``dt`` (ReportEntry models)."""
        rows = list(rows)
        table = np.zeros(len(rows), dtype=ENTRY_DTYPE)
        for n, r in enumerate(rows):
            table[n] = (r.origin, r.round, tuple(r.w_bar), r.dt)
        _check(table)
        return cls(table)

    @classmethod
    def one(cls, *, origin: int, round: int, w_bar: np.ndarray, dt: float) -> "Reports":
        table = np.zeros(1, dtype=ENTRY_DTYPE)
        table[0] = (origin, round, (float(w_bar[0]), float(w_bar[1])), dt)
        _check(table)
        return cls(table)

    def to_bytes(self) -> bytes:
        return self.table.tobytes()

    # ------------------------------------------------------------ columns
    @property
    def origin(self) -> np.ndarray:
        return self.table["origin"]

    @property
    def round(self) -> np.ndarray:
        return self.table["round"]

    @property
    def w_bar(self) -> np.ndarray:
        return self.table["w_bar"]

    @property
    def keys(self) -> np.ndarray:
        """origin << 32 | round, as int64: one number per (origin, round)."""
        if self._keys is None:
            self._keys = (self.table["origin"].astype(np.int64) << 32) | self.table["round"].astype(np.int64)
        return self._keys

    # ------------------------------------------------------------ set algebra
    def select(self, mask: np.ndarray) -> "Reports":
        return Reports(self.table[mask])

    def key_list(self) -> list[int]:
        """:attr:`keys` as Python ints (for set lookups, cheaper than numpy at frame sizes)."""
        return self.keys.tolist()

    def not_in(self, known: set[int], *, skip_origin: int | None = None) -> "Reports":
        """The rows whose (origin, round) is not in ``known``, each key once (the first kept).

        Rows from ``skip_origin`` are left out too.
        """
        keep: list[int] = []
        seen: set[int] = set()
        skip = -1 if skip_origin is None else int(skip_origin)
        for n, k in enumerate(self.key_list()):
            if k not in known and k not in seen and k >> 32 != skip:
                seen.add(k)
                keep.append(n)
        if len(keep) == len(self.table):
            return self
        return Reports(self.table[keep])

    def tail(self, n: int) -> "Reports":
        return self if len(self) <= n else Reports(self.table[len(self) - n :])

    def __add__(self, other: "Reports") -> "Reports":
        if not len(other):
            return self
        if not len(self):
            return other
        return Reports(np.concatenate((self.table, other.table)))

    # ------------------------------------------------------------ container
    def __len__(self) -> int:
        return len(self.table)

    def __bool__(self) -> bool:
        return len(self.table) > 0

    def __iter__(self) -> Iterator[Any]:
        from .messages import ReportEntry

        for row in self.table:
            yield ReportEntry(
                origin=int(row["origin"]), round=int(row["round"]),
                w_bar=(float(row["w_bar"][0]), float(row["w_bar"][1])), dt=float(row["dt"]),
            )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Reports):
            return NotImplemented
        return self.to_bytes() == other.to_bytes()

    def __hash__(self) -> int:
        return hash(self.to_bytes())

    def __repr__(self) -> str:
        return f"Reports({len(self)} rows: {[(int(o), int(r)) for o, r in zip(self.origin[:8], self.round[:8])]}{' ...' if len(self) > 8 else ''})"


def _check(table: np.ndarray) -> None:
    """Every row valid, or ReportsError naming the first bad one (vectorised)."""
    if len(table) > MAX_ENTRIES:
        raise ReportsError(f"{len(table)} reports in one table (at most {MAX_ENTRIES})")
    if not len(table):
        return
    bad = (
        (table["origin"] < 1) | (table["origin"] > _MAX_AGENT) | (table["round"] < 1)
        | ~np.isfinite(table["w_bar"]).all(axis=1) | ~np.isfinite(table["dt"]) | ~(table["dt"] > 0)
    )
    if bad.any():
        n = int(np.argmax(bad))
        r = table[n]
        raise ReportsError(
            f"report {n}: origin {int(r['origin'])}, round {int(r['round'])}, w_bar {r['w_bar'].tolist()}, "
            f"dt {float(r['dt'])} (origin 1..{_MAX_AGENT}, round >= 1, finite w_bar, dt > 0 and finite)"
        )
