"""Bring your own vehicle software: an agent written from docs/protocol.md alone flies with auvfleet's.

tests/doc_agent.py imports only zenoh, msgpack and the standard library. Its record must
equal the one auvfleet's own agent gives for the same scenario and seed
(world.record.comparable), in one process (the world core driving it directly) and as
its own process over Zenoh (``auvfleet run --external-agent``).
"""

from __future__ import annotations

import ast
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

from auvfleet import engine
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, ROOT, pid_alive

DOC_AGENT = Path(__file__).with_name("doc_agent.py")
sys.path.insert(0, str(DOC_AGENT.parent))
import doc_agent  # noqa: E402  (the script, as a module: no auvfleet import in it)

#: what an agent that leaves out Listen changes in the record: only the world's work
#: (steps it sent, their batches) and the frames the radio filtered for it
NOT_OPTIONAL = {("mission", "steps"), ("mission", "batches"), ("radio", "rx_filtered")}


def test_doc_agent_imports_only_zenoh_msgpack_and_the_standard_library():
    tree = ast.parse(DOC_AGENT.read_text())
    names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    outside = {n for n in names if n not in sys.stdlib_module_names} - {"__future__"}
    assert outside == {"zenoh", "msgpack"}


def _inproc(path: Path, who: int | None, *, optional: bool = True, **kw) -> dict:
    """The record of a run in one process, agent ``who`` (None: nobody) replaced by the doc agent."""
    scn = load_scenario(path)
    if who is None:
        return engine.run_inproc(scn, **kw)
    orig = engine.build_agents

    def build(scenario, **k):
        agents = orig(scenario, **k)
        cfg = doc_agent.Config(str(path), who, strategy=k.get("strategy"), dissemination=k.get("dissemination"))
        agents[who] = doc_agent.Agent(cfg, optional=optional)
        return agents

    engine.build_agents = build
    try:
        return engine.run_inproc(scn, **kw)
    finally:
        engine.build_agents = orig


def _differences(a, b, path=()) -> set[tuple]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = set()
        for k in set(a) | set(b):
            out |= {path + (k,)} if (k not in a or k not in b) else _differences(a[k], b[k], path + (k,))
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return set().union(*(_differences(x, y, path) for x, y in zip(a, b)))
    return set() if a == b else {path}


@pytest.mark.parametrize(("example", "who", "strategy", "seed"), [
    ("example1.toml", 1, "h1", 1), ("example1.toml", 1, "h2", 1), ("example1.toml", 1, "h1", 7),
    ("example3.toml", 3, "h1", 1), ("example3.toml", 2, "h2", 2),
    ("example5.toml", 5, "h1", 1),  # lost at stops 1-2, navigating alone, rejoined at stop 3
    ("example5.toml", 5, "h2", 3),
])
def test_doc_agent_gives_the_same_record_in_process(example, who, strategy, seed):
    real = _inproc(EXAMPLES / example, None, strategy=strategy, seed=seed)
    mine = _inproc(EXAMPLES / example, who, strategy=strategy, seed=seed)
    assert comparable(mine) == comparable(real)
    assert real["agents"][str(who)]["stops"]  # (it flew)


def test_the_lost_and_rejoined_path_is_exercised():
    real = _inproc(EXAMPLES / "example5.toml", None, seed=1)  # (seed re-chosen with the block current draws)
    assert real["agents"]["5"]["lost_rounds"] and real["agents"]["5"]["rejoined_rounds"]


def test_leaving_out_listen_changes_only_the_steps_and_the_filtered_frames():
    real = _inproc(EXAMPLES / "example3.toml", None)
    bare = _inproc(EXAMPLES / "example3.toml", 3, optional=False)
    assert _differences(comparable(real), comparable(bare)) == NOT_OPTIONAL
    assert bare["mission"]["steps"] > real["mission"]["steps"]  # Listen only saves steps
    # single agent: nothing to filter, the same record
    assert comparable(_inproc(EXAMPLES / "example1.toml", 1, optional=False)) == comparable(
        _inproc(EXAMPLES / "example1.toml", None))


def test_doc_agent_refuses_what_it_does_not_implement(tmp_path):
    with pytest.raises(doc_agent.Unsupported, match="dissemination 'tree-bfs'"):
        doc_agent.Config(str(EXAMPLES / "example3.toml"), 3, strategy=None, dissemination="tree-bfs")
    with pytest.raises(doc_agent.Unsupported, match="leader of a fleet"):
        doc_agent.Config(str(EXAMPLES / "example3.toml"), 1, strategy=None, dissemination=None)


# ------------------------------------------------------------------ as its own process
def _fly_external(tmp_path: Path, example: str, who: int, *extra: str) -> tuple[dict, subprocess.CompletedProcess, str]:
    """``auvfleet run --external-agent who`` with tests/doc_agent.py as that agent; (record, agent, launcher output)."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / example), "--out", str(out),
           "--external-agent", str(who), "--no-plots", "--external-timeout", "60"]
    launcher = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    agent = None
    try:
        deadline = time.monotonic() + 30
        line = ""
        while time.monotonic() < deadline:
            line = launcher.stdout.readline()
            if line.startswith(f"start agent {who}: ") or not line:
                break
        assert line.startswith(f"start agent {who}: "), line
        printed = shlex.split(line.split(": ", 1)[1])
        opt = {k: printed[printed.index(k) + 1]
               for k in ("--connect", "--fleet", "--id", "--strategy", "--dissemination") if k in printed}
        agent = subprocess.Popen(
            [sys.executable, str(DOC_AGENT), str(EXAMPLES / example), *(x for kv in opt.items() for x in kv), *extra],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        rest, _ = launcher.communicate(timeout=90)
        a_out, a_err = agent.communicate(timeout=15)
    finally:
        for p in (launcher, agent):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    done = subprocess.CompletedProcess(agent.args, agent.returncode, a_out, a_err)
    done.pid = agent.pid
    assert not pid_alive(agent.pid)
    return json.loads((out / "summary.json").read_text()), done, rest


@pytest.mark.parametrize(("example", "who"), [("example1.toml", 1), ("example3.toml", 3)])
def test_doc_agent_flies_over_zenoh_with_the_same_record(tmp_path, example, who):
    record, agent, launcher_out = _fly_external(tmp_path, example, who)
    assert agent.returncode == 0, agent.stderr
    assert record["outcome"] == "complete", launcher_out
    assert record["agents"][str(who)]["pid"] == agent.pid and record["agents"][str(who)]["status"] == "arrived"
    assert comparable(record) == comparable(_inproc(EXAMPLES / example, None))


def test_an_agent_of_another_protocol_version_is_refused_naming_both(tmp_path):
    record, agent, _ = _fly_external(tmp_path, "example3.toml", 3, "--protocol", "2")
    why = "protocol version mismatch: agent 3 speaks protocol version 2, the world speaks protocol version 1"
    assert agent.returncode == 5
    assert why in agent.stderr
    a3 = record["agents"]["3"]
    assert a3["fault"]["kind"] == "protocol" and a3["fault"]["why"] == why
    assert a3["status"] == "dead" and record["outcome"] == "degraded"
    assert record["rejections"]["by_key"]["agent/3/ack"] == {"protocol version": 1}
    assert a3["stops"] == []  # refused at its first answer: nothing of it was taken
    assert f"agent 3 refused: {why}" in (tmp_path / "run" / "world.log").read_text()
    # the others flew on without it (agent 5 heard the leader only through agent 3: lost)
    assert {i: a["status"] for i, a in record["agents"].items()} == {
        "1": "arrived", "2": "arrived", "3": "dead", "4": "arrived", "5": "lost"}
