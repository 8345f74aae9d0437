"""Operator tools over runs and scenarios: ``plot``, ``record``, ``view``, ``export``, ``sweep``, ``compose``, ``schema``."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape

from auvfleet.protocol.scenario import ScenarioError
from auvfleet.world.record import EXIT_REFUSED

from auvfleet.outputs import check_file, check_port, claim_dir, default_dir
from auvfleet.cpu_budget import DEFAULT_SHARE

from .common import _check_output, _load, _SECURE_HELP, _val, app, console, Dissemination, out, SecureScheme, Strategy
from .common import _scenario_arg, DISSEMINATION_HELP, Engine, SCENARIO_HELP, STRATEGY_HELP


@app.command()
def plot(run_dir: Path = typer.Argument(..., help="a run directory with summary.json")) -> None:
    """(Re)draw the figures of a run from its record."""
    from auvfleet.plot import plot_run_dir

    try:
        paths = plot_run_dir(run_dir)
    except (FileNotFoundError, ValueError) as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}")
        raise typer.Exit(2) from None
    for p in paths:
        out.print(str(p))


@app.command()
def record(run_dir: Path = typer.Argument(..., help="a run directory with events.jsonl")) -> None:
    """Rebuild summary.json from events.jsonl (the world's journal), also of a run cut short."""
    from auvfleet.world.events import rebuild_run, write_record
    from auvfleet.world.journal import JournalError

    try:
        rec, notes = rebuild_run(run_dir)
    except FileNotFoundError as exc:
        console.print(f"[red]error:[/red] {escape(str(run_dir))}: no events.jsonl to rebuild the record from "
                      f"({escape(str(exc.strerror))})")
        raise typer.Exit(2) from None
    except JournalError as exc:
        console.print(f"[red]error:[/red] {escape(str(run_dir / 'events.jsonl'))}: {escape(str(exc))}")
        raise typer.Exit(2) from None
    for note in notes:
        console.print(f"[yellow]note:[/yellow] {escape(str(note))}", highlight=False)
    path = write_record(rec, run_dir)
    stops = sum(len(a["stops"]) for a in rec["agents"].values())
    state = "complete" if rec["complete"] else f"incomplete: {rec['aborted']}"
    out.print(f"wrote {escape(str(path))}: {stops} stops to t = {rec['mission']['t_end']:.3f} s ({escape(state)})",
              highlight=False)


def _credentials_for(secure: Optional[Path], credentials: Path) -> Path:
    """``--secure SCHEME --credentials DIR``: DIR, if its material is of that scheme (exit 2 if not)."""
    from auvfleet.protocol.security import SCHEMES, SecurityError, read_manifest

    if secure is not None and str(secure) not in SCHEMES:
        console.print(f"[red]error:[/red] --credentials {escape(str(credentials))}: give --secure "
                      f"{' or '.join(SCHEMES)} with it, "
                      "or --secure DIR alone", highlight=False)
        raise typer.Exit(2)
    try:
        scheme = read_manifest(credentials)["scheme"]
    except SecurityError as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
        raise typer.Exit(2) from None
    if secure is not None and str(secure) != scheme:
        console.print(f"[red]error:[/red] --secure {escape(str(secure))}: the credentials in "
                      f"{escape(str(credentials))} are {scheme}'s",
                      highlight=False)
        raise typer.Exit(2)
    return credentials


#: a watcher's ``--idle`` (auvfleet view, auvfleet foxglove)
_IDLE = typer.Option(False, "--idle", help="run below every other process here (Linux's SCHED_IDLE, nice 19): "
                     "run --view/--foxglove start it so, the fleet never waits for it")


def _go_idle(idle: bool) -> None:
    """``--idle``: first thing in the command, so that every thread started after it has the idle class."""
    if idle:
        from auvfleet.priority import watch_idle

        watch_idle()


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
    field: Optional[Path] = typer.Option(None, help="a current field to draw: JSON {x, y, u, v} (m, m/s; u[j][i] "
                                         "at x[i], y[j]); a field scenario's own is drawn without it"),
    idle: bool = _IDLE,
) -> None:
    """Watch a fleet in the browser: live from its router, or a finished run replayed from events.jsonl."""
    _go_idle(idle)
    from auvfleet.view.server import serve
    from auvfleet.view.source import JournalLines, ViewSourceError, load_run
    from auvfleet.protocol.zenoh_config import InvalidEndpoint, validate_endpoint
    from auvfleet.world.journal import JournalError

    _check_output(lambda: check_port(port, host=host, option="--port"))  # (before anything is read or started)
    path = Path(source)
    if path.is_dir():
        try:
            journal = load_run(path)
        except (ViewSourceError, JournalError, OSError) as exc:
            console.print(f"[red]error:[/red] {escape(str(exc))}")
            raise typer.Exit(2) from None
        live = None
    else:
        try:
            validate_endpoint(source, role="connect")
        except InvalidEndpoint as exc:
            console.print(f"[red]error:[/red] {escape(str(source))}: not a run directory, and {escape(str(exc))}")
            raise typer.Exit(2) from None
        if credentials is not None:
            secure = _credentials_for(secure, credentials)
        if secure is not None:  # (the observer identity: checked now, not after the page is up)
            from auvfleet.view.source import observer_profile
            from auvfleet.protocol.zenoh_config import make_config

            try:
                make_config(mode="client", connect=[source], security=observer_profile(secure))
            except (ViewSourceError, InvalidEndpoint) as exc:
                console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
                raise typer.Exit(2) from None
        journal = JournalLines(mode="live")
        live = {"endpoint": source, "fleet": fleet, "secure": secure, "run_dir": run_dir}

    grid = None
    if field is not None:
        import json

        from auvfleet.view.server import check_field

        try:
            grid = check_field(json.loads(field.read_text(encoding="utf-8")))
        except (OSError, ValueError) as exc:
            console.print(f"[red]error:[/red] --field {field}: {exc}", highlight=False)
            raise typer.Exit(2) from None

    def say(text: str) -> None:
        print(text, flush=True)

    try:
        serve(journal, host=host, port=port, say=say, live=live, field=grid)
    except OSError as exc:
        console.print(f"[red]error:[/red] cannot serve on {escape(str(host))}:{port}: {escape(str(exc))}")
        raise typer.Exit(2) from None


