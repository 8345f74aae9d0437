"""A fleet over several hosts: routers meshed across network namespaces, delay, partitions, teardown.

Each "host" is a Linux network namespace (tests/netns.py): the shore runs the world
and its router, three hosts run a router each and a group of agents
(``auvfleet agents``), and only the routers cross the bridge between them. Needs
root, ``ip`` and ``tc``; the netem tests also need the kernel's sch_netem. Where
something is missing the tests skip saying what. Pure tests of the pieces (ids,
fault merging, the command line) run everywhere.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from itertools import count
from pathlib import Path

import pytest

from auvfleet.engine import run_inproc
from auvfleet.faults import LOST_WORLD_RC, ProcessFacts, classify
from auvfleet.hosts import GroupError, merge_host_facts, parse_ids
from bench.bench_fleet import grid_scenario_dict, to_toml
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import comparable

from . import netns
from .conftest import EXAMPLES, ROOT, pid_alive
from .netfleet import run_fleet, split_ids

PREFIX = f"auvt-{os.getpid()}-"
_n = count(1)
_MISSING = netns.missing()
_NETEM_MISSING = netns.netem_missing() if _MISSING is None else _MISSING
needs_netns = pytest.mark.skipif(_MISSING is not None, reason=f"needs network namespaces: {_MISSING}")
needs_netem = pytest.mark.skipif(_NETEM_MISSING is not None, reason=f"needs tc netem: {_NETEM_MISSING}")

#: what netem does to each host's link, each way: 20 +- 5 ms, 1 % loss, 10 Mbit/s
SHAPED = netns.Link(delay_ms=20, jitter_ms=5, loss_pct=1, rate="10mbit")


def _strip(rec: dict) -> dict:
    c = comparable(rec)
    c.pop("rejected_inputs", None)
    return c


def _root_links() -> set[str]:
    """The links in the machine's own namespace that could be a lab's (its bridge ports, bridge, probes).

    Only those: other sessions on the machine add and remove links of their own meanwhile.
    """
    res = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True, check=True)
    names = {line.split(":")[1].strip().split("@")[0] for line in res.stdout.splitlines()}
    return {n for n in names if n.startswith("v-") or n in ("br0", "p0", "p1", "b0")}


@pytest.fixture(scope="session", autouse=True)
def _sweep_leftovers():
    """Before and after the session: no namespace of this run's prefix is left (even after a crash)."""
    if _MISSING is None:
        netns.sweep(PREFIX)
        netns.sweep_stale("auvt-")  # a run killed outright (SIGKILL) left its labs: their creator is gone
        netns.sweep_stale("auvh-")
    yield
    if _MISSING is None:
        left = netns.sweep(PREFIX)
        assert not left, f"namespaces left behind and swept: {left}"


@pytest.fixture
def make_lab(request):
    """``make_lab(**kw)``: a NetLab with a unique prefix; after the test nothing of it may remain."""
    labs: list[netns.NetLab] = []
    before = _root_links()

    def make(**kw) -> netns.NetLab:
        lab = netns.NetLab(prefix=f"{PREFIX}{next(_n)}", **kw)
        labs.append(lab)
        lab.build()
        return lab

    yield make
    for lab in labs:
        lab.close()
        assert not netns.lab_namespaces(lab.prefix), f"namespaces of {lab.prefix} remain"
        alive = sorted(p for p in lab.seen_pids if pid_alive(p))
        assert not alive, f"processes of {lab.prefix} still running: {alive}"
    assert _root_links() == before, "a lab's links were left in (or moved to) the machine's own namespace"


def _grid25(tmp: Path, dissemination: str) -> Path:
    path = tmp / f"grid25-{dissemination}.toml"
    path.write_text(to_toml(grid_scenario_dict(25, dissemination=dissemination)), encoding="utf-8")
    return path


def _scenario(name: str, tmp: Path, *, dissemination: str = "tree-bfs") -> Path:
    """example3, or bench_fleet's 25-agent grid (tree-bfs by default)."""
    return EXAMPLES / "example3.toml" if name == "example3" else _grid25(tmp, dissemination)


def _agent_pids(run) -> list[int]:
    pids = []
    for k in run.group_rcs:
        data = json.loads((run.out_dir / f"h{k}" / "agents.json").read_text())
        pids += [a["pid"] for a in data["agents"].values()]
    return pids


