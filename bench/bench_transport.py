"""Round-trip time of a small payload between two processes over Zenoh.

Two topologies, as ``auvfleet run --router`` has them:

* ``--router ping`` (the default, as the launcher runs a fleet): the pinging
  process's own session is the router, like the world's, and the pong process is
  its client: ping -> pong -> ping, one link each way;
* ``--router separate``: a router hosted in this process with
  :func:`protocol.router.open_router` and two client processes, ping -> router
  -> pong -> router -> ping (the launcher-hosted router, or docker-compose).

With ``--secure tls`` or ``--secure usrpwd`` every session has the profile of
``auvfleet run --secure`` (credentials made for the benchmark: ping is the
``world``, pong ``agent-1``, the separate router ``router``), and the router
enforces the fleet's access-control list: the keys are a fleet's step, ack and
liveliness keys, so each message is checked as a mission's are.

Ping and pong are subprocesses of this same script (``--role ping`` / ``--role
pong``), each a :class:`protocol.transport.Bus`, so the figure includes the
Inbox's callback thread and queue hop on both sides.

Run from the repository root::

    .venv/bin/python -m bench.bench_transport            # 1000 round trips, 64 B
    .venv/bin/python -m bench.bench_transport -n 5000 --size 256
    .venv/bin/python -m bench.bench_transport --secure tls
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

from auvfleet.protocol import keys
from auvfleet.protocol.security import ROUTER, WORLD, Security, agent_identity
from auvfleet.protocol.router import open_router
from auvfleet.protocol.transport import Bus
from auvfleet.protocol.zenoh_config import free_loopback_port, loopback_endpoint, make_config

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
FLEET = "bench"
# a fleet's keys, so that a secure router's access-control list applies as in a mission
PING_KEY, PONG_KEY, READY_KEY = keys.step_key(FLEET, 1), keys.ack_key(FLEET, 1), keys.agent_token(FLEET, 1)
SECURITY = (None, "tls", "usrpwd")
STOP = b""  # an empty ping tells the pong process to leave


def _profile(creds: str | None, identity: str, *, hub: bool = False) -> Security | None:
    return Security.load(creds, identity, hub=hub) if creds else None


def _pong(endpoint: str, creds: str | None = None) -> None:
    with Bus(make_config(mode="client", connect=[endpoint], security=_profile(creds, agent_identity(1)))) as bus:
        bus.subscribe(PING_KEY, "ping")
        bus.declare_token(READY_KEY)  # after subscribing: the pinger's handshake
        while (item := bus.inbox.get(timeout=10.0)) is not None and item.payload != STOP:
            bus.publish(PONG_KEY, item.payload)


def _ping(endpoint: str, *, round_trips: int, warmup: int, size: int, router: bool = False,
          creds: str | None = None) -> None:
    samples_ns: list[int] = []
    security = _profile(creds, WORLD, hub=router)
    config = (make_config(mode="router", listen=[endpoint], security=security) if router
              else make_config(mode="client", connect=[endpoint], security=security))
    with Bus(config) as bus:
        bus.subscribe(PONG_KEY, "pong")
        bus.watch_liveliness(READY_KEY, "ready")
        ready = bus.inbox.get(timeout=10.0)
        if ready is None or ready.kind != "put":
            sys.exit("pong process never became ready")
        filler = bytes(max(size - 8, 0))
        for seq in range(warmup + round_trips):
            payload = seq.to_bytes(8, "big") + filler
            start = time.perf_counter_ns()
            bus.publish(PING_KEY, payload)
            reply = bus.inbox.get(timeout=2.0)
            stop = time.perf_counter_ns()
            if reply is None or reply.payload != payload:
                sys.exit(f"round trip {seq}: no or wrong reply {reply!r}")
            if seq >= warmup:
                samples_ns.append(stop - start)
        bus.publish(PING_KEY, STOP)
    print(json.dumps(samples_ns), flush=True)


def _percentile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank percentile of an ascending list (q in [0, 100])."""
    rank = max(1, min(len(sorted_values), round(q / 100.0 * len(sorted_values) + 0.5)))
    return sorted_values[rank - 1]


