"""The benchmarks' own measuring code: the transport floor of N echo processes (bench.bench_echo)."""

from __future__ import annotations

import pytest

from bench.bench_echo import echo_floor
from bench.bench_fleet import above_floor_ms


def test_the_echo_floor_times_every_config_on_one_set_of_processes_and_stops_them():
    figs = echo_floor(3, configs=[(2.0, 100), (1.5, 40)], steps=30, startup_timeout=120.0)
    assert [f["batch"] for f in figs] == [2.0, 1.5] and [f["payload"] for f in figs] == [100, 40]
    for f in figs:
        assert f["steps"] >= 30 and f["n"] == 3
        assert 0 < f["us_per_step"] < 1e6  # a step is a real round trip: neither free nor a second
        assert f["echo_cpu_us_per_step"] >= 0 and f["driver_cpu_us_per_step"] > 0


@pytest.mark.parametrize("kw", [dict(n=0, configs=[(1, 10)]), dict(n=2, configs=[(0.5, 10)]),
                                dict(n=2, configs=[(1, 0)]), dict(n=2, configs=[])])
def test_the_echo_floor_refuses_what_it_cannot_time(kw):
    with pytest.raises(ValueError):
        echo_floor(**kw)


def test_the_cost_above_the_floor_takes_the_floor_of_every_step_of_a_stop():
    fig = {"stop_ms": 40.0, "steps": 1000, "rounds": 20, "floor": {"us_per_step": 200.0}}
    assert above_floor_ms(fig) == pytest.approx(40.0 - 0.2 * 50)
    assert above_floor_ms({**fig, "floor": None}) is None


def test_repeated_runs_report_the_median_run_and_growth_within_each_repeat():
    from bench.bench_fleet import growth_ranges, median_run

    runs = [{"stop_ms": 9.0, "k": "a"}, {"stop_ms": 7.0, "k": "b"}, {"stop_ms": None, "k": "c"}, {"stop_ms": 8.0, "k": "d"}]
    chosen = median_run(runs)
    assert chosen["k"] == "d" and chosen["stop_ms_runs"] == [9.0, 7.0, None, 8.0]  # 7, 8, 9, (none): the 2nd
    assert median_run([{"stop_ms": 3.0}])["stop_ms_runs"] == [3.0]
    # repeat i against repeat i; a repeat without a cost is left out
    assert growth_ranges([10.0, 20.0, None], [45.0, 80.0, 50.0], 25, 100) == pytest.approx([1.125, 1.0])
