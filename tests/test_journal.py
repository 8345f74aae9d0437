"""The world's journal (world/journal.py): every fact as it happens; the record rebuilt from it.

Over Zenoh processes the same is checked in tests/test_processes.py (complete runs, and a
SIGKILL of the world half-way).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from auvfleet.cli import app
from auvfleet.engine import build_agents, run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.core import WorldCore
from auvfleet.world.events import EventsWriter, read_events
from auvfleet.world.journal import JournalError, header, parse_lines, scenario_sha256
from auvfleet.world.record import build_record, comparable
from auvfleet.world.replay import rebuild_record, replay

from .conftest import EXAMPLES

STRESS = Path(__file__).parent / "data" / "stress.toml"


def _on_disk(obj):
    """What a JSON file gives back (tuples become lists)."""
    return json.loads(json.dumps(obj))


def _run(path: Path, overrides: dict | None = None, **kw) -> tuple[dict, list[dict]]:
    journal: list[dict] = []
    rec = run_inproc(load_scenario(path, overrides=overrides), journal=journal, **kw)
    return rec, journal


CASES = {
    "example1": (EXAMPLES / "example1.toml", {}),
    "example1-h2": (EXAMPLES / "example1.toml", {"strategy": "h2"}),
    "example3": (EXAMPLES / "example3.toml", {}),
    "example3-tree-mst": (EXAMPLES / "example3.toml", {"strategy": "h2", "dissemination": "tree-mst"}),
    "example3-agent-killed": (EXAMPLES / "example3.toml", {"kill": {5: 30.0}}),
    # an agent that comes back and is re-admitted (its stops before and after, restarts, rejoins)
    "example3-agent-back": (EXAMPLES / "example3.toml", {"kill": {3: 30.0}, "revive": {3: (45.0, "restart")}}),
    # the leader killed, a successor takes over: every change of leader is journaled
    "example3-leader-killed": (EXAMPLES / "example3.toml",
                               {"kill": {1: 30.0}, "overrides": {"leadership.takeover_rounds": 1}}),
    "unicycle": (EXAMPLES / "example1-unicycle.toml", {}),
    "stress": (STRESS, {}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_rebuilt_record_of_a_complete_run_is_the_worlds_own(case):
    path, kw = CASES[case]
    rec, journal = _run(path, **kw)
    assert rec["aborted"] is None and rec["outcome"] == ("degraded" if kw.get("kill") else "complete")
    rebuilt = rebuild_record(_on_disk(journal))
    assert comparable(_on_disk(rebuilt)) == comparable(_on_disk(rec))
    # and what comparable leaves out but a journal knows
    assert set(rebuilt) == set(rec) - {"mission_s", "agent_logs"}  # (those the engine measures)
    assert (rebuilt["transport"], _on_disk(rebuilt["rejections"])) == ("inproc", _on_disk(rec["rejections"]))


def test_the_journal_says_what_happened_in_order():
    rec, journal = _run(EXAMPLES / "example3.toml", kill={5: 30.0})
    kinds = [e["kind"] for e in journal]
    assert kinds[0] == "header" and kinds[-1] == "end" and kinds.count("header") == kinds.count("end") == 1
    assert journal[-1]["aborted"] is None
    stops = [e for e in journal if e["kind"] == "stop"]
    assert len(stops) == sum(len(a["stops"]) for a in rec["agents"].values())
    assert [e for e in journal if e["kind"] == "vehicle" and e.get("status") == "dead"] == [
        {"kind": "vehicle", "t": pytest.approx(30.0, abs=4.0), "agent": 5, "status": "dead"}
    ]
    times = [e["t"] for e in journal if "t" in e]
    assert times == sorted(times)  # true time never goes back
    # the header alone rebuilds the same world
    head = journal[0]
    assert head["scenario_sha256"] == scenario_sha256(load_scenario(EXAMPLES / "example3.toml"))
    assert (head["seed"], head["strategy"], head["dissemination"], head["transport"]) == (1, "h1", "broadcast", "inproc")
    assert head["schedule"] == rec["schedule"]


def test_a_journal_cut_anywhere_gives_the_run_so_far():
    """Cut after any entry: the record has every stop journaled so far, each as in the full run."""
    rec, journal = _run(EXAMPLES / "example3.toml", dissemination="tree-bfs")
    journal = _on_disk(journal)
    full = _on_disk(rec)
    for cut in (1, 2, len(journal) // 3, len(journal) // 2, len(journal) - 1):
        part = rebuild_record(journal[:cut])
        assert part["complete"] is False and part["outcome"] == "aborted"
        assert "journal stops at t" in part["aborted"]
        assert part["schedule"] == full["schedule"] and part["mission"]["t0"] == full["mission"]["t0"]
        n = 0
        for i, a in part["agents"].items():
            ref = full["agents"][i]["stops"]
            for s, s_ref in zip(a["stops"], ref):
                if s["t_depart"] is None:  # not yet left at the cut
                    s = {**s, "t_depart": s_ref["t_depart"]}
                assert s == s_ref
            n += len(a["stops"])
        assert n == sum(e["kind"] == "stop" for e in journal[:cut])
        assert part["connectivity"] == full["connectivity"][:len(part["connectivity"])]


def test_drained_batch_by_batch_to_events_jsonl_it_rebuilds_the_same_record(tmp_path):
    """As the world's shell does it: drained after every batch, appended, read back."""
    scn = load_scenario(EXAMPLES / "example3.toml")
    w = WorldCore(scn, dissemination="tree-mst")
    agents = build_agents(scn, strategy=w.strategy, dissemination=w.dissemination)
    sizes = []
    with EventsWriter(tmp_path) as events:
        events.write(w.drain_journal())
        assert read_events(events.path) == ([_on_disk(header(
            scenario=w.scn, seed=w.seed, strategy=w.strategy, dissemination=w.dissemination, transport=w.transport,
            forced=w.forced, schedule=w.schedule.to_dict(),
        ))], None)  # flushed: there at once
        assert w.drain_journal() == []  # nothing new: nothing to write
        out = w.start()
        while not w.done:
            for i, data in out:
                w.on_ack(i, agents[i].on_step_bytes(data))
            out = [] if w.done else w.advance()
            batch = w.drain_journal()
            sizes.append(len(batch))
            events.write(batch)
    entries, cut = read_events(tmp_path / "events.jsonl")
    assert cut is None and entries[-1]["kind"] == "end"
    assert max(sizes) < len(entries) / 10  # written as it went, not at the end
    assert comparable(rebuild_record(entries)) == comparable(_on_disk(build_record(w)))
    ref = run_inproc(scn, dissemination="tree-mst")
    assert comparable(_on_disk(build_record(w))) == comparable(_on_disk(ref))


