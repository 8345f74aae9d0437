"""Drawing a current field on matplotlib axes: speed shading and a quiver (``currents show``, the formation figure)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["draw_field", "field_at_mid", "draw_record_field", "GID_FIELD"]

#: gid of the field's quiver (tests find it by this)
GID_FIELD = "current-field"


def draw_field(ax: Any, field: Any, t: float, *, frame: Any = None, extent: tuple[float, float, float, float] | None = None,
               n: int = 24, zorder: float = 0.0, colorbar: bool = True) -> Any:
    """The field at field time ``t`` (s since its epoch) on ``ax``: |w| shaded, arrows for w.

    Without ``frame`` the axes are the field's own coordinates. With the scenario's
    ``frame`` the axes are metres east/north and a lat/lon field is sampled at each
    point's lat/lon. ``extent`` (x0, x1, y0, y1) in the axes' coordinates: where to
    sample (default: the field's extent, or the axes' limits with a frame or an extent
    given). Samples outside the field are drawn as no current; the field's own counts
    are not touched. Returns the quiver.
    """
    f = field.fresh()
    f.outside = "zero"
    if extent is None:
        extent = f.extent() if frame is None or not f.geographic else (*ax.get_xlim(), *ax.get_ylim())
    x0, x1, y0, y1 = extent
    xs, ys = np.linspace(x0, x1, n), np.linspace(y0, y1, max(int(n * (y1 - y0) / max(x1 - x0, 1e-12)), 6))
    U = np.zeros((len(ys), len(xs)))
    V = np.zeros_like(U)
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            if frame is not None and f.geographic:
                lat, lon = frame.to_latlon(float(x), float(y))
                U[j, i], V[j, i] = f.velocity(lon, lat, t)
            else:
                U[j, i], V[j, i] = f.velocity(float(x), float(y), t)
    speed = np.hypot(U, V)
    mesh = ax.pcolormesh(xs, ys, speed, shading="nearest", cmap="Blues", alpha=0.45, zorder=zorder)
    q = ax.quiver(xs, ys, U, V, color="0.35", zorder=zorder + 0.1, width=0.002, gid=GID_FIELD)
    if colorbar:
        cb = ax.figure.colorbar(mesh, ax=ax, shrink=0.8, pad=0.01)
        cb.set_label("|w| (m/s)")
    q.speed_range = (float(speed.min()), float(speed.max()))
    return q


def field_at_mid(record: dict[str, Any]) -> float | None:
    """Field time (s since its epoch) of a record's mission mid time, or None when the record has no field."""
    cf = record.get("current_field")
    if not cf:
        return None
    m = record["mission"]
    mid = (m["t0"] + m["t_target"]) / 2
    return cf["start_s"] + cf["launch_s"] + (mid - m["t0"])


def draw_record_field(ax: Any, record: dict[str, Any]) -> bool:
    """The run's current field at the mission's mid time under what ``ax`` shows (the formation figure).

    Reads the record's ``current_field`` file again, the region the run read; False (and
    nothing drawn) when the record has no field or the file cannot be read any more.
    """
    cf = record.get("current_field")
    t = field_at_mid(record)
    if not cf or t is None or not cf.get("file"):
        return False
    from auvfleet.world.field_io import read_whole

    frame = None
    if record.get("frame"):
        from auvfleet.protocol.ocean import Frame

        frame = Frame.model_validate({"origin": record["frame"]["origin"]})
    try:
        f = read_whole(cf["file"], variables=tuple(cf["variables"]) if cf.get("variables") else None,
                       depth_range=tuple(cf["depth_range"]) if cf.get("depth_range") else None,
                       bounds=tuple(cf["extent"]))
    except (OSError, ValueError):
        return False
    ax.apply_aspect()  # the limits the equal aspect gives, before drawing over them
    xlim, ylim = ax.get_xlim(), ax.get_ylim()
    q = draw_field(ax, f, t, frame=frame, extent=(*xlim, *ylim), zorder=0.0, colorbar=False)
    ax.set_xlim(xlim)
    ax.set_ylim(ylim)
    lo, hi = q.speed_range
    ax.set_title(ax.get_title() + f"\nunder them the current field at mid mission (field time {t:.0f} s; "
                 f"arrows w, shading |w| from {lo:.2g} to {hi:.2g} m/s)", fontsize=10)
    return True