@app.command()
def foxglove(
    endpoint: str = typer.Argument(..., help="a router's endpoint tcp/HOST:PORT of a running fleet"),
    fleet: Optional[str] = typer.Option(None, help="the fleet to serve (default: the one running there)"),
    host: str = typer.Option("127.0.0.1", help="address the Foxglove WebSocket server binds"),
    port: int = typer.Option(8765, help="its port (Foxglove's default 8765; 0: a free one)"),
    secure: Optional[Path] = typer.Option(None, help=_SECURE_HELP + "; connects as the observer"),
    run_dir: Optional[Path] = typer.Option(None, help="the run's directory here, read once the world is gone"),
    idle: bool = _IDLE,
    cpu_share: float = typer.Option(DEFAULT_SHARE, min=0.0, max=1.0, help="of one CPU, the most the server spends "
                                    "while the fleet runs (behind it if need be; it catches up after); 0: no limit"),
) -> None:
    """Serve a running fleet live to Foxglove (WebSocket, foxglove.websocket.v1): the MCAP file's channels."""
    _go_idle(idle)
    from auvfleet.live_foxglove import serve_foxglove
    from auvfleet.protocol.zenoh_config import InvalidEndpoint, make_config, validate_endpoint
    from auvfleet.view.source import JournalLines, ViewSourceError, observer_profile

    if Path(endpoint).is_dir():
        console.print(f"[red]error:[/red] {endpoint}: a run directory; for Foxglove write it as MCAP "
                      f"(auvfleet export {endpoint} --mcap FILE) and open the file", highlight=False)
        raise typer.Exit(2)
    try:
        validate_endpoint(endpoint, role="connect")
        if secure is not None:
            make_config(mode="client", connect=[endpoint], security=observer_profile(secure))
    except (InvalidEndpoint, ViewSourceError) as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(2) from None
    live = {"endpoint": endpoint, "fleet": fleet, "secure": secure, "run_dir": run_dir}
    try:
        serve_foxglove(JournalLines(mode="live"), host=host, port=port, say=lambda s: print(s, flush=True), live=live,
                       cpu_share=cpu_share)
    except OSError as exc:
        console.print(f"[red]error:[/red] cannot serve on {host}:{port}: {exc}", highlight=False)
        raise typer.Exit(2) from None


