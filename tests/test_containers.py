"""The compose files in real containers: Podman and podman-compose (marker ``containers``).

tests/test_compose.py proves the compose file's commands as local processes in
seconds; these tests run the same files in real containers, built from
``docker/Dockerfile`` unchanged (tests/podman_env.py prepares Podman, the stand-in
base and the image, and reuses them when present). Each run gets a test-unique
compose project (``-p``) and a second compose file that only points every service
at the test's image and renames the runs volume, so a user's ``auvfleet-runs`` and
``auvfleet:latest`` are never touched and two test runs on one machine do not meet;
``down`` must leave no container, network or volume of the project behind.

Where podman cannot run containers the tests skip with the reason
(:class:`tests.podman_env.Unavailable`); anything else that fails is a failure.
``pytest -m containers`` runs only these (all of them), ``-m "not containers"`` all but
these; plain ``pytest`` leaves out those also marked ``containers_more`` (CI's time).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import EXIT_CODES, comparable

from . import podman_env
from .podman_env import Fleet, PodmanError, podman

pytestmark = pytest.mark.containers

ROOT = podman_env.ROOT
COMPOSE = ROOT / "docker" / "compose.yaml"
EXAMPLE3 = ROOT / "examples" / "example3.toml"
UP_TIMEOUT = 240  # s: seven containers start one after another, then the mission

#: a scenario of the test's own, outside examples/: three agents, its own name and seed
TRIO = """\
name = "Trio_ro"
seed = 11

[mission]
t0 = 0.0
t_target = 120.0
epsilon = 6.0
gamma = 1.0
u_max = 5.0
target = [150.0, 40.0]

[[agents]]
id = 3
role = "leader"

[[agents]]
id = 8
offset = [-12.0, 8.0]

[[agents]]
id = 9
offset = [-12.0, -8.0]
"""


@pytest.fixture(scope="session")
def image() -> str:
    """The project image (built or reused); skips, saying why, where podman cannot run containers."""
    try:
        return podman_env.prepare().image
    except podman_env.Unavailable as exc:
        pytest.skip(f"real containers cannot run here: {exc}")


def _inproc(scenario: Path) -> dict[str, Any]:
    return comparable(run_inproc(load_scenario(scenario)))


def _fly(fleet: Fleet, dest: Path) -> dict[str, Any]:
    """The README's command (up --abort-on-container-exit --exit-code-from world): the record, then down."""
    t0 = time.perf_counter()
    try:
        up = fleet.compose("up", "--no-build", "--abort-on-container-exit", "--exit-code-from", "world",
                           timeout=UP_TIMEOUT)
        up_s = time.perf_counter() - t0
        assert up.returncode == EXIT_CODES["complete"], f"up: exit {up.returncode}\n{up.stdout[-3000:]}\n{fleet.logs()}"
        assert fleet.exit_code("world") == 0
        record = fleet.copy_record(dest)
        record["_inspect"] = {service: fleet.inspect(service) for service in fleet.services}
    finally:
        left = fleet.down()
    assert not left, f"down left {left} behind"
    podman_env.TIMINGS.setdefault("runs", []).append({"project": fleet.project, "up_s": round(up_s, 1),
                                                      "startup_s": record.get("startup_s"),
                                                      "mission_s": record.get("mission_s")})
    return record


def _one_container_each(record: dict[str, Any], fleet: Fleet, compose_file: Path) -> dict[str, Any]:
    """Every service ran in its own container of the test image, as the compose file says; the world's."""
    inspect = record.pop("_inspect")
    spec = yaml.safe_load(compose_file.read_text(encoding="utf-8"))["services"]
    assert {f"agent-{a}" for a in record["agents"]} == {s for s in fleet.services if s.startswith("agent-")}
    assert len({c["Id"] for c in inspect.values()}) == len(fleet.services)
    for service, c in inspect.items():
        assert c["Config"]["Cmd"] == spec[service]["command"], service
        assert c["ImageName"] == fleet.image, service
        assert c["Config"]["User"] == "auv", f"{service}: the image runs as its non-root user"
        if service != "router":  # stopped by compose once the world exits
            assert c["State"]["ExitCode"] == 0, f"{service}: exit {c['State']['ExitCode']}"
    return inspect["world"]


# --------------------------------------------------------------------------- #
# (1) docker/compose.yaml: example 3 in seven containers
# --------------------------------------------------------------------------- #


