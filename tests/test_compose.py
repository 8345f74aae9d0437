"""The docker-compose launch: the generated compose file, the Dockerfile, and a real run.

There is no Docker engine on the test machines, so the compose file is proven the
way a container would see it: every service's command is run as a local process
(``python -m auvfleet.cli`` + the command's arguments), with the container paths
mapped through the service's own volume mounts and the ``router`` host name mapped
to a free loopback port. The mission must complete with one process per agent.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from auvfleet.cli import app
from auvfleet.compose import RUNS_VOLUME, ComposeError, compose_spec, compose_yaml, dump_yaml
from auvfleet.protocol.scenario import load_scenario, parse_scenario
from auvfleet.protocol.zenoh_config import free_loopback_port

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker" / "compose.yaml"
DOCKERFILE = ROOT / "docker" / "Dockerfile"
EXAMPLE3 = Path("examples/example3.toml")
ENDPOINT = re.compile(r"tcp/(?P<host>[^:/]+):(?P<port>\d+)\Z")


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))


def _opt(command: list[str], flag: str) -> str:
    assert command.count(flag) == 1, f"{flag} must appear exactly once in {command}"
    return command[command.index(flag) + 1]


def _two_agent_scenario() -> Any:
    return parse_scenario({
        "name": "Pair_2",
        "mission": {"t0": 0.0, "t_target": 40.0, "epsilon": 5.0, "gamma": 1.0, "u_max": 5.0, "target": [60.0, 0.0]},
        "agents": [{"id": 42, "role": "leader"}, {"id": 7, "offset": [-10.0, 0.0]}],
    })


# --------------------------------------------------------------------------- #
# (1) the committed compose file for example 3
# --------------------------------------------------------------------------- #


def test_services_are_router_world_and_one_per_agent(compose: dict[str, Any]) -> None:
    assert list(compose["services"]) == ["router", "world"] + [f"agent-{i}" for i in range(1, 6)]
    assert compose["name"] == "auvfleet-example3"


def test_router_listens_on_every_interface(compose: dict[str, Any]) -> None:
    router = compose["services"]["router"]
    assert router["command"] == ["router", "--listen", "tcp/0.0.0.0:7447"]
    assert "depends_on" not in router


def test_world_and_agents_connect_to_the_router_with_one_fleet(compose: dict[str, Any]) -> None:
    services = compose["services"]
    world = services["world"]["command"]
    assert world[:2] == ["world", "/scenarios/example3.toml"]
    assert _opt(world, "--out") == "/runs/example3"
    assert _opt(world, "--log-file") == "/runs/example3/world.log"
    fleets = set()
    for name in ["world"] + [f"agent-{i}" for i in range(1, 6)]:
        cmd = services[name]["command"]
        assert all(isinstance(a, str) for a in cmd), f"{name}: every argument must be a string: {cmd}"
        assert _opt(cmd, "--connect") == "tcp/router:7447"
        fleets.add(_opt(cmd, "--fleet"))
        assert services[name]["depends_on"] == ["router"]
    assert fleets == {"example3"}
    for i in range(1, 6):
        cmd = services[f"agent-{i}"]["command"]
        assert cmd[:2] == ["agent", "/scenarios/example3.toml"]
        assert _opt(cmd, "--id") == str(i)
        assert _opt(cmd, "--log-file") == f"/runs/example3/agent-{i}.log"


def test_every_service_builds_the_image_and_runs_once(compose: dict[str, Any]) -> None:
    for name, svc in compose["services"].items():
        assert svc["image"] == "auvfleet:latest", name
        assert svc["build"] == {"context": "..", "dockerfile": "docker/Dockerfile"}, name
        assert (COMPOSE.parent / svc["build"]["context"]).resolve() == ROOT
        assert (ROOT / svc["build"]["dockerfile"]).is_file()
        assert svc["restart"] == "no", f"{name}: restart must be the string 'no' (unquoted no is false)"
        assert svc["environment"] == {"PYTHONUNBUFFERED": "1"}, name
        assert svc["init"] is True, name


def test_volumes_mount_the_scenario_read_only_and_the_runs_volume(compose: dict[str, Any]) -> None:
    assert compose["volumes"] == {"runs": {"name": RUNS_VOLUME}}
    assert "volumes" not in compose["services"]["router"]
    for name, svc in compose["services"].items():
        if name == "router":
            continue
        bind, runs = svc["volumes"]
        assert bind["type"] == "bind" and bind["read_only"] is True
        assert bind["bind"] == {"create_host_path": False}
        assert bind["target"] == "/scenarios/example3.toml"
        assert (COMPOSE.parent / bind["source"]).resolve() == (ROOT / EXAMPLE3).resolve()
        assert runs == {"type": "volume", "source": "runs", "target": "/runs"}
        assert _opt(svc["command"], "--log-file").startswith(runs["target"] + "/")


# --------------------------------------------------------------------------- #
# (2) the committed file cannot go stale
# --------------------------------------------------------------------------- #


def test_committed_compose_file_equals_a_fresh_generation() -> None:
    fresh = compose_yaml(load_scenario(ROOT / EXAMPLE3), scenario_path=EXAMPLE3)
    assert COMPOSE.read_text(encoding="utf-8") == fresh, (
        "docker/compose.yaml is stale: run `auvfleet compose examples/example3.toml -o docker/compose.yaml`"
    )


def test_cli_compose_prints_the_committed_file(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, ["compose", str(EXAMPLE3)])
    assert result.exit_code == 0, result.output
    assert result.stdout == COMPOSE.read_text(encoding="utf-8")


def test_text_parses_to_the_spec_and_is_deterministic() -> None:
    scn = load_scenario(ROOT / EXAMPLE3)
    text = compose_yaml(scn, scenario_path=EXAMPLE3)
    assert yaml.safe_load(text) == compose_spec(scn, scenario_path=EXAMPLE3)
    assert compose_yaml(scn, scenario_path=EXAMPLE3) == text
    assert "docker compose -f docker/compose.yaml up --abort-on-container-exit" in text


# --------------------------------------------------------------------------- #
# (3) any scenario
# --------------------------------------------------------------------------- #


def test_two_agent_scenario_has_exactly_its_services(tmp_path: Path) -> None:
    scn = _two_agent_scenario()
    path = tmp_path / "pair.toml"
    doc = yaml.safe_load(compose_yaml(scn, scenario_path=path, image="reg.example/auv:1.2", router_port=9000))
    services = doc["services"]
    assert list(services) == ["router", "world", "agent-42", "agent-7"]  # scenario order, ids not renumbered
    assert doc["name"] == "auvfleet-pair_2"  # compose project names are lower case
    assert services["router"]["command"] == ["router", "--listen", "tcp/0.0.0.0:9000"]
    for name in ("world", "agent-42", "agent-7"):
        cmd = services[name]["command"]
        assert cmd[1] == "/scenarios/pair.toml"
        assert _opt(cmd, "--connect") == "tcp/router:9000"
        assert _opt(cmd, "--fleet") == "Pair_2"
        assert services[name]["image"] == "reg.example/auv:1.2"
        assert services[name]["volumes"][0]["source"] == path.as_posix()  # absolute: used unchanged
    assert _opt(services["agent-7"]["command"], "--id") == "7"
    assert _opt(services["world"]["command"], "--out") == "/runs/Pair_2"


def test_relative_scenario_path_is_taken_from_the_repository_root() -> None:
    spec = compose_spec(_two_agent_scenario(), scenario_path=Path("scenarios/sub/pair.toml"), out_dir="/runs/x/")
    world = spec["services"]["world"]
    assert world["volumes"][0]["source"] == "../scenarios/sub/pair.toml"
    assert world["volumes"][0]["target"] == "/scenarios/pair.toml"
    assert _opt(world["command"], "--out") == "/runs/x"
    assert _opt(world["command"], "--log-file") == "/runs/x/world.log"


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"router_port": 0}, "router_port"),
        ({"router_port": 70000}, "router_port"),
        ({"router_port": True}, "router_port"),
        ({"image": ""}, "image"),
        ({"image": "auv fleet"}, "image"),
        ({"out_dir": "/tmp/run"}, "/runs volume"),
        ({"out_dir": "runs/x"}, "/runs volume"),
        ({"out_dir": "/runs/../etc"}, "/runs volume"),
    ],
)
def test_bad_arguments_are_refused_by_name(kwargs: dict[str, Any], words: str) -> None:
    with pytest.raises(ComposeError, match=re.escape(words)):
        compose_yaml(_two_agent_scenario(), scenario_path=Path("pair.toml"), **kwargs)
    assert issubclass(ComposeError, ValueError)


# --------------------------------------------------------------------------- #
# The YAML emitter: a table of tricky cases and a round-trip property
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    ("value", "text"),
    [
        ("no", '"no"'), ("On", '"On"'), ("NULL", '"NULL"'), ("7447", '"7447"'), ("1:20", '"1:20"'),
        ("-.inf", '"-.inf"'), (".nan", '".nan"'), ("a: b", '"a: b"'), ("x #y", '"x #y"'), ("", '""'),
        ("a:", '"a:"'), ("--fleet", "--fleet"), ("../a.toml", "../a.toml"), ("auvfleet:latest", "auvfleet:latest"),
        ("tab\there", '"tab\\x09here"'), ("\u2028", '"\\u2028"'), (7447, "7447"), (True, "true"), (None, "null"),
    ],
)
def test_emitter_quotes_exactly_what_yaml_would_misread(value: Any, text: str) -> None:
    assert dump_yaml({"k": value}) == f"k: {text}\n"
    assert yaml.safe_load(dump_yaml({"k": value, "l": [value]})) == {"k": value, "l": [value]}


def test_emitter_quotes_colons_inside_flow_sequences() -> None:
    # in a flow sequence "a:b" could be read as a one-pair mapping by some parsers
    assert dump_yaml({"k": ["auvfleet:latest", "tcp/router:7447", "x"]}) == 'k: ["auvfleet:latest", "tcp/router:7447", x]\n'


def test_emitter_refuses_types_it_cannot_write() -> None:
    with pytest.raises(TypeError, match="1.5"):
        dump_yaml({"k": 1.5})
    with pytest.raises(TypeError, match="str keys"):
        dump_yaml({1: "a"})  # type: ignore[dict-item]


_text = st.text(max_size=10) | st.sampled_from(["no", "yes", "~", "0o7", "0x1f", "1e3", "- a", "? x", "&a", "*a", "!t", "|", ">", "%", "@x", "`x", "a,b", "[", "{", "\x85", "\ufeff", "😀"])
_tree = st.recursive(
    _text | st.integers() | st.booleans() | st.none(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_text, inner, max_size=4),
    max_leaves=16,
)


_LOADERS = [yaml.SafeLoader] + ([yaml.CSafeLoader] if getattr(yaml, "__with_libyaml__", False) else [])


@settings(max_examples=150, deadline=None, derandomize=True)
@given(data=st.dictionaries(_text, _tree, max_size=5))
def test_emitter_round_trips_through_safe_load(data: dict[str, Any]) -> None:
    text = dump_yaml(data)
    for loader in _LOADERS:  # the pure-Python parser and libyaml's
        assert yaml.load(text, Loader=loader) == data, loader.__name__


# --------------------------------------------------------------------------- #
# (4) the Dockerfile and .dockerignore
# --------------------------------------------------------------------------- #


def _instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    out: list[tuple[str, str]] = []
    buf = ""
    for raw in path.read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if not buf and (not line or line.startswith("#")):
            continue
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        buf += line
        word, _, rest = buf.partition(" ")
        out.append((word.upper(), rest.strip()))
        buf = ""
    assert not buf, f"{path}: dangling line continuation"
    return out


def test_dockerfile_builds_a_slim_non_root_auvfleet_image() -> None:
    ins = _instructions(DOCKERFILE)
    froms = [a for i, a in ins if i == "FROM"]
    assert len(froms) == 1 and re.fullmatch(r"python:3\.11-slim(-[a-z]+)?", froms[0]), froms
    users = [a for i, a in ins if i == "USER"]
    assert users and users[-1] not in ("root", "0") and not users[-1].startswith("0:"), users
    runs = " && ".join(a for i, a in ins if i == "RUN")
    assert re.search(r"pip install --no-cache-dir \.(\s|$)", runs), "the project must be pip-installed from the context"
    assert "-e " not in runs and "--editable" not in runs
    assert [json.loads(a) for i, a in ins if i == "ENTRYPOINT"] == [["auvfleet"]]
    env = " ".join(a for i, a in ins if i == "ENV")
    assert "PYTHONUNBUFFERED=1" in env and "PIP_NO_CACHE_DIR=1" in env
    assert ["/runs"] in [json.loads(a) for i, a in ins if i == "VOLUME"]
    assert "chown auv:auv /runs" in runs, "the non-root user must own /runs to write records"
    copies = [a.split() for i, a in ins if i == "COPY"]
    assert ["examples/", "/app/examples/"] in copies
    for *sources, _dest in copies:
        for src in sources:
            assert (ROOT / src).exists(), f"COPY {src}: not in the build context"


def test_dockerignore_keeps_the_context_small_but_complete() -> None:
    patterns = {
        line.strip() for line in (ROOT / ".dockerignore").read_text(encoding="utf-8").splitlines()
        if line.strip() and not line.startswith("#")
    }
    assert {".venv", "runs", ".git", ".pytest_cache", ".hypothesis", "**/__pycache__"} <= patterns
    needed = {"pyproject.toml", "README.md", "LICENSE", "protocol", "mission", "agents", "world", "auvfleet", "examples", "docker/Dockerfile"}
    assert not needed & {p.rstrip("/") for p in patterns}


def _docker_engine() -> bool:
    docker = shutil.which("docker")
    if docker is None:
        return False
    for args in (["buildx", "version"], ["info"]):
        try:
            if subprocess.run([docker, *args], capture_output=True, timeout=20).returncode != 0:
                return False
        except (OSError, subprocess.TimeoutExpired):
            return False
    return True


@pytest.mark.skipif(not _docker_engine(), reason="needs a docker client with buildx and a reachable engine")
def test_dockerfile_passes_buildx_checks() -> None:
    proc = subprocess.run(
        ["docker", "buildx", "build", "--check", "-f", str(DOCKERFILE), str(ROOT)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


# --------------------------------------------------------------------------- #
# (5) the compose file's commands, run as local processes, fly the mission
# --------------------------------------------------------------------------- #


def _localize(arg: str, *, mounts: list[dict[str, Any]], runs_dir: Path, port: int, hosts: set[str]) -> str:
    """One container argument as the host sees it: endpoints to loopback, paths through the mounts."""
    m = ENDPOINT.fullmatch(arg)
    if m is not None:
        assert m["host"] in hosts, f"{arg}: connects to {m['host']!r}, which is no service of the compose file"
        assert m["port"] == "7447"
        return f"tcp/127.0.0.1:{port}"
    for mount in mounts:
        target = mount["target"]
        if arg == target or arg.startswith(target + "/"):
            if mount["type"] == "bind":
                base = (COMPOSE.parent / mount["source"]).resolve()
                assert base.exists(), f"bind source {mount['source']} does not exist"
            else:
                base = runs_dir
            return str(base) + arg[len(target):]
    assert not arg.startswith(("/scenarios", "/runs", "/app")), f"{arg}: a container path that no mount provides"
    return arg


def _wait_listening(port: int, proc: subprocess.Popen[bytes], *, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"router exited early with code {proc.returncode}"
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"router not listening on 127.0.0.1:{port} after {timeout} s")


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(encoding="utf-8", errors="replace").splitlines()[-n:])
    except OSError:
        return "<no output>"


def test_compose_commands_run_as_processes_complete_the_mission(compose: dict[str, Any], tmp_path: Path) -> None:
    services = compose["services"]
    port = free_loopback_port()
    runs_dir = tmp_path / "volume-runs"
    runs_dir.mkdir()
    hosts = set(services) | {"0.0.0.0"}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    outputs: dict[str, Path] = {}
    files = []

    def start(name: str) -> None:
        svc = services[name]
        args = [
            _localize(a, mounts=svc.get("volumes", []), runs_dir=runs_dir, port=port, hosts=hosts)
            for a in svc["command"]
        ]
        outputs[name] = tmp_path / f"{name}.out"
        fh = open(outputs[name], "wb")
        files.append(fh)
        procs[name] = subprocess.Popen(
            [sys.executable, "-m", "auvfleet.cli", *args], cwd=tmp_path,
            env={**os.environ, **svc["environment"]}, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
        )

    def logs() -> str:
        return "\n".join(f"--- {n}\n{_tail(p)}" for n, p in outputs.items())

    try:
        start("router")
        _wait_listening(port, procs["router"], timeout=20)
        for name in services:
            if name != "router":
                start(name)
        assert procs["world"].wait(timeout=45) == 0, logs()
        agents = [n for n in services if n.startswith("agent-")]
        for name in agents:
            assert procs[name].wait(timeout=10) == 0, f"{name}\n{logs()}"
        procs["router"].send_signal(signal.SIGTERM)
        assert procs["router"].wait(timeout=10) == 0, logs()
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
        for fh in files:
            fh.close()

    out = runs_dir / "example3"
    record = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert record["complete"] is True
    assert set(record["agents"]) == {n.removeprefix("agent-") for n in agents}
    assert all(a["status"] == "arrived" for a in record["agents"].values()), record["agents"]
    pids = {aid: a["pid"] for aid, a in record["agents"].items()}
    assert pids == {n.removeprefix("agent-"): procs[n].pid for n in agents}, "each agent is its own process"
    assert len(set(pids.values()) | {procs["world"].pid, procs["router"].pid}) == len(agents) + 2
    for log in ["world.log"] + [f"{n}.log" for n in agents]:
        assert (out / log).stat().st_size > 0, f"{log} is empty"
