"""``auvfleet.simulate``: one mission, in this process or as the Zenoh processes of ``auvfleet run``."""

from __future__ import annotations

import logging
import os
import signal
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from auvfleet.protocol.scenario import DISSEMINATIONS, STRATEGIES, Scenario, ScenarioError

from .record import Record
from .scenarios import load_scenario

__all__ = ["TRANSPORTS", "SimulationInterrupted", "simulate"]

#: ``simulate(transport=...)``: the in-process engine, or a process per agent and the world over Zenoh
TRANSPORTS = ("inproc", "zenoh")

log = logging.getLogger("auvfleet.simulate")


class SimulationInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM, SIGHUP) stopped a ``transport="zenoh"`` run; every process of it has ended.

    A ``KeyboardInterrupt``, so a script or a notebook cell stops as it would; ``record``
    is the partial :class:`~auvfleet.record.Record` (``outcome`` ``"aborted"``, ``aborted``
    saying why), also written to the run directory when one was given.
    """

    def __init__(self, record: Record) -> None:
        self.record = record
        super().__init__(record.aborted or "interrupted")


def _check(name: str, value: str | None, allowed: tuple[str, ...]) -> None:
    if value is not None and value not in allowed:
        raise ValueError(f"simulate: unknown {name} {value!r}; choose from {list(allowed)}")


def simulate(
    scenario: Scenario | str | os.PathLike[str] | Mapping[str, Any],
    seed: int | None = 1,
    strategy: str | None = None,
    dissemination: str | None = None,
    transport: str = "inproc",
    out: str | os.PathLike[str] | None = None,
    *,
    force: bool = False,
    speed: float | None = None,
) -> Record:
    """Run one mission and return its record.

    Parameters
    ----------
    scenario : Scenario, path, name, dict or TOML text
        What :func:`auvfleet.load_scenario` takes.
    seed : int or None
        The run's random seed (the currents' and the radio's draws); None: the
        scenario's own ``seed``. The same scenario and seed give the same record
        (:meth:`Record.comparable`) over either transport.
    strategy : str, optional
        The leader's control law, ``"h1"`` or ``"h2"`` (section 3.2); None: the scenario's.
    dissemination : str, optional
        How waypoints travel: ``"broadcast"``, ``"tree-bfs"``, ``"tree-mst"``; None: the scenario's.
    transport : str
        ``"inproc"``: the world and agent cores in this process (auvfleet.engine,
        milliseconds to a second); ``"zenoh"``: the processes of ``auvfleet run``, a
        router, the world and one process per agent on loopback (seconds).
    out : path, optional
        A run directory to write (summary.json and events.jsonl; with ``"zenoh"``
        also the processes' logs, run.json and the scenario.toml they read). None:
        nothing is kept (``"zenoh"`` runs in a temporary directory, removed after).
    force : bool
        Run a mission ``auvfleet plan`` refuses (an unreachable target), as ``--force``.
    speed : float, optional
        ``"zenoh"`` only: pace virtual time at this many times wall time (``--speed``).

    Returns
    -------
    Record

    Raises
    ------
    ScenarioError
        An invalid scenario, or one ``auvfleet plan`` refuses (without ``force``).
    ValueError
        An unknown strategy, dissemination or transport.
    SimulationInterrupted
        Ctrl-C during a ``"zenoh"`` run, once every process has ended (a KeyboardInterrupt).
    auvfleet.launcher.LaunchError
        The processes could not be started.
    """
    scn = load_scenario(scenario)
    _check("strategy", strategy, STRATEGIES)
    _check("dissemination", dissemination, DISSEMINATIONS)
    _check("transport", transport, TRANSPORTS)
    if speed is not None and transport != "zenoh":
        raise ValueError("simulate: speed paces the processes of transport='zenoh' (inproc runs as fast as it can)")
    from auvfleet.plan import refusals

    forced = refusals(scn)
    if forced and not force:
        raise ScenarioError(f"scenario {scn.name}: {'; '.join(forced)} (force=True runs it anyway)")
    if transport == "inproc":
        return _inproc(scn, seed=seed, strategy=strategy, dissemination=dissemination, out=out, forced=forced)
    if out is not None:
        return _zenoh(scn, Path(out), seed=seed, strategy=strategy, dissemination=dissemination, forced=forced,
                      speed=speed)
    with tempfile.TemporaryDirectory(prefix="auvfleet-run-") as tmp:
        return _zenoh(scn, Path(tmp), seed=seed, strategy=strategy, dissemination=dissemination, forced=forced,
                      speed=speed)


def _inproc(scn: Scenario, *, seed, strategy, dissemination, out, forced) -> Record:
    from auvfleet.engine import run_inproc

    journal: list[dict[str, Any]] = []
    raw = run_inproc(scn, seed=seed, strategy=strategy, dissemination=dissemination, journal=journal, forced=forced)
    record = Record(raw, journal=journal)
    if out is not None:
        record.save(out)
    return record


def _zenoh(scn: Scenario, run_dir: Path, *, seed, strategy, dissemination, forced, speed) -> Record:
    from auvfleet.launcher import LaunchOptions, launch
    from auvfleet.world.events import EVENTS_FILE, read_events

    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "scenario.toml"  # what the processes read: this scenario, overrides and all
    path.write_text(scn.to_toml(), encoding="utf-8")
    opts = LaunchOptions(scenario_path=path, out_dir=run_dir, seed=seed, strategy=strategy,
                         dissemination=dissemination, forced=forced, speed=speed)
    try:
        raw = launch(scn, opts, say=log.warning)
    finally:  # (also when a second Ctrl-C cut the launcher's own clean-up short)
        _end_processes(run_dir)
    journal = None
    if (run_dir / EVENTS_FILE).exists():
        journal, _ = read_events(run_dir / EVENTS_FILE)
    record = Record(raw, journal=journal)
    if str(record.aborted or "").startswith("interrupted"):
        raise SimulationInterrupted(record)
    return record


def _end_processes(run_dir: Path) -> list[int]:
    """SIGKILL whatever of the run is still there (by the pids in run.json); returns the pids it had to end.

    The launcher ends every process itself; this is for a clean-up cut short. A pid
    counts as the run's only while its command line names the run's fleet (its
    name has a random part), so a pid the system reused is never touched. Linux only
    (``/proc``); elsewhere it does nothing.
    """
    import json

    try:
        info = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    from auvfleet.forking import cmdline

    fleet = str(info.get("fleet") or "")
    ended = []
    for pid in (info.get("pids") or {}).values():
        if not fleet or not isinstance(pid, int) or fleet not in cmdline(pid):
            continue
        try:
            os.killpg(int(pid), signal.SIGKILL)  # (each was started in a session, and group, of its own)
        except OSError:
            try:
                os.kill(int(pid), signal.SIGKILL)
            except OSError:
                continue
        ended.append(int(pid))
        try:
            os.waitpid(int(pid), 0)
        except ChildProcessError:
            pass
    if ended:
        log.warning("ended %d process(es) of the run still there after the launcher: %s", len(ended), ended)
    return ended
