"""The built wheel, installed in a clean virtualenv far from the checkout (issue 23, items 1 and 2).

One virtualenv for the module (``installed``): the wheel is built from a copy of the
checkout's files (tracked, and new ones not ignored: a stale ``build/`` never leaks in),
installed after ``openai-agents`` (the OpenAI Agents SDK, which claims the top-level
name ``agents``) into a venv in a temporary folder, and every command then runs there
with that folder as its working directory and no PYTHONPATH: nothing of the checkout
can be imported or read. The tests check that both ``agents`` packages import, that a
mission flies (in process and over Zenoh processes, the same record), and every
subcommand's happy path from the installed package (``auvfleet --help``'s list of
commands is checked against the cases here, so a new command needs one).

Slow by nature (build and install: about 35 s on the 2-core machine with pip's
``--no-compile``, which left 4-5 minutes of byte-compiling every module installed),
marked ``wheel``:
``-m "not wheel"`` leaves them out. ``AUVFLEET_WHEEL=path/to.whl`` tests that wheel
instead of building one (the old layout's wheel fails ``test_both_agents_packages_import``).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import pytest

from auvfleet.world.record import comparable

from .conftest import ROOT, pid_alive

pytestmark = pytest.mark.wheel

#: every subcommand of ``auvfleet --help``, and the test here that runs it from the wheel
COVERED = {
    "run": "test_a_mission_flies_in_process_and_over_zenoh",
    "plan": "test_plan_and_examples",
    "world": "test_several_machines_on_loopback",
    "agent": "test_a_mission_flies_in_process_and_over_zenoh (the launcher starts one per agent)",
    "agents": "test_several_machines_on_loopback",
    "merge-hosts": "test_several_machines_on_loopback",
    "router": "test_several_machines_on_loopback",
    "credentials": "test_compose_credentials_schema",
    "observe": "test_several_machines_on_loopback",
    "plot": "test_record_export_plot_of_a_run",
    "record": "test_record_export_plot_of_a_run",
    "view": "test_view_serves_a_finished_run",
    "export": "test_record_export_plot_of_a_run",
    "sweep": "test_sweep_a_tiny_grid",
    "compose": "test_compose_credentials_schema",
    "schema": "test_compose_credentials_schema",
    "examples": "test_plan_and_examples",
    "currents": "test_a_current_field_from_the_wheel",
    "foxglove": "test_a_run_served_to_foxglove",
}


@dataclass
class Installed:
    """The venv with the wheel in it, and how to run its commands."""

    venv: Path
    work: Path  # the working directory of every command: beside the venv, far from the checkout
    wheel: Path
    env: dict[str, str]
    timings: dict[str, float]

    @property
    def python(self) -> Path:
        return self.venv / "bin" / "python"

    def auvfleet(self, *args: str, timeout: float = 300, check: int | None = 0) -> subprocess.CompletedProcess:
        res = subprocess.run([str(self.venv / "bin" / "auvfleet"), *args], cwd=self.work, env=self.env,
                             capture_output=True, text=True, timeout=timeout)
        if check is not None:
            said = f"auvfleet {' '.join(args)}: exit {res.returncode}\n{res.stdout}\n{res.stderr}"
            assert res.returncode == check, said
        return res

    def start(self, *args: str, log: str) -> subprocess.Popen:
        """A long-running ``auvfleet`` command in its own session, its output to ``work/<log>``."""
        fh = open(self.work / log, "w")
        return subprocess.Popen([str(self.venv / "bin" / "auvfleet"), *args], cwd=self.work, env=self.env,
                                stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _sources(dest: Path) -> Path:
    """A copy of the checkout's files (git's tracked and untracked-not-ignored; else all but the usual clutter)."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                                capture_output=True, check=True, timeout=60).stdout.decode().split("\0")
        files = [f for f in listed if f and (ROOT / f).is_file()]
    except (OSError, subprocess.SubprocessError):
        skip = {".venv", "build", "runs", ".git", "__pycache__", ".pytest_cache", ".hypothesis"}
        files = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
                 if p.is_file() and not skip.intersection(p.relative_to(ROOT).parts)]
    for f in files:
        (dest / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dest / f)
    return dest


