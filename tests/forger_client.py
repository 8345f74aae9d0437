"""An outside Zenoh client that forges one message for a running plain-mode fleet (issue 24, rows 4-5).

Like tests/hostile_client.py it imports only zenoh and msgpack (none of auvfleet) and
connects to the fleet's router as any outside client can. It watches agent N's step key
(plain mode: anyone may read it) and forges, once:

* ``ack``: after "go" on stdin, as soon as agent N has answered a step, its process
  (``--pid``) is stopped; the world's next step for it gets a forged Ack, a dive at
  ``--u`` m/s for ``--dive-s`` of the agent's clock, put on the agent's ack key; 0.4 s
  later the agent resumes (SIGCONT) and its own Ack for that step leaves, late;
* ``step``: after "go", the next step the world sends agent N is copied with its number
  plus one and its fixes moved 100 m east, and put on the agent's step key.

It prints ``ready`` once subscribed and ``forged STEP`` once it has put its forgery.

    python tests/forger_client.py ENDPOINT FLEET --agent 2 --mode ack --u 60
"""

from __future__ import annotations

import argparse
import os
import queue
import signal
import sys
import threading
import time

import msgpack
import zenoh

try:  # (run as python -m tests.forger_client, or as a script beside it)
    from tests.hostile_client import _config
except ImportError:  # pragma: no cover
    from hostile_client import _config  # type: ignore[no-redef]


def main(endpoint: str, fleet: str, agent: int, mode: str, u: float, dive_s: float, pid: int | None) -> None:
    prefix = f"auv/{fleet}/agent/{agent}/"
    heard: queue.Queue = queue.Queue()
    with zenoh.open(_config(endpoint)) as session:
        sub = session.declare_subscriber(prefix + "*", lambda s: heard.put(
            (str(s.key_expr).rsplit("/", 1)[-1], msgpack.unpackb(bytes(s.payload.to_bytes()), raw=False))))
        print("ready", flush=True)
        go = threading.Event()
        threading.Thread(target=lambda: (sys.stdin.readline(), go.set()), daemon=True).start()
        go.wait()
        while not heard.empty():  # what came before "go" is not what we forge
            heard.get_nowait()
        while True:
            kind, msg = heard.get(timeout=60)
            if mode == "step" and kind == "step":
                number = msg["step"] + 1
                forged = dict(msg, step=number)
                forged["events"] = [dict(e, x=[e["x"][0] + 100.0, e["x"][1]]) if "x" in e else e for e in msg["events"]]
                session.put(prefix + "step", msgpack.packb(forged, use_bin_type=True))
                break
            if mode == "ack" and kind == "ack" and pid is not None:
                # the agent just answered: stop it before its next step, and answer that one for it
                os.kill(pid, signal.SIGSTOP)
                try:
                    deadline = time.monotonic() + 0.5  # (its lease is 1 s)
                    nxt = None
                    while nxt is None and time.monotonic() < deadline:
                        try:
                            k, m = heard.get(timeout=max(0.0, deadline - time.monotonic()))
                        except queue.Empty:
                            break
                        if k == "step" and m["step"] > msg["step"]:
                            nxt = m
                    if nxt is not None:
                        number = nxt["step"]
                        t = float(nxt["events"][0].get("t", 0.0))
                        forged = {"step": number, "agent": agent, "rejected": 0, "protocol": 1,
                                  "actions": [{"type": "dive", "u": [u, 0.0], "until": t + dive_s}]}
                        session.put(prefix + "ack", msgpack.packb(forged, use_bin_type=True))
                        time.sleep(0.4)  # the world applies it and goes on; then the agent's own leaves
                finally:
                    os.kill(pid, signal.SIGCONT)
                if nxt is not None:
                    break
        print(f"forged {number}", flush=True)
        sub.undeclare()


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("endpoint")
    ap.add_argument("fleet")
    ap.add_argument("--agent", type=int, default=2)
    ap.add_argument("--mode", choices=("ack", "step"), required=True)
    ap.add_argument("--u", type=float, default=60.0, help="the forged dive's speed (m/s)")
    ap.add_argument("--pid", type=int, help="ack: the agent's process, stopped for 0.4 s around the forgery")
    ap.add_argument("--dive-s", type=float, default=4.0, help="how long the forged dive lasts (s of the agent's clock)")
    args = ap.parse_args()
    main(args.endpoint, args.fleet, args.agent, args.mode, args.u, args.dive_s, args.pid)
