"""An auvfleet agent written from docs/protocol.md alone: zenoh, msgpack and the standard library.

It imports no auvfleet module (a test checks it). It implements what the thesis's
examples 1 and 3 need, and refuses scenarios that need more (docs/protocol.md, "A minimal
agent"):

* a leader alone in its fleet (example 1): plans W_{k+1} with h1 (eq. 2.27) or h2
  (eq. 2.34), then the final approach (eq. 2.44), and records its disturbance estimate
  (eqs. 4.3, 4.6, 4.7);
* a follower under flooding (example 3, ``dissemination = "broadcast"``, reports
  flooded): takes W^j = w + c_Lj - c_L,basis from the waypoint frame (eq. 3.14),
  repeats it once, floods its reports towards the leader down the hop gradient, and,
  lost for a round, navigates alone with the law.

``--no-optional`` leaves out the optional actions (Listen, and so gathering):
docs/protocol.md says what that changes in the record.

    python tests/doc_agent.py SCENARIO --id 3 --fleet FLEET --connect tcp/127.0.0.1:PORT
"""

from __future__ import annotations

import argparse
import math
import os
import queue
import struct
import sys
import time
import tomllib

import msgpack
import zenoh

PROTOCOL_VERSION = 1
MIN_DIVE = 1e-6  # a waypoint due sooner than this is stale (s)
FLOOR_RTOL = 1e-9  # tolerance on the floor of N = (t_target - t0) / t_eps
ROW = struct.Struct("<IIddd")  # one packed report: origin, round, w_bar x, w_bar y, dt


class Unsupported(ValueError):
    """The scenario needs a part of the protocol this agent does not implement."""


# ------------------------------------------------------------------ what the agent knows
class Config:
    """What agent ``me`` derives from the scenario file (docs/protocol.md, "What an agent knows")."""

    def __init__(self, path: str, me: int, *, strategy: str | None, dissemination: str | None) -> None:
        with open(path, "rb") as f:
            scn = tomllib.load(f)
        m = scn["mission"]
        self.me = me
        self.t0 = float(m.get("t0", 0.0))
        self.t_target = float(m["t_target"])
        self.epsilon, self.gamma, self.u_max = float(m["epsilon"]), float(m["gamma"]), float(m["u_max"])
        start, target = m.get("start", [0.0, 0.0]), m["target"]
        self.strategy = strategy or scn.get("strategy", "h1")
        self.dissemination = dissemination or scn.get("dissemination", "broadcast")
        comms = scn.get("comms", {})
        self.listen_window = float(comms.get("listen_window", 2.0))
        self.report_history = int(comms.get("report_history", 4))
        self.on_lost = comms.get("on_lost", "continue")
        self.range = float(scn.get("radio", {}).get("range", math.inf))
        agents = scn["agents"]
        self.ids = sorted(a["id"] for a in agents)
        self.leader = next((a["id"] for a in agents if a.get("role") == "leader"), agents[0]["id"])
        spec = {a["id"]: a for a in agents}
        self.offsets = {}
        for a in agents:
            if a["id"] == self.leader:
                self.offsets[a["id"]] = (0.0, 0.0)
            elif "offset" in a:
                self.offsets[a["id"]] = (float(a["offset"][0]), float(a["offset"][1]))
            else:
                self.offsets[a["id"]] = (a["start"][0] - start[0], a["start"][1] - start[1])
        c = self.offsets[me]
        self.x_target = (target[0] + c[0], target[1] + c[1])
        self.on_lost = spec[me].get("on_lost", self.on_lost)
        # what this agent does not implement (docs/protocol.md lists them)
        if "leadership" in scn:
            raise Unsupported("leadership succession ([leadership])")
        if scn.get("estimation", {}).get("adaptive", False):
            raise Unsupported("adaptive gamma (estimation.adaptive)")
        if float(comms.get("hold", 0.0)) > 0:
            raise Unsupported("comms.hold > 0")
        flooded = comms.get("report_routing", "auto") in ("auto", "flood")
        if len(self.ids) > 1 and (self.dissemination != "broadcast" or not flooded):
            raise Unsupported(f"dissemination {self.dissemination!r} (only broadcast, reports flooded)")
        if len(self.ids) > 1 and me == self.leader:
            raise Unsupported("the leader of a fleet (only a leader alone, or a follower)")
        # the schedule: t_eps = eps / gamma, N stops, the final approach t_f
        horizon = self.t_target - self.t0
        self.t_eps = self.epsilon / self.gamma
        self.n = int(math.floor(horizon / self.t_eps * (1 + FLOOR_RTOL)))
        t_f = horizon - self.n * self.t_eps
        self.t_f = 0.0 if abs(t_f) <= FLOOR_RTOL * horizon else max(t_f, 0.0)
        self.last_stop = self.n + (1 if self.t_f > 0 else 0)
        self.t_n = self.t0 + self.n * self.t_eps
        self.x_0 = (start[0] + c[0], start[1] + c[1])
        # hop depths from the leader in the nominal graph (links no longer than the range)
        pos = self.offsets
        near = {i: [j for j in self.ids if j != i and math.hypot(pos[i][0] - pos[j][0], pos[i][1] - pos[j][1]) <= self.range]
                for i in self.ids}
        self.depth = {i: len(self.ids) for i in self.ids}
        level, frontier = 0, [self.leader]
        while frontier:
            for i in frontier:
                self.depth[i] = level
            frontier = sorted({j for i in frontier for j in near[i] if self.depth[j] == len(self.ids) and j not in frontier})
            level += 1
        # whose reports to wait for: the neighbours one hop deeper, those that stay in range first
        deeper = [j for j in near[me] if self.depth[j] == self.depth[me] + 1]
        sure = [j for j in deeper
                if math.hypot(pos[me][0] - pos[j][0], pos[me][1] - pos[j][1]) + 2 * self.epsilon <= self.range]
        self.report_children = sorted(sure or deeper) if len(self.ids) > 1 else []
        reachable = [d for d in self.depth.values() if d < len(self.ids)]
        self.report_patience = max(reachable, default=0) - self.depth[me] if self.depth[me] < len(self.ids) else 0

    def time(self, i: int) -> float:
        return self.t0 + i * self.t_eps if i <= self.n else self.t_target