def test_a_cut_off_last_line_is_left_out_and_said(tmp_path):
    rec, journal = _run(EXAMPLES / "example1.toml")
    lines = [json.dumps(e) + "\n" for e in journal]
    text = "".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2]  # killed mid-write
    (tmp_path / "events.jsonl").write_text(text)
    entries, note = read_events(tmp_path / "events.jsonl")
    assert len(entries) == len(journal) - 1
    assert note and "line %d is cut off" % len(journal) in note and "ignored" in note
    assert rebuild_record(entries)["complete"] is False  # the end was on the lost line


@pytest.mark.parametrize(
    "lines, match",
    [
        (['{"kind": "header"\n', '{"kind": "end", "t": 0, "aborted": null}\n'], "line 1: not JSON"),
        (['[1, 2]\n'], "line 1: an entry is a JSON object"),
    ],
)
def test_a_bad_line_before_the_last_is_an_error(lines, match):
    with pytest.raises(JournalError, match=match):
        parse_lines(lines)


def _journal() -> list[dict]:
    return _on_disk(_run(EXAMPLES / "example1.toml")[1])


@pytest.mark.parametrize(
    "spoil, match",
    [
        (lambda j: j[1:], "does not start with its header"),
        (lambda j: [{**j[0], "version": 99}, *j[1:]], "journal version 99"),
        (lambda j: [{**j[0], "scenario_sha256": "0" * 64}, *j[1:]], "does not match its scenario_sha256"),
        (lambda j: [{**j[0], "scenario": {"name": "x"}}, *j[1:]], "the header: ValidationError"),
        (lambda j: [{k: v for k, v in j[0].items() if k != "seed"}, *j[1:]], "the header: KeyError: 'seed'"),
        (lambda j: [*j[:2], {"kind": "warp"}, *j[2:]], "entry 3: unknown kind 'warp'"),
        (lambda j: [*j[:2], {"kind": "stop", "agent": 7, "stop": {}}, *j[2:]], "agent 7, who is not in the scenario"),
        (lambda j: [*j[:2], {"kind": "vehicle", "t": 0, "agent": 1, "mood": "good"}], "no attribute 'mood'"),
        (lambda j: [*j[:2], {"kind": "totals", "t": 0}], r"entry 3 \(totals\): KeyError"),
    ],
)
def test_a_journal_that_cannot_be_replayed_says_why(spoil, match):
    with pytest.raises(JournalError, match=match):
        replay(spoil(_journal()))


