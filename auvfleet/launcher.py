"""``auvfleet run``: start a router, the world and one process per agent; watch; gather the record.

The world process is the fleet's Zenoh router, listening on a free loopback port (the
pip package ships no zenohd; nothing else to install): everyone else connects to it,
so every step and ack crosses one link. With ``router = "launcher"`` the launcher
hosts the router inside its own process instead and the world is a client like the
agents (the topology of a docker-compose fleet). The launcher starts the world with
:mod:`subprocess` and the agents by forking them from one interpreter that has
imported what they need (:mod:`auvfleet.zygote`) when they outnumber the cores, or
each in a fresh interpreter (``spawn``: "auto", "fork" or "exec"; the launcher itself
never forks, since zenoh is loaded in it). It shows progress, and on Ctrl-C or the
world's death stops everything, leaves no process behind and still writes a valid
(partial) record. It notes when each process exits and with what code, and merges
that with what the world recorded (auvfleet.faults): an agent the world saw vanish
was ``killed``, ``exited`` or, alive long after, had its ``lease`` expire; the
record's ``outcome`` is then decided again (auvfleet.world.record.outcome_of).
If the world died without a record, it is rebuilt from the world's events.jsonl
(world/journal.py), with every stop up to the death.

With ``secure`` ("tls" or "usrpwd") the launcher first makes the run's credentials in
``OUT/credentials`` (auvfleet.credentials: a private CA and a certificate per process, or
passwords), every process gets ``--secure OUT/credentials`` and its own identity, the
router (the world, or the launcher) enforces the fleet's access-control list, and the
launcher watches the progress as the ``observer`` (protocol.security).
"""

from __future__ import annotations

import json
import os
import secrets
import shlex
import signal
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from auvfleet.signals import Interrupted, interrupted_by_signals
from auvfleet.protocol import keys
from auvfleet.protocol.scenario import Scenario

__all__ = ["LaunchOptions", "SPAWN_MODES", "launch", "agent_args", "agent_command", "resolve_spawn", "world_command",
           "LaunchError", "LaunchAborted"]


class LaunchError(RuntimeError):
    """The fleet could not be started or run."""


class LaunchAborted(LaunchError):
    """The fleet was started but the launcher could not go on (its own files refused: a full disk): exit 4."""


class _NoHub(Exception):
    """The world's router could not be reached (the reason is already said)."""


@dataclass
class LaunchOptions:
    scenario_path: Path
    out_dir: Path
    seed: int | None = None
    strategy: str | None = None
    dissemination: str | None = None
    speed: float | None = None
    external: Sequence[int] = ()
    log_level: str = "info"
    startup_timeout: float | None = None  # None: world.shell.default_startup_timeout(agents)
    external_timeout: float = 120.0
    kill_after: dict[int, float] = field(default_factory=dict)  # agent -> wall s after the mission starts (tests)
    router: str = "world"  # who hosts the fleet's router: "world" (one link less per message) or "launcher"
    answer_timeout: float | None = None  # None: the world's default (30 s)
    spawn: str = "auto"  # how agent processes start: "fork" from a zygote, "exec" (an interpreter each), "auto"
    forced: Sequence[str] = ()  # refusals the user overrode (--force): passed on to the world, recorded
    view_port: int | None = None  # start a viewer (auvfleet view) of the fleet on this port (0: a free one)
    view_host: str = "127.0.0.1"
    foxglove_port: int | None = None  # serve the fleet to Foxglove (auvfleet foxglove) on this port (0: a free one)
    secure: str | None = None  # None: plain tcp; "tls" or "usrpwd": credentials made for the run (auvfleet.protocol.security)
    agents_per_process: int = 1  # K > 1: K agent cores in each process, one session (agents.pack); not with secure

    @property
    def credentials_dir(self) -> Path:
        """Where a secure run's credentials are: ``OUT/credentials``."""
        return self.out_dir / "credentials"


