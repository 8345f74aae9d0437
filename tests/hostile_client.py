"""An outside Zenoh client that attacks a running fleet, the way an independent tester does.

It imports only zenoh and msgpack (none of auvfleet), connects to a fleet's router as
a plain client and sends every kind of bad input to every key of the fleet:

* random bytes, valid msgpack of the wrong shape, deep nesting, NaN and inf where
  numbers go, messages shaped like a Step or an Ack with step numbers that are not
  the ones expected and with unknown agent ids;
* payloads of 100 KB, 1 MB and 50 MB (the last is above Zenoh's own message limit
  of every auvfleet session, and is refused at the router's link);
* a flood of 1 KB messages with congestion control BLOCK, faster than an agent reads;
* liveliness tokens of unknown agents, of ``alive/agent/abc`` and a duplicate of a
  live agent's token (declared, then undeclared while the agent lives).

It prints one JSON object: ``sent``, how many payloads it put on each key (below the
fleet's prefix), so a test can check that every one was counted, and ``links_lost``, when
(s after its start) a transport of its session to the router closed. A put with BLOCK has
left the caller, not arrived: when the router falls silent for longer than the lease it
announced (1 s for an auvfleet router: a world a loaded machine did not run for that
long), Zenoh loses what was on the way, and ``sent`` is only an upper bound of what
reached the fleet (tests/test_hostile_input.py).

    python tests/hostile_client.py ENDPOINT FLEET --agents 1,2,3,4,5 [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import time

import msgpack
import zenoh

LARGE = (100_000, 1_000_000)  # refused by size where they arrive, and counted
HUGE = 50_000_000  # above every session's transport/link/rx/max_message_size: never reaches anyone


def _config(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    for key, value in {"mode": "client", "connect/endpoints": [endpoint], "scouting/multicast/enabled": False,
                       "scouting/gossip/enabled": False, "connect/timeout_ms": 5000}.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def _nested(depth: int) -> bytes:
    """``[[[...[1]...]]]`` `depth` arrays deep, written byte by byte (msgpack's packer stops at 511)."""
    return b"\x91" * depth + b"\x01"


def bad_payloads(rng: random.Random, agents: list[int]) -> list[bytes]:
    """Every shape of bad input (none of them a Step or Ack the receiver expects)."""
    a = agents[0]
    shapes = [
        lambda: rng.randbytes(rng.randint(0, 64)),
        lambda: b"",
        lambda: msgpack.packb(rng.randint(-(2**40), 2**40)),
        lambda: msgpack.packb([1, 2, 3]),
        lambda: msgpack.packb({"hello": "world"}),
        lambda: _nested(rng.choice([50, 500, 5000, 100_000])),
        lambda: msgpack.packb({"step": 10**9, "agent": a, "events": [{"type": "fix", "t": 1.0, "x": [0.0, 0.0]}]}),
        lambda: msgpack.packb({"step": -1, "agent": a, "events": []}),
        lambda: msgpack.packb({"step": 0, "agent": 10**6 + 7, "events": [{"type": "start", "t": 0.0, "x": [1, 2]}]}),
        lambda: msgpack.packb({"step": 10**9, "agent": a, "actions": [{"type": "dive", "u": [math.nan, 0.0], "until": 1.0}]}),
        lambda: msgpack.packb({"step": 10**9, "agent": a, "actions": [{"type": "dive", "u": [math.inf, 1e308], "until": math.inf}]}),
        lambda: msgpack.packb({"t": math.nan, "t_end": math.inf, "stops": -5, "live": "x"}),
        lambda: msgpack.packb({"t": 1.0, "t_end": 100.0, "stops": 3, "live": 5, "done": True}),  # a forged Progress
        lambda: msgpack.packb({"step": "0", "agent": str(a), "events": None}),
        lambda: rng.randbytes(200) + msgpack.packb({"step": 0}),
    ]
    return [shape() for shape in shapes for _ in range(4)]


def main(endpoint: str, fleet: str, agents: list[int], *, seed: int, flood: int) -> dict[str, object]:
    rng = random.Random(seed)
    prefix = f"auv/{fleet}/"
    sent: dict[str, int] = {}
    lost: list[float] = []  # when a transport to the router closed (its queued puts discarded with it)
    t0 = time.monotonic()
    session = None
    for _ in range(50):  # the router may refuse for a moment after it announced itself
        try:
            session = zenoh.open(_config(endpoint))
            break
        except zenoh.ZError:
            time.sleep(0.1)
    if session is None:
        raise SystemExit(f"could not connect to {endpoint}")
    session.info.declare_transport_events_listener(
        lambda event: lost.append(round(time.monotonic() - t0, 3)) if event.kind == zenoh.SampleKind.DELETE else None)
    try:
        # a client drops a put for which it knows no subscriber yet: wait until the world's
        # subscription to the fleet's keys has reached this session (else the first puts,
        # under load, never leave it and the count below is short)
        probe = session.declare_publisher(prefix + f"agent/{agents[0]}/step")
        deadline = time.monotonic() + 10
        while not probe.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        probe.undeclare()
        keys = [f"agent/{i}/{kind}" for i in [*agents, 99] for kind in ("step", "ack")]
        keys += ["world/progress", "alive/agent/2", "something/else", f"agent/{agents[0]}/ack/extra"]

        def put(rel: str, data: bytes, pub: zenoh.Publisher | None = None) -> None:
            # BLOCK: none is dropped on our own side (a put's default is DROP), so each one counted
            # here left this process; where it arrives, the router forwards it with DROP anyway
            if pub is not None:
                pub.put(data)
            else:
                session.put(prefix + rel, data, congestion_control=zenoh.CongestionControl.BLOCK)
            sent[rel] = sent.get(rel, 0) + 1

        # liveliness: unknown agents, a non-numeric id, and a duplicate of a live agent's token
        tokens = [session.liveliness().declare_token(prefix + f"alive/agent/{x}") for x in ("99", "abc", agents[-1])]
        for rel in keys:
            for data in bad_payloads(rng, agents):
                put(rel, data)
            for size in LARGE:
                put(rel, os.urandom(size))
            time.sleep(0.02)
        for rel in (f"agent/{agents[1]}/step", "world/progress"):
            session.put(prefix + rel, b"\0" * HUGE)  # refused by Zenoh at the router: not counted, never delivered
        # a flood with congestion control BLOCK, faster than the agent reads
        flood_key = f"agent/{agents[1]}/step"
        pub = session.declare_publisher(prefix + flood_key, congestion_control=zenoh.CongestionControl.BLOCK)
        junk = os.urandom(1000)
        for _ in range(flood):
            put(flood_key, junk, pub)
        pub.undeclare()
        time.sleep(0.5)
        for token in tokens:
            token.undeclare()  # the duplicate going must not make the live agent look dead
        time.sleep(0.3)
    finally:
        session.close()
    return {"sent": sent, "links_lost": lost}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("endpoint")
    ap.add_argument("fleet")
    ap.add_argument("--agents", required=True, help="comma-separated agent ids of the fleet")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--flood", type=int, default=20_000, help="1 KB messages put with BLOCK on one step key")
    args = ap.parse_args()
    result = main(args.endpoint, args.fleet, [int(x) for x in args.agents.split(",")], seed=args.seed, flood=args.flood)
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
