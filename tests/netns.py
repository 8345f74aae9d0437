"""A fleet over several "hosts" on one machine: Linux network namespaces joined by a bridge.

:class:`NetLab` builds a small network: a *shore* namespace (the world and its
router) and ``hosts`` host namespaces (a router and a group of agents each), every
one with an ``eth0`` joined by a veth pair to a bridge that lives in a namespace of
its own (so nothing is added to the machine's own namespace). Addresses are in
198.18.0.0/24 (RFC 2544's benchmarking range) and exist only inside those
namespaces: shore 198.18.0.1, host k 198.18.0.(10+k). ``tc netem`` on both ends of
each host's link gives it a one-way delay (jitter, loss, a rate) between that host
and everyone else; where the kernel lacks ``sch_netem`` a user-space relay in the
host's namespace (:func:`relay_main`, ``python -m tests.netns relay``) can hold
every byte of its router's link to the shore for a fixed delay instead (no loss,
no jitter). :meth:`NetLab.cut` takes a host's link down (a partition) and
:meth:`NetLab.heal` brings it back.

Every process is started with ``ip netns exec NS ...`` in a session of its own and
stopped by its process group; :meth:`NetLab.close` stops them, kills whatever
else still runs in the lab's namespaces (``ip netns pids``: only this lab's
processes can be there) and deletes the namespaces (their veths go with them).
:func:`sweep` does the same for any leftover lab whose name starts with a prefix.
Needs root, ``ip`` and ``tc`` (:func:`missing`, :func:`netem_missing` say what is
not there). This module is test plumbing; nothing in auvfleet imports it.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Sequence

__all__ = ["Link", "NetLab", "missing", "netem_missing", "relay_main", "sweep", "sweep_stale", "lab_namespaces"]

SUBNET = "198.18.0"
SHORE_ADDR = f"{SUBNET}.1"
ROUTER_PORT = 7447


def host_addr(k: int) -> str:
    """Host k's address (k = 1, 2, ...)."""
    return f"{SUBNET}.{10 + k}"