SPAWN_MODES = ("auto", "fork", "exec")


def resolve_spawn(spawn: str, agents: int, *, cores: int | None = None) -> str:
    """"auto" is "fork" when the agents to start outnumber the CPU cores, else "exec".

    Forking pays where interpreter starts would queue for the cores: 100 agents on 2
    cores are up in 4 s instead of 30-42 s, 5 (example 3) in 1.0 s instead of 2.3 s,
    with the same mission pace. With as many agents as cores the interpreters start side
    by side and a zygote saves nothing, and a forked agent's first steps pay for the
    pages it shares with the zygote (copy on write: 170 page faults over example 1's 20
    steps against 27; 972-1108 us a stop against 914-925), so one agent is not forked.
    """
    if spawn != "auto":
        return spawn
    if not sys.platform.startswith("linux"):  # no child subreaper to adopt the zygote's children
        return "exec"
    return "fork" if agents > (cores or os.cpu_count() or 1) else "exec"


def _cli() -> list[str]:
    return [sys.executable, "-m", "auvfleet.cli"]


def _common(opts: LaunchOptions) -> list[str]:
    args: list[str] = []
    if opts.strategy:
        args += ["--strategy", opts.strategy]
    if opts.dissemination:
        args += ["--dissemination", opts.dissemination]
    return args


def world_command(opts: LaunchOptions, *, endpoint: str, fleet: str, startup_timeout: float) -> list[str]:
    where = ["--listen", endpoint] if opts.router == "world" else ["--connect", endpoint]
    cmd = _cli() + [
        "world", str(opts.scenario_path), *where, "--fleet", fleet,
        "--out", str(opts.out_dir), "--log-level", opts.log_level,
        "--startup-timeout", f"{startup_timeout:g}",
    ] + _common(opts)
    if opts.seed is not None:
        cmd += ["--seed", str(opts.seed)]
    if opts.speed:
        cmd += ["--speed", f"{opts.speed:g}"]
    if opts.forced:
        cmd += ["--force"]
    for i in opts.external:  # the user's own agent, perhaps stopped in a debugger: never timed out
        cmd += ["--exempt", str(i)]
    if opts.answer_timeout is not None:
        cmd += ["--answer-timeout", f"{opts.answer_timeout:g}"]
    if opts.secure:
        cmd += ["--secure", str(opts.credentials_dir)]
    return cmd


def agent_args(
    opts: LaunchOptions, agent_id: int, *, endpoint: str, fleet: str, world_timeout: float | None = None
) -> list[str]:
    """The ``auvfleet`` arguments of one agent process; ``world_timeout``: how long it waits for the world."""
    args = [
        "agent", str(opts.scenario_path), "--id", str(agent_id), "--connect", endpoint, "--fleet", fleet,
        "--log-file", str(opts.out_dir / f"agent-{agent_id}.log"), "--log-level", opts.log_level,
    ] + _common(opts)
    if world_timeout is not None:
        args += ["--world-timeout", f"{world_timeout:g}"]
    if opts.secure:
        args += ["--secure", str(opts.credentials_dir)]
    return args


def pack_args(
    opts: LaunchOptions, name: str, agent_ids: Sequence[int], *, endpoint: str, fleet: str,
    world_timeout: float | None = None,
) -> list[str]:
    """The ``auvfleet`` arguments of a pack process ``name`` running ``agent_ids`` (auvfleet.agents.pack).

    Its own log is ``OUT/NAME.log``; each agent's is ``OUT/agent-N.log``, as without packing.
    """
    args = [
        "agent", str(opts.scenario_path), "--ids", ",".join(str(i) for i in agent_ids), "--connect", endpoint,
        "--fleet", fleet, "--log-file", str(opts.out_dir / f"{name}.log"), "--log-dir", str(opts.out_dir),
        "--log-level", opts.log_level,
    ] + _common(opts)
    if world_timeout is not None:
        args += ["--world-timeout", f"{world_timeout:g}"]
    return args