@app.command()
def export(
    run_dir: Path = typer.Argument(..., help="a run directory with events.jsonl"),
    mcap: Path = typer.Option(..., "--mcap", help="the MCAP file to write (its folder must exist)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace the MCAP file if it exists"),
) -> None:
    """Write a run as an MCAP file for Foxglove and log tools: Foxglove's 3D, map and log messages, and every journal entry as JSON."""
    from auvfleet.export import export_mcap
    from auvfleet.world.journal import JournalError

    _check_output(lambda: check_file(mcap, overwrite=overwrite, option="--mcap"))

    try:
        counts = export_mcap(run_dir, mcap)
    except FileNotFoundError as exc:
        console.print(f"[red]error:[/red] {escape(str(run_dir))}: no events.jsonl ({escape(str(exc.strerror))})")
        raise typer.Exit(2) from None
    except (JournalError, ValueError) as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}")
        raise typer.Exit(2) from None
    out.print(f"wrote {escape(str(mcap))}: {sum(counts.values())} messages on {len(counts)} channels", highlight=False)


@app.command()
def sweep(
    scenario: Path = typer.Argument(..., help=SCENARIO_HELP, callback=_scenario_arg),
    set_: List[str] = typer.Option([], "--set", help="NAME=V1,V2,... (epsilon, gamma, range, ... or a dotted field)"),
    seeds: int = typer.Option(100, help="number of seeds per grid point"),
    seed_base: int = typer.Option(0, help="first seed"),
    strategy: Optional[Strategy] = typer.Option(None, help=STRATEGY_HELP),
    dissemination: Optional[Dissemination] = typer.Option(None, help=DISSEMINATION_HELP),
    workers: Optional[int] = typer.Option(None, help="worker processes (default: all cores)"),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="sweep directory (default runs/sweep-<name>-<time>/); "
                                           "refused if not empty, unless --overwrite"),
    overwrite: bool = typer.Option(False, "--overwrite", help="empty the --out directory first if it holds anything"),
    force: bool = typer.Option(False, "--force", help="run grid points auvfleet plan refuses (unreachable target)"),
    engine: Engine = typer.Option(Engine.auto, "--engine", help="auto: the batch engine where it models the point, "
                               "else the event engine; batch: refuse points it cannot run; event: never batch"),
    cluster: Optional[str] = typer.Option(None, "--cluster", help="a dask.distributed scheduler address "
                                          "(tcp://host:8786), or 'local' for a LocalCluster of --workers processes"),
) -> None:
    """Monte Carlo over a parameter grid with the in-process engines: CSV + loss-share figure."""
    from auvfleet.sweep.cluster import ClusterError
    from auvfleet.sweep.grid import SweepSpec
    from auvfleet.sweep.overrides import parse_set
    from auvfleet.sweep.run import run_sweep

    try:
        params = [parse_set(s) for s in set_]
        spec = SweepSpec(
            scenario=scenario, params=params, seeds=seeds, seed_base=seed_base,
            strategy=_val(strategy), dissemination=_val(dissemination), workers=workers, force=force,
            engine=engine.value, cluster=cluster,
        )
        out_dir = _check_output(lambda: claim_dir(out_dir, overwrite=overwrite) if out_dir is not None
                                else default_dir(f"sweep-{scenario.stem}"))
        from auvfleet.plan_field import engine_note  # (a field scenario: said before it starts)
        from auvfleet.protocol.scenario import load_scenario

        if (note := engine_note(load_scenario(scenario), engine.value)) is not None:
            console.print(note, highlight=False)
        result = run_sweep(spec, out_dir=out_dir)
    except (ScenarioError, ValueError, ClusterError) as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    out.print(str(getattr(result, "summary_text", "")) or f"wrote {out_dir}", markup=False, highlight=False)
    if getattr(result, "interrupted", False):
        raise typer.Exit(130)


