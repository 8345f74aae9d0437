"""Sweeps on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1.

The rows must be those of a local sweep, in the same order, and a worker killed
mid-sweep must cost only its chunks, which the scheduler runs again on the other.
"""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip(
    "distributed", reason="dask.distributed is not installed: pip install -e '.[cluster]' (the test extra has it)"
)

from auvfleet.sweep.grid import SweepSpec  # noqa: E402
from auvfleet.sweep.overrides import parse_set  # noqa: E402
from auvfleet.sweep.run import run_sweep  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
DASK = Path(sys.executable).parent / "dask"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


@pytest.fixture
def dask_cluster(tmp_path):
    """(scheduler address, {worker name: Popen}): a scheduler and two single-threaded workers, no nanny."""
    if not DASK.exists():
        pytest.skip(f"no dask command next to {sys.executable}")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs: list[subprocess.Popen] = []
    try:
        procs.append(subprocess.Popen(
            [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=(tmp_path / "scheduler.log").open("w"),
        ))
        workers = {}
        for name in ("w0", "w1"):
            workers[name] = subprocess.Popen(
                [str(DASK), "worker", address, "--name", name, "--nthreads", "1", "--no-nanny",
                 "--host", "127.0.0.1", "--no-dashboard"],
                cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=(tmp_path / f"{name}.log").open("w"),
            )
            procs.append(workers[name])
        with distributed.Client(address, timeout=60, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        _stop(procs)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]


def test_a_cluster_sweep_equals_a_local_sweep(dask_cluster, tmp_path):
    address, _ = dask_cluster
    # latency 0.1 is not batch-capable: the sweep has chunks for both engines
    spec = dict(params=[parse_set("epsilon=10,20"), parse_set("latency=0,0.1")], seeds=5, strategy="h1",
                dissemination="broadcast")
    import dask

    before = dask.config.get("scheduler", None)
    remote = run_sweep(SweepSpec(EXAMPLES / "example5.toml", **spec, workers=2, cluster=address),
                       out_dir=tmp_path / "remote", progress=False)
    # the sweep's Client is not left behind as the process's default scheduler (a field's
    # dask reads afterwards raised "no Client active")
    assert dask.config.get("scheduler", None) == before
    local = run_sweep(SweepSpec(EXAMPLES / "example5.toml", **spec, workers=2), out_dir=tmp_path / "local",
                      progress=False)
    assert remote.finished == local.finished == 20
    assert {r["engine"] for r in _rows(remote.csv_path)} == {"batch", "event"}
    assert _rows(remote.csv_path) == _rows(local.csv_path)


def test_a_worker_lost_mid_sweep_costs_only_its_chunks(dask_cluster, tmp_path):
    address, workers = dask_cluster
    killed: dict[str, object] = {}

    def kill_w1_while_busy() -> None:
        with distributed.Client(address, timeout=30, set_as_default=False) as client:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                info = client.scheduler_info()["workers"]
                w1 = next((a for a, w in info.items() if w.get("name") == "w1"), None)
                busy = client.processing().get(w1) if w1 else None
                if busy:
                    time.sleep(0.3)
                    killed["tasks"] = list(client.processing().get(w1) or [])
                    workers["w1"].send_signal(signal.SIGKILL)
                    killed["at"] = time.monotonic()
                    return
                time.sleep(0.05)

    thread = threading.Thread(target=kill_w1_while_busy, daemon=True)
    thread.start()
    # event engine on a slow scenario: ~0.1 s a mission, chunks of two, so w1 is busy a while
    spec = dict(params=[], seeds=24, strategy="h1", dissemination="tree-mst")
    remote = run_sweep(SweepSpec(EXAMPLES / "example3.toml", **spec, workers=2, engine="event", cluster=address),
                       out_dir=tmp_path / "remote", progress=False)
    done = time.monotonic()
    thread.join(timeout=5)
    assert "at" in killed and killed["at"] < done and killed["tasks"], "w1 was not killed while running chunks"
    assert workers["w1"].wait(timeout=10) == -signal.SIGKILL
    assert remote.finished == remote.total == 24 and not remote.interrupted
    # the same rows as the batch engine gives here, in one process (engine column aside)
    ref = run_sweep(SweepSpec(EXAMPLES / "example3.toml", **spec, workers=1), out_dir=tmp_path / "ref", progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "engine"} for r in rows]  # noqa: E731
    assert strip(_rows(remote.csv_path)) == strip(_rows(ref.csv_path))


def test_an_unreachable_scheduler_is_named(tmp_path, monkeypatch):
    from auvfleet.sweep import cluster
    from auvfleet.sweep.cluster import ClusterError

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT", 2)
    port = _free_port()  # nothing listens there
    spec = SweepSpec(EXAMPLES / "example5.toml", seeds=2, workers=1, cluster=f"tcp://127.0.0.1:{port}")
    with pytest.raises(ClusterError, match=f"127.0.0.1:{port}"):
        run_sweep(spec, out_dir=tmp_path, progress=False)