def pack_agents(ids: Sequence[int], per_process: int) -> dict[str, list[int]]:
    """Process name -> its agents: ``agent-N`` each when ``per_process`` is 1, else ``pack-J`` of up to K in id order."""
    if per_process < 1:
        raise LaunchError(f"agents per process {per_process}: at least 1")
    if per_process == 1:
        return {f"agent-{i}": [i] for i in ids}
    ids = list(ids)
    return {f"pack-{j // per_process + 1}": ids[j:j + per_process] for j in range(0, len(ids), per_process)}


def agent_command(
    opts: LaunchOptions, agent_id: int, *, endpoint: str, fleet: str, world_timeout: float | None = None
) -> list[str]:
    """The command line of one agent process (what a user runs to start it by hand)."""
    return _cli() + agent_args(opts, agent_id, endpoint=endpoint, fleet=fleet, world_timeout=world_timeout)


#: how much lower the launched agents' CPU priority is than the world's (a nice value)
AGENT_NICE = 5


def view_command(endpoint: str, fleet: str, *, port: int, host: str = "127.0.0.1", run_dir: Path | None = None,
                 secure: Path | None = None) -> list[str]:
    """The viewer of a running fleet (``auvfleet view ENDPOINT --fleet F --idle``; ``secure``: as the observer)."""
    return _cli() + ["view", endpoint, "--fleet", fleet, "--port", str(port), "--host", host, "--idle"] + (
        ["--run-dir", str(run_dir)] if run_dir is not None else []) + (
        ["--secure", str(secure)] if secure is not None else [])


def foxglove_command(endpoint: str, fleet: str, *, port: int, host: str = "127.0.0.1", run_dir: Path | None = None,
                     secure: Path | None = None) -> list[str]:
    """The Foxglove server of a running fleet (``auvfleet foxglove ENDPOINT --fleet F``), like :func:`view_command`."""
    return _cli() + ["foxglove", endpoint, "--fleet", fleet, "--port", str(port), "--host", host, "--idle"] + (
        ["--run-dir", str(run_dir)] if run_dir is not None else []) + (
        ["--secure", str(secure)] if secure is not None else [])


def say_when_up(proc: subprocess.Popen, log_path: Path, prefix: str, say: Callable[[str], None],
                timeout: float = 120.0, start: int | None = None) -> threading.Thread:
    """Say the line starting with ``prefix`` that ``proc`` writes to ``log_path`` once it serves (from a thread).

    The viewer says its address when it answers (auvfleet/view/server.py), which takes its
    imports and Zenoh's start, seconds on a loaded machine: said here only then, an address
    printed opens at once. The line is kept as ``proc.said``.
    """
    if start is None:
        try:
            start = log_path.stat().st_size  # (the log is appended to: a line of an earlier run in it is not this one's)
        except OSError:
            start = 0

    def watch() -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with open(log_path, "rb") as fh:
                    fh.seek(start)
                    text = fh.read().decode("utf-8", errors="replace")
            except OSError:
                text = ""
            for line in text.splitlines():
                if line.startswith(prefix):
                    proc.said = line  # type: ignore[attr-defined]
                    say(line)
                    return
            time.sleep(0.05)

    th = threading.Thread(target=watch, name="auvfleet-say-when-up", daemon=True)
    th.start()
    return th


def yield_to_world(pid: int, nice: int = AGENT_NICE) -> None:
    """Let the world have the CPU before agent ``pid`` when both want it (best effort).

    Every step waits for the world, and at start-up 100 agents importing on 2 cores kept
    it from even opening its router for 24 s: nothing could be said about the start-up
    meanwhile. With the agents ``nice`` lower (Linux schedules each session as its own
    autogroup, and every process here has its own session, so the group's nice is what
    counts; the process's own nice where autogroups are off) the world is up in about a
    second and reports the agents coming up; the total start-up and the mission's pace
    were the same (measured: 27.4 and 26.9 s against 27.5 s; mission 3.42-3.49 s against
    3.45 s at 100 agents). Failures (another OS, a container without /proc access) are
    ignored: only the order of the start-up changes.
    """
    from .priority import lower

    lower(pid, nice)


