"""The watcher's CPU budget (auvfleet/cpu_budget.py): a token bucket of CPU time, and the pace it sets."""

from __future__ import annotations

import pytest

from auvfleet.cpu_budget import CpuBudget, Pace


class Clocks:
    """A wall clock and a process CPU clock the test moves by hand."""

    def __init__(self) -> None:
        self.wall = 100.0
        self.cpu = 5.0

    def budget(self, share: float, burst_s: float = 0.004, start_s: float | None = None) -> CpuBudget:
        return CpuBudget(share, burst_s=burst_s, start_s=burst_s if start_s is None else start_s, cpu=lambda: self.cpu,
                         clock=lambda: self.wall)


@pytest.mark.parametrize("share", [0.0, -0.1, 1.5, float("nan")])
def test_a_share_outside_zero_to_one_is_refused(share: float) -> None:
    with pytest.raises(ValueError, match="share"):
        CpuBudget(share)


def test_a_burst_must_be_positive_and_the_start_within_it() -> None:
    with pytest.raises(ValueError, match="burst"):
        CpuBudget(0.1, burst_s=0.0)
    for start in (-0.001, 0.005):
        with pytest.raises(ValueError, match="start"):
            CpuBudget(0.1, burst_s=0.004, start_s=start)


def test_by_default_a_budget_starts_with_no_credit_the_fleet_first() -> None:
    c = Clocks()
    b = CpuBudget(0.02, cpu=lambda: c.cpu, clock=lambda: c.wall)
    assert b.credit() == 0.0 and b.wait_s() == pytest.approx(0.001 / 0.02)  # (half the 2 ms burst, at 2 %)
    c.wall += 0.05
    assert b.wait_s() == 0.0
    c.cpu += 0.5
    b.restart()
    assert b.credit() == 0.0


def test_credit_accrues_at_the_share_and_is_capped_at_the_burst() -> None:
    c = Clocks()
    b = c.budget(0.05)
    assert b.credit() == pytest.approx(0.004)
    c.cpu += 0.010  # 10 ms spent at once: 6 ms owed
    assert b.credit() == pytest.approx(-0.006)
    c.wall += 0.1  # 0.1 s at 5 %: 5 ms back
    assert b.credit() == pytest.approx(-0.001)
    c.wall += 10.0  # a long rest gives back no more than the burst
    assert b.credit() == pytest.approx(0.004)


def test_wait_is_until_half_the_burst_is_back() -> None:
    c = Clocks()
    b = c.budget(0.05)
    assert b.wait_s() == 0.0
    c.cpu += 0.010
    assert b.wait_s() == pytest.approx((0.002 + 0.006) / 0.05)
    c.wall += (0.002 + 0.006) / 0.05
    assert b.credit() == pytest.approx(0.002)
    assert b.wait_s() == 0.0


def test_restart_forgives_what_was_spent_before() -> None:
    c = Clocks()
    b = c.budget(0.1)
    c.cpu += 1.0
    assert b.credit() < 0
    b.restart()
    assert b.credit() == pytest.approx(0.004)


def test_a_worker_that_obeys_it_spends_its_share_on_average() -> None:
    """Work of 0.6 ms a step, as long as the budget allows, over 10 s: about 5 % of a CPU (and never over)."""
    c = Clocks()
    b = c.budget(0.05)
    start_cpu, start_wall = c.cpu, c.wall
    while c.wall - start_wall < 10.0:
        wait = b.wait_s()
        if wait:
            c.wall += wait
        else:
            c.cpu += 0.0006
            c.wall += 0.0006
    share = (c.cpu - start_cpu) / (c.wall - start_wall)
    assert 0.045 < share <= 0.05 + 0.004 / 10.0


def _pace(c: Clocks, share: float | None = 0.05) -> Pace:
    return Pace(c.budget(share) if share else None, batch=16, quiet_s=0.5, clock=lambda: c.wall)


def _after_header(p: Pace, n: int) -> tuple[int, float]:
    """The header alone first, whatever the budget; then what comes of the rest (the cursor at 1)."""
    assert p.next(n, 0, lambda: False) == (1, 0.0)
    return p.next(n, 1, lambda: False)


def test_while_the_fleet_runs_lines_go_in_batches_and_wait_when_over_budget() -> None:
    c = Clocks()
    p = _pace(c)
    take, wait = _after_header(p, 300)
    assert (take, wait) == (16, 0.0) and p.running
    c.cpu += 0.010  # that batch cost 10 ms
    take, wait = p.next(300, 16, lambda: False)
    assert take == 0 and wait == pytest.approx((0.002 + 0.006) / 0.05)
    c.wall += wait
    assert p.next(300, 16, lambda: False) == (16, 0.0)
    assert p.held_s == pytest.approx(wait)


