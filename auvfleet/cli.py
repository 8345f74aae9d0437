"""The ``auvfleet`` command line (DESIGN.md "Contracts": run, plan, world, agent, router, ...).

Argument parsing only; every command calls a typed function elsewhere.
"""

from __future__ import annotations

import json
import math
import sys
import time
from enum import Enum
from pathlib import Path
from typing import Any, List, Optional

import typer
from rich.console import Console
from rich.table import Table

from protocol.scenario import Scenario, ScenarioError, load_scenario
from world.record import EXIT_CODES, EXIT_REFUSED

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Formations of AUVs that fix position and talk only while surfaced (thesis as Zenoh processes).",
)
console = Console(stderr=True, width=None if sys.stderr.isatty() else 160)
out = Console(width=None if sys.stdout.isatty() else 160)


class Strategy(str, Enum):
    h1 = "h1"
    h2 = "h2"


class Dissemination(str, Enum):
    broadcast = "broadcast"
    tree_bfs = "tree-bfs"
    tree_mst = "tree-mst"


class Transport(str, Enum):
    zenoh = "zenoh"
    inproc = "inproc"


class RouterHost(str, Enum):
    launcher = "launcher"
    world = "world"


class SecureScheme(str, Enum):
    tls = "tls"
    usrpwd = "usrpwd"


