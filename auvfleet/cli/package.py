"""What the installed package brings: ``auvfleet --version``, ``auvfleet examples [copy DIR]``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape

from auvfleet.world.record import EXIT_REFUSED

from .common import app, console, out


def version() -> str:
    """The installed distribution's version (the package's own when it is not installed)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("auvfleet")
    except PackageNotFoundError:  # pragma: no cover - run from a checkout without installing
        from auvfleet import __version__

        return __version__


def _print_version(value: bool) -> None:
    if value:
        print(f"auvfleet {version()}")
        raise typer.Exit(0)


@app.callback()
def _main(
    show_version: Optional[bool] = typer.Option(
        None, "--version", callback=_print_version, is_eager=True, help="print the version and exit"
    ),
) -> None:
    """Formations of AUVs that fix position and talk only while surfaced (thesis as Zenoh processes)."""


examples_app = typer.Typer(
    no_args_is_help=False, invoke_without_command=True,
    help="The scenarios shipped in the package (the thesis's examples, a 25-agent grid): list them, or copy them out.",
)
app.add_typer(examples_app, name="examples")


@examples_app.callback()
def examples(ctx: typer.Context) -> None:
    """List the shipped scenarios, one line each: the name any SCENARIO argument takes, and what it is."""
    if ctx.invoked_subcommand is not None:
        return
    from auvfleet.shipped import describe

    found = describe()
    width = max(map(len, found))
    for name, what in found.items():
        out.print(f"{name:<{width}}  {escape(what)}", highlight=False, soft_wrap=True)


@examples_app.command("copy")
def copy(
    directory: Path = typer.Argument(..., help="folder to write the scenario files into (created if missing)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace files of the same name"),
) -> None:
    """Write every shipped scenario into DIRECTORY as NAME.toml, to read and edit."""
    from auvfleet.shipped import copy_examples

    try:
        written = copy_examples(directory, overwrite=overwrite)
    except OSError as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_REFUSED) from None
    for path in written:
        out.print(escape(str(path)), highlight=False, soft_wrap=True)