def _clean_env(venv: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    # bytecode is written on first import, in the venv only: pip's --no-compile (below) compiles nothing of the
    # many modules no command imports (the install's slowest part: 26 s -> 8 s for numpy, scipy, matplotlib, pandas)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    base = tmp_path_factory.mktemp("wheel")
    assert ROOT not in base.resolve().parents, f"{base} is inside the checkout {ROOT}"
    timings: dict[str, float] = {}
    t0 = time.monotonic()
    given = os.environ.get("AUVFLEET_WHEEL")
    if given:
        wheel = Path(given).resolve()
    else:
        src = _sources(base / "src")
        subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(base / "dist"), str(src)],
                       check=True, capture_output=True, text=True, timeout=600)
        (wheel,) = (base / "dist").glob("auvfleet-*.whl")
        shutil.rmtree(src)  # nothing of the sources is left to import or read
    timings["build_s"] = time.monotonic() - t0
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    env = _clean_env(venv)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check", "--no-compile"]
    t1 = time.monotonic()
    # the SDK first, then the wheel: the order in which the old layout replaced the SDK's agents/
    for what in (["openai-agents"], [f"{wheel}[ocean]"]):  # (the ocean extra: the shipped field example)
        res = subprocess.run([*pip, *what], cwd=base, env=env, capture_output=True, text=True, timeout=1200)
        assert res.returncode == 0, f"pip install {' '.join(what)}:\n{res.stdout}\n{res.stderr}"
    timings["install_s"] = time.monotonic() - t1
    work = base / "work"
    work.mkdir()
    print(f"\nwheel test venv: built in {timings['build_s']:.1f} s, installed in {timings['install_s']:.1f} s")
    return Installed(venv=venv, work=work, wheel=wheel, env=env, timings=timings)


