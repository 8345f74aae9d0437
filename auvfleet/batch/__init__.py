"""The batch engine: many seeds of one scenario at once, vectorised with numpy (issue 15).

* :mod:`auvfleet.batch.support`: which scenarios it runs (:func:`unsupported` says why not);
* :mod:`auvfleet.batch.reach`: who hears whom at an instant, as boolean matrices;
* :mod:`auvfleet.batch.engine`: the rounds (:func:`run_batch`);
* :mod:`auvfleet.batch.rows`: a run reduced to sweep.csv's metrics.

An optimisation of the event engine (auvfleet.engine.run_inproc), never a second
opinion: tests/test_batch.py holds them equal, stop by stop.
"""

from .engine import BatchError, BatchRun, run_batch
from .rows import mission_metrics
from .support import unsupported

__all__ = ["BatchError", "BatchRun", "run_batch", "mission_metrics", "unsupported"]
