"""Sweeps beyond one machine: the sweep's chunks of seeds as tasks on a ``dask.distributed`` cluster.

``auvfleet sweep ... --cluster ADDRESS`` hands every chunk (a grid point, some of its
seeds, the engine to run them on) to the scheduler at ADDRESS (``tcp://host:8786``),
or to a LocalCluster of ``--workers`` processes with ``--cluster local``. A chunk is
a pure function of its arguments, so a chunk whose worker is lost mid-sweep is simply
run again elsewhere by the scheduler (its ``allowed-failures``, 3 by default, bound
the retries), and the rows, sorted by (grid point, seed), are the same as a local
sweep's. The workers need auvfleet installed, at the same version (``pip install
'auvfleet[cluster]'`` on each node); dask-jobqueue and the Dask Kubernetes operator
start such workers on SLURM, PBS or Kubernetes (README, "Sweeps on a cluster").
"""

from __future__ import annotations

import logging
import uuid
from typing import Any

__all__ = ["ClusterError", "run_on_cluster", "CONNECT_TIMEOUT"]

#: seconds to wait for the scheduler (a cluster starting its scheduler may take a while)
CONNECT_TIMEOUT = 30


class ClusterError(RuntimeError):
    """The Dask cluster cannot be used (dask.distributed missing, scheduler unreachable)."""


def _client(address: str, *, workers: int):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ClusterError(
            "--cluster needs dask.distributed, which is not installed: pip install 'auvfleet[cluster]'"
        ) from None
    if address == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
        return Client(cluster), cluster
    try:
        return Client(address, timeout=CONNECT_TIMEOUT), None
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"--cluster {address}: cannot reach the Dask scheduler: {exc}") from None


def run_on_cluster(chunks: list, results: list, bar, task_id, *, address: str, workers: int, console) -> tuple[bool, int]:
    """Run the chunks on the cluster; extend ``results`` with their rows; return (interrupted, abandoned).

    On Ctrl-C the chunks not yet collected are cancelled (the scheduler may already
    be running some: their rows are not waited for) and counted as abandoned.
    """
    import dask

    # the Client makes itself the process's default dask scheduler and does not always undo
    # it on close: a field's dask reads after the sweep then raised "no Client active"
    with dask.config.set({"scheduler": dask.config.get("scheduler", None)}):
        return _run_on(chunks, results, bar, task_id, address=address, workers=workers, console=console)


def _run_on(chunks: list, results: list, bar, task_id, *, address: str, workers: int, console) -> tuple[bool, int]:
    from dask.distributed import as_completed

    from .chunks import _run_chunk, _size

    client, cluster = _client(address, workers=workers)
    token = uuid.uuid4().hex[:8]
    pending: dict[Any, int] = {}
    try:
        for n, chunk in enumerate(chunks):
            f = client.submit(_run_chunk, chunk, key=f"auvfleet-sweep-{token}-{n}", pure=False)
            pending[f] = _size(chunk)
        try:
            for f in as_completed(list(pending)):
                rows = f.result()
                del pending[f]
                results.extend(rows)
                bar.advance(task_id, len(rows))
        except KeyboardInterrupt:
            left = sum(pending.values())
            client.cancel(list(pending))
            console.print(f"interrupted: cancelled the {left} missions not collected from the cluster", style="yellow")
            return True, left
        return False, 0
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