# ------------------------------------------------------------------ the agent
class Agent:
    """One AUV's onboard software: a step in, its one ack out."""

    def __init__(self, cfg: Config, *, optional: bool = True) -> None:
        self.cfg, self.optional = cfg, optional
        self.protocol = PROTOCOL_VERSION  # stated in the answer to step 0
        self.is_leader = cfg.me == cfg.leader
        self.mode = "init"
        self.rejected = 0
        self.last_step: int | None = None
        self.last_ack: bytes | None = None
        self.shutdown: str | None = None
        self.k, self.t, self.t_fix = 0, 0.0, 0.0
        self.x = self.aimed = None
        self.drift = (0.0, 0.0)
        self.u_last = self.u_req = self.dive_from = None
        self.clipped = False
        self.dive_dt = 0.0
        self.dive_final = False
        self.alone = self.lost_here = self.rejoined_here = False
        self.alone_last_leg = False
        self.k_base = 0  # stops skipped (a clock running late)
        self.my_reports: list[tuple] = []  # (origin, round, wx, wy, dt), the last report_history
        # the leader's estimate (eqs. 4.6, 4.7)
        self.n, self.mu, self.sigma = 0, [0.0, 0.0], [[0.0, 0.0], [0.0, 0.0]]
        self.est_changed = False
        # the follower's report relay
        self.receipt = (1, [])  # (first round, bitmaps): the leader's last receipt
        self.relayed: set[int] = set()
        self.outbox: list[tuple] = []
        self.outbox_keys: set[int] = set()
        self.awaiting: set[int] = set()
        self.flushed = True
        self.flush_pending = False
        self.listening: tuple | None = None  # (waypoints, reports) told to the radio

    # ---- steps
    def on_step(self, data: bytes) -> bytes | None:
        try:
            step = msgpack.unpackb(data, raw=False)
            n, agent, events = step["step"], step["agent"], step["events"]
            assert isinstance(n, int) and isinstance(events, list) and events
        except Exception as exc:  # anything malformed: refused and counted, no answer
            return self.reject(f"step: {exc!r}")
        if agent != self.cfg.me:
            return self.reject(f"step for agent {agent}")
        if n == self.last_step:
            return self.last_ack  # a re-send: the same answer again
        expected = 0 if self.last_step is None else self.last_step + 1
        if n != expected:
            return self.reject(f"step {n} out of sequence (expected {expected})")
        actions: list[dict] = []
        for ev in events:
            handler = TRANSITIONS.get((self.mode, ev.get("type")))
            if handler is None:
                self.reject(f"illegal event {ev.get('type')!r} in mode {self.mode}")
                continue
            self.t = ev.get("t", self.t)
            actions += handler(self, ev)
        if not self.is_leader:
            actions += self.end_of_step()
        if self.est_changed:
            actions.append(self.estimate_record())
            self.est_changed = False
        if self.optional:
            actions += self.listen_update()
        ack = {"step": n, "agent": self.cfg.me, "actions": actions, "pid": os.getpid(), "rejected": self.rejected}
        if n == 0:
            ack["protocol"] = self.protocol
        self.last_step, self.last_ack = n, msgpack.packb(ack, use_bin_type=True)
        return self.last_ack

    on_step_bytes = on_step  # (the name auvfleet's in-process engine calls)

    @property
    def log(self) -> list[str]:
        return []

    def reject(self, why: str) -> None:
        self.rejected += 1
        print(f"rejected: {why}", file=sys.stderr)
        return None

    def listen_update(self) -> list[dict]:
        want = (not self.is_leader and self.mode == "listening", self.mode != "stopped")
        if want == self.listening:
            return []
        old = self.listening or (None, None)
        listen: dict = {"type": "listen"}
        if want[0] != old[0]:
            listen["waypoints"] = want[0]
        if want[1] != old[1]:
            listen["reports"] = want[1]
        if self.listening is None and not self.is_leader:
            listen["report_srcs"] = [j for j in self.cfg.ids if self.cfg.depth[j] > self.cfg.depth[self.cfg.me]]
            if self.cfg.report_children:
                listen["gather"] = list(self.cfg.report_children)
        self.listening = want
        return [listen]

    # ---- events
    def on_start(self, ev: dict) -> list:
        if ev.get("protocol", PROTOCOL_VERSION) != PROTOCOL_VERSION:
            print(f"the world speaks protocol {ev['protocol']}, this agent {PROTOCOL_VERSION}", file=sys.stderr)
        self.k, self.x, self.t_fix = 0, tuple(ev["x"]), ev["t"]
        self.aimed, self.drift = self.x, (0.0, 0.0)
        return self.at_stop()

    def on_fix(self, ev: dict) -> list:
        self.k += 1
        self.x, self.t_fix = tuple(ev["x"]), ev["t"]
        x, w, dt = self.x, self.aimed, self.dive_dt
        self.drift = (x[0] - w[0], x[1] - w[1])  # delta_k = x_k - W_k
        # w_bar_k = (x_k - (x_{k-1} + u dt)) / dt (eq. 4.3)
        w_bar = ((x[0] - (self.dive_from[0] + self.u_last[0] * dt)) / dt,
                 (x[1] - (self.dive_from[1] + self.u_last[1] * dt)) / dt)
        mine = (self.cfg.me, self.k, w_bar[0], w_bar[1], dt)
        self.my_reports = (self.my_reports + [mine])[-self.cfg.report_history:]
        self.lost_here = self.rejoined_here = False
        actions: list = []
        if self.is_leader:
            self.fold([mine])
        else:
            actions += self.relay_at_stop()
        return actions + self.at_stop()

    def at_stop(self) -> list:
        if self.dive_final:
            return self.finish("arrived")
        if self.is_leader:
            plan = self.law_plan()
            if plan is None:
                return self.finish("stopped")
            return self.dive(*plan)
        self.mode = "listening"
        if self.cfg.listen_window <= 0:
            return self.window_closed()
        return [{"type": "set_timer", "at": self.t + self.cfg.listen_window, "tag": "window"}]

    def on_rx(self, ev: dict) -> list:
        cfg = self.cfg
        try:
            frame = msgpack.unpackb(ev["data"], raw=False)
            kind = frame["kind"]
        except Exception as exc:
            return self.reject(f"frame from {ev.get('src')}: {exc!r}") or []
        if kind == "waypoint" and self.mode != "listening":
            return []  # a duplicate: already diving for this round
        if kind == "report" and not self.is_leader and cfg.depth.get(ev["src"], 0) <= cfg.depth[cfg.me]:
            return []  # a report flowing away from the leader
        if kind not in ("waypoint", "report") or frame.get("src") != ev["src"]:
            return self.reject(f"frame of kind {kind!r} says src {frame.get('src')} but came from {ev['src']}") or []
        if kind == "report":
            return self.on_report(frame)
        return self.on_waypoint(frame, ev["data"])

    def on_waypoint(self, frame: dict, raw: bytes) -> list:
        cfg = self.cfg
        if frame["origin"] != cfg.leader or frame["basis"] not in cfg.offsets:
            return self.reject(f"waypoint origin {frame['origin']} / basis {frame['basis']}") or []
        if self.is_leader:
            return []
        if frame["round"] <= self.k or frame["arrival"] - self.t < MIN_DIVE:
            return []  # stale
        c_j, c_b, w = cfg.offsets[cfg.me], cfg.offsets[frame["basis"]], frame["w"]
        w_j = (w[0] + c_j[0] - c_b[0], w[1] + c_j[1] - c_b[1])  # eq. 3.14
        acked = frame.get("acked", [])
        first = frame.get("acked_to", 0) - len(acked) + 1
        self.receipt = (first, [int.from_bytes(m, "little") if first + i >= 1 else 0 for i, m in enumerate(acked)])
        # repeat it once, as mine (the same map, src changed: the same size)
        relay = {"type": "tx", "dst": None, "data": msgpack.packb({**frame, "src": cfg.me}, use_bin_type=True)}
        if self.alone:
            self.alone, self.rejoined_here = False, True
        return [relay] + self.dive(w_j, frame["arrival"], frame.get("final", False))

    def on_report(self, frame: dict) -> list:
        data = frame.get("entries", b"")
        rows = [ROW.unpack_from(data, o) for o in range(0, len(data) - len(data) % 32, 32)]
        fresh = self.not_in(rows, self.relayed | self.outbox_keys, skip=self.cfg.me, receipt=True)
        for r in fresh:
            self.relayed.add(key(r))
            self.outbox_keys.add(key(r))
        self.outbox += fresh
        self.awaiting -= {r[0] for r in rows if r[1] == self.k}
        return []

    def on_timer(self, ev: dict) -> list:
        if ev["tag"] == "flush":
            self.awaiting.clear()
            self.flush_pending = False
            return []
        if ev["tag"] == "window" and self.mode == "listening":
            return self.window_closed()
        return []

    def on_timer_surfacing(self, ev: dict) -> list:
        if ev["tag"] != "flush":
            return self.reject(f"timer {ev['tag']!r} in mode {self.mode}") or []
        return self.on_timer(ev)

    def on_shutdown(self, ev: dict) -> list:
        self.shutdown = ev.get("reason", "")
        if self.mode in ("arrived", "stopped"):
            self.mode = "stopped"
            return []
        return self.finish("stopped")

    def ignore(self, ev: dict) -> list:
        return []

    def window_closed(self) -> list:
        """No waypoint in the listening window: lost for this round, on alone (or stop)."""
        self.lost_here = True
        if self.cfg.on_lost == "stop":
            return self.finish("lost")
        was_alone, self.alone = self.alone, True
        plan = self.law_plan()
        if plan is None:
            return self.finish("lost")
        self.alone_last_leg = plan[2] and not was_alone  # it knows that waypoint: its target
        return self.dive(*plan)

    # ---- the law and the dive
    def law_plan(self) -> tuple | None:
        """(W_{k+1}, its time, final): h1 (eq. 2.27), h2 (eq. 2.34) or the final approach (eq. 2.44)."""
        cfg, x, t = self.cfg, self.x, self.t
        i = self.k + 1 - self.k_base
        while i <= cfg.last_stop and cfg.time(i) - t < MIN_DIVE:
            i += 1  # a stop this clock can no longer make: skipped
            self.k_base -= 1
        if i > cfg.last_stop:
            return None
        arrival, tg = cfg.time(i), cfg.x_target
        if i > cfg.n:
            w = tg
        elif cfg.strategy == "h1":
            u = ((tg[0] - x[0]) / (cfg.t_n - t), (tg[1] - x[1]) / (cfg.t_n - t))
            w = (x[0] + u[0] * (arrival - t), x[1] + u[1] * (arrival - t))
        else:
            v = ((tg[0] - cfg.x_0[0]) / (cfg.t_n - cfg.t0), (tg[1] - cfg.x_0[1]) / (cfg.t_n - cfg.t0))
            w = (x[0] + v[0] * cfg.t_eps - self.drift[0], x[1] + v[1] * cfg.t_eps - self.drift[1])
        return w, arrival, i == cfg.last_stop

    def dive(self, w: tuple, arrival: float, final: bool) -> list:
        x, t = self.x, self.t
        if arrival - t < MIN_DIVE:
            return self.finish("lost" if self.alone else "stopped")
        dt = arrival - t
        u_req = ((w[0] - x[0]) / dt, (w[1] - x[1]) / dt)
        norm = math.hypot(u_req[0], u_req[1])
        clipped = norm > self.cfg.u_max
        u = (u_req[0] * (self.cfg.u_max / norm), u_req[1] * (self.cfg.u_max / norm)) if clipped else u_req
        actions = [self.stop_record()]
        self.aimed, self.dive_from, self.dive_dt, self.dive_final = tuple(w), x, dt, final
        self.u_last, self.u_req, self.clipped = u, u_req, clipped
        self.mode = "diving"
        return actions + [{"type": "dive", "u": list(u), "until": arrival}]

    def finish(self, status: str) -> list:
        actions = [] if self.x is None else [self.stop_record()]
        self.mode = "arrived" if status == "arrived" else "stopped"
        lost = status == "arrived" and self.alone and not self.alone_last_leg
        return actions + [{"type": "finish", "status": "lost" if lost else status}]

    def stop_record(self) -> dict:
        first = self.k == 0
        return {
            "type": "stop", "k": self.k, "t": self.t_fix, "x": list(self.x),
            "waypoint": None if first else list(self.aimed), "drift": None if first else list(self.drift),
            "u": None if first else list(self.u_last), "u_requested": None if first else list(self.u_req),
            "clipped": False if first else self.clipped,
            "lost": self.lost_here, "rejoined": self.rejoined_here, "alone": self.alone,
        }

    # ---- the leader's estimate (eqs. 4.6, 4.7)
    def fold(self, rows: list) -> None:
        for r in rows:
            i = self.n + 1
            d = (r[2] - self.mu[0], r[3] - self.mu[1])
            s = self.sigma
            self.sigma = [[(1.0 - 1.0 / i) * (s[a][b] + d[a] * d[b] / i) for b in range(2)] for a in range(2)]
            self.mu = [(1.0 - 1.0 / i) * self.mu[0] + r[2] / i, (1.0 - 1.0 / i) * self.mu[1] + r[3] / i]
            self.n = i
            self.est_changed = True

    def estimate_record(self) -> dict:
        return {"type": "estimate", "k": self.k, "n": self.n, "mu": list(self.mu),
                "sigma": [list(self.sigma[0]), list(self.sigma[1])], "gamma": self.cfg.gamma, "replanned": False}

    # ---- the follower's reports, flooded towards the leader
    def relay_at_stop(self) -> list:
        self.relayed = set()
        new = self.not_in(self.my_reports, self.outbox_keys)
        self.outbox_keys.update(key(r) for r in new)
        self.outbox += new
        self.awaiting = set(self.cfg.report_children)
        self.flushed = False
        if not self.awaiting:
            return []
        self.flush_pending = True  # the end of this instant, once deeper agents gave up waiting
        return [{"type": "set_timer", "at": self.t, "tag": "flush", "patience": self.cfg.report_patience}]

    def end_of_step(self) -> list:
        actions: list = []
        if self.outbox and (self.flushed or not self.awaiting):
            rows = self.not_in(self.outbox, set(), receipt=True)
            if rows:
                frame = {"kind": "report", "src": self.cfg.me, "entries": b"".join(ROW.pack(*r) for r in rows),
                         "carried": []}
                actions.append({"type": "tx", "dst": None, "data": msgpack.packb(frame, use_bin_type=True)})
            self.outbox, self.outbox_keys, self.flushed = [], set(), True
        if self.flush_pending and not self.awaiting:
            actions.append({"type": "cancel_timer", "tag": "flush"})
            self.flush_pending = False
        return actions

    def not_in(self, rows: list, known: set, *, skip: int | None = None, receipt: bool = False) -> list:
        """Rows whose (origin, round) is not known, not from skip, not in the leader's receipt; each once."""
        first, masks = self.receipt if receipt else (1, [])
        index = {i: n for n, i in enumerate(self.cfg.ids)}
        out, seen = [], set()
        for r in rows:
            k = key(r)
            if k in known or k in seen or r[0] == skip:
                continue
            d = r[1] - first
            bit = index.get(r[0])
            if 0 <= d < len(masks) and bit is not None and masks[d] >> bit & 1:
                continue
            seen.add(k)
            out.append(r)
        return out


