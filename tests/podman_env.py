"""Real containers for the container tests: Podman set up as docs/containers.md says.

Everything specific to the test machines lives here, never in ``docker/Dockerfile`` or
the compose files:

- a ``containers.conf`` (runtime runc, cgroupfs, low default ulimits), used through
  ``CONTAINERS_CONF`` by every podman and podman-compose call of the tests;
- a stand-in ``docker.io/library/python:3.11-slim`` when no such image is present (no
  image registry is reachable here): Debian bookworm from ``debootstrap
  --variant=minbase --include=python3-venv``, a venv at /opt/python first on PATH (as
  the real image's pip, it installs system-wide), and the host's certificate authority
  as ``PIP_CERT``;
- the wheels the image needs, fetched once on the host with ``pip download`` (the
  host venv's versions, so the image computes with the same numpy and scipy as the
  in-process run it is compared with) and given to the build read-only with a pip.conf
  (``no-index``, ``find-links``) mounted only while ``docker/Dockerfile`` is built
  unchanged: the build needs no network;
- the project image, tagged ``localhost/auvfleet-test:<hash>`` where the hash covers
  every file the Dockerfile copies, the Dockerfile, the base image and the wheel set,
  so changed sources give a new image and unchanged ones reuse it.

The base image and the project image are kept on purpose between runs (a cache: about
1.5 minutes of debootstrap and build); the three newest project images are kept and
older ``auvfleet-test`` images removed. Every container, network and volume a test
starts carries a test-unique name and is removed by that test.

:func:`prepare` raises :class:`Unavailable` (the tests skip with its text) only when
podman cannot run containers here: no podman, runc or podman-compose, ``podman info``
failing, no root for debootstrap, or a trivial container that does not start. Any
other failure (a build, a download) is an error, never a skip.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCKERFILE = ROOT / "docker" / "Dockerfile"
#: image that docker/Dockerfile starts FROM
BASE_IMAGE = "docker.io/library/python:3.11-slim"
#: Debian imported from the debootstrap tree (the stand-in's only layer below it)
DEBIAN_IMAGE = "localhost/auvfleet-debian:bookworm"
#: repository of the project images the tests build (tag: hash of the sources)
TEST_REPO = "localhost/auvfleet-test"
KEEP_IMAGES = 3
CACHE = Path(os.environ.get("AUVFLEET_CONTAINER_CACHE", Path.home() / ".cache" / "auvfleet-containers"))
LAST_BUILD = CACHE / "last-build.json"
HOST_CA = Path("/etc/ssl/certs/ca-certificates.crt")

CONTAINERS_CONF = """\
# containers.conf for the auvfleet container tests (docs/containers.md): crun fails here
# ("cgroups in hybrid mode not supported"), runc needs cgroupfs (no systemd), and the
# sandbox cannot raise podman's default ulimits (no CAP_SYS_RESOURCE).
[containers]
default_ulimits = ["nofile=1024:1024", "nproc=4096:4096"]
[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
"""

STAND_IN = """\
# A stand-in for python:3.11-slim (no image registry reachable): Debian 12's python3 is 3.11.
FROM {debian}
COPY host-ca.crt /etc/ssl/certs/auvfleet-host-ca.crt
ENV LANG=C.UTF-8 \\
    PATH=/opt/python/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \\
    PIP_CERT=/etc/ssl/certs/auvfleet-host-ca.crt
RUN python3 -m venv /opt/python \\
 && ln -s /opt/python/bin/python /usr/local/bin/python \\
 && ln -s /opt/python/bin/pip /usr/local/bin/pip \\
 && python --version && pip --version
LABEL auvfleet.stand-in="debootstrap --variant=minbase bookworm + python3-venv"
"""

#: mounted at /etc/pip.conf while docker/Dockerfile builds: the wheels, no index
BUILD_PIP_CONF = "[global]\nno-index = true\nfind-links = /wheels\n"

#: directories dropped from the debootstrap tree before import (documentation, caches)
_TRIM = ("usr/share/doc", "usr/share/man", "usr/share/info", "usr/share/locale", "var/cache/apt", "var/lib/apt/lists")


class Unavailable(Exception):
    """Podman cannot run containers on this machine; the text says exactly why."""


class PodmanError(RuntimeError):
    """A podman (or podman-compose, debootstrap, pip) command failed: its command line and output."""


#: what preparing took, for the tests' report (conftest prints it) and the bench
TIMINGS: dict[str, Any] = {}


def podman_env() -> dict[str, str]:
    """The environment for podman and podman-compose: ours plus CONTAINERS_CONF."""
    return {**os.environ, "CONTAINERS_CONF": str(CACHE / "containers.conf")}


def compose_command() -> list[str]:
    """podman-compose: the one installed beside this interpreter, else on PATH."""
    here = Path(sys.executable).parent / "podman-compose"
    found = str(here) if here.is_file() else shutil.which("podman-compose")
    if found is None:
        raise Unavailable("podman-compose is not installed (pip install podman-compose)")
    return [found]


def run(args: list[str], *, timeout: float, check: bool = True, input: bytes | None = None,
        cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run one command with :func:`podman_env`; :class:`PodmanError` with its output if it fails."""
    try:
        proc = subprocess.run(args, env=podman_env(), capture_output=True, timeout=timeout, input=input, cwd=cwd)
    except subprocess.TimeoutExpired as exc:
        raise PodmanError(f"{' '.join(args)}: no answer after {timeout} s\n{_text(exc.stdout)}{_text(exc.stderr)}") from exc
    out = subprocess.CompletedProcess(args, proc.returncode, _text(proc.stdout), _text(proc.stderr))
    if check and proc.returncode != 0:
        raise PodmanError(f"{' '.join(args)}: exit {proc.returncode}\n{out.stdout[-3000:]}{out.stderr[-3000:]}")
    return out


def podman(*args: str, timeout: float = 60, check: bool = True) -> subprocess.CompletedProcess[str]:
    return run(["podman", *args], timeout=timeout, check=check)


def _text(data: bytes | str | None) -> str:
    if data is None:
        return ""
    return data if isinstance(data, str) else data.decode("utf-8", errors="replace")


def image_exists(ref: str) -> bool:
    return podman("image", "exists", ref, check=False).returncode == 0


def image_label(ref: str, label: str) -> str | None:
    out = podman("image", "inspect", "--format", "{{json .Labels}}", ref).stdout.strip()
    return (json.loads(out) or {}).get(label)


@contextlib.contextmanager
def _locked() -> Iterator[None]:
    """One preparer at a time on this machine (several worktrees share podman's store)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    with open(CACHE / "lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


# --------------------------------------------------------------------------- #
# The steps
# --------------------------------------------------------------------------- #


def check_podman() -> None:
    """:class:`Unavailable` unless podman, runc and podman-compose are here and podman answers."""
    for tool, how in (("podman", "apt-get install podman"), ("runc", "apt-get install runc")):
        if shutil.which(tool) is None:
            raise Unavailable(f"{tool} is not installed ({how}; .ci/run installs it)")
    compose_command()
    ensure_conf()
    info = podman("info", "--format", "{{.Host.OCIRuntime.Name}}", check=False, timeout=60)
    if info.returncode != 0:
        raise Unavailable(f"`podman info` fails here, so podman cannot run containers: {info.stderr.strip()[-500:]}")


def ensure_conf() -> Path:
    """Write the containers.conf of docs/containers.md into the cache unless it is there already."""
    path = CACHE / "containers.conf"
    CACHE.mkdir(parents=True, exist_ok=True)
    if not path.is_file() or path.read_text(encoding="utf-8") != CONTAINERS_CONF:
        path.write_text(CONTAINERS_CONF, encoding="utf-8")
    return path


def probe(image: str) -> None:
    """:class:`Unavailable` unless a trivial container of `image` starts (namespaces, cgroups, runtime)."""
    out = podman("run", "--rm", "--network", "none", image, "true", check=False, timeout=120)
    if out.returncode != 0:
        raise Unavailable(f"podman cannot start a container here (`podman run {image} true`: exit "
                          f"{out.returncode}): {out.stderr.strip()[-500:]}")


def ensure_base() -> None:
    """The stand-in python:3.11-slim, built once per machine unless an image of that name exists."""
    if image_exists(BASE_IMAGE):
        return
    if os.geteuid() != 0:
        raise Unavailable(f"no {BASE_IMAGE} image and debootstrap needs root to build the stand-in (uid {os.geteuid()})")
    if shutil.which("debootstrap") is None:
        raise Unavailable(f"no {BASE_IMAGE} image and debootstrap is not installed to build the stand-in "
                          "(apt-get install debootstrap; .ci/run installs it)")
    t0 = time.perf_counter()
    if not image_exists(DEBIAN_IMAGE):
        with tempfile.TemporaryDirectory(prefix="auvfleet-rootfs-") as tmp:
            rootfs = Path(tmp) / "rootfs"
            run(["debootstrap", "--variant=minbase", "--include=python3-venv", "bookworm", str(rootfs),
                 "http://deb.debian.org/debian"], timeout=900)
            for sub in _TRIM:
                shutil.rmtree(rootfs / sub, ignore_errors=True)
            TIMINGS["debootstrap_s"] = time.perf_counter() - t0
            tar = subprocess.run(["tar", "-C", str(rootfs), "-c", "."], capture_output=True, check=True).stdout
            run(["podman", "import", "-", DEBIAN_IMAGE], input=tar, timeout=300)
    probe(DEBIAN_IMAGE)
    with tempfile.TemporaryDirectory(prefix="auvfleet-stand-in-") as tmp:
        ctx = Path(tmp)
        (ctx / "Containerfile").write_text(STAND_IN.format(debian=DEBIAN_IMAGE), encoding="utf-8")
        shutil.copyfile(HOST_CA, ctx / "host-ca.crt")
        podman("build", "--network", "none", "--pull=never", "-t", BASE_IMAGE, str(ctx), timeout=600)
    TIMINGS["base_build_s"] = time.perf_counter() - t0


def _requirements() -> list[str]:
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return [*project["project"]["dependencies"], *project["build-system"]["requires"]]


def ensure_wheels() -> tuple[Path, str]:
    """The wheels the image installs, at the host venv's versions: (directory, key of the set).

    Kept per host venv (its ``pip freeze``) in ``CACHE/wheels-<key>``; the newest few kept."""
    freeze = run([sys.executable, "-m", "pip", "freeze", "--exclude-editable"], timeout=120).stdout
    reqs = _requirements()
    key = hashlib.sha256(json.dumps([reqs, freeze]).encode()).hexdigest()[:16]
    wheels = CACHE / f"wheels-{key}"
    stamp = wheels / ".complete"
    if stamp.is_file():
        return wheels, _set_key(wheels)
    t0 = time.perf_counter()
    shutil.rmtree(wheels, ignore_errors=True)
    wheels.mkdir(parents=True)
    constraints = wheels / ".constraints.txt"
    constraints.write_text(freeze, encoding="utf-8")
    run([sys.executable, "-m", "pip", "download", "-q", "--only-binary=:all:", "--python-version", "3.11",
         "-d", str(wheels), "-c", str(constraints), *reqs], timeout=600)
    older = sorted((d for d in CACHE.glob("wheels-*") if d != wheels), key=lambda d: d.stat().st_mtime)
    for old in older[: max(0, len(older) - (KEEP_IMAGES - 1))]:  # the sets of the kept images
        shutil.rmtree(old, ignore_errors=True)
    stamp.write_text(key)
    TIMINGS["wheels_s"] = time.perf_counter() - t0
    return wheels, _set_key(wheels)


def _set_key(wheels: Path) -> str:
    """What the image is made of: the wheel files' names (a venv with more packages, same set)."""
    return hashlib.sha256("\n".join(sorted(p.name for p in wheels.glob("*.whl"))).encode()).hexdigest()[:16]


def _copied_sources() -> list[Path]:
    """Every file the Dockerfile COPYs from the context (the sources the image is made of)."""
    files: list[Path] = []
    for line in DOCKERFILE.read_text(encoding="utf-8").splitlines():
        words = line.split()
        if not words or words[0].upper() != "COPY":
            continue
        for src in words[1:-1]:
            path = ROOT / src
            if path.is_dir():
                files += sorted(p for p in path.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                                and p.suffix != ".pyc")
            else:
                files.append(path)
    return files


def source_hash(base_id: str, wheel_key: str) -> str:
    h = hashlib.sha256()
    for path in [DOCKERFILE, *_copied_sources()]:
        h.update(path.relative_to(ROOT).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    h.update(base_id.encode() + wheel_key.encode())
    return h.hexdigest()[:16]


def ensure_project_image() -> str:
    """``localhost/auvfleet-test:<hash>`` built from docker/Dockerfile unchanged, or reused."""
    wheels, key = ensure_wheels()
    base_id = podman("image", "inspect", "--format", "{{.Id}}", BASE_IMAGE).stdout.strip()
    tag = f"{TEST_REPO}:{source_hash(base_id, key)}"
    if image_exists(tag):
        return tag
    t0 = time.perf_counter()
    conf = CACHE / "build-pip.conf"
    conf.write_text(BUILD_PIP_CONF, encoding="utf-8")
    podman("build", "--pull=never", "--network", "none", "-f", str(DOCKERFILE), "-t", tag,
           "-v", f"{wheels}:/wheels:ro", "-v", f"{conf}:/etc/pip.conf:ro",
           "--label", "auvfleet.test=1", str(ROOT), timeout=900)
    TIMINGS["project_build_s"] = time.perf_counter() - t0
    _prune()
    return tag


def _prune() -> None:
    """Remove all but the newest KEEP_IMAGES test images (one may be in use elsewhere: then it stays)."""
    out = podman("images", "--filter", "label=auvfleet.test=1", "--format", "{{.ID}} {{.CreatedAt}}").stdout
    rows = sorted((line.split(" ", 1) for line in out.splitlines() if line.strip()), key=lambda r: r[1], reverse=True)
    for image_id, _ in rows[KEEP_IMAGES:]:
        podman("rmi", image_id, check=False)


def image_size(ref: str) -> int:
    return int(podman("image", "inspect", "--format", "{{.Size}}", ref).stdout.strip())


class Fleet:
    """One compose project of the tests: `files` (the compose file first), its own name and volume.

    The second file points every service at the test's `image` and renames the runs
    volume (``<project>-runs``), so a user's ``auvfleet:latest`` and ``auvfleet-runs`` are
    never touched; `world_args` are appended to the world's command (``--speed``).
    """

    def __init__(self, compose_file: Path, image: str, *, world_args: tuple[str, ...] = ()) -> None:
        spec = yaml.safe_load(compose_file.read_text(encoding="utf-8"))
        self.project = f"auvfleet-test-{os.getpid()}-{secrets.token_hex(3)}"
        self.volume = f"{self.project}-runs"
        self.image = image
        self.services: list[str] = list(spec["services"])
        override: dict[str, Any] = {
            "services": {name: {"image": image} for name in self.services},
            "volumes": {"runs": {"name": self.volume}},
        }
        if world_args:
            override["services"]["world"]["command"] = [*spec["services"]["world"]["command"], *world_args]
        self.override = Path(tempfile.gettempdir()) / f"{self.project}.override.yaml"  # no paths in it
        self.override.write_text(yaml.safe_dump(override, sort_keys=False), encoding="utf-8")
        self.files = [compose_file, self.override]
        self.out_dir = spec["services"]["world"]["command"][spec["services"]["world"]["command"].index("--out") + 1]

    def compose(self, *args: str, timeout: float) -> subprocess.CompletedProcess[str]:
        argv = [*compose_command(), "-p", self.project]
        for f in self.files:
            argv += ["-f", str(f)]
        return run([*argv, *args], timeout=timeout, check=False, cwd=ROOT)

    def popen(self, *args: str, out: Path) -> subprocess.Popen[bytes]:
        argv = [*compose_command(), "-p", self.project]
        for f in self.files:
            argv += ["-f", str(f)]
        with open(out, "wb") as fh:
            return subprocess.Popen([*argv, *args], cwd=ROOT, env=podman_env(), stdin=subprocess.DEVNULL,
                                    stdout=fh, stderr=subprocess.STDOUT)

    def wait_mission_start(self, timeout: float = 120) -> None:
        """Until the world's log says the mission starts (read in the volume, on the host)."""
        deadline = time.monotonic() + timeout
        log = None
        while True:
            if log is None and podman("volume", "exists", self.volume, check=False).returncode == 0:
                log = self.volume_path() / Path(self.out_dir).relative_to("/runs") / "world.log"
            if log is not None and log.is_file() and "mission starts" in log.read_text(errors="replace"):
                return
            assert time.monotonic() < deadline, (f"the mission did not start in {timeout} s\n{self.logs()}\n"
                                                 f"{self.state('world')}")
            time.sleep(0.1)

    def state(self, service: str) -> str:
        """What podman says of a service's container: its state, what it wrote to its stdout and stderr, its
        processes (a container whose log file stays empty: did it start, exit, or hang, and where)."""
        name = self.container(service)
        out = [f"--- {service}: podman's view of {name}"]
        got = podman("inspect", "--format", "{{json .State}}", name, check=False, timeout=30)
        out.append(f"state: {(got.stdout or got.stderr).strip()[:1500]}")
        try:
            pid = int(json.loads(got.stdout)["Pid"])
        except (ValueError, KeyError, TypeError):
            pid = 0
        got = podman("logs", "--tail", "60", name, check=False, timeout=30)
        out.append(f"its output:\n{(got.stdout + got.stderr)[-3000:]}")
        got = podman("top", name, "pid", "state", "time", "args", check=False, timeout=30)  # (podman's own: no ps in it)
        out.append(f"its processes:\n{(got.stdout or got.stderr)[-1500:]}")
        if pid > 0:  # (on the host: its init's children, each thread's name, state and the kernel call it waits in)
            from .conftest import threads_of

            try:
                children = [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
            except (OSError, ValueError):
                children = []
            for child in children or [pid]:
                out.append(f"threads of host pid {child}: {threads_of(child)}")
        return "\n".join(out)

    def container(self, service: str) -> str:
        return f"{self.project}_{service}_1"

    def inspect(self, service: str) -> dict[str, Any]:
        return json.loads(podman("inspect", self.container(service)).stdout)[0]

    def exit_code(self, service: str) -> int:
        return int(self.inspect(service)["State"]["ExitCode"])

    def volume_path(self) -> Path:
        return Path(podman("volume", "inspect", "--format", "{{.Mountpoint}}", self.volume).stdout.strip())

    def copy_record(self, dest: Path) -> dict[str, Any]:
        """``podman cp`` the run directory out of the world container; the parsed summary.json."""
        podman("cp", f"{self.container('world')}:{self.out_dir}", str(dest), timeout=60)
        return json.loads((dest / "summary.json").read_text(encoding="utf-8"))

    def leftovers(self) -> list[str]:
        label = f"label=io.podman.compose.project={self.project}"
        left = [f"container {n}" for n in podman("ps", "-a", "--filter", label, "--format", "{{.Names}}").stdout.split()]
        left += [f"network {n}" for n in podman("network", "ls", "--format", "{{.Name}}").stdout.split()
                 if n.startswith(self.project)]
        left += [f"volume {n}" for n in podman("volume", "ls", "--format", "{{.Name}}").stdout.split()
                 if n.startswith(self.project)]
        return left

    def down(self) -> list[str]:
        """``down -v``; what it left of the project (then removed by force, and reported).

        podman-compose removes containers without their anonymous volumes (``podman rm``,
        not ``rm -v``): the router, which mounts nothing at the image's ``VOLUME /runs``,
        leaves one. Those, and only those, are removed here and not counted as left.
        """
        label = f"label=io.podman.compose.project={self.project}"
        names = podman("ps", "-a", "--filter", label, "--format", "{{.Names}}").stdout.split()
        anonymous = set()
        for name in names:
            for mount in json.loads(podman("inspect", name).stdout)[0]["Mounts"]:
                if mount["Type"] == "volume" and mount["Name"] != self.volume:
                    anonymous.add(mount["Name"])
        self.compose("down", "-v", "-t", "5", timeout=120)
        left = self.leftovers()
        for thing in left:
            kind, name = thing.split(" ", 1)
            podman(*({"container": ["rm", "-f", "-v"], "network": ["network", "rm", "-f"],
                      "volume": ["volume", "rm", "-f"]}[kind]), name, check=False)
        for name in anonymous:
            podman("volume", "rm", "-f", name, check=False)
        still = [f"volume {n}" for n in anonymous if podman("volume", "exists", n, check=False).returncode == 0]
        self.override.unlink(missing_ok=True)
        return left + still

    def logs(self) -> str:
        path = self.volume_path() if podman("volume", "exists", self.volume, check=False).returncode == 0 else None
        parts = []
        for service in self.services:
            if service == "router":
                continue
            name = "world.log" if service == "world" else f"{service}.log"
            text = ""
            if path is not None:
                log = path / Path(self.out_dir).relative_to("/runs") / name
                text = log.read_text(errors="replace")[-1500:] if log.is_file() else "<no log>"
            parts.append(f"--- {service}\n{text}")
        return "\n".join(parts)


@dataclass
class Prepared:
    """What the container tests run: the project image, and what preparing it took."""

    image: str
    timings: dict[str, Any] = field(default_factory=dict)


def prepare() -> Prepared:
    """Everything the container tests need, made or reused (see the module docstring)."""
    check_podman()
    t0 = time.perf_counter()
    with _locked():
        with ThreadPoolExecutor(max_workers=1) as pool:
            wheels = pool.submit(ensure_wheels)  # on the host's network while debootstrap runs
            ensure_base()
            probe(BASE_IMAGE)  # also when the base was there already
            wheels.result()
        image = ensure_project_image()
        built = any(k in TIMINGS for k in ("base_build_s", "wheels_s", "project_build_s"))
        TIMINGS["prepare_s"] = time.perf_counter() - t0
        TIMINGS["image"] = image
        TIMINGS["image_mb"] = image_size(image) / 1e6
        TIMINGS["base_mb"] = image_size(BASE_IMAGE) / 1e6
        if built:  # for the report of a later process that only reuses (.ci/run prepares beside pytest)
            LAST_BUILD.write_text(json.dumps({"at": time.strftime("%Y-%m-%d %H:%M:%S"), **TIMINGS}), encoding="utf-8")
    return Prepared(image=image, timings=dict(TIMINGS))


def last_build() -> dict[str, Any] | None:
    """What the last preparation that built something on this machine took (None if unknown)."""
    try:
        return json.loads(LAST_BUILD.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def main() -> int:
    """``python -m tests.podman_env``: prepare ahead of the tests (.ci/run does, beside the suite).

    Prints what it made or reused and its timings; exit 0, or 0 with the reason where
    podman cannot run containers (the tests then skip with the same reason), 1 on an error.
    """
    try:
        prepared = prepare()
    except Unavailable as exc:
        print(f"podman_env: real containers cannot run here: {exc}")
        return 0
    except (PodmanError, OSError, subprocess.SubprocessError) as exc:
        print(f"podman_env: preparing failed: {exc}")
        return 1
    print("podman_env: ready: " + ", ".join(f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}"
                                             for k, v in prepared.timings.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