def _security(directory: Optional[Path], identity: str, *, hub: bool = False) -> Any:
    """The profile of ``identity`` from ``--secure DIR`` (None without it); exit 2 if the material is unusable."""
    if directory is None:
        return None
    from protocol.security import Security, SecurityError

    try:
        return Security.load(directory, identity, hub=hub)
    except SecurityError as exc:
        console.print(f"[red]error:[/red] --secure {directory}: {exc}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None


def _warn_exposed(listen: List[str], security: Any) -> None:
    from protocol.transport import exposure_warning

    warning = exposure_warning(listen, security)
    if warning:
        console.print(f"[yellow]{warning}[/yellow]", highlight=False, soft_wrap=True)


_SECURE_HELP = "credentials directory (auvfleet credentials, auvfleet compose --secure): TLS or user/password, ACL"


class Spawn(str, Enum):
    auto = "auto"
    fork = "fork"
    exec = "exec"


def _load(
    path: Path, *, strategy: str | None = None, dissemination: str | None = None, only: int | None = None
) -> Scenario:
    """Load and fully validate a scenario (incl. the tree) before any process starts.

    ``only``: build just that agent's configuration (an agent process: the launcher or
    the world has checked every agent's; building all M in each of M agents is O(M^2),
    0.1 s of CPU an agent at 200 agents).
    """
    try:
        scn = load_scenario(path)
        from agents.config import AgentConfig

        for i in scn.ids if only is None or only not in scn.ids else [only]:
            AgentConfig.from_scenario(scn, i, strategy=strategy, dissemination=dissemination)
        return scn
    except (ScenarioError, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}", markup=True, highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None


def _refuse_or_force(scn: Scenario, path: Path, force: bool) -> list[str]:
    """Refuse (exit 2) a mission that cannot be flown, as ``auvfleet plan`` does, unless ``force``.

    Returns the refusals overridden (for the record's ``forced``); each is said as a warning.
    """
    from auvfleet.plan import refusals

    found = refusals(scn)
    for why in found:
        if force:
            console.print(f"[yellow]warning:[/yellow] {path}: {why} (running it anyway: --force)", highlight=False)
        else:
            console.print(f"[red]error:[/red] {path}: {why} (--force runs it anyway)", highlight=False)
    if found and not force:
        raise typer.Exit(EXIT_REFUSED)
    return found


def _val(e: Enum | None) -> str | None:
    return None if e is None else e.value


def _default_out(scn: Scenario) -> Path:
    return Path("runs") / f"{scn.name}-{time.strftime('%Y%m%d-%H%M%S')}"


# ---------------------------------------------------------------------- run
def _check_timeout(option: str, seconds: float | None) -> None:
    """A timeout given on the command line is a positive, finite number of seconds (or exit 2)."""
    if seconds is not None and not (seconds > 0 and math.isfinite(seconds)):
        console.print(f"[red]error:[/red] {option} must be a positive number of seconds, got {seconds:g}")
        raise typer.Exit(2)


@app.command()
def run(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="run directory (default runs/<name>-<time>/)"),
    seed: Optional[int] = typer.Option(None, help="random seed (default: the scenario's)"),
    strategy: Optional[Strategy] = typer.Option(None, help="leader control law"),
    dissemination: Optional[Dissemination] = typer.Option(None, help="how waypoints travel"),
    transport: Transport = typer.Option(Transport.zenoh, help="zenoh: separate processes; inproc: one process"),
    speed: Optional[float] = typer.Option(None, help="pace virtual time at X times wall time (zenoh)"),
    external_agent: List[int] = typer.Option([], "--external-agent", help="leave this agent for you to start"),
    log_level: str = typer.Option("info", help="log level of the processes"),
    plots: bool = typer.Option(True, help="draw the figures into the run directory"),
    startup_timeout: Optional[float] = typer.Option(
        None, help="seconds to wait for the agents to come up (default: 30 + 2 x agents / CPU cores)"
    ),
    external_timeout: float = typer.Option(120.0, help="seconds to wait for --external-agent processes"),
    router: RouterHost = typer.Option(
        RouterHost.world, help="who hosts the Zenoh router (zenoh): the world process itself, or this launcher"
    ),
    spawn: Spawn = typer.Option(
        Spawn.auto, help="how agent processes start (zenoh): forked from one interpreter that has imported "
        "what they need, or a fresh interpreter each; auto: fork when the agents outnumber the CPU cores",
    ),
    force: bool = typer.Option(False, "--force", help="run a mission auvfleet plan refuses (unreachable target)"),
    secure: Optional[SecureScheme] = typer.Option(
        None, help="Zenoh security (zenoh): --secure (tls: mutual TLS, a CA and a certificate per process) or "
        "--secure usrpwd (user/password); access control in the router; credentials in OUT/credentials",
    ),
    view: bool = typer.Option(False, "--view", help="watch the fleet live in the browser (zenoh; prints the URL)"),
    view_port: int = typer.Option(0, help="the viewer's port (0: a free one)"),
) -> None:
    """Run a mission and write its record (summary.json, events.jsonl, logs, figures).

    Exit code: 0 complete, 2 refused input, 3 degraded (an agent process died, froze or
    restarted), 4 aborted (the mission did not run to its end).
    """
    scn = _load(scenario, strategy=_val(strategy), dissemination=_val(dissemination))
    forced = _refuse_or_force(scn, scenario, force)
    if speed is not None and not (speed > 0 and math.isfinite(speed)):
        console.print("[red]error:[/red] --speed must be a positive number")
        raise typer.Exit(2)
    _check_timeout("--startup-timeout", startup_timeout)
    _check_timeout("--external-timeout", external_timeout)
    out_dir = out_dir or _default_out(scn)
    t0 = time.time()
    if transport is Transport.inproc:
        if external_agent or view:
            console.print(f"[red]error:[/red] {'--external-agent' if external_agent else '--view'} needs --transport zenoh"
                          " (auvfleet view RUN_DIR replays an inproc run)")
            raise typer.Exit(2)
        if secure is not None:
            console.print("[red]error:[/red] --secure needs --transport zenoh (in one process nothing crosses a network)")
            raise typer.Exit(2)
        from auvfleet.engine import run_inproc
        from world.shell import write_record

        journal: list[dict[str, Any]] = []
        record = run_inproc(scn, seed=seed, strategy=_val(strategy), dissemination=_val(dissemination), journal=journal,
                            forced=forced)
        record["wall_s"] = time.time() - t0
        write_record(record, out_dir, journal)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        from auvfleet.launcher import LaunchError, LaunchOptions, launch

        opts = LaunchOptions(
            scenario_path=scenario, out_dir=out_dir, seed=seed, strategy=_val(strategy),
            dissemination=_val(dissemination), speed=speed, external=external_agent, log_level=log_level,
            startup_timeout=startup_timeout, external_timeout=external_timeout, router=router.value,
            spawn=spawn.value, forced=forced, secure=_val(secure), view_port=view_port if view else None,
        )
        viewers: list[Any] = []
        with Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("t={task.completed:.1f}/{task.total:.0f} s"),
            TextColumn("{task.fields[stops]} stops, {task.fields[live]} live"), TimeElapsedColumn(),
            console=console, transient=True, disable=not console.is_terminal, redirect_stdout=False,
        ) as progress:
            task = progress.add_task(f"{scn.name} (starting)", total=scn.mission.t_target, stops=0, live=0)

            last_line = [time.monotonic()]

            def on_progress(p: dict[str, Any]) -> None:
                if p["starting"]:
                    line = f"{scn.name}: starting, {p['live']} of {p['agents']} agents up"
                    progress.update(task, description=f"{scn.name} (starting: {p['live']}/{p['agents']} up)",
                                    live=p["live"])  # fmt: skip
                else:
                    line = f"{scn.name}: t = {p['t']:.1f} / {p['t_end']:.0f} s, {p['stops']} stops, {p['live']} live"
                    progress.update(task, description=scn.name, completed=min(p["t"], p["t_end"]),
                                    stops=p["stops"], live=p["live"])  # fmt: skip
                if not console.is_terminal and time.monotonic() - last_line[0] >= 5.0:
                    # no live bar without a terminal: a line every 5 s for long runs
                    last_line[0] = time.monotonic()
                    console.print(line, highlight=False)

            def say(text: str) -> None:
                # a line of its own on stdout, whole, so it can be copied or read by a script
                print(text, flush=True)

            try:
                record = launch(scn, opts, say=say, on_progress=on_progress, viewer=viewers)
            except LaunchError as exc:
                _stop_viewers(viewers)
                console.print(f"[red]error:[/red] {exc}")
                raise typer.Exit(EXIT_REFUSED) from None
    if plots:
        try:
            from auvfleet.plot import plot_run

            plot_run(record, out_dir)
        except Exception as exc:  # figures must never lose the record
            console.print(f"[yellow]warning:[/yellow] figures not drawn: {exc}")
    _print_summary(record, out_dir)
    if transport is Transport.zenoh and viewers:
        if sys.stdin.isatty():
            console.print("the viewer still shows the run: Ctrl-C to stop it", highlight=False)
            try:
                while any(v.poll() is None for v in viewers):
                    time.sleep(0.5)
            except KeyboardInterrupt:
                pass
        _stop_viewers(viewers)
    raise typer.Exit(EXIT_CODES[record["outcome"]])