def main(*, round_trips: int = 1000, warmup: int = 100, size: int = 64, router: str = "ping",
         security: str | None = None) -> dict[str, float]:
    """Run the benchmark and return its figures in microseconds.

    Parameters
    ----------
    round_trips : int
        Timed round trips.
    warmup : int
        Untimed round trips first (route caches, first-message costs).
    size : int
        Payload bytes (at least 8: a sequence number leads it).
    router : {"ping", "separate"}
        The ping process is the router, or a router of its own sits between them.
    security : {None, "tls", "usrpwd"}
        Plain tcp, or the profile of ``auvfleet run --secure`` (module docstring).

    Returns
    -------
    dict
        ``median_us``, ``p99_us``, ``mean_us``, ``min_us``, ``max_us``, ``n``.
    """
    if size < 8 or round_trips < 1 or warmup < 0:
        raise ValueError(f"need size >= 8, round_trips >= 1, warmup >= 0; got {size}, {round_trips}, {warmup}")
    if router not in ("ping", "separate"):
        raise ValueError(f"router must be 'ping' or 'separate', got {router!r}")
    if security not in SECURITY:
        raise ValueError(f"security must be one of {SECURITY}, got {security!r}")
    endpoint = loopback_endpoint(free_loopback_port(), protocol="tls" if security == "tls" else "tcp")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    script = ["-m", "bench.bench_transport"]
    with ExitStack() as stack:
        creds: list[str] = []
        if security is not None:
            from auvfleet.credentials import make_credentials

            tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="bench_transport_"))
            make_credentials(Path(tmp) / "c", scheme=security, fleet=FLEET, agent_ids=[1])
            creds = ["--secure-dir", str(Path(tmp) / "c")]
        if router == "separate":
            stack.enter_context(open_router([endpoint], security=_profile(creds[1] if creds else None, ROUTER, hub=True)))
        ping = subprocess.Popen(
            [sys.executable, *script, "--role", "ping", "--endpoint", endpoint,
             "-n", str(round_trips), "--warmup", str(warmup), "--size", str(size), "--router", router, *creds],
            env=env, cwd=ROOT, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        pong = subprocess.Popen([sys.executable, *script, "--role", "pong", "--endpoint", endpoint, *creds],
                                env=env, cwd=ROOT)
        try:
            out, _ = ping.communicate(timeout=60 + round_trips * 0.01)
            pong.wait(timeout=10)
        finally:
            for proc in (ping, pong):
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    if ping.returncode != 0:
        raise RuntimeError(f"ping process failed with exit code {ping.returncode}")
    values = sorted(ns / 1000.0 for ns in json.loads(out))
    return {
        "n": float(len(values)),
        "median_us": statistics.median(values),
        "p99_us": _percentile(values, 99.0),
        "mean_us": statistics.fmean(values),
        "min_us": values[0],
        "max_us": values[-1],
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--role", choices=["bench", "ping", "pong"], default="bench")
    parser.add_argument("--endpoint", help="router endpoint (ping/pong roles)")
    parser.add_argument("-n", "--round-trips", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--size", type=int, default=64, help="payload bytes")
    parser.add_argument("--router", choices=["ping", "separate"], default="ping",
                        help="the ping process is the router (as the world is), or a separate router")
    parser.add_argument("--secure", choices=["tls", "usrpwd"], default=None, help="auvfleet run --secure's profile")
    parser.add_argument("--secure-dir", default=None, help=argparse.SUPPRESS)  # (ping/pong roles)
    args = parser.parse_args()
    if args.role == "pong":
        _pong(args.endpoint, args.secure_dir)
    elif args.role == "ping":
        _ping(args.endpoint, round_trips=args.round_trips, warmup=args.warmup, size=args.size,
              router=args.router == "ping", creds=args.secure_dir)
    else:
        figures = main(round_trips=args.round_trips, warmup=args.warmup, size=args.size, router=args.router,
                       security=args.secure)
        path = "ping->pong->ping" if args.router == "ping" else "ping->router->pong->router->ping"
        print(
            f"round trip, {args.size}-byte payload, {path}, {args.secure or 'plain tcp'}, "
            f"{int(figures['n'])} samples (after {args.warmup} warm-up), {os.cpu_count()} CPUs:"
        )
        print(
            f"  median {figures['median_us']:.0f} us   p99 {figures['p99_us']:.0f} us   "
            f"mean {figures['mean_us']:.0f} us   min {figures['min_us']:.0f} us   max {figures['max_us']:.0f} us"
        )
