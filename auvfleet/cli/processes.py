"""The processes of a run, one command each: ``world``, ``agent``, ``agents`` (a host's), ``merge-hosts``,
``router``, ``credentials`` (for the secure profile) and ``observe``."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape

from auvfleet.world.record import EXIT_CODES, EXIT_REFUSED

from auvfleet.outputs import claim_dir

from .common import (
    _check_output, _check_timeout, _load, _refuse_or_force, _SECURE_HELP, _security, _val, _warn_exposed, app, console,
    Dissemination, SecureScheme, Spawn, Strategy,
)
from .common import _scenario_arg, DISSEMINATION_HELP, SCENARIO_HELP, STRATEGY_HELP
from .run import _print_summary


@app.command()
def world(
    scenario: Path = typer.Argument(..., help=SCENARIO_HELP, callback=_scenario_arg),
    connect: List[str] = typer.Option([], help="router endpoint, e.g. tcp/127.0.0.1:7447"),
    listen: List[str] = typer.Option(
        [], help="be the fleet's router yourself, listening here (agents --connect to it) instead of --connect"
    ),
    fleet: str = typer.Option(..., help="fleet name (key prefix auv/<fleet>/)"),
    out_dir: Path = typer.Option(..., "--out", help="where to write summary.json and events.jsonl"),
    seed: Optional[int] = typer.Option(None, help="random seed (default: the scenario's)"),
    strategy: Optional[Strategy] = typer.Option(None, help=STRATEGY_HELP),
    dissemination: Optional[Dissemination] = typer.Option(None, help=DISSEMINATION_HELP),
    speed: Optional[float] = typer.Option(None, help="pace virtual time at X times wall time"),
    startup_timeout: Optional[float] = typer.Option(
        None, help="seconds to wait for every agent's token (default: 30 + 2 x agents / CPU cores)"
    ),
    log_level: str = typer.Option("info", help="log level (debug, info, warning, error)"),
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
    from auvfleet.protocol.security import WORLD

    security = _security(secure, WORLD, hub=bool(listen))
    _warn_exposed(listen, security)
    from auvfleet.agents.shell import setup_logging
    from auvfleet.world.shell import run_world

    setup_logging(name="world", level=log_level, log_file=log_file)
    rc = _profiled("world", run_world)(
        scenario=scn, fleet=fleet, connect=connect, out_dir=out_dir, seed=seed, strategy=_val(strategy),
        dissemination=_val(dissemination), speed=speed, startup_timeout=startup_timeout, listen=listen,
        forced=forced, answer_timeout=answer_timeout, exempt=exempt, security=security,
    )
    raise typer.Exit(rc)


def _profiled(name, fn):
    """``fn`` under cProfile when AUVFLEET_PROFILE names a directory: its stats go to DIR/NAME.prof."""
    out = os.environ.get("AUVFLEET_PROFILE")
    if not out:
        return fn

    def run(**kw):
        import cProfile

        prof = cProfile.Profile()
        try:
            return prof.runcall(fn, **kw)
        finally:
            Path(out).mkdir(parents=True, exist_ok=True)
            prof.dump_stats(str(Path(out) / f"{name}.prof"))
    return run


@app.command()
def agent(
    scenario: Path = typer.Argument(..., help=SCENARIO_HELP, callback=_scenario_arg),
    agent_id: Optional[int] = typer.Option(None, "--id", help="agent id in the scenario"),
    ids: Optional[str] = typer.Option(
        None, "--ids", help="instead of --id: several agents in this one process (a pack), e.g. 2-6 or 2,4,7; "
        "each keeps its own keys, token and log (agent-N.log in --log-dir)",
    ),
    connect: List[str] = typer.Option([], help="router endpoint, e.g. tcp/127.0.0.1:7447 (not with --hardware)"),
    fleet: Optional[str] = typer.Option(None, help="fleet name (key prefix auv/<fleet>/; not with --hardware)"),
    strategy: Optional[Strategy] = typer.Option(None, help=STRATEGY_HELP),
    dissemination: Optional[Dissemination] = typer.Option(None, help=DISSEMINATION_HELP),
    hardware: Optional[Path] = typer.Option(
        None, "--hardware", help="fly on a vehicle: gpsd, the autopilot (MAVLink) and the radio modem named in this "
        "hardware file (docs/at-sea.md), no world, no Zenoh",
    ),
    log_level: str = typer.Option("info", help="debug shows every event handled and action taken"),
    log_file: Optional[Path] = typer.Option(None, help="this process's own log file"),
    log_dir: Optional[Path] = typer.Option(None, help="with --ids: where each agent's agent-N.log goes"),
    world_timeout: float = typer.Option(60.0, help="seconds to wait for the world to appear"),
    rejoin: bool = typer.Option(False, "--rejoin", help="join a mission already running (this agent was restarted)"),
    rejoin_grace: float = typer.Option(
        10.0, help="seconds to wait for a lost link to the fleet to come back before giving up"
    ),
    secure: Optional[Path] = typer.Option(None, help=_SECURE_HELP),
) -> None:
    """One AUV's onboard software as its own process (or, with --ids, several AUVs' in one)."""
    if (agent_id is None) == (ids is None):
        console.print("[red]error:[/red] give --id N (one agent) or --ids LIST (a pack of agents), not both")
        raise typer.Exit(2)
    if hardware is not None:
        if ids is not None or connect or fleet or rejoin or secure:
            console.print("[red]error:[/red] --hardware flies one agent (--id N) with its own devices: "
                          "no --ids, --connect, --fleet, --rejoin or --secure")
            raise typer.Exit(2)
        _agent_hardware(scenario, agent_id, hardware, strategy=_val(strategy), dissemination=_val(dissemination),
                        log_level=log_level, log_file=log_file)
    if not connect or fleet is None:
        console.print("[red]error:[/red] give --connect ROUTER_ENDPOINT and --fleet NAME (or --hardware HW.toml)")
        raise typer.Exit(2)
    if ids is not None:
        _agent_pack(scenario, ids, connect=connect, fleet=fleet, strategy=_val(strategy),
                    dissemination=_val(dissemination), log_level=log_level, log_file=log_file, log_dir=log_dir,
                    world_timeout=world_timeout, rejoin=rejoin, rejoin_grace=rejoin_grace, secure=secure)
    assert agent_id is not None
    scn = _load(scenario, strategy=_val(strategy), dissemination=_val(dissemination), only=agent_id)
    if agent_id not in scn.ids:
        console.print(f"[red]error:[/red] {escape(str(scenario))}: no agent {agent_id} (agents {scn.ids})")
        raise typer.Exit(2)
    from auvfleet.protocol.security import agent_identity

    security = _security(secure, agent_identity(agent_id))
    from auvfleet.agents.shell import run_agent, setup_logging

    setup_logging(name=f"agent-{agent_id}", level=log_level, log_file=log_file)
    rc = _profiled(f"agent-{agent_id}", run_agent)(
        scenario=scn, agent_id=agent_id, fleet=fleet, connect=connect, strategy=_val(strategy),
        dissemination=_val(dissemination), world_timeout=world_timeout, rejoin=rejoin, rejoin_grace=rejoin_grace,
        security=security,
    )
    raise typer.Exit(rc)


def _agent_hardware(
    scenario: Path, agent_id: int | None, hardware: Path, *, strategy: str | None, dissemination: str | None,
    log_level: str, log_file: Optional[Path],
) -> None:
    """``auvfleet agent --hardware``: the agent on a vehicle's devices (auvfleet.agents.hardware); never returns."""
    assert agent_id is not None
    scn = _load(scenario, strategy=strategy, dissemination=dissemination, only=agent_id)
    if agent_id not in scn.ids:
        console.print(f"[red]error:[/red] {scenario}: no agent {agent_id} (agents {scn.ids})")
        raise typer.Exit(2)
    try:
        from auvfleet.agents.hardware.config import HardwareError, load_hardware
        from auvfleet.agents.hardware.shell import DeviceError, run_hardware_agent
    except ImportError as exc:  # the extra is not installed
        console.print(f"[red]error:[/red] --hardware needs the hardware extra (pip install 'auvfleet[hardware]'): "
                      f"{exc}", highlight=False)
        raise typer.Exit(2) from None
    try:
        hw = load_hardware(hardware)
    except HardwareError as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(2) from None
    from auvfleet.agents.shell import setup_logging

    setup_logging(name=f"agent-{agent_id}", level=log_level, log_file=log_file)
    try:
        rc = run_hardware_agent(scenario=scn, agent_id=agent_id, hw=hw, strategy=strategy, dissemination=dissemination)
    except (DeviceError, OSError) as exc:
        console.print(f"[red]error:[/red] {hardware}: {exc}", highlight=False)
        raise typer.Exit(2) from None
    raise typer.Exit(rc)


