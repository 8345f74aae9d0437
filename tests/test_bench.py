"""The benchmarks' own measuring code: the transport floor of N echo processes (bench.bench_echo)."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from bench.bench_echo import _timed, echo_floor
from bench.bench_echo import main as bench_echo_main
from bench.bench_fleet import above_floor_ms

ROOT = Path(__file__).resolve().parents[1]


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


def test_the_echo_floor_starts_every_process_but_steps_only_the_active_ones():
    figs = echo_floor(4, configs=[(2.0, 100)], steps=30, startup_timeout=120.0, active=2)
    (f,) = figs
    assert f["n"] == 4 and f["active"] == 2 and f["steps"] >= 30
    assert 0 < f["us_per_step"] < 1e6
    assert f["echo_cpu_us_per_step"] >= 0 and f["driver_cpu_us_per_step"] > 0
    assert echo_floor(2, configs=[(1.0, 10)], steps=5, startup_timeout=120.0)[0]["active"] == 2  # default: all


class _EchoBus:
    """A bus whose inbox answers each step published with one ack, and records the keys."""

    def __init__(self) -> None:
        self.keys: list[str] = []
        self.batches: list[int] = []
        self._pending = 0
        self.inbox = self

    def publish(self, key: str, payload: bytes) -> None:
        self.keys.append(key)
        self._pending += 1

    def get(self, timeout: float):
        if not self._pending:
            return None  # nothing in flight: the timer would wait for an ack that never comes
        if self._pending == len(self.keys) - sum(self.batches):
            self.batches.append(self._pending)
        self._pending -= 1
        return SimpleNamespace(tag="ack")


def test_only_the_first_active_processes_are_stepped_round_robin_in_batches_of_at_most_active():
    bus = _EchoBus()
    fig = _timed(bus, [], 5, batch=3.0, payload=8, steps=7, active=2)
    assert fig["n"] == 5 and fig["active"] == 2 and fig["steps"] == 8  # whole batches, capped at 2
    assert bus.batches == [2, 2, 2, 2]
    assert bus.keys == [f"echo/step/{i % 2}" for i in range(8)]
    bus = _EchoBus()
    assert _timed(bus, [], 3, batch=1.0, payload=8, steps=4)["active"] == 3
    assert bus.keys == ["echo/step/0", "echo/step/1", "echo/step/2", "echo/step/0"]


@pytest.mark.parametrize("active", [0, -1, 5])
def test_the_echo_floor_refuses_an_active_count_outside_1_to_n(active, monkeypatch):
    def popen(*args, **kwargs):
        raise AssertionError("an echo process was started before the active count was checked")

    monkeypatch.setattr("bench.bench_echo.subprocess.Popen", popen)
    with pytest.raises(ValueError, match="active must be between 1 and n = 4"):
        echo_floor(4, configs=[(1, 10)], steps=10, active=active)


def test_the_cli_refuses_more_active_processes_than_agents(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["bench_echo", "--agents", "3", "--active", "4"])
    with pytest.raises(SystemExit) as exc:
        bench_echo_main()
    assert exc.value.code == 2 and "--active must be between 1 and --agents (3)" in capsys.readouterr().err


def test_the_cost_above_the_floor_takes_the_floor_of_every_step_of_a_stop():
    fig = {"stop_ms": 40.0, "steps": 1000, "rounds": 20, "floor": {"us_per_step": 200.0}}
    assert above_floor_ms(fig) == pytest.approx(40.0 - 0.2 * 50)
    assert above_floor_ms({**fig, "floor": None}) is None


def test_growth_if_linear_above_the_floor_is_the_floors_share_of_the_growth():
    from bench.bench_fleet import growth_if_linear_above_floor

    # 25 agents: 40 ms a stop, 10 of it floor (50 steps x 200 us); 100 agents: floor 250 us/step, 200 steps
    fa = {"stop_ms": 40.0, "steps": 1000, "rounds": 20, "floor": {"us_per_step": 200.0}}
    fb = {"stop_ms": 175.0, "steps": 4000, "rounds": 20, "floor": {"us_per_step": 250.0}}
    # floor_b = 50 ms; the 30 ms above the floor x 4 = 120 ms; (50 + 120) / 160
    assert growth_if_linear_above_floor(fa, fb, 25, 100) == pytest.approx(170.0 / 160.0)
    # a floor that does not grow per step leaves exactly linear growth
    flat = {**fb, "floor": {"us_per_step": 200.0}}
    assert growth_if_linear_above_floor(fa, flat, 25, 100) == pytest.approx(1.0)
    assert growth_if_linear_above_floor(fa, {**fb, "floor": None}, 25, 100) is None


def test_repeated_runs_report_the_median_run_and_growth_within_each_repeat():
    from bench.bench_fleet import growth_ranges, median_run

    runs = [{"stop_ms": 9.0, "k": "a"}, {"stop_ms": 7.0, "k": "b"}, {"stop_ms": None, "k": "c"}, {"stop_ms": 8.0, "k": "d"}]
    chosen = median_run(runs)
    assert chosen["k"] == "d" and chosen["stop_ms_runs"] == [9.0, 7.0, None, 8.0]  # 7, 8, 9, (none): the 2nd
    assert median_run([{"stop_ms": 3.0}])["stop_ms_runs"] == [3.0]
    # repeat i against repeat i; a repeat without a cost is left out
    assert growth_ranges([10.0, 20.0, None], [45.0, 80.0, 50.0], 25, 100) == pytest.approx([1.125, 1.0])


def test_the_agents_cpu_split_is_summed_from_their_last_words(tmp_path):
    from bench.bench_fleet import agent_cpu_split

    assert agent_cpu_split(tmp_path) is None  # no logs
    (tmp_path / "agent-1.log").write_text(
        "2026-12-13 agent-1 INFO ready\n"
        "2026-12-13 agent-1 INFO cpu: 0.050 s to the first step; 0.030 s from it over 40 steps, 750 us a step, "
        "0.020 s of it in the core\n"
    )
    (tmp_path / "agent-2.log").write_text(
        "x INFO cpu: 0.070 s to the first step; 0.010 s from it over 10 steps, 1000 us a step, 0.004 s of it in the core\n"
    )
    (tmp_path / "agent-3.log").write_text("x INFO it died before its last words\n")
    split = agent_cpu_split(tmp_path)
    assert split["agents"] == 2 and split["steps"] == 50
    assert split["core_us_per_step"] == pytest.approx(0.024 / 50 * 1e6)
    assert split["outside_us_per_step"] == pytest.approx((0.040 - 0.024) / 50 * 1e6)
    assert split["start_cpu_s"] == pytest.approx(0.12)


def test_a_missions_batches_are_every_step_the_world_sent_in_the_order_it_sent_them():
    from auvfleet.engine import run_inproc
    from bench.bench_bound import mission_batches
    from auvfleet.protocol.scenario import load_scenario

    scn = load_scenario(ROOT / "examples" / "example3.toml")
    batches = mission_batches(scn)
    rec = run_inproc(scn)
    assert len(batches) == rec["mission"]["batches"] and sum(map(len, batches)) == rec["mission"]["steps"]
    assert batches[0] == [(n, batches[0][n][1]) for n in range(len(scn.agents))]  # the start: every agent
    for batch in batches:
        indexes = [i for i, _ in batch]
        assert indexes == sorted(set(indexes)) and all(0 <= i < len(scn.agents) for i in indexes)
        assert all(size > 0 for _, size in batch)


def test_the_work_of_a_mission_in_process_is_its_world_and_slowest_agents_and_the_idle_is_left_out():
    from bench.bench_bound import timed_inproc
    from auvfleet.protocol.scenario import load_scenario

    scn = load_scenario(ROOT / "examples" / "example1.toml")
    hot = timed_inproc(scn)
    idled = timed_inproc(scn, gap_s=0.02)
    assert hot["batches"] == idled["batches"] > 0 and hot["stops"] == idled["stops"] > 0
    for fig in (hot, idled):
        assert 0 < fig["critical_s"] <= fig["loop_s"] * 1.05  # (the loop's own bookkeeping is not work)
    # the gaps themselves (20 ms a batch) are not counted: what is left (the work, run cold, and each sleep's
    # overshoot) is far less than them, on a loaded machine too (2 ms gaps were within a loaded run's overshoot)
    assert idled["loop_s"] < 0.02 * idled["batches"]


def test_a_replay_steps_the_given_processes_batch_after_batch_and_stops_them():
    from bench.bench_echo import echo_replay

    walls = echo_replay(2, [[(0, 100), (1, 50)], [(1, 10)]] * 20, repeats=3, startup_timeout=120.0)
    assert len(walls) == 3 and all(0 < w < 30 for w in walls)  # 60 real round trips: neither free nor stuck


@pytest.mark.parametrize("n, batches", [(0, [[(0, 1)]]), (2, []), (2, [[(2, 10)]]), (2, [[(0, 0)]])])
def test_a_replay_refuses_what_it_cannot_replay_before_starting_anything(n, batches, monkeypatch):
    from bench.bench_echo import echo_replay

    def popen(*args, **kwargs):
        raise AssertionError("an echo process was started before the batches were checked")

    monkeypatch.setattr("bench.bench_echo.subprocess.Popen", popen)
    with pytest.raises(ValueError):
        echo_replay(n, batches, repeats=1)