def _py(inst: Installed, code: str) -> str:
    res = subprocess.run([str(inst.python), "-c", code], cwd=inst.work, env=inst.env, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, f"{code}\n{res.stdout}\n{res.stderr}"
    return res.stdout


def test_both_agents_packages_import(installed: Installed) -> None:
    """The SDK's ``agents`` (with its ``Agent``) and ``auvfleet.agents`` live side by side, both from the venv.

    The SDK first, alone: on the old layout (auvfleet installing a top-level ``agents``)
    this is what broke, ``from agents import Agent`` failing after the wheel replaced the
    SDK's ``agents/__init__.py``.
    """
    sdk = json.loads(_py(installed, (
        "import json, agents\nfrom agents import Agent\n"
        "print(json.dumps({'file': agents.__file__, 'agent_cls': Agent.__module__}))\n"
    )))
    ours = json.loads(_py(installed, (
        "import json, auvfleet, auvfleet.agents, auvfleet.agents.core, agents\nfrom agents import Agent\n"
        "print(json.dumps({'file': auvfleet.agents.__file__, 'pkg': auvfleet.__file__, 'sdk': agents.__file__}))\n"
    )))
    site = installed.venv / "lib"
    for path in (sdk["file"], ours["file"], ours["pkg"]):
        assert Path(path).is_relative_to(site), path
    assert Path(sdk["file"]).parent.name == "agents" and sdk["agent_cls"].startswith("agents")
    assert ours["sdk"] == sdk["file"]  # importing auvfleet.agents leaves the SDK's agents alone
    assert Path(ours["file"]).parent.parent.name == "auvfleet"
    # and the wheel claims no other top-level name
    top = _py(installed, (
        "import importlib.metadata as m\n"
        "print(sorted({f.parts[0] for f in m.files('auvfleet') if not f.parts[0].endswith(('.dist-info', '.data'))"
        " and f.parts[0] != '..'}))\n"
    ))
    assert json.loads(top.replace("'", '"')) == ["auvfleet"]


def test_every_subcommand_has_a_case(installed: Installed) -> None:
    """``auvfleet --help`` (and the app it shows) lists exactly the commands covered here."""
    listed = json.loads(_py(installed, (
        "import json, typer.main\nfrom auvfleet.cli import app\n"
        "print(json.dumps(sorted(typer.main.get_command(app).commands)))\n"
    )))
    assert sorted(COVERED) == listed
    shown = installed.auvfleet("--help").stdout
    for name in listed:
        assert re.search(rf"\b{re.escape(name)}\b", shown), name
    assert installed.auvfleet("--version").stdout.strip() == f"auvfleet {installed.wheel.name.split('-')[1]}"


def test_a_mission_flies_in_process_and_over_zenoh(installed: Installed) -> None:
    """``auvfleet run example3`` (a shipped name) in process and as processes: complete, the same record."""
    inproc = installed.auvfleet("run", "example3", "--transport", "inproc", "--out", "e3-inproc", "--no-plots")
    assert "outcome: complete" in inproc.stdout
    zenoh = installed.auvfleet("run", "example3", "--out", "e3-zenoh", timeout=300)
    assert "outcome: complete" in zenoh.stdout
    a = json.loads((installed.work / "e3-inproc" / "summary.json").read_text())
    b = json.loads((installed.work / "e3-zenoh" / "summary.json").read_text())
    assert b["transport"] == "zenoh" and len(b["agents"]) == 5
    assert all(agent["pid"] for agent in b["agents"].values())
    # each agent ran as its own `auvfleet agent` process of the venv, with its own log
    assert all((installed.work / "e3-zenoh" / f"agent-{i}.log").stat().st_size > 0 for i in range(1, 6))
    assert comparable(a) == comparable(b)
    assert sorted(p.name for p in (installed.work / "e3-zenoh").glob("*.png")), "no figures drawn"


def test_plan_and_examples(installed: Installed) -> None:
    plan = json.loads(installed.auvfleet("plan", "example3", "--json").stdout)
    assert plan["schedule"]["n_waypoints"] == 25 and plan["errors"] == []
    assert "grid25" in installed.auvfleet("plan", "grid25.toml").stdout
    listed = installed.auvfleet("examples").stdout.splitlines()
    names = [line.split()[0] for line in listed]
    assert names == ["example1", "example1-unicycle", "example2", "example3", "example3-gyre", "example3-logistic",
                     "example4", "example5", "grid25"]
    assert all(len(line.split(None, 1)) == 2 for line in listed), listed
    copied = installed.auvfleet("examples", "copy", "mine").stdout.split()
    assert sorted(Path(p).name for p in copied) == sorted([f"{n}.toml" for n in names] + ["gyre.nc"])
    again = installed.auvfleet("examples", "copy", "mine", check=2)
    assert again.stderr.count("\n") == 1 and "--overwrite" in again.stderr
    installed.auvfleet("examples", "copy", "mine", "--overwrite")
    # a copied file is a scenario like any other
    assert json.loads(installed.auvfleet("plan", "mine/grid25.toml", "--json").stdout)["errors"] == []
    missing = installed.auvfleet("run", "example9", check=2)
    assert "example3" in missing.stderr and missing.stderr.count("\n") == 1


def test_sweep_a_tiny_grid(installed: Installed) -> None:
    installed.auvfleet("sweep", "example3", "--set", "epsilon=10,20", "--seeds", "2", "--workers", "1", "--out", "sw",
                       timeout=300)
    rows = (installed.work / "sw" / "sweep.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2, rows


def _a_run(installed: Installed, name: str) -> Path:
    if not (installed.work / name / "events.jsonl").exists():
        installed.auvfleet("run", "example1", "--transport", "inproc", "--out", name, "--no-plots")
    return installed.work / name


def test_record_export_plot_of_a_run(installed: Installed) -> None:
    run = _a_run(installed, "e1")
    before = comparable(json.loads((run / "summary.json").read_text()))
    (run / "summary.json").unlink()
    assert "wrote" in installed.auvfleet("record", "e1").stdout
    assert comparable(json.loads((run / "summary.json").read_text())) == before
    said = installed.auvfleet("export", "e1", "--mcap", "e1.mcap").stdout
    assert int(re.search(r"(\d+) messages", said).group(1)) > 0 and (installed.work / "e1.mcap").stat().st_size > 0
    drawn = [Path(line) for line in installed.auvfleet("plot", "e1").stdout.split()]
    assert drawn and all(p.suffix == ".png" and (installed.work / p).stat().st_size > 0 for p in drawn)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


def _wait_for(path: Path, pattern: str, proc: subprocess.Popen, timeout: float = 60) -> re.Match:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(pattern, path.read_text(errors="replace")) if path.exists() else None
        if m:
            return m
        assert proc.poll() is None, f"ended with {proc.returncode}: {path.read_text(errors='replace')}"
        time.sleep(0.1)
    raise AssertionError(f"{pattern!r} not in {path} after {timeout:g} s: {path.read_text(errors='replace')}")


def _fetch(url: str, proc: subprocess.Popen, timeout: float = 30) -> tuple[int, bytes]:
    """GET ``url``; the viewer says its URL once its socket is bound, a moment before it accepts: retry until then."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=30) as res:
                return res.status, res.read()
        except urllib.error.URLError as exc:
            if not isinstance(exc.reason, ConnectionRefusedError) or time.monotonic() > deadline:
                raise
            assert proc.poll() is None, f"the viewer ended with {proc.returncode}"
            time.sleep(0.1)


def test_view_serves_a_finished_run(installed: Installed) -> None:
    _a_run(installed, "e1")
    proc = installed.start("view", "e1", "--host", "127.0.0.1", "--port", "0", log="view.log")
    try:
        url = _wait_for(installed.work / "view.log", r"http://127\.0\.0\.1:\d+/", proc).group(0)
        status, page = _fetch(url, proc)
        assert status == 200 and "<title>auvfleet view</title>" in page.decode()
        status, script = _fetch(url + "static/view.js", proc)
        assert status == 200 and len(script) > 1000
    finally:
        _stop(proc)
    assert not pid_alive(proc.pid)


def test_compose_credentials_schema(installed: Installed) -> None:
    res = installed.auvfleet("compose", "example3", "-o", "compose.yaml")
    text = (installed.work / "compose.yaml").read_text()
    assert "world:" in text and "agent-5:" in text and "example3.toml" in text, text[:500]
    assert "warning" in res.stderr
    installed.auvfleet("credentials", "creds", "--scenario", "example3")
    manifest = json.loads((installed.work / "creds" / "security.json").read_text())
    assert manifest["scheme"] == "tls"
    schemas = json.loads(installed.auvfleet("schema").stdout)
    assert {"waypoint_frame", "step", "ack"} <= set(schemas)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_several_machines_on_loopback(installed: Installed) -> None:
    """The README's several-machines commands on one host: router, world, a group of agents, observe, merge-hosts."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    fleet = f"wheel{os.getpid()}"
    procs: list[subprocess.Popen] = []
    try:
        router = installed.start("router", "--listen", endpoint, log="router.log")
        procs.append(router)
        _wait_for(installed.work / "router.log", "router listening", router)
        observer = installed.start("observe", endpoint, "--fleet", fleet, "--timeout", "120", log="observe.log")
        procs.append(observer)
        world = installed.start("world", "example3", "--connect", endpoint, "--fleet", fleet, "--out", "hosts-world",
                                "--speed", "20", log="world.log")
        procs.append(world)
        group = installed.start("agents", "example3", "--ids", "1-5", "--connect", endpoint, "--fleet", fleet,
                                "--out", "hosts-h1", log="agents.log")
        procs.append(group)
        assert world.wait(timeout=300) == 0, (installed.work / "world.log").read_text(errors="replace")
        assert group.wait(timeout=120) == 0, (installed.work / "agents.log").read_text(errors="replace")
        assert observer.wait(timeout=60) == 0, (installed.work / "observe.log").read_text(errors="replace")
    finally:
        for p in reversed(procs):
            _stop(p)
    seen = (installed.work / "observe.log").read_text()
    assert f"observing fleet {fleet}" in seen and re.search(r"t = \d", seen), seen
    merged = installed.auvfleet("merge-hosts", "hosts-world", "hosts-h1")
    assert "outcome: complete" in merged.stdout
    rec = json.loads((installed.work / "hosts-world" / "summary.json").read_text())
    assert rec["outcome"] == "complete" and len(rec["agents"]) == 5
    assert not [p.pid for p in procs if pid_alive(p.pid)]


def test_a_current_field_from_the_wheel(installed: Installed) -> None:
    """The shipped field example flies from the wheel, and ``currents make/show`` write and read a CF file."""
    run = installed.auvfleet("run", "example3-gyre", "--transport", "inproc", "--out", "gyre", "--no-plots")
    assert "outcome: complete" in run.stdout, run.stdout
    rec = json.loads((installed.work / "gyre" / "summary.json").read_text())
    assert Path(rec["current_field"]["file"]).name == "gyre.nc", rec["current_field"]
    installed.auvfleet("currents", "make", "tidal", "--out", "tidal.nc")
    shown = installed.auvfleet("currents", "show", "tidal.nc", "--png", "tidal.png")
    assert "m/s" in shown.stdout and (installed.work / "tidal.png").stat().st_size > 1000, shown.stdout


def test_a_run_served_to_foxglove(installed: Installed) -> None:
    """``run --foxglove 0``: the Foxglove server says its address, serves the finished run until Ctrl-C, exit 0."""
    proc = installed.start("run", "example3", "--speed", "20", "--foxglove", "0", "--out", "fox", log="fox.log")
    try:
        _wait_for(installed.work / "fox.log", r"foxglove: the run is over", proc)
        assert "outcome: complete" in (installed.work / "fox.log").read_text()
        assert re.search(r"ws://127\.0\.0\.1:\d+", (installed.work / "fox.log").read_text())
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        _stop(proc)
    assert not pid_alive(proc.pid)
