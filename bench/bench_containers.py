"""Example 3 in real containers (Podman, docker/compose.yaml) against local processes.

Measures

* the images: the project image built from ``docker/Dockerfile`` and its base (sizes
  from ``podman image inspect``), and what preparing took (tests/podman_env.py: the
  stand-in base from debootstrap, the wheel set, the build; the last build on this
  machine unless ``--rebuild``, which builds the Dockerfile again with ``--no-cache``
  under a throwaway tag and removes it);
* example 3, ``--repeat`` times each, alternating:

  - processes: ``auvfleet run examples/example3.toml`` (the launcher: world as router,
    five agent processes): start-up and mission from the record (``startup_s``,
    ``mission_s``), and the command's own wall time;
  - containers: ``podman-compose up --abort-on-container-exit --exit-code-from world``
    on docker/compose.yaml (seven containers; a test-unique project and volume, as the
    tests), then ``down``: start-up from ``up`` until the world's log says the mission
    starts (its own timestamp), the mission from the record (``mission_s``), ``up``'s
    wall time (to the fleet stopped) and ``down``'s.

Run from the repository root (as root, podman installed: see docs/containers.md)::

    .venv/bin/python -m bench.bench_containers [--repeat 3] [--rebuild] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from tests import podman_env
from tests.podman_env import Fleet, podman

ROOT = podman_env.ROOT
COMPOSE = ROOT / "docker" / "compose.yaml"
EXAMPLE3 = ROOT / "examples" / "example3.toml"


def processes_once(tmp: Path) -> dict[str, float]:
    out = tmp / f"proc-{time.monotonic_ns()}"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLE3), "--out", str(out), "--no-plots"],
                   cwd=ROOT, check=True, capture_output=True, timeout=300)
    wall = time.perf_counter() - t0
    rec = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert rec["outcome"] == "complete", rec["outcome"]
    return {"startup_s": rec["startup_s"], "mission_s": rec["mission_s"], "wall_s": wall}


def _mission_start(log: Path) -> float:
    for line in log.read_text(encoding="utf-8", errors="replace").splitlines():
        if "mission starts" in line:
            return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").replace(tzinfo=timezone.utc).timestamp()  # containers log UTC
    raise AssertionError(f"{log}: no 'mission starts' line")


def containers_once(image: str, tmp: Path) -> dict[str, float]:
    fleet = Fleet(COMPOSE, image)
    dest = tmp / fleet.project
    t_up = time.time()
    t0 = time.perf_counter()
    try:
        up = fleet.compose("up", "--no-build", "--abort-on-container-exit", "--exit-code-from", "world", timeout=300)
        up_s = time.perf_counter() - t0
        assert up.returncode == 0, up.stdout[-2000:]
        rec = fleet.copy_record(dest)
    finally:
        t1 = time.perf_counter()
        left = fleet.down()
        down_s = time.perf_counter() - t1
    assert not left, left
    assert rec["outcome"] == "complete", rec["outcome"]
    return {"startup_s": _mission_start(dest / "world.log") - t_up, "mission_s": rec["mission_s"], "wall_s": up_s,
            "down_s": down_s}


def rebuild(image: str) -> float:
    """Seconds to build docker/Dockerfile again from the cached base and wheels, no layer cache."""
    wheels, _ = podman_env.ensure_wheels()
    conf = podman_env.CACHE / "build-pip.conf"
    tag = f"{podman_env.TEST_REPO}:bench-rebuild"
    t0 = time.perf_counter()
    podman("build", "--no-cache", "--pull=never", "--network", "none", "-f", str(podman_env.DOCKERFILE), "-t", tag,
           "-v", f"{wheels}:/wheels:ro", "-v", f"{conf}:/etc/pip.conf:ro", str(ROOT), timeout=900)
    took = time.perf_counter() - t0
    podman("rmi", tag, check=False)
    return took


def _stats(rows: list[dict[str, float]], key: str) -> str:
    vals = [r[key] for r in rows]
    return f"{statistics.median(vals):7.2f} (min {min(vals):.2f}, max {max(vals):.2f})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rebuild", action="store_true", help="time a --no-cache build of docker/Dockerfile")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        prepared = podman_env.prepare()
    except podman_env.Unavailable as exc:
        print(f"real containers cannot run here: {exc}")
        return 1
    result: dict[str, Any] = {"prepare": prepared.timings, "last_build": podman_env.last_build()}
    if args.rebuild:
        result["rebuild_s"] = rebuild(prepared.image)
    procs: list[dict[str, float]] = []
    conts: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory(prefix="bench-containers-") as tmp:
        for _ in range(args.repeat):
            procs.append(processes_once(Path(tmp)))
            conts.append(containers_once(prepared.image, Path(tmp)))
    result["processes"], result["containers"] = procs, conts
    result["load"] = Path("/proc/loadavg").read_text().split()[:3]
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    t = prepared.timings
    print(f"image {t['image']}: {t['image_mb']:.0f} MB (base {t['base_mb']:.0f} MB)   load {' '.join(result['load'])}")
    if result["last_build"]:
        lb = result["last_build"]
        print("last build here (" + lb.get("at", "?") + "): " + ", ".join(
            f"{k} {lb[k]:.0f} s" for k in ("debootstrap_s", "base_build_s", "wheels_s", "project_build_s") if k in lb))
    if "rebuild_s" in result:
        print(f"docker/Dockerfile --no-cache on the cached base and wheels: {result['rebuild_s']:.0f} s")
    print(f"example 3, {args.repeat} runs each, median (min, max), seconds:")
    print(f"{'':12}{'start-up':>28}{'mission':>28}{'to exit':>28}")
    for name, rows in (("processes", procs), ("containers", conts)):
        print(f"{name:12}" + "".join(f"{_stats(rows, k):>28}" for k in ("startup_s", "mission_s", "wall_s")))
    print(f"containers: down {_stats(conts, 'down_s')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
