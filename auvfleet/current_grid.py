"""A scenario's current field on a grid over its mission's box, as the viewers draw it.

The browser map (auvfleet/view) and the Foxglove scene (auvfleet/scene.py) draw a
field scenario's current (``current.model = "field"``) as arrows. They sample it with
the world's own code: :class:`auvfleet.world.ocean.FieldCurrent` over the field that
:func:`auvfleet.world.field_io.load_field` reads (the mission's box and time window),
so an arrow at (x, y) at world time t is omega(x, t) as the world integrates a dive
through it (eq. 2.5 with omega = omega(x, t); bilinear in space, linear in time), at
the run's own launch (the header's seed). The scenario's residual ``mean``/``cov``
draw, a random current held over each dive, is not drawn.

:class:`CurrentGrid` is the sampling (no I/O); :func:`grid_for_header` is its shell
(reads the file named in a journal header's scenario). The viewers run it in their own
process: the cost is theirs, never the world's.
"""

from __future__ import annotations

import logging
import math
from collections import OrderedDict
from typing import Any

__all__ = ["GRID_POINTS", "CurrentGrid", "grid_for_header"]

log = logging.getLogger("auvfleet.view")

#: arrows along the box's longer side (the shorter side in proportion, at least 6)
GRID_POINTS = 24

#: grids kept, by the time asked (a page asks again as its time moves)
_KEEP = 64


class CurrentGrid:
    """omega(x, t) of one run at the nodes of a regular grid over ``box`` (see the module's docstring).

    Parameters
    ----------
    current
        The run's :class:`auvfleet.world.ocean.FieldCurrent` (its ``flow(x, y, t)``: omega
        at (x, y) metres east/north and world time t).
    box
        (x0, x1, y0, y1) metres: where to sample (the mission's box,
        :func:`auvfleet.world.field_io.mission_box`).
    t_mid
        The world time drawn when no time is asked: the mission's mid time (t0 + t_target) / 2.
    steady
        The field has no time axis: every time gives the same grid.
    n
        Points along the longer side.
    """

    def __init__(self, current: Any, box: tuple[float, float, float, float], *, t_mid: float, steady: bool,
                 n: int = GRID_POINTS) -> None:
        x0, x1, y0, y1 = (float(v) for v in box)
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"current grid: box {box} is empty")
        w, h = x1 - x0, y1 - y0
        nx = n if w >= h else max(6, round(n * w / h))
        ny = n if h > w else max(6, round(n * h / w))
        self.x = [x0 + w * i / (nx - 1) for i in range(nx)]
        self.y = [y0 + h * j / (ny - 1) for j in range(ny)]
        self.current = current
        self.t_mid = float(t_mid)
        self.steady = steady
        self.name = getattr(current.field, "name", "field")
        self._grids: OrderedDict[float, dict[str, Any]] = OrderedDict()

    def at(self, t: float | None = None) -> dict[str, Any]:
        """The grid at world time ``t`` (None: :attr:`t_mid`): ``{x, y, u, v, t, source}``, ``u[j][i]`` at (x[i], y[j]).

        A node where the world would refuse the field (outside it, or a missing value,
        under ``current.outside = "refuse"``) is null; under ``zero`` or ``clamp`` it is
        what the world would take there.
        """
        from auvfleet.world.field import FieldOutsideError

        t = self.t_mid if t is None or self.steady else float(t)
        if not math.isfinite(t):
            raise ValueError(f"current grid: time {t!r} is not a number")
        hit = self._grids.get(t)
        if hit is not None:
            self._grids.move_to_end(t)
            return hit
        u: list[list[float | None]] = []
        v: list[list[float | None]] = []
        for y in self.y:
            ru: list[float | None] = []
            rv: list[float | None] = []
            for x in self.x:
                try:
                    a, b = self.current.flow(x, y, t)
                except FieldOutsideError:
                    a = b = None
                ru.append(a)
                rv.append(b)
            u.append(ru)
            v.append(rv)
        grid = {"x": self.x, "y": self.y, "u": u, "v": v, "t": t, "source": self.name}
        self._grids[t] = grid
        if len(self._grids) > _KEEP:
            self._grids.popitem(last=False)
        return grid


def grid_for_header(header: dict[str, Any], *, n: int = GRID_POINTS) -> CurrentGrid | None:
    """The field of a journal header's scenario on a grid, or None when its current is not a field.

    Reads the field file the scenario names (an absolute path, as the world read it:
    the file must be on this host too). ValueError (a FieldFileError, or the scenario
    not valid) saying why it cannot be drawn.
    """
    sc = header.get("scenario") or {}
    if (sc.get("current") or {}).get("model") != "field":
        return None
    from auvfleet.protocol.scenario import Scenario
    from auvfleet.world.field_io import load_field, mission_box
    from auvfleet.world.ocean import FieldCurrent

    try:
        scenario = Scenario.model_validate(sc)
    except ValueError as exc:  # (pydantic's ValidationError is one)
        raise ValueError(f"the journal header's scenario: {exc}") from None
    field = load_field(scenario)
    m = scenario.mission
    current = FieldCurrent(field, scenario, seed=int(header.get("seed", scenario.seed)))
    return CurrentGrid(current, mission_box(scenario), t_mid=(m.t0 + m.t_target) / 2, steady=field.steady, n=n)