def agent_preload(scenario: Scenario, opts: LaunchOptions) -> list[str]:
    """The modules the zygote imports for this fleet's agents (scipy only where a tree needs it)."""
    from auvfleet.forking import PRELOAD, TREE_PRELOAD

    trees = (opts.dissemination or scenario.dissemination) != "broadcast" or scenario.comms.report_routing == "tree"
    return [*PRELOAD, *(TREE_PRELOAD if trees else ())]


def _connect_to_world(
    world: subprocess.Popen, endpoint: str, opts: LaunchOptions, say: Callable[[str], None], stack: ExitStack,
    security: Any = None,
) -> Any:
    """A client session to the world's own router (closed with ``stack``), retried while the world starts.

    Returns None if the world has already exited (a short run can be over before the
    launcher connects; its record says how it went). Gives up (``_NoHub``, the reason
    said) after the start-up timeout.
    """
    from auvfleet.protocol.router import open_client
    from auvfleet.protocol.transport import BusOpenError

    assert opts.startup_timeout is not None  # resolved by launch()
    deadline = time.monotonic() + opts.startup_timeout
    while True:
        try:
            return stack.enter_context(open_client([endpoint], connect_timeout_ms=100,  # short: notice a world gone
                                                   security=security))
        except BusOpenError as exc:
            if world.poll() is not None:
                return None
            if time.monotonic() > deadline:
                reason = (f"the world's router did not come up (no router after {opts.startup_timeout:g} s: {exc}; "
                          f"see {opts.out_dir / 'world.log'})")
                say(f"error: {reason}")
                raise _NoHub(reason) from None


def launch(scenario: Scenario, opts: LaunchOptions, *args: Any, **kwargs: Any) -> dict[str, Any]:
    """Run a fleet as processes and return its record (see :func:`_launch` for the arguments).

    SIGTERM and SIGHUP to this process stop the run as Ctrl-C does (:class:`Interrupted`).
    """
    with interrupted_by_signals():
        return _launch(scenario, opts, *args, **kwargs)


def _terminate(procs: dict[str, Any], *, grace: float = 3.0) -> set[str]:
    """SIGTERM every process still running, SIGKILL those still there after ``grace``; returns their names."""
    stopped: set[str] = set()
    for name, p in procs.items():
        if p.poll() is None:
            stopped.add(name)
            try:
                p.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace
    for p in procs.values():
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)
    return stopped


def _note_exits(procs: dict[str, Any], exited_at: dict[str, float]) -> None:
    """Remember the wall time at which each process is first seen gone (for auvfleet.faults)."""
    now = time.time()
    for name, p in procs.items():
        if name not in exited_at and p.poll() is not None:
            exited_at[name] = now


def _write_or_abort(path: Path, text: str) -> None:
    """Write ``path`` (the launcher's own run.json) or stop the launch with a one-line :class:`LaunchError`."""
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        from auvfleet.world.disk import what_failed

        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass
        raise LaunchAborted(f"{what_failed(exc)} writing {path}: the fleet is stopped (nothing of it is whole)") from None