def _agent_pack(
    scenario: Path, ids: str, *, connect: List[str], fleet: str, strategy: str | None, dissemination: str | None,
    log_level: str, log_file: Optional[Path], log_dir: Optional[Path], world_timeout: float, rejoin: bool,
    rejoin_grace: float, secure: Optional[Path],
) -> None:
    """``auvfleet agent --ids``: a pack of agents in this process (auvfleet.agents.pack); never returns."""
    from auvfleet.hosts import GroupError, parse_ids

    if secure is not None:
        from auvfleet.agents.pack import SECURE_REFUSAL

        console.print(f"[red]error:[/red] {SECURE_REFUSAL} (here: one --id per process)", highlight=False)
        raise typer.Exit(EXIT_REFUSED)
    if rejoin:
        console.print("[red]error:[/red] --rejoin restarts one agent: give --id, not --ids")
        raise typer.Exit(EXIT_REFUSED)
    scn = _load(scenario, strategy=strategy, dissemination=dissemination, only=())
    try:
        chosen = parse_ids(ids, known=scn.ids)
    except GroupError as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    from auvfleet.agents.pack import run_pack
    from auvfleet.agents.shell import setup_logging

    setup_logging(name=f"pack-{chosen[0]}", level=log_level, log_file=log_file)
    try:
        rc = _profiled(f"pack-{chosen[0]}", run_pack)(scenario=scn, agent_ids=chosen, fleet=fleet, connect=connect, strategy=strategy,
                      dissemination=dissemination, world_timeout=world_timeout, rejoin_grace=rejoin_grace,
                      log_level=log_level, log_dir=log_dir)
    except ValueError as exc:  # an agent's configuration (checked by whoever started the pack, usually)
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    raise typer.Exit(rc)