def _stop_viewers(viewers: list[Any]) -> None:
    """End the viewer processes the launcher started (SIGTERM, then SIGKILL after 3 s)."""
    import subprocess

    for v in viewers:
        if v.poll() is None:
            v.terminate()
    for v in viewers:
        try:
            v.wait(timeout=3)
        except subprocess.TimeoutExpired:
            v.kill()
            v.wait(timeout=5)


def _fmt(x: Any, nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def _print_summary(record: dict[str, Any], out_dir: Path) -> None:
    sch = record["schedule"]
    title = (
        f"{record['scenario']}  seed {record['seed']}  {record['strategy']}  {record['dissemination']}  "
        f"{record['transport']}  t_eps={sch['t_eps']:.3g} s  N={sch['n_waypoints']}  t_f={sch['t_f']:.3g} s"
    )
    t = Table(title=title)
    cols = ("agent", "role", "pid", "status", "fault", "stops", "lost rounds", "|x_N - target| m", "final error m",
            "max |u| m/s")
    for col in cols:
        t.add_column(col, justify="right" if col not in ("role", "status", "fault") else "left")
    faulted = []
    for aid, a in record["agents"].items():
        fault = a.get("fault")
        if fault is not None:
            faulted.append((aid, fault))
        restarts = a.get("restarts") or 0
        t.add_row(
            aid, a["role"], str(a.get("pid") or "-"), a["status"], _fault_cell(fault, restarts),
            str(len(a.get("stops", []))), ",".join(map(str, a["lost_rounds"])) or "-", _fmt(a.get("error_at_tN")),
            _fmt(a.get("final_error")), _fmt(a.get("max_u")),
        )
    out.print(t)
    outcome = record.get("outcome", "complete" if record.get("complete") else "aborted")
    colour = {"complete": "green", "degraded": "yellow", "aborted": "red"}.get(outcome, "red")
    out.print(f"outcome: [bold {colour}]{outcome}[/bold {colour}] (exit {EXIT_CODES.get(outcome, 4)})", highlight=False)
    for aid, fault in faulted:
        out.print(f"  agent {aid}: [bold]{fault['kind']}[/bold]: {fault['why']}", highlight=False)
    limited = {aid: (a.get("world_saturated", 0), a.get("refused_dives", 0)) for aid, a in record["agents"].items()
               if a.get("world_saturated") or a.get("refused_dives")}
    for aid, (sat, ref) in limited.items():
        out.print(f"  agent {aid}: {sat} dive(s) saturated to u_max by the world, {ref} refused", highlight=False)
    if record.get("forced"):
        out.print(f"[yellow]forced:[/yellow] {'; '.join(record['forced'])}", highlight=False)
    r = record.get("radio", {})
    est = record.get("estimate", {})
    line = (
        f"radio: {r.get('frames_tx', 0)} frames sent, {r.get('frames_rx', 0)} delivered, "
        f"{r.get('dropped_range', 0)} out of range, {r.get('dropped_submerged', 0)} submerged, "
        f"{r.get('dropped_loss', 0)} lost   estimate: n={est.get('n_reports', 0)} "
        f"e_mu={_fmt(est.get('e_mu'), 3)} e_Sigma={_fmt(est.get('e_sigma'), 3)}   "
        f"rejected inputs: {record.get('rejected_inputs', 0)}"
    )
    out.print(line, highlight=False)
    changes = [e for e in record.get("leadership", []) if e["reason"] != "scenario"]
    if changes:
        said = "; ".join(
            f"k={e['k']} a{e['agent']} " + ("dead" if e["leader"] is None else
                                             "took over" if e["leader"] == e["agent"] else f"follows a{e['leader']}")
            for e in changes
        )
        out.print(f"leadership: {said}", highlight=False)
    timing = f"wall {record.get('wall_s') or 0:.2f} s"
    if record.get("startup_s") is not None:
        timing += f" (start-up {record['startup_s']:.2f} s, mission {record.get('mission_s', 0):.3f} s)"
    out.print(f"{timing}   record: {out_dir / 'summary.json'}", highlight=False)
    if record.get("aborted"):
        out.print(f"[red]aborted:[/red] {record['aborted']}", highlight=False)


def _fault_cell(fault: dict[str, Any] | None, restarts: int) -> str:
    """``killed SIGKILL``, ``exited 1``, ``lease``, ... (and the restarts); ``-`` for none."""
    parts = []
    if fault is not None:
        detail = fault.get("signal") or (fault.get("returncode") if fault["kind"] == "exited" else None)
        parts.append(fault["kind"] + (f" {detail}" if detail is not None else ""))
    if restarts:
        parts.append(f"restarted x{restarts}")
    return ", ".join(parts) or "-"


# ---------------------------------------------------------------------- plan
@app.command()
def plan(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
    strategy: Optional[Strategy] = typer.Option(None),
) -> None:
    """Schedule, reachability conditions 1-3, eps bounds, connectivity, gamma^k; no simulation."""
    scn = _load(scenario)
    from auvfleet.plan import plan_scenario

    try:
        p = plan_scenario(scn, strategy=_val(strategy))
    except ValueError as exc:
        console.print(f"[red]error:[/red] {scenario}: {exc}")
        raise typer.Exit(2) from None
    if as_json:
        print(json.dumps(p, indent=1))
    else:
        _print_plan(p, scn)
    if p["errors"]:
        for e in p["errors"]:
            console.print(f"[red]error:[/red] {e}")
        raise typer.Exit(2)


def _print_plan(p: dict[str, Any], scn: Scenario) -> None:
    s = p["schedule"]
    m = scn.mission
    out.print(f"[bold]{scn.name}[/bold]: {scn.description}", highlight=False)
    out.print(
        f"schedule: t_eps = eps/gamma = {m.epsilon:g}/{m.gamma:g} = {s['t_eps']:.4g} s, "
        f"N = {s['n_waypoints']} waypoints, t_N = {p['t_n']:.4g} s, t_f = {s['t_f']:.4g} s", highlight=False,
    )
    r = p["reachability"]
    t = Table(title=f"reachability (u_max = {r['u_max']:g} m/s)")
    for col in ("condition", "requires m/s", "holds"):
        t.add_column(col)
    t.add_row("1: ||x_T - x_0|| / (t_T - t_0)   (eq. 2.11)", f"{r['u_required']:.4g}", str(r["condition1"]))
    t.add_row(f"2: h1, + gamma H_(N-1) = {r['harmonic_n_minus_1']:.4g}   (eq. 2.32)", f"{r['h1_bound']:.4g}", str(r["condition2"]))
    t.add_row("3: h2, + gamma   (eq. 2.39)", f"{r['h2_bound']:.4g}", str(r["condition3"]))
    out.print(t)
    f = p.get("formation")
    if f:
        out.print(f"formation graph at r = {f['radio_range']:g} m: edges {f['edges']}", highlight=False)
        out.print("Laplacian L = D - A (eq. 3.2):", highlight=False)
        for row in f["laplacian"]:
            out.print("  " + " ".join(f"{v:3d}" for v in row), highlight=False)
        ev = ", ".join(f"{v:.4g}" for v in f["laplacian_eigenvalues"])
        out.print(f"eigenvalues {ev}: {f['components']} connected component(s)", highlight=False)
        cb, rb = f.get("collision_bound"), f.get("range_bound")
        out.print(
            f"collision bound (eq. 3.18): eps < {_fmt(cb, 4)}   range bound (eq. 3.19): eps <= {_fmt(rb, 4)}   "
            f"(eps = {m.epsilon:g})", highlight=False,
        )
        for kind, tree in p.get("trees", {}).items():
            if tree.get("error"):
                out.print(f"tree-{kind}: cannot be built: {tree['error']}", highlight=False)
                continue
            out.print(
                f"tree-{kind}: {len(tree['links'])} links, {len(tree['unsure_links'])} longer than r - 2 eps "
                f"(may break)", highlight=False,
            )
    g = p.get("gamma_table")
    if g:
        t = Table(title=f"disturbance bounds for the scenario's current (gamma = {m.gamma:g}: "
                        f"P[|w| <= gamma] = {p['p_within_gamma']:.4f})")
        for col in ("k", "P[w in E(mu, k^2 Sigma)]", "gamma^k = max |w| on it", "P[|w| <= gamma^k]"):
            t.add_column(col)
        for row in g:
            t.add_row(f"{row['k']:g}", f"{row['confidence']:.4f}", f"{row['gamma']:.4f}", f"{row['p_disc']:.4f}")
        out.print(t)
    for w in p["warnings"]:
        out.print(f"[yellow]warning:[/yellow] {w}", highlight=False)


# ---------------------------------------------------------------------- processes
@app.command()
def world(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    connect: List[str] = typer.Option([], help="router endpoint, e.g. tcp/127.0.0.1:7447"),
    listen: List[str] = typer.Option(
        [], help="be the fleet's router yourself, listening here (agents --connect to it) instead of --connect"
    ),
    fleet: str = typer.Option(..., help="fleet name (key prefix auv/<fleet>/)"),
    out_dir: Path = typer.Option(..., "--out", help="where to write summary.json and events.jsonl"),
    seed: Optional[int] = typer.Option(None),
    strategy: Optional[Strategy] = typer.Option(None),
    dissemination: Optional[Dissemination] = typer.Option(None),
    speed: Optional[float] = typer.Option(None, help="pace virtual time at X times wall time"),
    startup_timeout: Optional[float] = typer.Option(
        None, help="seconds to wait for every agent's token (default: 30 + 2 x agents / CPU cores)"
    ),
    log_level: str = typer.Option("info"),
    log_file: Optional[Path] = typer.Option(None, help="log file (default OUT/world.log via the launcher)"),
    force: bool = typer.Option(False, "--force", help="run a mission auvfleet plan refuses (unreachable target)"),
    answer_timeout: float = typer.Option(
        30.0, help="seconds an agent may leave its step unanswered, its token still there, before it counts as dead"
    ),
    exempt: List[int] = typer.Option([], "--exempt", help="agent id that never times out (started by hand)"),
    secure: Optional[Path] = typer.Option(None, help=_SECURE_HELP),
) -> None:
    """The world simulator process (true state, currents, clocks, GPS, radio relay, record).

    Exit code as ``auvfleet run``: 0 complete, 2 refused input, 3 degraded, 4 aborted.
    """
    if not connect and not listen:
        console.print("[red]error:[/red] give --connect ROUTER_ENDPOINT, or --listen ENDPOINT to be the router")
        raise typer.Exit(2)
    _check_timeout("--startup-timeout", startup_timeout)
    _check_timeout("--answer-timeout", answer_timeout)
    scn = _load(scenario, strategy=_val(strategy), dissemination=_val(dissemination))
    forced = _refuse_or_force(scn, scenario, force)
    from protocol.security import WORLD

    security = _security(secure, WORLD, hub=bool(listen))
    _warn_exposed(listen, security)
    from agents.shell import setup_logging
    from world.shell import run_world

    setup_logging(name="world", level=log_level, log_file=log_file)
    rc = run_world(
        scenario=scn, fleet=fleet, connect=connect, out_dir=out_dir, seed=seed, strategy=_val(strategy),
        dissemination=_val(dissemination), speed=speed, startup_timeout=startup_timeout, listen=listen,
        forced=forced, answer_timeout=answer_timeout, exempt=exempt, security=security,
    )
    raise typer.Exit(rc)


@app.command()
def agent(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    agent_id: int = typer.Option(..., "--id", help="agent id in the scenario"),
    connect: List[str] = typer.Option(..., help="router endpoint, e.g. tcp/127.0.0.1:7447"),
    fleet: str = typer.Option(..., help="fleet name (key prefix auv/<fleet>/)"),
    strategy: Optional[Strategy] = typer.Option(None),
    dissemination: Optional[Dissemination] = typer.Option(None),
    log_level: str = typer.Option("info", help="debug shows every event handled and action taken"),
    log_file: Optional[Path] = typer.Option(None, help="this process's own log file"),
    world_timeout: float = typer.Option(60.0, help="seconds to wait for the world to appear"),
    rejoin: bool = typer.Option(False, "--rejoin", help="join a mission already running (this agent was restarted)"),
    rejoin_grace: float = typer.Option(
        10.0, help="seconds to wait for a lost link to the fleet to come back before giving up"
    ),
    secure: Optional[Path] = typer.Option(None, help=_SECURE_HELP),
) -> None:
    """One AUV's onboard software as its own process."""
    scn = _load(scenario, strategy=_val(strategy), dissemination=_val(dissemination), only=agent_id)
    if agent_id not in scn.ids:
        console.print(f"[red]error:[/red] {scenario}: no agent {agent_id} (agents {scn.ids})")
        raise typer.Exit(2)
    from protocol.security import agent_identity

    security = _security(secure, agent_identity(agent_id))
    from agents.shell import run_agent, setup_logging

    setup_logging(name=f"agent-{agent_id}", level=log_level, log_file=log_file)
    rc = run_agent(
        scenario=scn, agent_id=agent_id, fleet=fleet, connect=connect, strategy=_val(strategy),
        dissemination=_val(dissemination), world_timeout=world_timeout, rejoin=rejoin, rejoin_grace=rejoin_grace,
        security=security,
    )
    raise typer.Exit(rc)


@app.command()
def agents(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    ids: str = typer.Option(..., "--ids", help="the agents this host runs, e.g. 1-50 or 2,4,6-9"),
    connect: List[str] = typer.Option(..., help="this host's router, e.g. tcp/127.0.0.1:7447"),
    fleet: str = typer.Option(..., help="fleet name (key prefix auv/<fleet>/), the world's"),
    out_dir: Path = typer.Option(Path("."), "--out", help="where the agents' logs and agents.json go"),
    strategy: Optional[Strategy] = typer.Option(None),
    dissemination: Optional[Dissemination] = typer.Option(None),
    log_level: str = typer.Option("info"),
    spawn: Spawn = typer.Option(Spawn.auto, help="forked from a zygote or an interpreter each (as auvfleet run)"),
    world_timeout: float = typer.Option(60.0, help="seconds each agent waits for its router and the world"),
) -> None:
    """A group of agents on this host (one process each, supervised): for fleets over several machines.

    Exit code: 0 every agent shut down by the world at the mission's end, 3 some did not, 130 interrupted.
    """
    from auvfleet.hosts import GroupError, parse_ids, run_agents

    _check_timeout("--world-timeout", world_timeout)
    scn = _load(scenario, strategy=_val(strategy), dissemination=_val(dissemination))
    try:
        chosen = parse_ids(ids, known=scn.ids)
    except GroupError as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    from protocol.keys import validate_fleet
    from protocol.transport import InvalidEndpoint, validate_endpoint

    try:
        validate_fleet(fleet)
        for ep in connect:
            validate_endpoint(ep, role="connect")
    except (InvalidEndpoint, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    rc = run_agents(scn, scenario_path=scenario, ids=chosen, connect=connect, fleet=fleet, out_dir=out_dir,
                    strategy=_val(strategy), dissemination=_val(dissemination), log_level=log_level,
                    spawn=spawn.value, world_timeout=world_timeout, say=lambda text: print(text, flush=True))
    raise typer.Exit(rc)


@app.command("merge-hosts")
def merge_hosts(
    world_out: Path = typer.Argument(..., help="the world's --out directory (summary.json)"),
    hosts: List[Path] = typer.Argument(..., help="each host's auvfleet agents --out directory (agents.json)"),
) -> None:
    """Merge the hosts' process facts into the world's record: why each lost agent stopped, and the outcome.

    Exit code: the merged record's (0 complete, 3 degraded, 4 aborted); 2 if a file is missing or bad.
    """
    from auvfleet.hosts import GroupError, merge_host_facts
    from world.shell import write_record

    try:
        record = json.loads((world_out / "summary.json").read_text(encoding="utf-8"))
        merge_host_facts(record, hosts)
    except (OSError, ValueError, KeyError, GroupError) as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    write_record(record, world_out)
    _print_summary(record, world_out)
    raise typer.Exit(EXIT_CODES[record["outcome"]])


@app.command()
def router(
    listen: List[str] = typer.Option(["tcp/127.0.0.1:7447"], help="endpoint(s) to listen on (tls/... with tls)"),
    connect: List[str] = typer.Option(
        [], help="another host's router to link to (repeat; Zenoh routes between meshed routers, retrying lost links)"
    ),
    secure: Optional[Path] = typer.Option(None, help=_SECURE_HELP + "; the router enforces the fleet's ACL"),
) -> None:
    """A Zenoh router (for docker-compose or multi-host runs: one per host, meshed with --connect)."""
    from protocol.security import ROUTER
    from protocol.transport import InvalidEndpoint, run_router, use_router_runtime

    use_router_runtime()  # before the session: see protocol.transport.ROUTER_RUNTIME
    security = _security(secure, ROUTER, hub=True)
    _warn_exposed(listen, security)
    console.print(f"router listening on {', '.join(listen)}" + (f", linked to {', '.join(connect)}" if connect else "")
                  + (f" ({security.scheme}, access control)" if security else ""))
    try:
        run_router(listen=listen, connect=connect, security=security)
    except InvalidEndpoint as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None


@app.command()
def credentials(
    directory: Path = typer.Argument(..., help="new directory for the credentials (made 0700)"),
    scenario: Path = typer.Option(..., help="scenario TOML file (its agent ids)"),
    fleet: Optional[str] = typer.Option(None, help="fleet name (default: the scenario's name)"),
    scheme: SecureScheme = typer.Option(SecureScheme.tls, help="tls (a CA and a certificate each) or usrpwd"),
    host: List[str] = typer.Option([], help="more names or addresses the router is reached by (tls)"),
) -> None:
    """Make a fleet's credentials by hand: for router/world/agent --secure DIR on several machines."""
    from auvfleet.credentials import make_credentials
    from protocol.security import SecurityError

    scn = _load(scenario)
    try:
        make_credentials(directory, scheme=scheme.value, fleet=fleet or scn.name, agent_ids=scn.ids, hosts=host)
    except (SecurityError, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    console.print(f"wrote {scheme.value} credentials for fleet {fleet or scn.name} into {directory}: give each "
                  f"machine ca.pem (tls), security.json and only its own directory (hub/ to the router)")


@app.command()
def observe(
    endpoint: str = typer.Argument(..., help="the fleet's router, e.g. tls/router.example:7447"),
    fleet: Optional[str] = typer.Option(None, help="fleet name (default: the one --secure's credentials are for)"),
    secure: Optional[Path] = typer.Option(None, help=_SECURE_HELP + "; connects as the observer"),
    timeout: float = typer.Option(10.0, help="seconds to wait for the router"),
) -> None:
    """Print a running fleet's live progress as an outside client (the observer identity with --secure)."""
    from auvfleet.observe import ObserveError, observe as run_observe
    from protocol.security import OBSERVER, read_manifest

    security = _security(secure, OBSERVER)
    if fleet is None and secure is not None:
        fleet = read_manifest(secure).get("fleet")
    if not fleet:
        console.print("[red]error:[/red] give --fleet (or --secure DIR, whose credentials name it)")
        raise typer.Exit(EXIT_REFUSED)
    try:
        rc = run_observe(endpoint, fleet=fleet, security=security, timeout=timeout,
                         say=lambda line: print(line, flush=True))
    except ObserveError as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(1) from None
    raise typer.Exit(rc)


# ---------------------------------------------------------------------- operator tools
@app.command()
def plot(run_dir: Path = typer.Argument(..., help="a run directory with summary.json")) -> None:
    """(Re)draw the figures of a run from its record."""
    from auvfleet.plot import plot_run_dir

    try:
        paths = plot_run_dir(run_dir)
    except (FileNotFoundError, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    for p in paths:
        out.print(str(p))


@app.command()
def record(run_dir: Path = typer.Argument(..., help="a run directory with events.jsonl")) -> None:
    """Rebuild summary.json from events.jsonl (the world's journal), also of a run cut short."""
    from world.events import rebuild_run, write_record
    from world.journal import JournalError

    try:
        rec, notes = rebuild_run(run_dir)
    except FileNotFoundError as exc:
        console.print(f"[red]error:[/red] {run_dir}: no events.jsonl to rebuild the record from ({exc.strerror})")
        raise typer.Exit(2) from None
    except JournalError as exc:
        console.print(f"[red]error:[/red] {run_dir / 'events.jsonl'}: {exc}")
        raise typer.Exit(2) from None
    for note in notes:
        console.print(f"[yellow]note:[/yellow] {note}", highlight=False)
    path = write_record(rec, run_dir)
    stops = sum(len(a["stops"]) for a in rec["agents"].values())
    state = "complete" if rec["complete"] else f"incomplete: {rec['aborted']}"
    out.print(f"wrote {path}: {stops} stops to t = {rec['mission']['t_end']:.3f} s ({state})", highlight=False)


def _credentials_for(secure: Optional[Path], credentials: Path) -> Path:
    """``--secure SCHEME --credentials DIR``: DIR, if its material is of that scheme (exit 2 if not)."""
    from protocol.security import SCHEMES, SecurityError, read_manifest

    if secure is not None and str(secure) not in SCHEMES:
        console.print(f"[red]error:[/red] --credentials {credentials}: give --secure {' or '.join(SCHEMES)} with it, "
                      "or --secure DIR alone", highlight=False)
        raise typer.Exit(2)
    try:
        scheme = read_manifest(credentials)["scheme"]
    except SecurityError as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(2) from None
    if secure is not None and str(secure) != scheme:
        console.print(f"[red]error:[/red] --secure {secure}: the credentials in {credentials} are {scheme}'s",
                      highlight=False)
        raise typer.Exit(2)
    return credentials


@app.command()
def view(
    source: str = typer.Argument(..., help="a run directory (replay) or a router's endpoint tcp/HOST:PORT (live)"),
    fleet: Optional[str] = typer.Option(None, help="the fleet to watch (live; default: the one running there)"),
    host: str = typer.Option("127.0.0.1", help="address the page is served on"),
    port: int = typer.Option(0, help="port of the page (0: a free one)"),
    secure: Optional[Path] = typer.Option(None, help=_SECURE_HELP + "; connects as the observer (or tls|usrpwd "
                                          "with --credentials DIR)"),
    credentials: Optional[Path] = typer.Option(None, help="with --secure tls|usrpwd: the credentials directory "
                                               "(auvfleet run --secure writes it in OUT/credentials)"),
    run_dir: Optional[Path] = typer.Option(None, help="live: the run's directory here, read once the world is gone"),
) -> None:
    """Watch a fleet in the browser: live from its router, or a finished run replayed from events.jsonl."""
    from auvfleet.view.server import serve
    from auvfleet.view.source import JournalLines, ViewSourceError, load_run
    from protocol.transport import InvalidEndpoint, validate_endpoint
    from world.journal import JournalError

    path = Path(source)
    if path.is_dir():
        try:
            journal = load_run(path)
        except (ViewSourceError, JournalError, OSError) as exc:
            console.print(f"[red]error:[/red] {exc}")
            raise typer.Exit(2) from None
        live = None
    else:
        try:
            validate_endpoint(source, role="connect")
        except InvalidEndpoint as exc:
            console.print(f"[red]error:[/red] {source}: not a run directory, and {exc}")
            raise typer.Exit(2) from None
        if credentials is not None:
            secure = _credentials_for(secure, credentials)
        if secure is not None:  # (the observer identity: checked now, not after the page is up)
            from auvfleet.view.source import observer_profile
            from protocol.transport import make_config

            try:
                make_config(mode="client", connect=[source], security=observer_profile(secure))
            except (ViewSourceError, InvalidEndpoint) as exc:
                console.print(f"[red]error:[/red] {exc}", highlight=False)
                raise typer.Exit(2) from None
        journal = JournalLines(mode="live")
        live = {"endpoint": source, "fleet": fleet, "secure": secure, "run_dir": run_dir}

    def say(text: str) -> None:
        print(text, flush=True)

    try:
        serve(journal, host=host, port=port, say=say, live=live)
    except OSError as exc:
        console.print(f"[red]error:[/red] cannot serve on {host}:{port}: {exc}")
        raise typer.Exit(2) from None


@app.command()
def export(
    run_dir: Path = typer.Argument(..., help="a run directory with events.jsonl"),
    mcap: Path = typer.Option(..., "--mcap", help="the MCAP file to write"),
) -> None:
    """Write a run as an MCAP file (a channel per agent and kind, JSON with schemas) for Foxglove and log tools."""
    from auvfleet.export import export_mcap
    from world.journal import JournalError

    try:
        counts = export_mcap(run_dir, mcap)
    except FileNotFoundError as exc:
        console.print(f"[red]error:[/red] {run_dir}: no events.jsonl ({exc.strerror})")
        raise typer.Exit(2) from None
    except (JournalError, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    out.print(f"wrote {mcap}: {sum(counts.values())} messages on {len(counts)} channels", highlight=False)


@app.command()
def sweep(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    set_: List[str] = typer.Option([], "--set", help="NAME=V1,V2,... (epsilon, gamma, range, ... or a dotted field)"),
    seeds: int = typer.Option(100, help="number of seeds per grid point"),
    seed_base: int = typer.Option(0, help="first seed"),
    strategy: Optional[Strategy] = typer.Option(None),
    dissemination: Optional[Dissemination] = typer.Option(None),
    workers: Optional[int] = typer.Option(None, help="worker processes (default: all cores)"),
    out_dir: Optional[Path] = typer.Option(None, "--out"),
    force: bool = typer.Option(False, "--force", help="run grid points auvfleet plan refuses (unreachable target)"),
    engine: str = typer.Option("auto", "--engine", help="auto: the batch engine where it models the point, "
                               "else the event engine; batch: refuse points it cannot run; event: never batch"),
    cluster: Optional[str] = typer.Option(None, "--cluster", help="a dask.distributed scheduler address "
                                          "(tcp://host:8786), or 'local' for a LocalCluster of --workers processes"),
) -> None:
    """Monte Carlo over a parameter grid with the in-process engines: CSV + loss-share figure."""
    from auvfleet import sweep as sw
    from auvfleet.cluster import ClusterError

    try:
        params = [sw.parse_set(s) for s in set_]
        spec = sw.SweepSpec(
            scenario=scenario, params=params, seeds=seeds, seed_base=seed_base,
            strategy=_val(strategy), dissemination=_val(dissemination), workers=workers, force=force,
            engine=engine, cluster=cluster,
        )
        out_dir = out_dir or Path("runs") / f"sweep-{scenario.stem}-{time.strftime('%Y%m%d-%H%M%S')}"
        result = sw.run_sweep(spec, out_dir=out_dir)
    except (ScenarioError, ValueError, ClusterError) as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    out.print(str(getattr(result, "summary_text", "")) or f"wrote {out_dir}", highlight=False)
    if getattr(result, "interrupted", False):
        raise typer.Exit(130)


@app.command()
def compose(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="compose file to write (default stdout)"),
    secure: Optional[SecureScheme] = typer.Option(
        None, help="--secure (tls) or --secure usrpwd: also write the credentials beside the compose file "
        "(credentials/), TLS endpoints, access control in the router; needs -o",
    ),
) -> None:
    """Write a docker-compose file: router, world and one service per agent."""
    scn = _load(scenario)
    from auvfleet.compose import compose_yaml

    if secure is not None:
        from auvfleet.credentials import make_credentials
        from protocol.security import SecurityError

        if output is None:
            console.print("[red]error:[/red] --secure writes credentials beside the compose file: give -o FILE")
            raise typer.Exit(EXIT_REFUSED)
        try:
            make_credentials(output.parent / "credentials", scheme=secure.value, fleet=scn.fleet_name(),
                             agent_ids=scn.ids)
        except SecurityError as exc:
            console.print(f"[red]error:[/red] {exc}", highlight=False)
            raise typer.Exit(EXIT_REFUSED) from None
        console.print(f"wrote {secure.value} credentials into {output.parent / 'credentials'}")
    else:
        console.print("[yellow]warning: the plain compose profile's router listens on 0.0.0.0 with no TLS and no "
                      "access control: anyone who reaches it can read and steer the fleet; see --secure[/yellow]",
                      highlight=False, soft_wrap=True)
    text = compose_yaml(scn, scenario_path=scenario, secure=_val(secure),
                        **({"file": output.as_posix()} if output is not None else {}))
    if output:
        output.write_text(text, encoding="utf-8")
        console.print(f"wrote {output}")
    else:
        print(text, end="")


@app.command()
def schema(
    out_dir: Optional[Path] = typer.Option(None, "--out", help="directory to write <message>.json into (default: print)"),
) -> None:
    """JSON Schema of every protocol message, generated from the message models (docs/protocol.md)."""
    from protocol.schema import schemas, write_schemas

    if out_dir is None:
        print(json.dumps(schemas(), indent=2, sort_keys=True))
        return
    for path in write_schemas(out_dir):
        console.print(f"wrote {path}", highlight=False)


def _secure_default(argv: list[str]) -> list[str]:
    """``run``/``compose``: a bare ``--secure`` means ``--secure tls`` (typer options take a value)."""
    if len(argv) < 2 or argv[1] not in ("run", "compose"):
        return argv
    fixed = list(argv)
    for i in range(len(fixed) - 1, 0, -1):
        if fixed[i] == "--secure" and (i + 1 == len(fixed) or fixed[i + 1] not in {s.value for s in SecureScheme}):
            fixed.insert(i + 1, SecureScheme.tls.value)
    return fixed


def main() -> None:
    # Ctrl-C stops a run even when this process was started with SIGINT ignored (a
    # background job of a non-interactive shell: Python then keeps it ignored)
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.argv = _secure_default(sys.argv)
    app()


if __name__ == "__main__":
    main()