def key(row: tuple) -> int:
    return row[1] << 32 | row[0]


TRANSITIONS = {
    ("init", "start"): Agent.on_start,
    ("diving", "fix"): Agent.on_fix,
    ("listening", "rx"): Agent.on_rx,
    ("diving", "rx"): Agent.on_rx,
    ("arrived", "rx"): Agent.on_rx,
    ("stopped", "rx"): Agent.ignore,
    ("listening", "timer"): Agent.on_timer,
    ("diving", "timer"): Agent.on_timer_surfacing,
    ("arrived", "timer"): Agent.on_timer_surfacing,
    **{(m, "shutdown"): Agent.on_shutdown for m in ("init", "listening", "diving", "arrived", "stopped")},
}


# ------------------------------------------------------------------ the Zenoh side
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--id", type=int, required=True)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--strategy")
    ap.add_argument("--dissemination")
    ap.add_argument("--no-optional", action="store_true", help="leave out Listen (and so gathering)")
    ap.add_argument("--protocol", type=int, default=PROTOCOL_VERSION, help="the version to state (tests)")
    args, _ = ap.parse_known_args(argv)
    try:
        agent = Agent(Config(args.scenario, args.id, strategy=args.strategy, dissemination=args.dissemination),
                      optional=not args.no_optional)
    except Unsupported as exc:
        print(f"doc_agent: not implemented here: {exc}", file=sys.stderr)
        return 2
    agent.protocol = args.protocol
    prefix = f"auv/{args.fleet}"
    conf = zenoh.Config()
    for k, v in (("mode", '"client"'), ("connect/endpoints", f'["{args.connect}"]'), ("listen/endpoints", "[]"),
                 ("scouting/multicast/enabled", "false"), ("scouting/gossip/enabled", "false")):
        conf.insert_json5(k, v)
    inbox: queue.Queue = queue.Queue()
    session = None
    for _ in range(60):  # the router may not be up yet (docs/protocol.md, "Joining"): retry for 30 s
        try:
            session = zenoh.open(conf)
            break
        except zenoh.ZError:
            time.sleep(0.5)
    if session is None:
        print(f"doc_agent: no router at {args.connect}", file=sys.stderr)
        return 3
    with session:
        # subscribe to my steps first, then say I am alive: the world's first step cannot be missed
        # (kept in variables: each lives as long as its handle)
        steps = session.declare_subscriber(f"{prefix}/agent/{args.id}/step",
                                           lambda s: inbox.put(("step", s.payload.to_bytes())))
        world = session.liveliness().declare_subscriber(
            f"{prefix}/alive/world", lambda s: inbox.put(("world", s.kind == zenoh.SampleKind.DELETE)), history=True)
        token = session.liveliness().declare_token(f"{prefix}/alive/agent/{args.id}")
        ack_key = f"{prefix}/agent/{args.id}/ack"
        deadline = time.monotonic() + 60
        while True:
            try:
                what, data = inbox.get(timeout=1.0)
            except queue.Empty:
                if agent.last_step is None and time.monotonic() > deadline:
                    print("doc_agent: no world", file=sys.stderr)
                    return 3
                continue
            if what == "world":
                if data:  # the world's token went
                    return 0 if agent.mode == "stopped" else 4
                continue
            ack = agent.on_step(data)
            if ack is not None:
                session.put(ack_key, ack)
            if agent.mode == "stopped" and agent.shutdown is not None:
                if agent.shutdown.startswith("protocol version mismatch"):
                    print(f"doc_agent: refused by the world: {agent.shutdown}", file=sys.stderr)
                    return 5
                return 0


if __name__ == "__main__":
    sys.exit(main())