def _held(c: Clocks, spent_s: float) -> Pace:
    """A pace whose fleet runs (300 lines), held after its first batch cost ``spent_s`` of CPU."""
    p = _pace(c)
    _after_header(p, 300)
    c.cpu += spent_s
    assert p.next(300, 16, lambda: False)[0] == 0
    return p


def test_once_the_end_entry_is_in_the_journal_everything_goes_at_once() -> None:
    c = Clocks()
    p = _held(c, 0.010)
    c.wall += 0.01
    asked: list[int] = []
    take, wait = p.next(598, 16, lambda: asked.append(1) or True)  # the rest arrived, the end last
    assert (take, wait) == (598 - 16, 0.0) and not p.running and p.ended and asked == [1]
    assert p.caught_up() == pytest.approx(0.01)
    assert p.caught_up() == 0.0  # said once
    assert p.next(598, 598, lambda: pytest.fail("the journal did not grow: not asked")) == (0, 0.0)


def test_a_journal_that_stops_growing_is_caught_up_with_no_end_entry() -> None:
    """A world that died writes no end entry: after quiet_s the watcher is no longer held."""
    c = Clocks()
    p = _held(c, 0.050)
    c.wall += 0.49
    assert p.next(300, 16, lambda: False)[0] == 0  # (still owed: held)
    c.wall += 0.02
    assert p.next(300, 16, lambda: False) == (284, 0.0) and not p.running


def test_the_budget_restarts_when_the_fleet_runs_again() -> None:
    """Work done unlimited (catching up) is not owed once lines come again."""
    c = Clocks()
    p = _pace(c)
    _after_header(p, 300)
    c.wall += 1.0
    assert p.next(300, 16, lambda: False) == (284, 0.0)  # quiet: all of it
    c.cpu += 0.5  # feeding it cost half a second
    assert p.next(320, 300, lambda: False) == (16, 0.0)  # grew again: running, with a fresh budget


def test_without_a_budget_everything_goes_at_once() -> None:
    c = Clocks()
    p = _pace(c, share=None)
    assert _after_header(p, 300) == (299, 0.0) and not p.running
    c.cpu += 10.0
    assert p.next(600, 300, lambda: False) == (300, 0.0)


def test_catching_up_between_rounds_of_a_paced_fleet_is_said_at_most_every_ten_seconds() -> None:
    c = Clocks()
    p = _pace(c)
    said = []
    for _ in range(5):  # a round's lines, more than the budget, then a pause of a second
        n = 300 * (len(said) + 1)
        p.next(n, n - 299, lambda: False)
        c.cpu += 0.010
        c.wall += 0.001
        assert p.next(n, n - 284, lambda: False)[0] == 0  # held
        c.wall += 0.6
        assert p.next(n, n - 284, lambda: False)[1] == 0.0  # quiet: no longer held
        said.append(p.caught_up())
    assert said[0] == pytest.approx(0.6) and said[1:] == [0.0] * 4  # (the next four within 10 s of it: not yet)
    c.wall += 10.0
    assert p.caught_up() == pytest.approx(4 * 0.6)


def test_forgive_clears_what_the_set_up_cost() -> None:
    c = Clocks()
    p = _pace(c)
    _after_header(p, 300)
    c.cpu += 0.030  # the header's channels
    p.forgive()
    assert p.next(300, 16, lambda: False) == (16, 0.0)
    _pace(c, share=None).forgive()  # (no budget: nothing to forgive)


def test_what_was_spent_before_the_first_line_is_not_owed() -> None:
    """The process's start (imports, opening its Zenoh session) comes before the fleet is seen to run."""
    c = Clocks()
    p = _pace(c)
    assert p.next(0, 0, lambda: False) == (0, 0.0) and not p.running
    c.cpu += 0.1
    assert p.next(1, 0, lambda: False) == (1, 0.0) and p.running


def test_the_header_goes_at_once_with_no_credit_and_the_next_line_waits() -> None:
    c = Clocks()
    p = Pace(c.budget(0.001, start_s=0.0), batch=16, quiet_s=0.5, clock=lambda: c.wall)
    assert p.next(300, 0, lambda: False) == (1, 0.0)
    p.forgive()
    take, wait = p.next(300, 1, lambda: False)
    assert take == 0 and wait == pytest.approx(0.002 / 0.001)
