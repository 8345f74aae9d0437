"""What the ``auvfleet`` commands share: the typer app, the consoles, option enums, loading and refusing a scenario."""

from __future__ import annotations

import math
import sys
from enum import Enum
from pathlib import Path
from typing import Any, List, Optional

import typer
from rich.console import Console
from rich.markup import escape

from auvfleet.protocol.scenario import Scenario, ScenarioError, load_scenario
from auvfleet.world.record import EXIT_REFUSED


def _flags_take_no_value() -> None:
    """``--help`` shows no ``<bool>`` after a flag; typer's rich help (0.29 here) prints one as if it took a value.

    Its ``TyperOption.display_type_rich`` returns ``display_type()`` (``<bool>``) for every
    option, flags included, and the rich help panel prints it beside ``--force``,
    ``--help`` and every other flag. A flag takes no value, so it gets no type column;
    every other option keeps its own (``<float>``, ``<text>``, the choices).
    """
    from typer.core import TyperOption

    shown = getattr(TyperOption, "display_type_rich", None)
    if shown is None or getattr(shown, "_auvfleet_flags", False):
        return  # an older typer, which shows none, or done already

    def display_type_rich(self: TyperOption, ctx: Any) -> Any:
        if getattr(self, "is_flag", False) and self.metavar is None:
            return None
        return shown(self, ctx)

    display_type_rich._auvfleet_flags = True  # type: ignore[attr-defined]
    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


_flags_take_no_value()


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
        console.print(f"[red]error:[/red] --secure {escape(str(directory))}: {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None


def _warn_exposed(listen: List[str], security: Any) -> None:
    from auvfleet.protocol.zenoh_config import exposure_warning

    warning = exposure_warning(listen, security)
    if warning:
        console.print(f"[yellow]{escape(str(warning))}[/yellow]", highlight=False, soft_wrap=True)


_SECURE_HELP = "credentials directory (auvfleet credentials, auvfleet compose --secure): TLS or user/password, ACL"


class Engine(str, Enum):
    """``auvfleet sweep --engine`` (auvfleet.sweep.grid.ENGINES)."""

    auto = "auto"
    batch = "batch"
    event = "event"


class Spawn(str, Enum):
    auto = "auto"
    fork = "fork"
    exec = "exec"


#: the help of every SCENARIO argument (resolved by :func:`_scenario_arg`)
SCENARIO_HELP = "scenario: a TOML file, or the name of a shipped one (auvfleet examples lists them)"


#: the help of --strategy and --dissemination where a command does not say more
STRATEGY_HELP = "leader control law (default: the scenario's)"
DISSEMINATION_HELP = "how waypoints travel (default: the scenario's)"


def _scenario_arg(value: Optional[Path]) -> Optional[Path]:
    """A SCENARIO argument as the file it names: a path, or a shipped scenario's name (exit 2 if neither)."""
    if value is None:
        return None
    from auvfleet.shipped import resolve

    try:
        return resolve(value)
    except FileNotFoundError as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_REFUSED) from None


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
        console.print(f"[red]error:[/red] {escape(str(exc))}", markup=True, highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None


def _refuse_or_force(scn: Scenario, path: Path, force: bool) -> list[str]:
    """Refuse (exit 2) a mission that cannot be flown, as ``auvfleet plan`` does, unless ``force``.

    Returns the refusals overridden (for the record's ``forced``); each is said as a warning.
    """
    from auvfleet.plan import refusals

    found = refusals(scn)
    for why in found:
        if force:
            console.print(f"[yellow]warning:[/yellow] {escape(str(path))}: {escape(str(why))} "
                          "(running it anyway: --force)", highlight=False)
        else:
            console.print(f"[red]error:[/red] {escape(str(path))}: {escape(str(why))} (--force runs it anyway)",
                          highlight=False)
    if found and not force:
        raise typer.Exit(EXIT_REFUSED)
    return found


def _val(e: Enum | None) -> str | None:
    return None if e is None else e.value


def _check_output(make: Any) -> Any:
    """``make()`` (auvfleet.outputs: claim a directory, check a file or a port), or its error in one line and exit 2."""
    from auvfleet.outputs import OutputError

    try:
        return make()
    except OutputError as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_REFUSED) from None


def _check_timeout(option: str, seconds: float | None) -> None:
    """A timeout given on the command line is a positive, finite number of seconds (or exit 2)."""
    if seconds is not None and not (seconds > 0 and math.isfinite(seconds)):
        console.print(f"[red]error:[/red] {option} must be a positive number of seconds, got {seconds:g}")
        raise typer.Exit(2)


def _fmt(x: Any, nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"