@app.command()
def agents(
    scenario: Path = typer.Argument(..., help=SCENARIO_HELP, callback=_scenario_arg),
    ids: str = typer.Option(..., "--ids", help="the agents this host runs, e.g. 1-50 or 2,4,6-9"),
    connect: List[str] = typer.Option(..., help="this host's router, e.g. tcp/127.0.0.1:7447"),
    fleet: str = typer.Option(..., help="fleet name (key prefix auv/<fleet>/), the world's"),
    out_dir: Path = typer.Option(Path("."), "--out", help="where the agents' logs and agents.json go"),
    strategy: Optional[Strategy] = typer.Option(None, help=STRATEGY_HELP),
    dissemination: Optional[Dissemination] = typer.Option(None, help=DISSEMINATION_HELP),
    log_level: str = typer.Option("info", help="log level of the agent processes"),
    spawn: Spawn = typer.Option(Spawn.auto, help="forked from a zygote or an interpreter each (as auvfleet run)"),
    world_timeout: float = typer.Option(60.0, help="seconds each agent waits for its router and the world"),
    agents_per_process: int = typer.Option(
        1, "--agents-per-process", min=1, help="pack K agents into each process (as auvfleet run); not with --secure",
    ),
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
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    from auvfleet.protocol.keys import validate_fleet
    from auvfleet.protocol.zenoh_config import InvalidEndpoint, validate_endpoint

    try:
        validate_fleet(fleet)
        for ep in connect:
            validate_endpoint(ep, role="connect")
    except (InvalidEndpoint, ValueError) as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    rc = run_agents(scn, scenario_path=scenario, ids=chosen, connect=connect, fleet=fleet, out_dir=out_dir,
                    strategy=_val(strategy), dissemination=_val(dissemination), log_level=log_level,
                    spawn=spawn.value, world_timeout=world_timeout, say=lambda text: print(text, flush=True),
                    per_process=agents_per_process)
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
    from auvfleet.world.shell import write_record

    try:
        record = json.loads((world_out / "summary.json").read_text(encoding="utf-8"))
        merge_host_facts(record, hosts)
    except (OSError, ValueError, KeyError, GroupError) as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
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
    from auvfleet.protocol.security import ROUTER
    from auvfleet.protocol.router import run_router
    from auvfleet.protocol.zenoh_config import InvalidEndpoint

    security = _security(secure, ROUTER, hub=True)
    _warn_exposed(listen, security)
    said = f"router listening on {', '.join(listen)}" + (f", linked to {', '.join(connect)}" if connect else "")
    console.print(escape(said) + (f" ({security.scheme}, access control)" if security else ""))
    try:
        run_router(listen=listen, connect=connect, security=security)
    except InvalidEndpoint as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None


@app.command()
def credentials(
    directory: Path = typer.Argument(..., help="new (or empty) directory for the credentials (made 0700)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="empty the directory first if it holds anything"),
    scenario: Path = typer.Option(..., help=SCENARIO_HELP + " (its agent ids)", callback=_scenario_arg),
    fleet: Optional[str] = typer.Option(None, help="fleet name (default: the scenario's name)"),
    scheme: SecureScheme = typer.Option(SecureScheme.tls, help="tls (a CA and a certificate each) or usrpwd"),
    host: List[str] = typer.Option([], help="more names or addresses the router is reached by (tls)"),
) -> None:
    """Make a fleet's credentials by hand: for router/world/agent --secure DIR on several machines."""
    from auvfleet.credentials import make_credentials
    from auvfleet.protocol.security import SecurityError

    scn = _load(scenario)
    _check_output(lambda: claim_dir(directory, overwrite=overwrite, option="credentials"))
    try:
        make_credentials(directory, scheme=scheme.value, fleet=fleet or scn.name, agent_ids=scn.ids, hosts=host)
    except (SecurityError, ValueError) as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    console.print(f"wrote {scheme.value} credentials for fleet {escape(str(fleet or scn.name))} into {escape(str(directory))}: give each "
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
    from auvfleet.protocol.security import OBSERVER, read_manifest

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
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
        raise typer.Exit(1) from None
    raise typer.Exit(rc)