def _assert_matches_inproc(run, path: Path) -> None:
    assert run.record is not None, f"no record; notes {run.notes}; world log:\n{run.world_log()[-2000:]}"
    assert run.record["outcome"] == "complete", run.record.get("aborted")
    assert run.world_rc == 0 and set(run.group_rcs.values()) == {0}, (run.world_rc, run.group_rcs)
    ref = run_inproc(load_scenario(path))
    assert _strip(run.record) == _strip(ref)
    assert not [p for p in _agent_pids(run) if pid_alive(p)]


# ---------------------------------------------------------------------- pure pieces
def test_parse_ids():
    assert parse_ids("1-3,7") == [1, 2, 3, 7]
    assert parse_ids("5, 2-3,3") == [2, 3, 5]
    with pytest.raises(GroupError, match="range"):
        parse_ids("4-2")
    with pytest.raises(GroupError, match="not an id"):
        parse_ids("1-")
    with pytest.raises(GroupError, match=r"agents \[9\] are not in the scenario"):
        parse_ids("1,9", known=[1, 2, 3])


def test_netem_arguments():
    assert SHAPED.netem_args() == ["netem", "delay", "20ms", "5ms", "loss", "1%", "rate", "10mbit"]
    assert netns.Link(delay_ms=5).netem_args() == ["netem", "delay", "5ms"]
    assert not netns.Link().shaped


@needs_netns
def test_stale_labs_of_a_dead_run_are_swept():
    """A lab whose creating process is gone (killed outright) is swept; a live process's lab is not."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale, live = f"auvt-{dead.pid}-1-s", f"{PREFIX}{next(_n)}-s"
    for ns in (stale, live):
        subprocess.run(["ip", "netns", "add", ns], check=True)
    try:
        swept = netns.sweep_stale("auvt-")
        assert stale in swept and live not in swept
        assert netns.lab_namespaces(live) == [live] and not netns.lab_namespaces(stale)
    finally:
        netns.sweep(stale)
        netns.sweep(live)


def test_split_ids_deals_every_agent_once():
    groups = split_ids(list(range(1, 26)), 3)
    assert [len(g) for g in groups.values()] == [9, 8, 8]
    assert sorted(i for g in groups.values() for i in g) == list(range(1, 26))


def test_an_agent_that_lost_the_world_was_cut_off():
    """A vanished agent whose process exited LOST_WORLD_RC by itself, at once, is a lease fault, not an exit."""
    world = {"kind": "vanished", "t": 12.0, "noticed_at": 100.0, "why": "token gone"}
    cut = classify(world, ProcessFacts(returncode=LOST_WORLD_RC, exited_at=100.1), aborted=False)
    assert cut["kind"] == "lease" and "lost the world" in cut["why"]
    other = classify(world, ProcessFacts(returncode=1, exited_at=100.1), aborted=False)
    assert other["kind"] == "exited"


def test_merge_host_facts(tmp_path):
    record = {"aborted": None, "agents": {
        "1": {"status": "arrived", "fault": None, "reached": True},
        "2": {"status": "dead", "reached": False,
              "fault": {"kind": "vanished", "t": 4.0, "noticed_at": 50.0, "why": "token gone"}},
    }}
    for k, (aid, rc, at) in enumerate([("1", 0, 60.0), ("2", LOST_WORLD_RC, 50.2)], start=1):
        d = tmp_path / f"h{k}"
        d.mkdir()
        (d / "agents.json").write_text(json.dumps({"fleet": "f", "agents": {
            aid: {"pid": 1, "returncode": rc, "exited_at": at, "stopped_by_supervisor": False}}}))
    merge_host_facts(record, [tmp_path / "h1", tmp_path / "h2"])
    assert record["agents"]["1"]["fault"] is None
    assert record["agents"]["2"]["fault"]["kind"] == "lease"
    assert record["outcome"] == "degraded"
    with pytest.raises(GroupError, match="also in another group"):
        merge_host_facts(record, [tmp_path / "h1", tmp_path / "h1"])


def test_agents_command_refuses_unknown_ids(tmp_path):
    res = subprocess.run([sys.executable, "-m", "auvfleet.cli", "agents", str(EXAMPLES / "example3.toml"),
                          "--ids", "4-9", "--connect", "tcp/127.0.0.1:1", "--fleet", "f", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 2
    assert "[6, 7, 8, 9] are not in the scenario" in res.stderr.replace("\n", "")


def test_agents_command_stops_its_agents_on_sigterm(tmp_path):
    """No router anywhere: the agents wait; SIGTERM to the group stops them all and writes agents.json."""
    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "agents", str(EXAMPLES / "example3.toml"),
                             "--ids", "2-4", "--connect", "tcp/127.0.0.1:9", "--fleet", "f", "--out", str(tmp_path),
                             "--spawn", "exec"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 30
        while not all((tmp_path / f"agent-{i}.log").exists() for i in (2, 3, 4)):
            assert time.monotonic() < deadline, "agents did not start"
            assert proc.poll() is None, proc.stdout.read().decode()
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    facts = json.loads((tmp_path / "agents.json").read_text())
    assert sorted(facts["agents"]) == ["2", "3", "4"]
    for a in facts["agents"].values():
        assert a["stopped_by_supervisor"] and not pid_alive(a["pid"])


# ---------------------------------------------------------------------- over namespaces
@needs_netns
@pytest.mark.parametrize("name", ["example3", "grid25"])
def test_three_hosts_match_inproc(make_lab, tmp_path, name):
    """The world on the shore, agents on three hosts behind their own routers: the in-process record."""
    path = _scenario(name, tmp_path)
    lab = make_lab(hosts=3)
    run = run_fleet(lab, path, out_dir=tmp_path / "run", groups=split_ids(load_scenario(path).ids, 3), timeout_s=120)
    _assert_matches_inproc(run, path)


@needs_netem
@pytest.mark.parametrize("name", ["example3", "grid25"])
def test_three_hosts_with_netem_match_inproc(make_lab, tmp_path, name):
    """20 +- 5 ms, 1 % loss and 10 Mbit/s on every host's link: latency is invisible to the science."""
    path = _scenario(name, tmp_path)
    lab = make_lab(hosts=3, link=SHAPED)
    run = run_fleet(lab, path, out_dir=tmp_path / "run", groups=split_ids(load_scenario(path).ids, 3), timeout_s=240)
    _assert_matches_inproc(run, path)
    assert run.record["mission_s"] >= run.record["mission"]["batches"] * 2 * (SHAPED.delay_ms - SHAPED.jitter_ms) / 1e3


