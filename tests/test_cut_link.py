"""One agent's link cut without a reset: the rest of the fleet flies on, and the agent comes back.

A partition, a NAT or a firewall that drops a connection sends no reset: both ends keep a
socket that nothing crosses. The test runs example 3 inside a network namespace of its
own (its loopback only: nothing of the machine's is touched) and, mid-mission, drops
every packet of agent 2's connection to the world (the fleet's router) with iptables in
that namespace for 6 s, then lets them through again.

Found by doing exactly this from outside: on the single worker thread auvfleet then gave
Zenoh (protocol.transport.SINGLE_WORKER_RUNTIME), the world stopped serving every other
link as well, the four other agents' 1 s leases expired and the whole fleet was lost; and
agent 2 could not reconnect before its grace ran out. Now only agent 2 is touched: its
lease expires, it reconnects at once on a new connection, the world re-admits it and it
arrives with the others.

The second test cuts the world's own link, to a router the launcher hosts: every agent's
token then goes from the world at once, which it took for the whole fleet dying and ended
the mission. It now holds those losses while its own link is down (world/freeze.py
``LinkHold``), and the mission goes on as if nothing had happened.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests import netns

from .conftest import EXAMPLES, ROOT

CUT_S = 6.0


def _why_not() -> str | None:
    why = netns.missing()
    if why is None and shutil.which("iptables") is None:
        why = "iptables is not installed (apt-get install iptables)"
    if why is None and shutil.which("ss") is None:
        why = "ss is not installed (iproute2)"
    return why


pytestmark = pytest.mark.skipif(_why_not() is not None, reason=str(_why_not()))


def _ns(ns: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    res = subprocess.run(["ip", "netns", "exec", ns, *args], capture_output=True, text=True, timeout=20)
    if check and res.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} in {ns}: exit {res.returncode}: {res.stderr.strip()}")
    return res


def _ports(ns: str, *, router_port: int, pid: int) -> list[str]:
    """The local ports of process ``pid``'s connections to the fleet's router's port."""
    out = _ns(ns, "ss", "-tnpH", "state", "established", f"( dport = :{router_port} )").stdout
    return [line.split()[2].rsplit(":", 1)[1] for line in out.splitlines() if f"pid={pid}," in line]


def _drop(ns: str, ports: list[str], *, add: bool) -> None:
    for port in ports:
        for match in ("--sport", "--dport"):
            _ns(ns, "iptables", "-I" if add else "-D", "INPUT", "-p", "tcp", match, port, "-j", "DROP")


@pytest.fixture
def namespace():
    ns = f"auvt-{os.getpid()}-cut"  # (netns.sweep_stale finds it if this process dies)
    netns.sweep(ns)  # (a leftover of a run of this pid killed outright)
    subprocess.run(["ip", "netns", "add", ns], check=True, capture_output=True, timeout=20)
    try:
        _ns(ns, "ip", "link", "set", "lo", "up")
        yield ns
    finally:
        netns.sweep(ns)  # every process still in it, then the namespace (its rules go with it)


def _run_with_cut(namespace: str, out: Path, *, victim: str, cut_s: float, extra: tuple[str, ...] = ()):
    """Run example 3 at 4x in ``namespace``; 3 s into the mission drop ``victim``'s link for ``cut_s``.

    ``victim``: a process name of run.json (``agent-2``, ``world``): its connection to the
    fleet's router. Returns (exit code, stderr, record).
    """
    cmd = [sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / "example3.toml"), "--speed", "4",
           "--no-plots", "--out", str(out), *extra]
    launcher = subprocess.Popen(["ip", "netns", "exec", namespace, *cmd], cwd=ROOT, stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "run.json").exists():
            assert launcher.poll() is None and time.monotonic() < deadline, "the run did not start"
            time.sleep(0.1)
        ports: list[str] = []
        while not ports:  # (run.json names the agents once they are started; they connect as the world starts)
            assert launcher.poll() is None and time.monotonic() < deadline, f"{victim} never connected"
            info = json.loads((out / "run.json").read_text())
            if victim in info["pids"] and "agent-5" in info["pids"]:
                router_port = int(info["endpoint"].rsplit(":", 1)[1])
                ports = _ports(namespace, router_port=router_port, pid=info["pids"][victim])
            time.sleep(0.1)
        time.sleep(3.0)  # the mission under way (t = 12 s of its 100 at 4x)
        _drop(namespace, ports, add=True)
        try:
            time.sleep(cut_s)
        finally:
            _drop(namespace, ports, add=False)
        _, err = launcher.communicate(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate(timeout=10)
    return launcher.returncode, err, json.loads((out / "summary.json").read_text())


def test_a_link_cut_without_a_reset_costs_only_its_agent(namespace, tmp_path):
    rc, err, rec = _run_with_cut(namespace, tmp_path / "run", victim="agent-2", cut_s=CUT_S)
    assert rc == 3, err[-2000:]  # degraded: an agent's fault, the mission complete
    agents = rec["agents"]
    for i in "1345":  # untouched
        assert agents[i]["fault"] is None and agents[i]["restarts"] == 0, (i, agents[i]["fault"])
        assert agents[i]["status"] == "arrived", (i, agents[i]["status"])
    a2 = agents["2"]
    assert a2["fault"]["kind"] == "lease" and a2["restarts"] == 1 and len(a2["rejoins"]) == 1
    assert a2["status"] == "arrived"
    assert rec["outcome"] == "degraded" and rec["aborted"] is None


def test_a_world_whose_own_link_is_cut_holds_its_agents_and_the_mission_goes_on(namespace, tmp_path):
    """The launcher hosts the router (as a host's router or docker-compose's would): the world's
    own link to it dropped for 3 s takes every agent's token from the world at once. Counting
    them dead would end the mission there (it did); they are held, the world reconnects, they
    are all still there, and the run is the undisturbed one, the outage on its record."""
    from auvfleet.engine import run_inproc
    from auvfleet.protocol.scenario import load_scenario
    from auvfleet.world.record import comparable

    rc, err, rec = _run_with_cut(namespace, tmp_path / "run", victim="world", cut_s=3.0,
                                 extra=("--router", "launcher"))
    assert rc == 0, err[-2000:]
    assert rec["outcome"] == "complete" and all(a["fault"] is None for a in rec["agents"].values())
    (outage,) = rec["world_link_outages"]
    assert outage["for_s"] < 10.0 and outage["t"] > 0
    assert comparable(rec) == comparable(run_inproc(load_scenario(EXAMPLES / "example3.toml")))
