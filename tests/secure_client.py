"""An outside client of a secure fleet's router, with whatever identity a test gives it.

Each run is its own process with its own Zenoh session (the router's access control
judges links, so an identity must be its own session). It prints one JSON object.

``listen``: subscribe to key expressions and watch liveliness tokens for a while;
print every sample received (key, payload sha256) and every token seen::

    python tests/secure_client.py listen ENDPOINT --as observer --dir CREDS --sub 'auv/f/**' \
        --tokens 'auv/f/alive/**' --seconds 3

``attack``: declare tokens and put payloads (``KEY=TEXT``: the text's bytes) a few
times; print what it sent (key -> sha256 of each payload)::

    python tests/secure_client.py attack ENDPOINT --as agent-2 --dir CREDS --put 'auv/f/agent/3/ack=x'

``forge``: the attack of issue 13 on a running mission: with agent 2's identity,
follow agent 2's steps and forge the next one (a fake fix and a fake waypoint of
the leader, during a dive), and spray acks for agent 3 (a dive of u = (0, 60), four
times u_max) for every step number; print how many of each it sent.

Identities: ``--as NAME`` with ``--dir`` (NAME's own credentials), ``--as none``
(tls: the CA but no certificate; usrpwd: no login), ``--password`` (usrpwd: a wrong
password for NAME), ``--plain`` (no security at all: tcp, also to a tls port).
Without a session (refused at open) it prints ``{"opened": false, "error": ...}``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from auvfleet.protocol import keys  # noqa: E402
from auvfleet.protocol.codec import decode_step, encode  # noqa: E402
from auvfleet.protocol.messages import Ack, Dive, Fix, Rx, Step, WaypointFrame  # noqa: E402
from auvfleet.protocol.security import Security, read_manifest  # noqa: E402
from auvfleet.protocol.transport import Bus, BusOpenError  # noqa: E402
from auvfleet.protocol.zenoh_config import make_config  # noqa: E402


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def profile(args: argparse.Namespace) -> Security | None:
    if args.plain:
        return None
    scheme = read_manifest(Path(args.dir))["scheme"]
    if args.identity == "none":
        if scheme == "tls":
            return Security(scheme="tls", identity="none", ca=str(Path(args.dir) / "ca.pem"))
        return Security(scheme="usrpwd", identity="none")
    security = Security.load(args.dir, args.identity)
    if args.password is not None:
        security = replace(security, password=args.password)
    return security


def open_bus(args: argparse.Namespace) -> Bus | dict:
    endpoint = args.endpoint
    if args.plain:  # plain tcp, whatever the router speaks (e.g. to its tls port)
        endpoint = "tcp/" + endpoint.split("/", 1)[1]
    config = make_config(mode="client", connect=[endpoint], connect_timeout_ms=args.timeout_ms,
                         security=profile(args))
    try:
        return Bus(config).__enter__()
    except BusOpenError as exc:
        return {"opened": False, "error": str(exc)[:300]}


def listen(bus: Bus, args: argparse.Namespace) -> dict:
    for i, expr in enumerate(args.sub):
        bus.subscribe(expr, f"sub{i}")
    for expr in args.tokens:
        bus.watch_liveliness(expr, "token")
    print("ready", file=sys.stderr, flush=True)
    samples: list[list[str]] = []
    tokens: list[list[str]] = []
    deadline = time.monotonic() + args.seconds
    while (left := deadline - time.monotonic()) > 0:
        item = bus.inbox.get(timeout=min(left, 0.2))
        if item is None:
            continue
        if item.tag == "token":
            tokens.append([item.key, item.kind])
        else:
            samples.append([item.key, sha(item.payload)])
    return {"opened": True, "samples": samples, "tokens": tokens}


def attack(bus: Bus, args: argparse.Namespace) -> dict:
    sent: dict[str, list[str]] = {}
    for expr in args.declare:
        bus.declare_token(expr)
    time.sleep(args.settle)
    for _ in range(args.repeat):
        for spec in args.put:
            key, _, text = spec.partition("=")
            payload = text.encode()
            bus.publish(key, payload)
            sent.setdefault(key, []).append(sha(payload))
        time.sleep(0.05)
    time.sleep(args.settle)  # tokens held a while, so that a listener would see them
    return {"opened": True, "sent": sent}


def forge(bus: Bus, args: argparse.Namespace) -> dict:
    """Forged steps for agent 2 and forged acks for agent 3 until the mission ends (or ``--seconds``)."""
    fleet = args.fleet
    bus.subscribe(keys.step_key(fleet, 2), "step2", remote_only=True)  # agent 2 may read its own steps
    bus.watch_liveliness(keys.world_token(fleet), "world")
    forged_steps = forged_acks = 0
    deadline = time.monotonic() + args.seconds
    fake_wp = WaypointFrame(src=1, origin=1, basis=1, round=1, w=(5000.0, 5000.0), arrival=1e4)
    t_last = 0.0
    next_ack = time.monotonic()
    while time.monotonic() < deadline:
        item = bus.inbox.get(timeout=0.01)
        if item is not None and item.tag == "world" and item.kind == "delete":
            break
        if item is not None and item.tag == "step2":
            try:
                step = decode_step(item.payload)
            except ValueError:
                continue
            t_last = max([getattr(e, "t", t_last) for e in step.events] + [t_last])
            # the next step in sequence, before the world's: agent 2 takes it, and the world's
            # own next step then looks like a re-sent duplicate
            fake = Step(step=step.step + 1, agent=2, events=[
                Fix(t=t_last + 1.0, x=(4000.0, -4000.0)),
                Rx(t=t_last + 1.0, src=1, data=encode(replace_round(fake_wp, step.step + 1))),
            ])
            bus.publish(keys.step_key(fleet, 2), encode(fake))
            forged_steps += 1
        if time.monotonic() >= next_ack:
            next_ack = time.monotonic() + 0.02
            for k in range(0, args.max_step):
                ack = Ack(step=k, agent=3, actions=[Dive(u=(0.0, 60.0), until=1e4)])
                bus.publish(keys.ack_key(fleet, 3), encode(ack), block=False)
            forged_acks += args.max_step
    return {"opened": True, "forged_steps": forged_steps, "forged_acks": forged_acks}


def replace_round(frame: WaypointFrame, round_: int) -> WaypointFrame:
    return frame.model_copy(update={"round": max(1, round_)})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("command", choices=["listen", "attack", "forge"])
    ap.add_argument("endpoint")
    ap.add_argument("--as", dest="identity", default="observer")
    ap.add_argument("--dir", default=None)
    ap.add_argument("--password", default=None)
    ap.add_argument("--plain", action="store_true")
    ap.add_argument("--fleet", default=None)
    ap.add_argument("--sub", action="append", default=[])
    ap.add_argument("--tokens", action="append", default=[])
    ap.add_argument("--declare", action="append", default=[])
    ap.add_argument("--put", action="append", default=[])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--settle", type=float, default=0.5)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--max-step", type=int, default=120)
    ap.add_argument("--timeout-ms", type=int, default=3000)
    args = ap.parse_args()
    bus = open_bus(args)
    if isinstance(bus, dict):
        result = bus
    else:
        try:
            result = {"listen": listen, "attack": attack, "forge": forge}[args.command](bus, args)
        finally:
            bus.close()
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
