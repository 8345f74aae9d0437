"""``auvfleet currents make|show``: analytic current fields written as CF NetCDF, and a look at a field file."""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Optional

import typer

from auvfleet.world.record import EXIT_REFUSED

from .common import app, console, out

currents_app = typer.Typer(no_args_is_help=True, help="Current fields: make analytic ones (CF NetCDF), show a file.")
app.add_typer(currents_app, name="currents")


def _floats(text: str, n: int, option: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        console.print(f"[red]error:[/red] {option} {text!r}: needs {n} numbers separated by commas", highlight=False)
        raise typer.Exit(EXIT_REFUSED)
    return vals


@currents_app.command("make")
def make(
    kind: str = typer.Argument(..., help="double-gyre | eddy | tidal | shear"),
    out_file: Path = typer.Option(..., "--out", help="NetCDF file to write"),
    extent: str = typer.Option("-300,900,-300,300", help="X0,X1,Y0,Y1: the grid's extent in metres east/north"),
    dx: float = typer.Option(30.0, help="grid spacing (m)"),
    duration: float = typer.Option(3600.0, help="time span (s); 0: a steady field with no time axis"),
    dt: float = typer.Option(60.0, "--dt", help="time step of the file (s)"),
    start: str = typer.Option("2026-01-01T00:00:00", help="the file's first time (ISO 8601, UTC)"),
    origin: Optional[str] = typer.Option(None, help="LAT,LON: write a lat/lon grid around this origin"),
    units: str = typer.Option("m s-1", help="units of the components: m s-1 or cm s-1"),
    param: List[str] = typer.Option([], "--param", help="NAME=VALUE, a parameter of the field (U, L, period, ...)"),
) -> None:
    """Write an analytic current field as CF NetCDF (see auvfleet.oceanfields for each field's parameters)."""
    import inspect

    import numpy as np

    from auvfleet.oceanfields import FIELDS, dataset, write_netcdf
    from auvfleet.protocol.ocean import parse_time

    fn = FIELDS.get(kind)
    if fn is None:
        console.print(f"[red]error:[/red] unknown field {kind!r}: {' | '.join(FIELDS)}", highlight=False)
        raise typer.Exit(EXIT_REFUSED)
    accepted = inspect.signature(fn).parameters
    kwargs = {}
    for p in param:
        name, _, value = p.partition("=")
        if name not in accepted:
            console.print(f"[red]error:[/red] --param {p!r}: {kind} takes {', '.join(accepted)}", highlight=False)
            raise typer.Exit(EXIT_REFUSED)
        kwargs[name] = _floats(value, 1, f"--param {name}")[0]
    x0, x1, y0, y1 = _floats(extent, 4, "--extent")
    if not (x1 > x0 and y1 > y0 and dx > 0 and duration >= 0 and dt > 0):
        console.print("[red]error:[/red] needs X1 > X0, Y1 > Y0, --dx > 0, --duration >= 0, --dt > 0")
        raise typer.Exit(EXIT_REFUSED)
    if units not in ("m s-1", "m/s", "cm s-1", "cm/s"):
        console.print(f"[red]error:[/red] --units {units!r}: m s-1 or cm s-1", highlight=False)
        raise typer.Exit(EXIT_REFUSED)
    try:
        epoch = parse_time(start).isoformat()
    except ValueError:
        console.print(f"[red]error:[/red] --start {start!r}: not an ISO 8601 date/time", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    org = tuple(_floats(origin, 2, "--origin")) if origin else None
    xs = np.arange(x0, x1 + dx / 2, dx)
    ys = np.arange(y0, y1 + dx / 2, dx)
    times = np.arange(0.0, duration + dt / 2, dt) if duration > 0 else None
    ds = dataset(fn(**kwargs), x=xs, y=ys, times=times, epoch=epoch, origin=org, units=units,
                 title=f"{kind} {' '.join(param)}".strip())
    write_netcdf(ds, out_file)
    size = out_file.stat().st_size
    out.print(f"wrote {out_file}: {kind}, {len(xs)} x {len(ys)} points, "
              f"{'steady' if times is None else f'{len(times)} times'}, {size / 1024:.0f} KiB", highlight=False)


@currents_app.command("show")
def show(
    file: Path = typer.Argument(..., help="NetCDF (or Zarr) current field"),
    png: Optional[Path] = typer.Option(None, "--png", help="write a quiver figure (default FILE.png)"),
    at: Optional[float] = typer.Option(None, "--at", help="seconds after the file's start for the figure (default: mid)"),
    variables: Optional[str] = typer.Option(None, "--variables", help="U,V: the components' names"),
    depth_range: Optional[str] = typer.Option(None, "--depth-range", help="Z0,Z1: average these depths (m)"),
) -> None:
    """Extent, time span and speed statistics of a field file, and a quiver figure."""
    import numpy as np

    from auvfleet.world.field_io import FieldFileError, read_whole

    names = tuple(variables.split(",")) if variables else None
    if names is not None and len(names) != 2:
        console.print("[red]error:[/red] --variables U,V: two names", highlight=False)
        raise typer.Exit(EXIT_REFUSED)
    zr = tuple(_floats(depth_range, 2, "--depth-range")) if depth_range else None
    try:
        f = read_whole(file, variables=names, depth_range=zr)  # type: ignore[arg-type]
    except FieldFileError as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(EXIT_REFUSED) from None
    x0, x1, y0, y1 = f.extent()
    unit = "deg" if f.geographic else "m"
    what = ("lon", "lat") if f.geographic else ("x", "y")
    out.print(f"{f.name}", highlight=False)
    out.print(f"  {what[0]} {x0:.6g} .. {x1:.6g} {unit} ({len(f.x)} points), {what[1]} {y0:.6g} .. {y1:.6g} {unit} "
              f"({len(f.y)} points)", highlight=False)
    if f.steady:
        out.print("  steady (no time axis)", highlight=False)
    else:
        out.print(f"  time {f.epoch} + 0 .. {f.t[-1]:.6g} s ({len(f.t)} steps of {f.t[1] - f.t[0]:.6g} s)",
                  highlight=False)
    s = f.speeds()
    ok = s[np.isfinite(s)]
    out.print(f"  |w| m/s: mean {ok.mean():.4g}, 95th percentile {np.percentile(ok, 95):.4g}, max {ok.max():.4g}; "
              f"{s.size - ok.size} of {s.size} values missing", highlight=False)
    t = at if at is not None else (0.0 if f.steady else (f.t[0] + f.t[-1]) / 2)
    png = png or file.with_suffix(".png")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from auvfleet.field_plot import draw_field

    fig, ax = plt.subplots(figsize=(7, 4.5))
    draw_field(ax, f, t, frame=None)
    ax.set_title(f"{file.name}  t = {t:g} s")
    ax.set_xlabel(f"{what[0]} ({unit})")
    ax.set_ylabel(f"{what[1]} ({unit})")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    out.print(f"  figure {png}", highlight=False)