def test_example3_compose_file_flies_in_containers_with_the_inproc_record(image: str, tmp_path: Path) -> None:
    fleet = Fleet(COMPOSE, image)
    assert fleet.services == ["router", "world"] + [f"agent-{i}" for i in range(1, 6)]
    record = _fly(fleet, tmp_path / "example3")
    _one_container_each(record, fleet, COMPOSE)
    assert record["outcome"] == "complete" and record["complete"] is True
    assert all(a["status"] == "arrived" and a["fault"] is None for a in record["agents"].values()), record["agents"]
    assert comparable(record) == _inproc(EXAMPLE3)
    for log in ["world.log"] + [f"agent-{i}.log" for i in range(1, 6)]:
        assert (tmp_path / "example3" / log).stat().st_size > 0, f"{log} is empty"


# --------------------------------------------------------------------------- #
# (2) a compose file auvfleet compose writes for a scenario outside examples/
# --------------------------------------------------------------------------- #


def test_generated_compose_file_for_a_scenario_outside_examples(image: str, tmp_path: Path) -> None:
    scenario = tmp_path / "scenarios" / "trio.toml"
    scenario.parent.mkdir()
    scenario.write_text(TRIO, encoding="utf-8")
    compose_file = tmp_path / "compose.yaml"
    gen = subprocess.run([sys.executable, "-m", "auvfleet.cli", "compose", str(scenario), "-o", str(compose_file)],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert gen.returncode == 0, gen.stdout + gen.stderr
    fleet = Fleet(compose_file, image)
    assert fleet.services == ["router", "world", "agent-3", "agent-8", "agent-9"]
    record = _fly(fleet, tmp_path / "trio")
    inspect = _one_container_each(record, fleet, compose_file)
    mounts = {m["Destination"]: m for m in inspect["Mounts"]}
    assert mounts["/scenarios/trio.toml"]["Source"] == str(scenario)
    assert mounts["/scenarios/trio.toml"]["RW"] is False, "the scenario is mounted read-only"
    assert record["scenario"] == "Trio_ro" and record["outcome"] == "complete"
    assert comparable(record) == _inproc(scenario)


# --------------------------------------------------------------------------- #
# (3) podman kill of one agent container mid-mission
# --------------------------------------------------------------------------- #


def test_a_killed_agent_container_makes_the_run_degraded(image: str, tmp_path: Path) -> None:
    # paced (--speed) so that "mid-mission" lasts long enough to kill in; detached, because
    # --abort-on-container-exit would stop the whole fleet at the first container that exits
    fleet = Fleet(COMPOSE, image, world_args=("--speed", "20"))
    try:
        up = fleet.compose("up", "-d", "--no-build", timeout=UP_TIMEOUT)
        assert up.returncode == 0, up.stdout[-3000:] + up.stderr[-3000:]
        fleet.wait_mission_start()
        time.sleep(0.5)
        podman("kill", fleet.container("agent-5"))
        code = int(podman("wait", fleet.container("world"), timeout=180).stdout.strip())
        assert code == EXIT_CODES["degraded"] == 3, f"world exit {code}\n{fleet.logs()}"
        assert fleet.exit_code("agent-5") == 137  # SIGKILL
        record = fleet.copy_record(tmp_path / "example3")
        agents_exit = {f"agent-{i}": int(podman("wait", fleet.container(f"agent-{i}"), timeout=60).stdout) for i in range(1, 5)}
    finally:
        left = fleet.down()
    assert not left, f"down left {left} behind"
    assert agents_exit == {f"agent-{i}": 0 for i in range(1, 5)}
    assert record["outcome"] == "degraded" and record["complete"] is False and record["aborted"] is None
    a5 = record["agents"]["5"]
    assert a5["status"] == "dead", a5
    assert a5["fault"]["kind"] == "vanished", a5["fault"]  # the world's view: no launcher knows container pids
    full = len(record["agents"]["1"]["stops"])
    assert 0 < a5["fault"]["t"] and 1 < len(a5["stops"]) < full, "killed mid-mission: after some stops, before the end"
    assert all(record["agents"][i]["status"] == "arrived" and record["agents"][i]["fault"] is None for i in "1234")


@pytest.mark.containers_more
def test_abort_on_container_exit_stops_the_whole_fleet_at_a_killed_agent(image: str, tmp_path: Path) -> None:
    """Why the kill test runs detached: ``up --abort-on-container-exit --exit-code-from world``
    stops every container once the first one exits, so a killed agent takes the rest of the
    fleet down with it and compose's exit code is not the world's (podman-compose 1.6 gives
    up on its attached processes and returns 247); the run is never reported complete."""
    fleet = Fleet(COMPOSE, image, world_args=("--speed", "5"))  # 20 s of mission: stopped well before its end
    out = tmp_path / "up.out"
    proc = fleet.popen("up", "--no-build", "--abort-on-container-exit", "--exit-code-from", "world", out=out)
    try:
        fleet.wait_mission_start()
        time.sleep(0.5)
        podman("kill", fleet.container("agent-5"))
        code = proc.wait(timeout=120)
        world = int(podman("wait", fleet.container("world"), timeout=60).stdout.strip())
        record = fleet.copy_record(tmp_path / "example3")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        left = fleet.down()
    assert not left, f"down left {left} behind"
    assert code != 0 and world != 0, (code, world)
    assert record["outcome"] in ("degraded", "aborted") and world == EXIT_CODES[record["outcome"]], (record["outcome"], world)
    assert record["agents"]["5"]["status"] == "dead"
    stopped = [i for i in "1234" if record["agents"][i]["status"] != "arrived"]
    assert stopped or record["aborted"], "compose stopped the rest of the fleet, so not all four can have arrived"


# --------------------------------------------------------------------------- #
# (4) the secure profile: each container holds only its own key
# --------------------------------------------------------------------------- #


def _has_secure_profile() -> bool:
    out = subprocess.run([sys.executable, "-m", "auvfleet.cli", "compose", "--help"], capture_output=True, text=True,
                         timeout=60, env={**os.environ, "COLUMNS": "200"})
    return "--secure" in out.stdout


def test_secure_compose_file_flies_each_container_with_only_its_own_key(image: str, tmp_path: Path) -> None:
    if not _has_secure_profile():
        pytest.skip("needs the secure profile (auvfleet compose --secure)")
    compose_file = tmp_path / "compose.secure.yaml"
    gen = subprocess.run([sys.executable, "-m", "auvfleet.cli", "compose", str(EXAMPLE3), "--secure", "-o",
                          str(compose_file)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert gen.returncode == 0, gen.stdout + gen.stderr
    credentials = tmp_path / "credentials"
    identities = {p.name for p in credentials.iterdir() if p.is_dir() and p.name != "hub"}
    assert identities >= {"router", "world", *(f"agent-{i}" for i in range(1, 6))}
    subprocess.run(["chown", "-R", "1000:1000", str(credentials)], check=True, timeout=30)  # the image's user, auv
    fleet = Fleet(compose_file, image)
    held: dict[str, set[str]] = {}
    t0 = time.perf_counter()
    try:
        up = fleet.compose("up", "--no-build", "--abort-on-container-exit", "--exit-code-from", "world",
                           timeout=UP_TIMEOUT)
        assert up.returncode == 0, f"up: exit {up.returncode}\n{up.stdout[-3000:]}\n{fleet.logs()}"
        for service in fleet.services:
            mounts = fleet.inspect(service)["Mounts"]
            held[service] = {Path(m["Source"]).name for m in mounts if Path(m["Source"]).parent == credentials
                             and (credentials / Path(m["Source"]).name).is_dir()}
            assert all(m["RW"] is False for m in mounts if m["Destination"].startswith("/credentials")), service
        record = fleet.copy_record(tmp_path / "example3")
    finally:
        left = fleet.down()
    assert not left, f"down left {left} behind"
    podman_env.TIMINGS.setdefault("runs", []).append({"project": fleet.project, "secure": True,
                                                      "up_s": round(time.perf_counter() - t0, 1)})
    assert held == {s: ({s, "hub"} if s == "router" else {s}) for s in fleet.services}, held
    assert record["outcome"] == "complete"
    assert comparable(record) == _inproc(EXAMPLE3)


def test_skip_reason_names_what_is_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without podman the fixture's reason says so (and never pretends to have run)."""
    monkeypatch.setattr(shutil, "which", lambda name: None if name == "podman" else "/usr/bin/" + name)
    with pytest.raises(podman_env.Unavailable, match=r"podman is not installed \(apt-get install podman"):
        podman_env.check_podman()


def test_a_failing_command_is_an_error_with_its_output() -> None:
    with pytest.raises(PodmanError, match="exit 3"):
        podman_env.run([sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"], timeout=30)


def test_a_container_that_cannot_start_is_a_skip_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    """No namespaces (or no root) shows as `podman run` failing: that text is the reason."""
    def fake(*args: str, **_: object) -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess(["podman", *args], 125, "", "Error: cannot clone: Operation not permitted")

    monkeypatch.setattr(podman_env, "podman", fake)
    with pytest.raises(podman_env.Unavailable, match=r"podman cannot start a container here .*Operation not permitted"):
        podman_env.probe(podman_env.BASE_IMAGE)