@needs_netns
def test_three_hosts_with_delay_relay_match_inproc(make_lab, tmp_path):
    """Without netem: every host router's link held 20 ms each way in user space; the same record."""
    path = EXAMPLES / "example3.toml"
    lab = make_lab(hosts=3, relay_delay_ms=20)
    run = run_fleet(lab, path, out_dir=tmp_path / "run", groups=split_ids(load_scenario(path).ids, 3), timeout_s=120)
    _assert_matches_inproc(run, path)
    # the delay was really on the path: every batch of steps waited at least one 40 ms round trip
    assert run.record["mission_s"] >= run.record["mission"]["batches"] * 0.040


def _partition(k: int, *, after_s: float, for_s: float):
    def during(lab: netns.NetLab, world_log: Path) -> None:
        time.sleep(after_s)
        lab.cut(k)
        try:
            time.sleep(for_s)
        finally:
            lab.heal(k)

    return during


#: how long host 3 is cut: past the 1 s lease, within the 10 s an agent waits for the world's token to
#: come back (agents.shell, --rejoin-grace): its agents are counted dead, then re-admitted when it heals
CUT_S = 4.0


def _partitioned_run(make_lab, tmp_path, name: str):
    """Host 3 cut 1 s into the mission for CUT_S, then healed; the mission paced at 10x.

    The grid floods its waypoints (broadcast): in a tree, the followers below a lost
    relay are lost too, and "the rest arrive" would not hold.
    """
    path = _scenario(name, tmp_path, dissemination="broadcast")
    groups = split_ids(load_scenario(path).ids, 3)
    lab = make_lab(hosts=3)
    t0 = time.monotonic()
    run = run_fleet(lab, path, out_dir=tmp_path / "run", groups=groups, timeout_s=120,
                    world_args=["--speed", "10"], during=_partition(3, after_s=1.0, for_s=CUT_S))
    assert time.monotonic() - t0 < 110, "the run did not end by itself"
    assert run.record is not None, f"no record; notes {run.notes}"
    assert not run.notes, run.notes
    return run, groups


