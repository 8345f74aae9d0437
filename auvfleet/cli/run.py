"""``auvfleet run``: a mission over Zenoh processes or in process, and its summary on the terminal."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, List, Optional

import typer
from rich.markup import escape
from rich.table import Table

from auvfleet.world.record import EXIT_CODES, EXIT_REFUSED

from auvfleet.outputs import check_port, claim_dir, default_dir

from .common import (
    _check_output, _check_timeout, _fmt, _load, _refuse_or_force, _val, app, console, Dissemination, out,
    RouterHost, SecureScheme, Spawn, Strategy, Transport,
)
from .common import _scenario_arg, SCENARIO_HELP


@app.command()
def run(
    scenario: Path = typer.Argument(..., help=SCENARIO_HELP, callback=_scenario_arg),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="run directory (default runs/<name>-<time>/); "
                                           "refused if not empty, unless --overwrite"),
    overwrite: bool = typer.Option(False, "--overwrite", help="empty the --out directory first if it holds anything"),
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
    foxglove: Optional[int] = typer.Option(
        None, "--foxglove", metavar="[PORT]", help="serve the fleet live to Foxglove (zenoh; ws://127.0.0.1:PORT, "
        "default 8765, 0: a free one)"),
    agents_per_process: int = typer.Option(
        1, "--agents-per-process", min=1, help="pack K agents into each process (zenoh), each with its own keys, "
        "token and log, over one session: for fleets of hundreds; not with --secure",
    ),
    hil: Optional[int] = typer.Option(
        None, "--hil", help="hardware in the loop: fly this agent on its hardware shell (auvfleet agent --hardware), "
        "its GPS (a real gpsd), autopilot (MAVLink) and radio played by the world, in real time (docs/at-sea.md)",
    ),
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
    if transport is Transport.inproc and hil is None:
        if external_agent or view or foxglove is not None:
            what = '--external-agent' if external_agent else '--view' if view else '--foxglove'
            console.print(f"[red]error:[/red] {what} needs --transport zenoh"
                          " (auvfleet view RUN_DIR replays an inproc run; auvfleet export --mcap writes one for Foxglove)")
            raise typer.Exit(2)
        if secure is not None:
            console.print("[red]error:[/red] --secure needs --transport zenoh (in one process nothing crosses a network)")
            raise typer.Exit(2)
    elif view:  # (before anything starts: a busy port would show another program's page)
        _check_output(lambda: check_port(view_port, option="--view-port"))
    out_dir = _check_output(lambda: claim_dir(out_dir, overwrite=overwrite) if out_dir is not None
                            else default_dir(scn.name))
    t0 = time.time()
    if hil is not None:
        viewers: list[Any] = []
        record = _run_hil(scn, scenario, hil, out_dir=out_dir, seed=seed, speed=speed, log_level=log_level,
                          strategy=_val(strategy),
                          plain=transport is Transport.zenoh and not external_agent and not view and secure is None)
    elif transport is Transport.inproc:
        from auvfleet.engine import run_inproc
        from auvfleet.world.shell import write_record

        journal: list[dict[str, Any]] = []
        record = run_inproc(scn, seed=seed, strategy=_val(strategy), dissemination=_val(dissemination), journal=journal,
                            forced=forced)
        record["wall_s"] = time.time() - t0
        from auvfleet.world.disk import DiskError

        try:
            write_record(record, out_dir, journal)  # (the journal first: whole, it rebuilds the record)
        except DiskError as exc:
            from auvfleet.world.record import apply_outcome

            if "auvfleet record" in exc.strerror:  # the journal's own sentence (world/events.py)
                record["aborted"] = exc.strerror
            else:
                record["aborted"] = (f"{exc.strerror}: events.jsonl is whole; `auvfleet record {out_dir}` rebuilds "
                                     "the record once there is space")
            apply_outcome(record)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        from auvfleet.launcher import LaunchAborted, LaunchError, LaunchOptions, launch

        opts = LaunchOptions(
            scenario_path=scenario, out_dir=out_dir, seed=seed, strategy=_val(strategy),
            dissemination=_val(dissemination), speed=speed, external=external_agent, log_level=log_level,
            startup_timeout=startup_timeout, external_timeout=external_timeout, router=router.value,
            spawn=spawn.value, forced=forced, secure=_val(secure), view_port=view_port if view else None,
            foxglove_port=foxglove,
            agents_per_process=agents_per_process,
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
                console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False, soft_wrap=True)
                raise typer.Exit(EXIT_CODES["aborted"] if isinstance(exc, LaunchAborted) else EXIT_REFUSED) from None
    if plots and (out_dir / "summary.json").exists():  # (no figures of a record the disk refused)
        try:
            from auvfleet.plot import plot_run

            plot_run(record, out_dir)
        except Exception as exc:  # figures must never lose the record
            console.print(f"[yellow]warning:[/yellow] figures not drawn: {escape(str(exc))}")
    _print_summary(record, out_dir)
    if transport is Transport.zenoh and viewers:
        _serve_until_interrupted(viewers)
    raise typer.Exit(EXIT_CODES[record["outcome"]])


def _serve_until_interrupted(viewers: list[Any]) -> None:
    """The run is over: its viewer (and Foxglove server) keep serving it, as a replay, until Ctrl-C (or SIGTERM)."""
    import signal

    for v in viewers:
        deadline = time.monotonic() + 60  # (a short run can be over before its viewer is up)
        while getattr(v, "said", None) is None and v.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        said = getattr(v, "said", None)
        if said is None or v.poll() is not None:
            continue
        if said.startswith("view: "):
            print(f"view: the run is over; {said.removeprefix('view: ')} replays it until Ctrl-C", flush=True)
        else:
            print(f"foxglove: the run is over; {said.removeprefix('foxglove: ')} serves its last state until Ctrl-C",
                  flush=True)

    def stop(*_: Any) -> None:
        raise KeyboardInterrupt

    before = signal.signal(signal.SIGTERM, stop)
    try:
        while any(v.poll() is None for v in viewers):
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, before)
        _stop_viewers(viewers)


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
        out.print(f"  agent {aid}: [bold]{fault['kind']}[/bold]: {escape(str(fault['why']))}", highlight=False)
    limited = {aid: (a.get("world_saturated", 0), a.get("refused_dives", 0)) for aid, a in record["agents"].items()
               if a.get("world_saturated") or a.get("refused_dives")}
    for aid, (sat, ref) in limited.items():
        out.print(f"  agent {aid}: {sat} dive(s) saturated to u_max by the world, {ref} refused", highlight=False)
    if record.get("forced"):
        out.print(f"[yellow]forced:[/yellow] {escape(str('; '.join(record['forced'])))}", highlight=False)
    r = record.get("radio", {})
    est = record.get("estimate", {})
    line = (
        f"radio: {r.get('frames_tx', 0)} frames sent, {r.get('frames_rx', 0)} delivered, "
        f"{r.get('dropped_range', 0)} out of range, "
        + (f"{r['dropped_fading']} faded, " if "dropped_fading" in r else "")
        + f"{r.get('dropped_submerged', 0)} submerged, "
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
        out.print(f"leadership: {escape(str(said))}", highlight=False)
    timing = f"wall {record.get('wall_s') or 0:.2f} s"
    if record.get("startup_s") is not None:
        timing += f" (start-up {record['startup_s']:.2f} s, mission {record.get('mission_s', 0):.3f} s)"
    summary = out_dir / "summary.json"
    out.print(f"{timing}   record: {escape(str(summary)) if summary.exists() else 'not written (see aborted)'}",
              highlight=False)
    if record.get("aborted"):
        out.print(f"[red]aborted:[/red] {escape(str(record['aborted']))}", highlight=False)


def _fault_cell(fault: dict[str, Any] | None, restarts: int) -> str:
    """``killed SIGKILL``, ``exited 1``, ``lease``, ... (and the restarts); ``-`` for none."""
    parts = []
    if fault is not None:
        detail = fault.get("signal") or (fault.get("returncode") if fault["kind"] == "exited" else None)
        parts.append(fault["kind"] + (f" {detail}" if detail is not None else ""))
    if restarts:
        parts.append(f"restarted x{restarts}")
    return ", ".join(parts) or "-"


def _run_hil(scn, scenario: Path, agent_id: int, *, out_dir: Path, seed: Optional[int], speed: Optional[float],
             log_level: str, plain: bool, strategy: Optional[str]) -> dict[str, Any]:
    """``auvfleet run --hil N`` (auvfleet.hil): refused with one line, exit 2, where it cannot fly."""
    if not plain:
        console.print("[red]error:[/red] --hil runs the world here and the agent on its devices: no --transport, "
                      "--external-agent, --view or --secure")
        raise typer.Exit(EXIT_REFUSED)
    if speed is not None and speed != 1:
        console.print("[red]error:[/red] --hil runs at the vehicle's pace, real time: --speed 1 or none")
        raise typer.Exit(EXIT_REFUSED)
    from auvfleet.hil import HilError, hil_refusal, run_hil
    from auvfleet.world.hil.devices import GpsdError
    from auvfleet.world.shell import write_record

    why = hil_refusal(scn, agent_id)
    if why is not None:
        console.print(f"[red]error:[/red] {why}", highlight=False)
        raise typer.Exit(EXIT_REFUSED)
    try:
        if len(scn.ids) > 1:
            from auvfleet.hil import run_hil_fleet

            fleet = run_hil_fleet(scn, scenario_path=scenario, agent_id=agent_id, out_dir=out_dir, seed=seed,
                                  log_level=log_level, strategy=strategy)
        else:
            record = run_hil(scn, scenario_path=scenario, agent_id=agent_id, out_dir=out_dir, seed=seed,
                             log_level=log_level, strategy=strategy)
    except (HilError, GpsdError) as exc:
        console.print(f"[red]error:[/red] --hil {agent_id}: {exc} (logs in {out_dir})", highlight=False)
        raise typer.Exit(4) from None
    if len(scn.ids) > 1:  # not the world core's record: each vehicle's own stops, with the truth
        import json

        (out_dir / "hil-fleet.json").write_text(json.dumps(fleet, indent=1) + "\n", encoding="utf-8")
        for i, a in fleet["agents"].items():
            print(f"agent {i}{' (hardware)' if int(i) == agent_id else ''}: {a['status']}, {len(a['stops'])} stops, "
                  f"lost rounds {a['lost_rounds'] or '-'}", flush=True)
        print(f"radio: {fleet['radio']['frames_tx']} frames sent; record in {out_dir / 'hil-fleet.json'}", flush=True)
        ok = all(a["status"] in ("arrived", "missed", "lost") for a in fleet["agents"].values())
        raise typer.Exit(0 if ok and fleet["hil"]["exit"] == 0 else 3)
    write_record(record, out_dir, [])
    return record