@app.command()
def compose(
    scenario: Path = typer.Argument(..., help=SCENARIO_HELP, callback=_scenario_arg),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="compose file to write (default stdout)"),
    secure: Optional[SecureScheme] = typer.Option(
        None, help="--secure (tls) or --secure usrpwd: also write the credentials beside the compose file "
        "(credentials/), TLS endpoints, access control in the router; needs -o",
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace the compose file (and credentials/) if there"),
) -> None:
    """Write a docker-compose file: router, world and one service per agent."""
    scn = _load(scenario)
    from auvfleet.compose import compose_yaml

    if output is not None:
        _check_output(lambda: check_file(output, overwrite=overwrite, option="-o"))

    if secure is not None:
        from auvfleet.credentials import make_credentials
        from auvfleet.protocol.security import SecurityError

        if output is None:
            console.print("[red]error:[/red] --secure writes credentials beside the compose file: give -o FILE")
            raise typer.Exit(EXIT_REFUSED)
        _check_output(lambda: claim_dir(output.parent / "credentials", overwrite=overwrite, option="--secure"))
        try:
            make_credentials(output.parent / "credentials", scheme=secure.value, fleet=scn.fleet_name(),
                             agent_ids=scn.ids)
        except SecurityError as exc:
            console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False)
            raise typer.Exit(EXIT_REFUSED) from None
        console.print(f"wrote {secure.value} credentials into {escape(str(output.parent / 'credentials'))}")
        from auvfleet.compose import IMAGE_UID
        from auvfleet.credentials import give_to

        if os.geteuid() == 0:  # the containers' user reads them, and no one else
            give_to(output.parent / "credentials", IMAGE_UID)
        elif os.geteuid() != IMAGE_UID:
            console.print(f"[yellow]warning:[/yellow] the containers run as uid {IMAGE_UID} and the keys are yours "
                          f"(0600): give them to it with `sudo chown -R {IMAGE_UID}:{IMAGE_UID} "
                          f"{output.parent / 'credentials'}` (Docker, rootful Podman) or `podman unshare chown -R "
                          f"{IMAGE_UID}:{IMAGE_UID} ...` (rootless Podman)", highlight=False, soft_wrap=True)
    else:
        console.print("[yellow]warning: the plain compose profile's router listens on 0.0.0.0 with no TLS and no "
                      "access control: anyone who reaches it can read and steer the fleet; see --secure[/yellow]",
                      highlight=False, soft_wrap=True)
    place: dict = {}
    if output is not None:
        from auvfleet.compose import find_root, placement

        root = find_root()
        if root is None:  # an installed package: nothing to build from; the scenario bound by its absolute path
            console.print("note: no repository here (docker/Dockerfile) to build the image from: the file runs the "
                          "image auvfleet:latest, which must exist", highlight=False, markup=False)
            scenario_path = scenario.resolve()
            place = {"file": output.as_posix(), "context": None, "run_from": "any folder"}
        else:
            context, scenario_path = placement(output, scenario, root=root)
            place = {"file": output.as_posix(), "context": context,
                     **({"run_from": "the folder it was generated in"} if Path.cwd().resolve() != root else {})}
    else:
        scenario_path = scenario
    text = compose_yaml(scn, scenario_path=scenario_path, secure=_val(secure), **place)
    if output:
        output.write_text(text, encoding="utf-8")
        console.print(f"wrote {escape(str(output))}")
    else:
        print(text, end="")


@app.command()
def schema(
    out_dir: Optional[Path] = typer.Option(None, "--out", help="directory to write <message>.json into (default: print)"),
) -> None:
    """JSON Schema of every protocol message, generated from the message models (docs/protocol.md)."""
    from auvfleet.protocol.schema import schemas, write_schemas

    if out_dir is None:
        print(json.dumps(schemas(), indent=2, sort_keys=True))
        return
    for path in write_schemas(out_dir):
        console.print(f"wrote {escape(str(path))}", highlight=False)