def _partial_record(scenario: Scenario, opts: LaunchOptions, reason: str, say: Callable[[str], None]) -> dict[str, Any]:
    """The record of a world that died without writing one: rebuilt from its events.jsonl.

    Everything the world journaled up to its death is there (mission, schedule, stops,
    connectivity, estimates); ``aborted`` says why it stopped (and if the journal's last
    line was cut off), ``complete`` is false and ``outcome`` "aborted". Without a
    journal (the world never started) it is the record of a run where nothing happened.
    """
    from auvfleet.world.core import WorldCore
    from auvfleet.world.events import EVENTS_FILE, read_events
    from auvfleet.world.journal import JournalError
    from auvfleet.world.record import build_record
    from auvfleet.world.replay import rebuild_record

    events = opts.out_dir / EVENTS_FILE
    record = None
    if events.exists():
        try:
            entries, cut = read_events(events)
            record = rebuild_record(entries)
            reason = f"{reason}; the record is rebuilt from {EVENTS_FILE}" + (f" ({cut})" if cut else "")
        except (OSError, JournalError) as exc:
            say(f"warning: {events}: the record cannot be rebuilt from it: {exc}")
            reason = f"{reason}; {EVENTS_FILE} unreadable: {exc}"
    if record is None:
        record = build_record(WorldCore(
            scenario, seed=opts.seed, strategy=opts.strategy, dissemination=opts.dissemination, transport="zenoh",
            forced=opts.forced,
        ))
    record["aborted"] = reason
    record["complete"] = False
    record["outcome"] = "aborted"
    return record