@needs_netns
@pytest.mark.parametrize("name", ["example3", "grid25"])
def test_partitioned_host_is_lost_the_rest_arrive(make_lab, tmp_path, name):
    """Host 3 cut past the lease, then healed: its agents are counted dead (a lease fault), come
    back when the link heals and are re-admitted (restarts, rejoins); the rest arrive."""
    run, groups = _partitioned_run(make_lab, tmp_path, name)
    rec = run.record
    cut = {str(i) for i in groups[3]}
    for aid, a in rec["agents"].items():
        if aid in cut:
            assert a["fault"]["kind"] == "lease", (aid, a["fault"])
            assert a["restarts"] >= 1 and a["rejoins"], (aid, a["restarts"], a["rejoins"])
            assert a["status"] != "dead", (aid, a["status"])  # they flew on to the end after the heal
        else:
            # flew to the end, no fault; within eps of its target ("arrived") or not ("missed": an
            # h1 agent's last drift, eq. 2.28, is the draw's; issue 15 changed the draws)
            assert a["status"] in ("arrived", "missed") and a["fault"] is None, (aid, a["status"], a["fault"])
    assert rec["outcome"] == "degraded" and not rec["aborted"]
    assert run.world_rc == 3
    assert run.group_rcs[1] == run.group_rcs[2] == 0, run.group_rcs
    assert not [p for p in _agent_pids(run) if pid_alive(p)]
    # the world alone knows only that their tokens vanished; merge-hosts adds why, on disk
    world_dir = run.out_dir / "world"
    own = json.loads((world_dir / "summary.json").read_text())
    assert {own["agents"][i]["fault"]["kind"] for i in cut} == {"vanished"}
    res = subprocess.run([sys.executable, "-m", "auvfleet.cli", "merge-hosts", str(world_dir),
                          *(str(run.out_dir / f"h{k}") for k in groups)], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert res.returncode == 3, res.stderr
    merged = json.loads((world_dir / "summary.json").read_text())
    assert {merged["agents"][i]["fault"]["kind"] for i in cut} == {"lease"}
    assert merged["outcome"] == "degraded"


@needs_netns
def test_partitioned_host_rejoins_when_healed(make_lab, tmp_path):
    """After the heal, each re-admitted agent flies its schedule to its end (its stops go on
    past the rejoin), whether or not it is back in radio range of the others."""
    run, groups = _partitioned_run(make_lab, tmp_path, "example3")
    rec = run.record
    last = rec["schedule"]["n_waypoints"]
    for i in groups[3]:
        a = rec["agents"][str(i)]
        assert a["restarts"] >= 1, a
        (back, *_) = a["rejoins"]
        ks = [s["k"] for s in a["stops"]]
        assert back["k"] in ks and ks[-1] >= last, (back, ks)


# ---------------------------------------------------------------------- teardown
@needs_netns
def test_teardown_after_a_failure(tmp_path):
    """A lab whose test fails mid-run leaves no namespace, veth or process."""
    before = _root_links()
    prefix = f"{PREFIX}{next(_n)}"
    lab = netns.NetLab(prefix=prefix, hosts=2)
    with pytest.raises(RuntimeError, match="the test failed"):
        with lab:
            lab.start_routers(log_dir=tmp_path)
            # a process that ignores SIGTERM, and one started behind the lab's back in its namespace
            lab.start("stubborn", lab.host(1), [sys.executable, "-c",
                      "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(600)"],
                      log_dir=tmp_path)
            stray = subprocess.Popen(["ip", "netns", "exec", lab.host(2), "sleep", "600"], start_new_session=True)
            time.sleep(0.5)
            assert len(netns.lab_namespaces(prefix)) == 4
            raise RuntimeError("the test failed")
    stray.wait(timeout=5)
    assert not netns.lab_namespaces(prefix)
    assert stray.pid in lab.seen_pids
    assert not [p for p in lab.seen_pids if pid_alive(p)]
    assert _root_links() == before


@needs_netns
def test_hand_run_script_cleans_up_when_interrupted(tmp_path):
    """bench/bench_hosts.py interrupted (SIGINT) in the middle of a mission leaves nothing behind."""
    prefix = f"{PREFIX}{next(_n)}"
    proc = subprocess.Popen([sys.executable, "-m", "bench.bench_hosts", "run", str(EXAMPLES / "example3.toml"),
                             "--prefix", prefix, "--out", str(tmp_path), "--speed", "2"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "world" / "world.log").exists() or "mission starts" not in \
                (tmp_path / "world" / "world.log").read_text(errors="replace"):
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < deadline, "the mission did not start"
            time.sleep(0.1)
        pids = set()
        for ns in netns.lab_namespaces(prefix):
            pids.update(netns._ns_pids(ns))
        assert pids
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, out.decode()
    assert not netns.lab_namespaces(prefix)
    assert not [p for p in pids if pid_alive(p)]
