"""auvfleet.protocol.reports: the packed report table (set algebra the agents rely on)."""

from __future__ import annotations

import numpy as np
import pytest

from auvfleet.protocol.messages import ReportEntry
from auvfleet.protocol.reports import ENTRY_DTYPE, Reports, ReportsError


def table(*pairs: tuple[int, int]) -> Reports:
    return Reports.from_rows(ReportEntry(origin=o, round=r, w_bar=(o / 10, -r / 10), dt=4.0) for o, r in pairs)


def pairs(r: Reports) -> list[tuple[int, int]]:
    return [(e.origin, e.round) for e in r]


def test_rows_round_trip_through_bytes() -> None:
    r = table((4, 2), (5, 2), (1_000_000, 2**32 - 1))
    back = Reports.from_bytes(r.to_bytes())
    assert back == r and len(back.to_bytes()) == 3 * ENTRY_DTYPE.itemsize == 96
    assert list(back)[0] == ReportEntry(origin=4, round=2, w_bar=(0.4, -0.2), dt=4.0)


def test_keys_tell_origin_and_round_apart() -> None:
    r = table((1, 2), (2, 1), (1, 1))
    assert len(set(r.key_list())) == 3
    assert [divmod(k, 2**32)[::-1] for k in r.key_list()] == [(1, 2), (2, 1), (1, 1)]


def test_not_in_drops_known_keys_and_repeats_keeping_first_order() -> None:
    r = table((7, 1), (3, 1), (7, 1), (5, 2), (3, 1))
    known = set(table((5, 2)).key_list())
    assert pairs(r.not_in(known)) == [(7, 1), (3, 1)]
    assert pairs(r.not_in(set())) == [(7, 1), (3, 1), (5, 2)]
    assert pairs(r.not_in(set(), skip_origin=7)) == [(3, 1), (5, 2)]
    assert pairs(table().not_in(known)) == []


def test_tail_and_concatenation() -> None:
    r = table((1, 1), (1, 2)) + table((1, 3))
    assert pairs(r.tail(2)) == [(1, 2), (1, 3)] and pairs(r.tail(5)) == pairs(r)
    assert pairs(Reports.empty() + r) == pairs(r) and not Reports.empty()


def test_the_table_is_read_only() -> None:
    r = table((1, 1))
    with pytest.raises(ValueError):
        r.words[0, 3] = 0


@pytest.mark.parametrize("row", [
    (0, 1, (0.0, 0.0), 1.0), (1, 0, (0.0, 0.0), 1.0), (1, 1, (np.inf, 0.0), 1.0),
    (1, 1, (0.0, 0.0), 0.0), (1, 1, (0.0, 0.0), -2.0), (1, 1, (0.0, 0.0), np.nan), (1_000_001, 1, (0.0, 0.0), 1.0),
])
def test_invalid_rows_are_refused_naming_the_row(row: tuple) -> None:
    good = (2, 1, (0.5, 0.5), 4.0)
    data = np.array([good, row], dtype=ENTRY_DTYPE).tobytes()
    with pytest.raises(ReportsError, match="report 1:"):
        Reports.from_bytes(data)


def test_torn_bytes_are_refused() -> None:
    with pytest.raises(ReportsError, match="whole number"):
        Reports.from_bytes(table((1, 1)).to_bytes()[:-3])


def test_a_receipt_names_exactly_the_reports_held() -> None:
    from auvfleet.protocol.reports import receipt_bits, receipt_keys, report_key

    ids = tuple(range(1, 12))  # 11 agents: two bytes per round, the last one partly used
    have = {report_key(o, r) for o, r in [(1, 3), (11, 3), (5, 4), (9, 2), (2, 7)]}
    maps = receipt_bits(ids, have, range(2, 5))
    assert [len(m) for m in maps] == [2, 2, 2]
    # (2, 7) is outside the rounds asked for
    assert receipt_keys(ids, 4, maps) == {report_key(o, r) for o, r in [(1, 3), (11, 3), (5, 4), (9, 2)]}
    # a receipt whose first round would be before round 1 skips those maps
    assert receipt_keys(ids, 1, maps) == {report_key(5, 1)}
    assert receipt_keys(ids, 0, []) == set()


def test_a_receipt_over_ids_that_are_not_contiguous() -> None:
    from auvfleet.protocol.reports import receipt_bits, receipt_keys, report_key

    ids = (3, 40, 41, 1000)
    have = {report_key(40, 1), report_key(1000, 1)}
    assert receipt_keys(ids, 1, receipt_bits(ids, have, range(1, 2))) == have


def test_one_row_is_the_same_bytes_as_a_table_of_one() -> None:
    w = np.array([0.3, -0.2])
    one = Reports.one(origin=7, round=3, w_bar=w, dt=4.0)
    assert one == table_of(7, 3, (0.3, -0.2), 4.0) and list(one)[0].w_bar == (0.3, -0.2)
    for bad in [dict(origin=0, round=1), dict(origin=1, round=0), dict(origin=1, round=1, dt=0.0),
                dict(origin=1, round=1, w_bar=np.array([np.nan, 0.0]))]:
        kw = {"w_bar": w, "dt": 4.0, **bad}
        with pytest.raises(ReportsError, match="report 0:"):
            Reports.one(**kw)


def table_of(origin: int, rnd: int, w: tuple[float, float], dt: float) -> Reports:
    return Reports.from_rows([ReportEntry(origin=origin, round=rnd, w_bar=w, dt=dt)])


def test_rows_a_receipt_names_are_left_out_and_the_rest_kept_in_order() -> None:
    from auvfleet.protocol.reports import NO_RECEIPT, fleet_index, read_receipt, receipt_bits, report_key

    ids = (3, 40, 41, 1000)
    have = {report_key(40, 1), report_key(1000, 2), report_key(3, 2)}
    receipt = read_receipt(fleet_index(ids), 2, receipt_bits(ids, have, range(1, 3)))
    rows = table((40, 1), (41, 1), (1000, 2), (3, 3), (7, 2), (3, 2))  # 7 is not in the fleet
    kept = rows.not_in(set(), receipt=receipt)
    assert list(zip(kept.origin.tolist(), kept.round.tolist())) == [(41, 1), (3, 3), (7, 2)]
    assert rows.not_in(set(), receipt=NO_RECEIPT) == rows
    assert not NO_RECEIPT and receipt
