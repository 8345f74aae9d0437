"""What the ``auvfleet`` commands share: the typer app, the consoles, option enums, loading and refusing a scenario."""

from __future__ import annotations

import math
import sys
import time
from enum import Enum
from pathlib import Path
from typing import Any, List, Optional

import typer
from rich.console import Console

from auvfleet.protocol.scenario import Scenario, ScenarioError, load_scenario
from auvfleet.world.record import EXIT_REFUSED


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
    from auvfleet.protocol.security import Security, SecurityError

    try:
        return Security.load(directory, identity, hub=hub)
    except SecurityError as exc:
        console.print(f"[red]error:[/red] --secure {directory}: {exc}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None


def _warn_exposed(listen: List[str], security: Any) -> None:
    from auvfleet.protocol.zenoh_config import exposure_warning

    warning = exposure_warning(listen, security)
    if warning:
        console.print(f"[yellow]{warning}[/yellow]", highlight=False, soft_wrap=True)


_SECURE_HELP = "credentials directory (auvfleet credentials, auvfleet compose --secure): TLS or user/password, ACL"


class Spawn(str, Enum):
    auto = "auto"
    fork = "fork"
    exec = "exec"


def _load(
    path: Path, *, strategy: str | None = None, dissemination: str | None = None, only: int | tuple[int, ...] | None = None
) -> Scenario:
    """Load and fully validate a scenario (incl. the tree) before any process starts.

    ``only``: build just that agent's configuration (an agent process: the launcher or
    the world has checked every agent's; building all M in each of M agents is O(M^2),
    0.1 s of CPU an agent at 200 agents).
    """
    try:
        scn = load_scenario(path)
        from auvfleet.agents.config import AgentConfig

        if isinstance(only, int) and only in scn.ids:
            chosen = [only]
        elif isinstance(only, tuple):  # a pack's agents: built (and checked) by the pack itself
            chosen = [i for i in only if i in scn.ids]
        else:
            chosen = scn.ids
        for i in chosen:
            AgentConfig.from_scenario(scn, i, strategy=strategy, dissemination=dissemination)
        if only is None and scn.current.model == "field":  # its file read and checked (world/field_io.py)
            from auvfleet.world.field_io import check_field

            check_field(scn)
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


def _check_timeout(option: str, seconds: float | None) -> None:
    """A timeout given on the command line is a positive, finite number of seconds (or exit 2)."""
    if seconds is not None and not (seconds > 0 and math.isfinite(seconds)):
        console.print(f"[red]error:[/red] {option} must be a positive number of seconds, got {seconds:g}")
        raise typer.Exit(2)


def _fmt(x: Any, nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"