def _run(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    res = subprocess.run(list(args), capture_output=True, text=True, timeout=20)
    if check and res.returncode != 0:
        raise RuntimeError(f"{' '.join(args)}: exit {res.returncode}: {res.stderr.strip() or res.stdout.strip()}")
    return res


def missing() -> str | None:
    """Why a namespace lab cannot be built here (None: it can): not root, no ``ip``/``tc``, no netns."""
    if os.geteuid() != 0:
        return "network namespaces need root (this process runs as uid %d)" % os.geteuid()
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return f"the {tool!r} command (iproute2) is not installed"
    probe = f"auvprobe-{os.getpid()}"
    res = _run("ip", "netns", "add", probe, check=False)
    if res.returncode != 0:
        return f"cannot create a network namespace: ip netns add: {res.stderr.strip()}"
    try:
        res = _run("ip", "-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1", check=False)
        if res.returncode != 0:
            return f"cannot create a veth pair: {res.stderr.strip()}"
        res = _run("ip", "-n", probe, "link", "add", "b0", "type", "bridge", check=False)
        if res.returncode != 0:
            return f"cannot create a bridge: {res.stderr.strip()}"
    finally:
        _run("ip", "netns", "del", probe, check=False)
    return None


def netem_missing() -> str | None:
    """Why ``tc qdisc ... netem`` does not work here (None: it does), e.g. a kernel without sch_netem."""
    why = missing()
    if why:
        return why
    probe = f"auvprobe-{os.getpid()}"
    _run("ip", "netns", "add", probe)
    try:
        _run("ip", "-n", probe, "link", "set", "lo", "up")
        res = _run("ip", "netns", "exec", probe, "tc", "qdisc", "add", "dev", "lo", "root", "netem", "delay", "20ms",
                   check=False)
        if res.returncode != 0:
            return (f"tc netem does not work on this kernel ({os.uname().release}): "
                    f"'tc qdisc add dev lo root netem delay 20ms' said: {res.stderr.strip()} (no sch_netem)")
    finally:
        _run("ip", "netns", "del", probe, check=False)
    return None


def lab_namespaces(prefix: str) -> list[str]:
    """The namespaces whose name starts with ``prefix``."""
    res = _run("ip", "netns", "list", check=False)
    return [line.split()[0] for line in res.stdout.splitlines() if line.split() and line.split()[0].startswith(prefix)]


def _ns_pids(ns: str) -> list[int]:
    res = _run("ip", "netns", "pids", ns, check=False)
    return [int(p) for p in res.stdout.split() if p.isdigit()]


def _kill_ns_processes(ns: str, *, grace: float = 2.0) -> list[int]:
    """SIGTERM, then SIGKILL, every process in namespace ``ns``; returns the pids found."""
    found = _ns_pids(ns)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in _ns_pids(ns):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace
        while _ns_pids(ns) and time.monotonic() < deadline:
            time.sleep(0.05)
        if not _ns_pids(ns):
            break
    return found


def sweep(prefix: str) -> list[str]:
    """Delete every namespace named ``prefix...`` after killing what runs in it; returns their names."""
    names = lab_namespaces(prefix)
    for ns in names:
        _kill_ns_processes(ns)
        _run("ip", "netns", "del", ns, check=False)
    return names


def sweep_stale(kind: str = "auvt-") -> list[str]:
    """Sweep the labs named ``KIND<pid>-...`` whose creating process ``pid`` is gone (a run killed outright)."""
    stale = []
    for ns in lab_namespaces(kind):
        pid = ns[len(kind):].split("-", 1)[0]
        if pid.isdigit() and not os.path.exists(f"/proc/{pid}"):
            stale.append(ns)
    for ns in stale:
        _kill_ns_processes(ns)
        _run("ip", "netns", "del", ns, check=False)
    return stale


@dataclass(frozen=True)
class Link:
    """What ``tc netem`` does to each direction of a host's link (one-way figures)."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss_pct: float = 0.0
    rate: str | None = None  # e.g. "10mbit"

    @property
    def shaped(self) -> bool:
        return bool(self.delay_ms or self.jitter_ms or self.loss_pct or self.rate)

    def netem_args(self) -> list[str]:
        args = ["netem"]
        if self.delay_ms or self.jitter_ms:
            args += ["delay", f"{self.delay_ms:g}ms"] + ([f"{self.jitter_ms:g}ms"] if self.jitter_ms else [])
        if self.loss_pct:
            args += ["loss", f"{self.loss_pct:g}%"]
        if self.rate:
            args += ["rate", self.rate]
        return args


@dataclass
class _Proc:
    name: str
    ns: str
    popen: subprocess.Popen
    log: IO[bytes]


@dataclass
class NetLab:
    """A shore namespace and ``hosts`` host namespaces on one bridge; see the module docstring.

    Use as a context manager (or call :meth:`close`): it always tears everything down.
    ``relay_delay_ms``: delay each host router's link to the shore in user space
    (:func:`relay_main`), for kernels without netem.
    """

    prefix: str
    hosts: int = 3
    link: Link = field(default_factory=Link)
    relay_delay_ms: float | None = None  # None: no relay (0: a relay that adds no delay, to measure its cost)
    procs: list[_Proc] = field(default_factory=list)
    built: list[str] = field(default_factory=list)
    seen_pids: set[int] = field(default_factory=set)  # every pid started or found in the namespaces at close

    @property
    def bridge_ns(self) -> str:
        return f"{self.prefix}-net"

    @property
    def shore(self) -> str:
        return f"{self.prefix}-s"

    def host(self, k: int) -> str:
        return f"{self.prefix}-h{k}"

    @property
    def namespaces(self) -> list[str]:
        return [self.bridge_ns, self.shore] + [self.host(k) for k in range(1, self.hosts + 1)]

    # ------------------------------------------------------------------ build
    def __enter__(self) -> NetLab:
        try:
            self.build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def build(self) -> None:
        for ns in self.namespaces:
            _run("ip", "netns", "add", ns)
            self.built.append(ns)
            _run("ip", "-n", ns, "link", "set", "lo", "up")
        _run("ip", "-n", self.bridge_ns, "link", "add", "br0", "type", "bridge")
        _run("ip", "-n", self.bridge_ns, "link", "set", "br0", "up")
        ends = [(self.shore, "v-s", SHORE_ADDR)] + [(self.host(k), f"v-h{k}", host_addr(k))
                                                      for k in range(1, self.hosts + 1)]
        for ns, port, addr in ends:
            _run("ip", "link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", port, "netns", self.bridge_ns)
            _run("ip", "-n", self.bridge_ns, "link", "set", port, "master", "br0")
            _run("ip", "-n", self.bridge_ns, "link", "set", port, "up")
            _run("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
            _run("ip", "-n", ns, "link", "set", "eth0", "up")
        if self.link.shaped:
            for k in range(1, self.hosts + 1):  # both directions of host k's link
                _run("ip", "netns", "exec", self.host(k), "tc", "qdisc", "add", "dev", "eth0", "root",
                     *self.link.netem_args())
                _run("ip", "netns", "exec", self.bridge_ns, "tc", "qdisc", "add", "dev", f"v-h{k}", "root",
                     *self.link.netem_args())

    # ------------------------------------------------------------------ partitions
    def cut(self, k: int) -> None:
        """Partition host k: its link to the bridge goes down (nothing in or out)."""
        _run("ip", "-n", self.bridge_ns, "link", "set", f"v-h{k}", "down")

    def heal(self, k: int) -> None:
        """Bring host k's link back."""
        _run("ip", "-n", self.bridge_ns, "link", "set", f"v-h{k}", "up")

    # ------------------------------------------------------------------ processes
    def start(self, name: str, ns: str, argv: Sequence[str], *, log_dir: Path) -> subprocess.Popen:
        """Run ``argv`` inside namespace ``ns`` in a session of its own; output to ``log_dir/name.out``."""
        log_dir.mkdir(parents=True, exist_ok=True)
        log = open(log_dir / f"{name}.out", "ab")
        popen = subprocess.Popen(["ip", "netns", "exec", ns, *argv], stdout=log, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, start_new_session=True,
                                 env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.procs.append(_Proc(name, ns, popen, log))
        return popen

    def stop(self, popen: subprocess.Popen, *, grace: float = 3.0) -> int | None:
        """SIGTERM ``popen``'s process group, SIGKILL after ``grace``; returns its exit code."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            if popen.poll() is not None:
                break
            try:
                os.killpg(popen.pid, sig)
            except ProcessLookupError:
                break
            try:
                popen.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                continue
        try:  # what the group left (a forked agent) goes too
            os.killpg(popen.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        return popen.poll()

    def close(self) -> list[int]:
        """Stop every process, kill any other in the lab's namespaces, delete the namespaces.

        Returns the pids found still running in the namespaces after the lab's own
        processes were stopped (strays: none if every process was the lab's).
        """
        self.seen_pids.update(p.popen.pid for p in self.procs)
        for ns in self.built:
            self.seen_pids.update(_ns_pids(ns))
        for p in reversed(self.procs):
            self.stop(p.popen, grace=2.0)
            p.log.close()
        strays: list[int] = []
        for ns in self.built:
            strays += _kill_ns_processes(ns)
        for ns in reversed(self.built):
            _run("ip", "netns", "del", ns, check=False)
        self.built.clear()
        return strays

    # ------------------------------------------------------------------ the fleet's routers
    def router_endpoint(self, k: int | None = None) -> str:
        """The endpoint of the shore's router (k None) or host k's (reached inside its namespace)."""
        return f"tcp/{SHORE_ADDR}:{ROUTER_PORT}" if k is None else f"tcp/127.0.0.1:{ROUTER_PORT}"

    def start_routers(self, *, log_dir: Path) -> None:
        """The shore's router, and one per host, listening on its loopback, linked to the shore's."""
        cli = [sys.executable, "-m", "auvfleet.cli"]
        self.start("router-shore", self.shore, [*cli, "router", "--listen", self.router_endpoint()], log_dir=log_dir)
        for k in range(1, self.hosts + 1):
            upstream = self.router_endpoint()
            if self.relay_delay_ms is not None:
                relay_port = ROUTER_PORT + 1
                self.start(f"relay-h{k}", self.host(k), [
                    sys.executable, "-m", "tests.netns", "relay", "--listen", f"127.0.0.1:{relay_port}",
                    "--to", f"{SHORE_ADDR}:{ROUTER_PORT}", "--delay-ms", f"{self.relay_delay_ms:g}",
                ], log_dir=log_dir)
                upstream = f"tcp/127.0.0.1:{relay_port}"
            self.start(f"router-h{k}", self.host(k), [
                *cli, "router", "--listen", self.router_endpoint(k), "--connect", upstream,
            ], log_dir=log_dir)


# ---------------------------------------------------------------------- user-space delay
async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, delay_s: float) -> None:
    """Copy reader to writer, each chunk held ``delay_s`` after it arrived (order kept)."""
    queue: asyncio.Queue = asyncio.Queue()

    async def pump_in() -> None:
        while True:
            data = await reader.read(65536)
            await queue.put((time.monotonic() + delay_s, data))
            if not data:
                return

    async def pump_out() -> None:
        while True:
            due, data = await queue.get()
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            if not data:
                writer.close()
                return
            writer.write(data)
            await writer.drain()

    try:
        await asyncio.gather(pump_in(), pump_out())
    except (ConnectionError, OSError):
        writer.close()


async def _relay(listen: tuple[str, int], to: tuple[str, int], delay_s: float) -> None:
    async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection(*to)
        except OSError:
            writer.close()
            return
        for w in (writer, up_writer):  # as zenoh's own links: no Nagle wait on top of the delay
            w.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        await asyncio.gather(_pipe(reader, up_writer, delay_s), _pipe(up_reader, writer, delay_s),
                             return_exceptions=True)

    server = await asyncio.start_server(on_client, *listen)
    async with server:
        await server.serve_forever()


def relay_main(argv: Sequence[str] | None = None) -> None:
    """``python -m tests.netns relay --listen H:P --to H:P --delay-ms D``: a TCP relay adding D ms each way."""
    ap = argparse.ArgumentParser(prog="python -m tests.netns relay")
    ap.add_argument("--listen", required=True)
    ap.add_argument("--to", required=True)
    ap.add_argument("--delay-ms", type=float, required=True)
    args = ap.parse_args(argv)

    def hostport(text: str) -> tuple[str, int]:
        host, port = text.rsplit(":", 1)
        return host, int(port)

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        asyncio.run(_relay(hostport(args.listen), hostport(args.to), args.delay_ms / 1000.0))
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "relay":
        relay_main(sys.argv[2:])
    else:
        sys.exit("usage: python -m tests.netns relay --listen H:P --to H:P --delay-ms D")