def _launch(
    scenario: Scenario,
    opts: LaunchOptions,
    *,
    say: Callable[[str], None] = print,
    on_progress: Callable[[dict[str, Any]], None] | None = None,
    viewer: list[Any] | None = None,
) -> dict[str, Any]:
    """Run the scenario as separate processes over Zenoh; return the record (also on disk).

    With ``opts.view_port`` a viewer process (``auvfleet view``) watches the fleet (with
    ``opts.foxglove_port`` a Foxglove server, ``auvfleet foxglove``, too); it is
    not one of the fleet's processes (not in the record). It is appended to ``viewer``
    (and left running: the caller ends it) if that is given, else stopped at the end.
    """
    from auvfleet.protocol.codec import DecodeError, decode_progress
    from auvfleet.protocol.limits import PROGRESS_MAX_BYTES
    from auvfleet.protocol.router import open_router
    from auvfleet.protocol.transport import Inbox
    from auvfleet.protocol.zenoh_config import free_loopback_port, loopback_endpoint

    from auvfleet.world.shell import default_startup_timeout

    t_launch = time.time()
    if opts.spawn not in SPAWN_MODES:
        raise LaunchError(f"spawn {opts.spawn!r}: one of {', '.join(SPAWN_MODES)}")
    if opts.agents_per_process < 1:
        raise LaunchError(f"agents per process {opts.agents_per_process}: at least 1")
    if opts.secure and opts.agents_per_process > 1:
        from auvfleet.agents.pack import SECURE_REFUSAL

        raise LaunchError(SECURE_REFUSAL)
    if opts.startup_timeout is None:
        opts = replace(opts, startup_timeout=default_startup_timeout(len(scenario.agents)))
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    unknown = sorted(set(opts.external) - set(scenario.ids))
    if unknown:
        raise LaunchError(f"--external-agent {unknown}: not in scenario {scenario.name} (agents {scenario.ids})")
    fleet = f"{scenario.name}-{secrets.token_hex(3)}"
    port = free_loopback_port()
    watch_as = hub_as = None  # the launcher's own security profiles: observer, and router (router="launcher")
    credentials_s = None
    if opts.secure:
        import shutil

        from auvfleet.credentials import make_credentials
        from auvfleet.protocol.security import OBSERVER, ROUTER, SCHEMES, Security

        if opts.secure not in SCHEMES:
            raise LaunchError(f"secure {opts.secure!r}: one of {', '.join(SCHEMES)}")
        t_cred = time.perf_counter()
        shutil.rmtree(opts.credentials_dir, ignore_errors=True)  # (made for one run: never reused)
        make_credentials(opts.credentials_dir, scheme=opts.secure, fleet=fleet, agent_ids=scenario.ids)
        watch_as = Security.load(opts.credentials_dir, OBSERVER)
        if opts.router != "world":
            hub_as = Security.load(opts.credentials_dir, ROUTER, hub=True)
        credentials_s = time.perf_counter() - t_cred
    endpoint = loopback_endpoint(port, protocol="tls" if opts.secure == "tls" else "tcp")
    procs: dict[str, Any] = {}  # subprocess.Popen, or forking.Adopted for a forked agent
    # process name (agent-N, or pack-J with --agents-per-process) -> the agents it runs
    members = pack_agents([i for i in scenario.ids if i not in opts.external], opts.agents_per_process)
    owner = {i: name for name, ids in members.items() for i in ids}
    exited_at: dict[str, float] = {}  # process name -> wall time it was first seen gone
    stopped: set[str] = set()  # processes the launcher itself had to stop at the end
    spawned = {"mode": "exec"}
    logs: list[Any] = []
    reason: str | None = None
    inbox = Inbox()
    startup_timeout = opts.external_timeout if opts.external else opts.startup_timeout
    env = dict(os.environ, PYTHONUNBUFFERED="1")

    def start_world() -> None:
        wlog = open(opts.out_dir / "world.log", "ab")
        logs.append(wlog)
        procs["world"] = subprocess.Popen(
            world_command(opts, endpoint=endpoint, fleet=fleet, startup_timeout=startup_timeout),
            stdout=wlog, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
            start_new_session=True,
        )

    def start_agents() -> None:
        jobs: list[tuple[str, list[str]]] = []
        for i in opts.external:
            say(f"start agent {i}: {shlex.join(agent_command(opts, i, endpoint=endpoint, fleet=fleet))}")
        # each waits for the world's router as long as the launcher does (both start together)
        world_timeout = max(60.0, opts.startup_timeout)
        for name, ids in members.items():
            jobs.append((name, agent_args(opts, ids[0], endpoint=endpoint, fleet=fleet, world_timeout=world_timeout)
                         if opts.agents_per_process == 1 else
                         pack_args(opts, name, ids, endpoint=endpoint, fleet=fleet, world_timeout=world_timeout)))
        if resolve_spawn(opts.spawn, len(jobs)) == "fork":
            from auvfleet.forking import fork_agents, set_child_subreaper

            can_adopt = set_child_subreaper(False)  # (asks whether this process may be a subreaper)
            jobs = fork_agents(
                jobs, fleet=fleet, preload=agent_preload(scenario, opts), out_dir=opts.out_dir, env=env,
                timeout=opts.startup_timeout, started=procs, nice=AGENT_NICE, scenarios=[str(opts.scenario_path)],
                dissemination=opts.dissemination,
            )
            forked = sum(n in members for n in procs)
            if jobs:
                why = (f"the zygote stopped after {forked} (see {opts.out_dir / 'zygote.log'})"
                       if can_adopt else "this system cannot adopt forked processes")
                say(f"note: {len(jobs)} agents start an interpreter each: {why}")
            spawned["mode"] = "fork" if not jobs else ("fork+exec" if forked else "exec")
        for name, args in jobs:
            cmd = _cli() + args
            alog = open(opts.out_dir / f"{name}.stderr", "ab")
            logs.append(alog)
            procs[name] = subprocess.Popen(
                cmd, stdout=alog, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                start_new_session=True,
            )
            yield_to_world(procs[name].pid)

    def write_run_json() -> None:
        tmp = opts.out_dir / "run.json.tmp"
        _write_or_abort(tmp, json.dumps({
            "endpoint": endpoint, "fleet": fleet, "scenario": str(opts.scenario_path),
            "pids": {name: p.pid for name, p in procs.items()},
            "external": list(opts.external),
            "spawn": spawned["mode"],
            **({"packs": members} if opts.agents_per_process > 1 else {}),
        }, indent=1))
        tmp.replace(opts.out_dir / "run.json")  # whole or not at all, for whoever reads it meanwhile

    views: list[Any] = []

    def start_watcher(command: Any, port: int | None, name: str) -> None:
        """A process that watches the fleet (the viewer, the Foxglove server): below everything (``--idle``:
        auvfleet.priority.watch_idle), said when up."""
        port = port or free_loopback_port()
        log = open(opts.out_dir / f"{name}.log", "ab")
        logs.append(log)
        at = log.tell()
        views.append(subprocess.Popen(
            command(endpoint, fleet, port=port, host=opts.view_host, run_dir=opts.out_dir,
                    secure=opts.credentials_dir if opts.secure else None), stdout=log, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, env=env, start_new_session=True,
        ))
        say_when_up(views[-1], opts.out_dir / f"{name}.log", f"{name}: ", say, start=at)

    def start_all() -> None:
        """The world, the agents, and run.json with their pids (the world's first, then everyone's)."""
        start_world()
        write_run_json()
        start_agents()
        write_run_json()
        if opts.view_port is not None:  # (after the zygote: it kills what it finds under the fleet's name)
            start_watcher(view_command, opts.view_port, "view")
        if opts.foxglove_port is not None:
            start_watcher(foxglove_command, opts.foxglove_port, "foxglove")

    sub = None
    world_last: dict[str, str] = {}  # what the world's last progress said (its "aborted")
    try:
        with ExitStack() as stack:
            try:
                if opts.router == "world":
                    # the world is the router: start it and the agents (their open retries
                    # while it starts), then connect to it (None: the run is already over)
                    start_all()
                    hub = _connect_to_world(procs["world"], endpoint, opts, say, stack, security=watch_as)
                else:
                    hub = stack.enter_context(open_router([endpoint], security=hub_as))
                if hub is not None:
                    # (larger payloads are forged: the world counts them; here they are not even copied)
                    sub = hub.declare_subscriber(keys.progress_key(fleet),
                                                 inbox.data_callback("progress", max_bytes=PROGRESS_MAX_BYTES))
                if opts.router != "world":
                    start_all()  # after subscribing: no progress message is missed
                kill_at: dict[str, float] = {}
                armed = False
                started = False  # a progress message came: the mission runs
                world = procs["world"]
                while world.poll() is None:
                    item = inbox.get(timeout=0.05)
                    if not started and item is None:
                        # an agent that failed at start-up (exit 0 is one the world already shut
                        # down: a short run can be over before the launcher hears of it)
                        dead = [(n, p.returncode) for n, p in procs.items()
                                if n != "world" and p.poll() is not None and p.returncode != 0]
                        if dead:
                            name, rc = dead[0]
                            reason = (f"{name} exited with code {rc} before the mission started "
                                      f"(see {opts.out_dir / (name + '.stderr')})")
                            say(f"error: {reason}")
                            world.send_signal(signal.SIGINT)
                            try:
                                world.wait(timeout=10)
                            except subprocess.TimeoutExpired:
                                pass
                            break
                    if item is not None and item.refused is None:
                        try:
                            progress = decode_progress(item.payload).model_dump()
                        except DecodeError:
                            continue
                        if progress.get("aborted"):  # the world's own word (its record may not be on disk)
                            world_last["aborted"] = progress["aborted"]
                        if progress["starting"]:  # the world's readiness handshake, still going
                            if on_progress is not None:
                                on_progress(progress)
                            continue
                        started = True
                        if not armed and opts.kill_after:
                            armed = True
                            t_mission = time.time()  # first progress: the mission is running
                            for i, s in sorted(opts.kill_after.items(), key=lambda kv: -kv[1]):  # (a pack: the earliest)
                                kill_at[owner[i]] = t_mission + s
                        if on_progress is not None:
                            on_progress(progress)
                    _note_exits(procs, exited_at)
                    now = time.time()
                    for name, when in list(kill_at.items()):
                        if now >= when and procs[name].poll() is None:
                            procs[name].send_signal(signal.SIGKILL)
                            del kill_at[name]
                while (item := inbox.get(timeout=0)) is not None:  # the world's last word, if not read yet (no wait)
                    if item.refused is None:
                        try:
                            said = decode_progress(item.payload).aborted
                        except DecodeError:
                            continue
                        if said:
                            world_last["aborted"] = said
            except KeyboardInterrupt as exc:
                reason = f"interrupted ({exc.signal_name})" if isinstance(exc, Interrupted) else "interrupted (Ctrl-C)"
                say("interrupted: stopping the world (it writes a partial record)")
                w = procs.get("world")
                if w is not None and w.poll() is None:
                    w.send_signal(signal.SIGINT)
                    try:
                        w.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        pass
            finally:
                if sub is not None:
                    sub.undeclare()
                # agents exit on the world's shutdown or when its token vanishes; make sure.
                deadline = time.monotonic() + 3.0
                _note_exits(procs, exited_at)
                for name, p in procs.items():
                    try:
                        p.wait(timeout=max(0.0, deadline - time.monotonic()))
                        _note_exits(procs, exited_at)
                    except subprocess.TimeoutExpired:
                        pass
                stopped = _terminate(procs)
                _note_exits(procs, exited_at)
    except _NoHub as exc:
        reason = str(exc)
    finally:
        if viewer is not None:
            viewer.extend(views)
        else:
            _terminate({f"view-{n}": p for n, p in enumerate(views)})
        for fh in logs:
            fh.close()
    world_rc = procs["world"].returncode if "world" in procs else None
    summary = opts.out_dir / "summary.json"
    if summary.exists():
        record = json.loads(summary.read_text(encoding="utf-8"))
    else:
        ended = (f"was killed by {signal.Signals(-world_rc).name}" if world_rc is not None and world_rc < 0
                 and -world_rc in signal.valid_signals() else f"exited with code {world_rc}")
        # (a world that could not write its record said why in its last progress: a full disk)
        reason = reason or world_last.get("aborted")
        record = _partial_record(scenario, opts, reason or f"world {ended} without a record", say)
    if reason:
        world_said = record.get("aborted")
        if not world_said or not world_said.startswith(reason):  # (a partial record already says it)
            record["aborted"] = f"{reason}; world: {world_said}" if world_said else reason
    from auvfleet.faults import ProcessFacts, merge_process_faults

    merge_process_faults(record, {  # a pack's facts are each of its agents' (killed together, exited together)
        i: ProcessFacts(returncode=p.returncode, exited_at=exited_at.get(name), stopped_by_launcher=name in stopped)
        for name, p in procs.items() if name in members for i in members[name]
    })  # the outcome follows (world.record.apply_outcome)
    record["wall_s"] = time.time() - t_launch
    if record.get("started_at"):
        record["startup_s"] = record["started_at"] - t_launch
    record["processes"] = {
        name: {"pid": p.pid, "returncode": p.returncode, **({"cpu_s": c} if (c := getattr(p, "cpu_s", None)) is not None else {}),
               **({"agents": members[name]} if name in members and opts.agents_per_process > 1 else {})}
        for name, p in procs.items()
    }
    record["fleet"] = fleet
    record["security"] = {"scheme": opts.secure or "none", "credentials_s": credentials_s}
    from auvfleet.world.disk import DiskError, aborted_by
    from auvfleet.world.shell import write_record

    try:
        write_record(record, opts.out_dir)
    except DiskError as exc:  # the record is in hand (the caller prints it) but not on disk
        if world_last.get("aborted") and "auvfleet record" in world_last["aborted"]:
            record["aborted"] = world_last["aborted"]  # the world's one line: what failed, what is whole
        elif not record.get("aborted"):
            record["aborted"] = aborted_by(exc, opts.out_dir / "summary.json", t=record["mission"].get("t_end"),
                                           whole="events.jsonl is whole", run_dir=opts.out_dir)
        else:
            record["aborted"] += f"; {exc.strerror} (the record is not on disk)"
        from auvfleet.world.record import apply_outcome

        apply_outcome(record)
        say(f"error: {record['aborted']}")
    return record
