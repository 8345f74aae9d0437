"""Monte Carlo over a parameter grid: the engine behind ``auvfleet sweep``.

The thesis's bounds on the waypoint spacing epsilon (section 3.3.3: eq. 3.19 for
the radio range, eq. 3.22 for collisions) are sufficient, not necessary; a sweep
measures how often a formation actually loses an agent when they are broken. Each
grid point is a set of dotted scenario overrides (plus, optionally, the strategy
and the dissemination, which go to :func:`auvfleet.engine.run_inproc` rather than
to the scenario); every point is run for the same seeds.

The grid is validated in full before any mission runs. Each grid point runs on the
batch engine (auvfleet/batch: many seeds at once, vectorised) when it models the
scenario, else on the event engine (``engine="auto"``; ``"batch"`` refuses a point it
cannot run, ``"event"`` uses the event engine throughout); the ``engine`` column says
which produced each row, and both give the same row for the same point and seed
(tests/test_batch.py). Missions run in chunks of seeds in a ``spawn`` process pool
(never ``fork``: the parent may hold zenoh's threads), or on a Dask cluster
(``cluster``: auvfleet.sweep.cluster), and the rows are sorted by (grid point, seed), so
the output does not depend on the number of workers or where they run (``wall_s``
aside). Outputs, in ``out_dir``:

``sweep.csv``
    one row per mission (see :data:`auvfleet.sweep.rows.CSV_METRICS`).
``sweep_summary.json``
    per grid point: runs, runs that lost at least one agent and runs that ended an
    agent outside eps (``missed``), their shares and 95 % Wilson intervals
    (:func:`auvfleet.sweep.summary.wilson_interval`), mean final errors (m).
``sweep.png``
    for each swept parameter, those two shares (%) with their intervals against the
    value, and below the mean final error (m), one colour per combination of the other
    swept parameters (auvfleet.sweep.plot).

No CLI code here: ``auvfleet.cli`` turns ``--set``/``--seeds``/``--workers`` into a
:class:`~auvfleet.sweep.grid.SweepSpec`. One module a step:

* :mod:`auvfleet.sweep.overrides`: ``--set NAME=V1,V2,...`` parsed and typed against the scenario's fields;
* :mod:`auvfleet.sweep.grid`: what to sweep (:class:`~auvfleet.sweep.grid.SweepSpec`), its grid
  points and their validated scenarios, and which engine runs each;
* :mod:`auvfleet.sweep.chunks`: the units of work (a point, some seeds, an engine) and what a
  worker runs for one (a row per mission, an engine failure included as a row);
* :mod:`auvfleet.sweep.pool`: running the chunks in this process or a ``spawn`` pool, Ctrl-C included;
* :mod:`auvfleet.sweep.cluster`: running them on a Dask cluster;
* :mod:`auvfleet.sweep.rows`: one mission's row and ``sweep.csv``;
* :mod:`auvfleet.sweep.summary`: per grid point, the loss share and its Wilson interval;
* :mod:`auvfleet.sweep.plot`: ``sweep.png``;
* :mod:`auvfleet.sweep.run`: :func:`~auvfleet.sweep.run.run_sweep`, the driver that ties them together;
* :mod:`auvfleet.sweep.frame`: :func:`~auvfleet.sweep.frame.sweep`, the same from Python, a DataFrame back.

The package is callable: ``auvfleet.sweep(scenario, grid=..., seeds=...)`` is
:func:`auvfleet.sweep.frame.sweep` (the public name, docs/api.md), while
``auvfleet.sweep.run`` and the rest stay its modules.
"""

import sys as _sys
import types as _types


class _CallableModule(_types.ModuleType):
    """This package's module type: calling it runs :func:`auvfleet.sweep.frame.sweep`."""

    def __call__(self, *args, **kwargs):
        from .frame import sweep

        return sweep(*args, **kwargs)

    @property
    def __signature__(self):  # (what a notebook's help and completion show for auvfleet.sweep)
        import inspect

        from .frame import sweep

        return inspect.signature(sweep)


_sys.modules[__name__].__class__ = _CallableModule
