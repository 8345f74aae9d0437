"""The record tells the truth: outcome, faults, statuses; an impossible mission is refused.

Pure parts (auvfleet.world.record.outcome_of, auvfleet.faults.classify) and the CLI's refusal
of a mission ``auvfleet plan`` refuses (here in one process; the exit codes of runs
over Zenoh processes are in tests/test_outcome_processes.py).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from auvfleet.engine import run_inproc
from auvfleet.faults import LEASE_SLACK_S, ProcessFacts, classify, merge_process_faults
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import EXIT_CODES, EXIT_REFUSED, build_record, outcome_of

from .conftest import EXAMPLES, ROOT

UNREACHABLE = "target unreachable: condition 1 (eq. 2.11) needs 500 m/s > u_max = 15"


def impossible(tmp: Path) -> Path:
    """Example 3 with the leader's target moved to [50000, 0]: 500 m/s needed in 100 s, u_max 15."""
    text = (EXAMPLES / "example3.toml").read_text(encoding="utf-8")
    assert "target = [500.0, 0.0]" in text
    path = tmp / "impossible.toml"
    path.write_text(text.replace("target = [500.0, 0.0]", "target = [50000.0, 0.0]"), encoding="utf-8")
    return path


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "auvfleet.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


# --- outcome_of ------------------------------------------------------------------------------


def _record(**agents) -> dict:
    return {"aborted": None, "agents": {k: {"fault": None, "restarts": 0, **v} for k, v in agents.items()}}


def test_outcome_of_each_case() -> None:
    assert outcome_of(_record(a={}, b={})) == "complete"
    assert outcome_of(_record(a={}, b={"status": "lost", "lost_rounds": [3, 4]})) == "complete"  # the science
    assert outcome_of(_record(a={}, b={"fault": {"kind": "killed"}})) == "degraded"
    assert outcome_of(_record(a={"restarts": 1}, b={})) == "degraded"
    assert outcome_of({**_record(a={"fault": {"kind": "killed"}}), "aborted": "interrupted"}) == "aborted"
    assert EXIT_CODES == {"complete": 0, "degraded": 3, "aborted": 4} and EXIT_REFUSED == 2


def test_the_world_records_a_dead_agent_as_a_fault_and_the_run_degraded() -> None:
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"), seed=2, kill={5: 20.0})
    assert rec["outcome"] == "degraded" and rec["complete"] is False and rec["aborted"] is None
    fault = rec["agents"]["5"]["fault"]
    assert fault["kind"] == "vanished" and fault["t"] < 20.0 and "liveliness token vanished" in fault["why"]
    assert all(rec["agents"][i]["fault"] is None for i in "1234")
    whole = run_inproc(load_scenario(EXAMPLES / "example3.toml"), seed=2)
    assert whole["outcome"] == "complete" and whole["complete"] is True


# --- the launcher's merge ---------------------------------------------------------------------

VANISHED = {"kind": "vanished", "t": 12.0, "signal": None, "returncode": None, "why": "token", "noticed_at": 1000.0}


def test_a_process_gone_when_the_world_noticed_was_killed_or_exited() -> None:
    killed = classify(VANISHED, ProcessFacts(returncode=-signal.SIGKILL, exited_at=1000.05), aborted=False)
    assert killed["kind"] == "killed" and killed["signal"] == "SIGKILL" and killed["returncode"] == -9
    assert killed["t"] == 12.0 and "SIGKILL" in killed["why"]
    exited = classify(VANISHED, ProcessFacts(returncode=1, exited_at=1000.1), aborted=False)
    assert exited["kind"] == "exited" and exited["returncode"] == 1 and exited["signal"] is None


def test_a_process_alive_well_after_the_world_noticed_had_its_lease_expire() -> None:
    late = classify(VANISHED, ProcessFacts(returncode=4, exited_at=1000.0 + LEASE_SLACK_S + 2.0), aborted=False)
    assert late["kind"] == "lease" and late["returncode"] == 4 and "lease expired at t=12.000 s" in late["why"]
    cleaned = classify(VANISHED, ProcessFacts(returncode=-signal.SIGTERM, exited_at=1000.2, stopped_by_launcher=True),
                       aborted=False)  # fmt: skip
    assert cleaned["kind"] == "lease" and cleaned["signal"] == "SIGTERM"


def test_an_agent_the_world_never_saw_go_is_faulted_only_if_it_failed_by_itself() -> None:
    assert classify(None, ProcessFacts(returncode=0, exited_at=1.0), aborted=False) is None
    assert classify(None, ProcessFacts(returncode=130, exited_at=1.0, stopped_by_launcher=True), aborted=False) is None
    assert classify(None, ProcessFacts(returncode=1, exited_at=1.0), aborted=True) is None  # the abort explains it
    crashed = classify(None, ProcessFacts(returncode=1, exited_at=1.0), aborted=False)
    assert crashed["kind"] == "exited" and crashed["t"] is None


def test_merge_rewrites_the_faults_and_the_outcome() -> None:
    rec = _record(**{"1": {}, "2": {"fault": dict(VANISHED)}})
    rec.update(outcome="degraded", complete=False)
    merge_process_faults(rec, {1: ProcessFacts(0, 1001.0), 2: ProcessFacts(-9, 1000.01)})
    assert rec["agents"]["2"]["fault"]["kind"] == "killed" and rec["agents"]["1"]["fault"] is None
    assert rec["outcome"] == "degraded"
    rec = _record(**{"1": {}})
    merge_process_faults(rec, {1: ProcessFacts(2, 1001.0)})
    assert rec["outcome"] == "degraded" and rec["complete"] is False