def test_auvfleet_record_rebuilds_summary_json(tmp_path):
    runner = CliRunner()
    out = tmp_path / "run"
    res = runner.invoke(app, ["run", str(EXAMPLES / "example3.toml"), "--transport", "inproc", "--out", str(out),
                              "--no-plots"])  # fmt: skip
    assert res.exit_code == 0, res.output
    written = json.loads((out / "summary.json").read_text())
    (out / "summary.json").unlink()
    res = runner.invoke(app, ["record", str(out)])
    assert res.exit_code == 0, res.output
    assert "130 stops to t = " in res.output and "(complete)" in res.output
    rebuilt = json.loads((out / "summary.json").read_text())
    assert comparable(rebuilt) == comparable(written)
    assert rebuilt["wall_s"] is None  # only the processes knew it
    # rebuilt over an existing summary.json, its wall-clock fields are kept
    (out / "summary.json").write_text(json.dumps(written))
    res = runner.invoke(app, ["record", str(out)])
    assert res.exit_code == 0, res.output
    assert json.loads((out / "summary.json").read_text())["wall_s"] == written["wall_s"] > 0
    # a journal cut off mid-line: said, and the record of the run so far
    lines = (out / "events.jsonl").read_text().splitlines(keepends=True)
    (out / "events.jsonl").write_text("".join(lines[: len(lines) // 2]) + lines[len(lines) // 2][:10])
    res = runner.invoke(app, ["record", str(out)])
    assert res.exit_code == 0, res.output
    assert "is cut off" in res.output and "incomplete" in res.output
    part = json.loads((out / "summary.json").read_text())
    assert part["complete"] is False and part["outcome"] == "aborted"
    assert 0 < sum(len(a["stops"]) for a in part["agents"].values()) < 130


def test_auvfleet_record_without_a_journal_says_so(tmp_path):
    res = CliRunner().invoke(app, ["record", str(tmp_path)])
    assert res.exit_code == 2 and "no events.jsonl" in res.output


def test_the_launchers_record_of_a_dead_world_is_rebuilt_from_its_journal(tmp_path):
    from auvfleet.launcher import LaunchOptions, _partial_record

    path = EXAMPLES / "example3.toml"
    scn = load_scenario(path)
    said: list[str] = []
    opts = LaunchOptions(scenario_path=path, out_dir=tmp_path)
    # no journal at all (the world never started): nothing happened, but the plan is known
    rec = _partial_record(scn, opts, "world exited with code 1 without a record", said.append)
    assert (rec["complete"], rec["outcome"], rec["aborted"]) == (False, "aborted", "world exited with code 1 without a record")
    assert rec["mission"]["t_target"] == 100.0 and rec["schedule"]["n_waypoints"] == 25 and rec["connectivity"] == []
    assert all(a["stops"] == [] and a["status"] == "incomplete" for a in rec["agents"].values())
    # a journal cut off mid-line: everything before the cut, and the cut said
    full, journal = _run(path)
    lines = [json.dumps(e) + "\n" for e in journal]
    (tmp_path / "events.jsonl").write_text("".join(lines[:300]) + lines[300][:7])
    rec = _partial_record(scn, opts, "world exited with code -9 without a record", said.append)
    assert rec["aborted"].startswith("world exited with code -9 without a record; the record is rebuilt from events.jsonl")
    assert "line 301 is cut off" in rec["aborted"]
    assert rec["outcome"] == "aborted" and rec["complete"] is False
    assert sum(len(a["stops"]) for a in rec["agents"].values()) == sum(e["kind"] == "stop" for e in journal[:300])
    assert rec["connectivity"] == _on_disk(full["connectivity"][: len(rec["connectivity"])])
    # a journal that cannot be replayed: said, and the empty record
    (tmp_path / "events.jsonl").write_text('{"kind": "stop"}\n')
    rec = _partial_record(scn, opts, "world died", said.append)
    assert "events.jsonl unreadable" in rec["aborted"] and any("cannot be rebuilt" in s for s in said)
    assert rec["mission"]["t_target"] == 100.0