# --- statuses: arrived, missed, reached -------------------------------------------------------


def test_example2_ends_outside_eps_and_says_so() -> None:
    """Example 2's gamma = 1 is below the true |w| (mean |(-1, 1)| = 1.41, the thesis's point):
    the leader flies its schedule to the end 20.6 m from the target, eps = 20."""
    rec = run_inproc(load_scenario(EXAMPLES / "example2.toml"))
    a = rec["agents"]["1"]
    assert a["final_error"] > rec["mission"]["epsilon"]
    assert a["status"] == "missed" and a["reached"] is False
    assert rec["outcome"] == "complete"  # the science, not a fault
    ok = run_inproc(load_scenario(EXAMPLES / "example1.toml"))["agents"]["1"]
    assert ok["status"] == "arrived" and ok["reached"] is True and ok["final_error"] <= 20.0


# --- an impossible mission ---------------------------------------------------------------------


def test_plan_run_world_and_sweep_refuse_an_unreachable_target_alike(tmp_path: Path) -> None:
    path = impossible(tmp_path)
    runs = {
        "plan": cli("plan", str(path)),
        "run": cli("run", str(path), "--out", str(tmp_path / "run"), "--no-plots", "--transport", "inproc"),
        "run zenoh": cli("run", str(path), "--out", str(tmp_path / "runz"), "--no-plots"),
        "world": cli("world", str(path), "--listen", "tcp/127.0.0.1:1", "--fleet", "f", "--out", str(tmp_path / "w")),
        "sweep": cli("sweep", str(path), "--set", "epsilon=10", "--seeds", "1", "--workers", "1",
                     "--out", str(tmp_path / "sweep")),
    }
    for what, p in runs.items():
        assert p.returncode == EXIT_REFUSED, (what, p.returncode, p.stderr[-2000:])
        assert UNREACHABLE in " ".join(p.stderr.split()), (what, p.stderr)
    for what in ("run", "world", "sweep"):
        assert "--force" in runs[what].stderr
    for d in ("run", "runz", "w", "sweep"):
        assert not (tmp_path / d / "summary.json").exists() and not (tmp_path / d / "sweep.csv").exists()


def test_a_sweep_refuses_only_the_grid_points_that_cannot_be_flown(tmp_path: Path) -> None:
    """u_max = 15 flies example 3, u_max = 4 cannot (5 m/s needed): the point is named and the
    sweep refused; without it the sweep runs, and with --force it runs and says so."""
    grid = ["sweep", str(EXAMPLES / "example3.toml"), "--seeds", "1", "--workers", "1"]
    bad = cli(*grid, "--set", "mission.u_max=15,4", "--out", str(tmp_path / "a"))
    assert bad.returncode == EXIT_REFUSED and "grid point 2/2 (mission.u_max=4.0)" in bad.stderr, bad.stderr
    assert not (tmp_path / "a" / "sweep.csv").exists()
    good = cli(*grid, "--set", "mission.u_max=15", "--out", str(tmp_path / "b"))
    assert good.returncode == 0, good.stderr
    assert json.loads((tmp_path / "b" / "sweep_summary.json").read_text())["forced"] == []
    forced = cli(*grid, "--set", "mission.u_max=15,4", "--out", str(tmp_path / "c"), "--force")
    assert forced.returncode == 0, forced.stderr
    doc = json.loads((tmp_path / "c" / "sweep_summary.json").read_text())
    assert doc["forced"] == ["mission.u_max=4.0: target unreachable: condition 1 (eq. 2.11) needs 5 m/s > u_max = 4"]
    assert doc["points"][1]["runs"] == 1 and doc["points"][1]["runs_with_missed"] == 1


def test_a_forced_impossible_mission_runs_and_misses_its_target(tmp_path: Path) -> None:
    path = impossible(tmp_path)
    p = cli("run", str(path), "--out", str(tmp_path / "run"), "--no-plots", "--transport", "inproc", "--force")
    assert p.returncode == EXIT_CODES["complete"], p.stderr[-2000:]
    assert "warning" in p.stderr and UNREACHABLE in " ".join(p.stderr.split())
    rec = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert rec["forced"] == [UNREACHABLE]
    assert rec["outcome"] == "complete"
    for a in rec["agents"].values():
        # it flew the whole schedule, 48 km short: not "arrived"
        assert a["status"] == "missed" and a["reached"] is False and a["final_error"] > 40_000
    assert "missed" in p.stdout and "forced" in p.stdout


def test_an_agent_that_never_answers_has_a_timeout_fault_and_the_run_is_aborted() -> None:
    from auvfleet.protocol.codec import decode_step, encode
    from auvfleet.protocol.messages import Ack
    from auvfleet.world.core import WorldCore

    w = WorldCore(load_scenario(EXAMPLES / "example3.toml"))
    for i, data in w.start():
        if i != 3:
            w.on_ack(i, encode(Ack(step=decode_step(data).step, agent=i)))
    assert w.waiting == {3}
    w.stalled(60.0)  # what the world shell does after stall_timeout s without an answer
    rec = build_record(w)
    assert rec["outcome"] == "aborted" and rec["aborted"] == "no answer from agents [3] for 60 s"
    assert rec["agents"]["3"]["fault"]["kind"] == "timeout" and "no answer to step 0" in rec["agents"]["3"]["fault"]["why"]
    assert all(rec["agents"][i]["fault"] is None for i in "1245")
