"""The batch engine: many seeds of one scenario at once, in synchronous rounds, with numpy.

State arrays have shape (S, M, 2) for S seeds and M agents (``scenario.ids`` sorted).
One loop iteration is one stop k at the instant t_k (eq. 2.23), the same for every
running agent of a seed (support.py lists what guarantees it):

1. fixes: delta_k = x_k - W_k (eq. 2.25), w_bar_k = (x_k - x_{k-1} - u dt) / dt
   (eq. 4.3); agents whose dive was the last one arrive;
2. the leader folds its own w_bar_k, replans gamma if adaptive (eq. 4.13,
   :meth:`agents.planner.Planner.maybe_replan`), and plans W_{k+1} with h1
   (eq. 2.27), h2 (eq. 2.34) or the final approach (eq. 2.44);
3. dissemination: the followers that adopt W^j = w + c_Lj - c_L,basis
   (eqs. 3.14, 3.15) are the listening ones reachable from the leader
   (:mod:`auvfleet.batch.reach`); the reports reaching the leader at this instant
   are folded into the estimate as running sums (eqs. 4.4, 4.5);
4. the others are lost for the round: at t_k + listen_window they stop
   (``on_lost = "stop"``) or plan alone with their own law (section 5.2.2);
5. every dive: u = (W - x) / (t_{k+1} - t) clipped to u_max (eq. 2.9), and
   x_{k+1} = x_k + (u + omega_k) dt (eq. 2.5) with omega from
   :func:`auvfleet.world.currents.normal_block`, the world's own draws.

Every float is computed with the same operations, in the same order, as the event
engine (agents/core.py, world/core.py), so states agree bit for bit. The leader's
estimate is folded with the same recursion (eqs. 4.6, 4.7), its own report first, then
the others by round and agent: the leader's order for one agent, within rounding for
more (it folds reports in their order of arrival). That order would set adaptive
gamma's schedule, so adaptive gamma with several agents runs on the event engine. A seed whose
rounds would stop being synchronous (a lost agent's own schedule no longer meeting
the leader's after an adaptive replan, a surfacing one rounding apart) is marked
``irregular``: the caller runs it on the event engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from auvfleet.agents.config import AgentConfig
from auvfleet.agents.planner import MIN_DIVE
from auvfleet.mission.schedule import ScheduleError, waypoint_schedule
from auvfleet.protocol.scenario import Scenario
from auvfleet.world.currents import normal_block, velocities

from .reach import adjacency, flood_adopters, reports_flooded, reports_on_tree, tree_adopters
from .support import unsupported

__all__ = ["BatchError", "BatchRun", "run_batch"]

_RUNNING, _ARRIVED, _LOST, _STOPPED = 0, 1, 2, 3
_STATUS = {_RUNNING: "running", _ARRIVED: "arrived", _LOST: "lost", _STOPPED: "stopped"}


class BatchError(ValueError):
    """A scenario the batch engine does not model (the message says which feature)."""


@dataclass
class BatchRun:
    """The outcome of :func:`run_batch`: per-stop arrays, statuses, estimates.

    ``stops[k]`` holds the arrays of stop k (``has`` says which agents recorded it);
    ``estimates[k]`` the leader's estimate after the instant t_k (``has`` per seed).
    """

    scenario: Scenario
    seeds: np.ndarray
    ids: list[int]
    strategy: str
    dissemination: str
    status: np.ndarray  # (S, M) int
    irregular: np.ndarray  # (S,) bool: run these on the event engine
    stops: list[dict[str, np.ndarray]] = field(default_factory=list)
    estimates: list[dict[str, np.ndarray]] = field(default_factory=list)

    def agent_view(self, s: int) -> dict[str, Any]:
        """Seed index s as the record's ``agents`` and ``estimate.history`` (world/record.py), for comparisons."""
        scn = self.scenario
        eps = scn.mission.epsilon
        n_wp = waypoint_schedule(t0=scn.mission.t0, t_target=scn.mission.t_target, epsilon=eps,
                                 gamma=scn.mission.gamma).n_waypoints
        agents: dict[str, Any] = {}
        for m, i in enumerate(self.ids):
            stops = [_stop_dict(rec, s, m, k) for k, rec in enumerate(self.stops) if rec["has"][s, m]]
            target = scn.target(i)
            final_error = math.hypot(stops[-1]["x"][0] - target[0], stops[-1]["x"][1] - target[1]) if stops else None
            at_n = next((st for st in stops if st["k"] == n_wp), None)
            status = _STATUS[int(self.status[s, m])]
            if status == "running":
                status = "incomplete"
            elif status == "stopped":
                status = "lost" if any(st["lost"] for st in stops) else "incomplete"
            elif status == "arrived" and not (final_error is not None and final_error <= eps):
                status = "missed"
            agents[str(i)] = {
                "status": status,
                "lost_rounds": [st["k"] for st in stops if st["lost"]],
                "rejoined_rounds": [st["k"] for st in stops if st["rejoined"]],
                "final_error": final_error,
                "error_at_tN": math.hypot(at_n["x"][0] - target[0], at_n["x"][1] - target[1]) if at_n else None,
                "max_u": max((math.hypot(*st["u"]) for st in stops if st["u"] is not None), default=0.0),
                "stops": stops,
            }
        history = []
        for k, e in enumerate(self.estimates):
            if e["has"][s]:
                history.append({
                    "k": k, "n": int(e["n"][s]), "mu": e["mu"][s].tolist(), "sigma": e["sigma"][s].tolist(),
                    "gamma": float(e["gamma"][s]), "replanned": bool(e["replanned"][s]),
                })
        return {"agents": agents, "estimate": {"history": history}}


def _stop_dict(rec: dict[str, np.ndarray], s: int, m: int, k: int) -> dict[str, Any]:
    first = k == 0
    x = rec["x"][s, m].tolist()
    tdep = float(rec["tdep"][s, m])
    return {
        "k": k, "t": float(rec["t"][s]), "x": x,
        "waypoint": None if first else rec["wp"][s, m].tolist(),
        "drift": None if first else rec["drift"][s, m].tolist(),
        "u": None if first else rec["u"][s, m].tolist(),
        "u_requested": None if first else rec["ureq"][s, m].tolist(),
        "clipped": False if first else bool(rec["clipped"][s, m]),
        "lost": bool(rec["lost"][s, m]), "rejoined": bool(rec["rejoined"][s, m]), "alone": bool(rec["alone"][s, m]),
        "x_fix": x, "t_local": float(rec["tloc"][s, m]),
        "t_depart": None if math.isnan(tdep) else tdep,
        "u_applied": None if first else rec["u"][s, m].tolist(),
        **({} if first else {"current": rec["cur"][s, m].tolist()}),
    }


def _saturate(u: np.ndarray, u_max: float) -> tuple[np.ndarray, np.ndarray]:
    """auvfleet.agents.control.saturate over (..., 2): u cut to |u| <= u_max (eq. 2.9), direction kept.

    The norm that decides and scales is math.hypot's, as the agent's: np.hypot picks the
    candidates (it may differ from it by a rounding), math.hypot settles each of them.
    """
    norm = np.hypot(u[..., 0], u[..., 1])
    maybe = norm >= u_max * (1.0 - 1e-12)
    for idx in zip(*np.nonzero(maybe)):
        norm[idx] = math.hypot(float(u[idx][0]), float(u[idx][1]))
    clipped = norm > u_max
    safe = np.where(clipped, norm, 1.0)
    out = np.where(clipped[..., None], u * (u_max / safe)[..., None], u)
    return out, clipped


class _Schedules:
    """The leader's schedule in force per seed (auvfleet.mission.schedule.Schedule as arrays)."""

    def __init__(self, s: int, sched) -> None:
        self.t0 = np.full(s, sched.t0)
        self.t_eps = np.full(s, sched.t_eps)
        self.n = np.full(s, sched.n_waypoints, dtype=np.int64)
        self.t_f = np.full(s, sched.t_f)
        self.t_target = sched.t_target

    @property
    def last(self) -> np.ndarray:
        return self.n + (self.t_f > 0)

    def time(self, i: np.ndarray) -> np.ndarray:
        return np.where(i <= self.n, self.t0 + i * self.t_eps, self.t_target)

    @property
    def t_n(self) -> np.ndarray:
        return self.t0 + self.n * self.t_eps


def _law(strategy, *, i, n, final_target, x, t, arrival, x_target, t_n, drift, x_ref, t0s, t_eps):
    """W_{k+1}: final approach (eq. 2.44) past N, else h1 (eq. 2.27) or h2 (eq. 2.34); (S, 2) or (S, M, 2)."""
    if strategy == "h1":
        u = (x_target - x) / (t_n - t)[..., None]
        w = x + u * (arrival - t)[..., None]
    else:
        v_star = (x_target - x_ref) / (t_n - t0s)[..., None]
        w = x + v_star * t_eps[..., None] - drift
    return np.where((i > n)[..., None], final_target, w)


def run_batch(
    scenario: Scenario, seeds, *, strategy: str | None = None, dissemination: str | None = None
) -> BatchRun:
    """Run ``scenario`` for every seed in ``seeds`` at once (see the module docstring).

    Raises
    ------
    BatchError
        If the scenario has a feature the batch engine does not model
        (:func:`auvfleet.batch.support.unsupported`).
    """
    why = unsupported(scenario)
    if why:
        raise BatchError(f"{scenario.name}: the batch engine does not model {', '.join(why)}")
    with np.errstate(divide="ignore", invalid="ignore"):  # lanes masked out divide by zero
        return _run(scenario, seeds, strategy=strategy, dissemination=dissemination)


def _run(scenario: Scenario, seeds, *, strategy: str | None, dissemination: str | None) -> BatchRun:
    strategy = strategy or scenario.strategy
    dissemination = dissemination or scenario.dissemination
    seeds = np.asarray(list(seeds), dtype=np.int64)
    S = len(seeds)
    ids = sorted(scenario.ids)
    M = len(ids)
    col = {i: n for n, i in enumerate(ids)}
    lid = col[scenario.leader_id]
    cfgs = [AgentConfig.from_scenario(scenario, i, strategy=strategy, dissemination=dissemination) for i in ids]
    m_ = scenario.mission
    base = cfgs[0].schedule
    lw = scenario.comms.listen_window
    resync = scenario.gps.resync_clock
    H = scenario.comms.report_history
    adaptive = scenario.estimation.adaptive
    u_max = m_.u_max
    radio_range = scenario.radio.range

    offsets = np.array([scenario.offsets()[i] for i in ids], dtype=float)
    starts = np.array([scenario.start(i) for i in ids], dtype=float)
    targets = np.array([scenario.target(i) for i in ids], dtype=float)
    on_stop = np.array([c.on_lost == "stop" for c in cfgs])
    depth = np.array([cfgs[lid].depth.get(i, 0) for i in ids], dtype=np.int64)
    parents = {i: c.parent for i, c in zip(ids, cfgs)}
    uses_tree = cfgs[lid].uses_tree
    wp_order = _tree_order(parents, ids, col, scenario.leader_id) if uses_tree else []
    rparents = cfgs[lid].tree_parent
    rep_order = _tree_order(rparents, ids, col, scenario.leader_id) if rparents else []

    # current draws: one block per (seed, agent), rows = dives (prefix-stable, extended on demand)
    models = [scenario.current_for(i) for i in ids]
    random = [mo.model == "normal-per-dive" for mo in models]

    def omegas(n_dives: int) -> np.ndarray:
        z = np.zeros((S, M, n_dives, 2))
        for m, i in enumerate(ids):
            if random[m]:
                for s, seed in enumerate(seeds.tolist()):
                    z[s, m] = normal_block(seed, i, n_dives)
        w = np.empty_like(z)
        for m in range(M):
            w[:, m] = velocities(models[m], z[:, m])
        return w

    n_dives = base.last_stop + 2
    omega = omegas(n_dives)

    # per-agent state
    x = np.broadcast_to(starts, (S, M, 2)).copy()
    a_true = np.full((S, M), float(m_.t0))
    a_local = np.full((S, M), float(m_.t0) + 0.0)
    status = np.zeros((S, M), dtype=np.int8)
    alone = np.zeros((S, M), dtype=bool)
    last_leg = np.zeros((S, M), dtype=bool)  # alone only for the schedule's last leg (it knows that waypoint)
    aimed = x.copy()
    drift = np.zeros((S, M, 2))
    dive_from = np.zeros((S, M, 2))
    u_last = np.zeros((S, M, 2))
    ureq_last = np.zeros((S, M, 2))
    clip_last = np.zeros((S, M), dtype=bool)
    dt_last = np.ones((S, M))
    final_dive = np.zeros((S, M), dtype=bool)
    cur_last = np.zeros((S, M, 2))
    until = np.zeros((S, M))
    T = np.full(S, float(m_.t0))  # the instant of stop k, per seed
    live = np.ones(S, dtype=bool)
    irregular = np.zeros(S, dtype=bool)

    # the leader's planner and estimate
    sch = _Schedules(S, base)
    k_base = np.zeros(S, dtype=np.int64)
    x_ref = np.broadcast_to(starts[lid], (S, 2)).copy()
    gamma_use = np.full(S, float(m_.gamma))
    replans = np.zeros(S, dtype=np.int64)
    n_est = np.zeros(S, dtype=np.int64)
    mu_est = np.zeros((S, 2))
    sigma_est = np.zeros((S, 2, 2))
    wbars: list[np.ndarray] = []  # per round r (index r - 1): (S, M, 2)
    ingested: list[np.ndarray] = []  # per round: (S, M) bool

    stops: list[dict[str, np.ndarray]] = []
    estimates: list[dict[str, np.ndarray]] = []
    k = 0
    while live.any():
        R = (status == _RUNNING) & live[:, None]
        t_loc = a_local + (T[:, None] - a_true) * 1.0  # the clock's local(t) (world/clock.py)
        rec = {
            "has": np.zeros((S, M), dtype=bool), "t": T.copy(), "x": x.copy(), "tloc": t_loc.copy(),
            "wp": aimed.copy(), "drift": drift.copy(), "u": u_last.copy(), "ureq": ureq_last.copy(),
            "clipped": clip_last.copy(), "lost": np.zeros((S, M), dtype=bool), "rejoined": np.zeros((S, M), dtype=bool),
            "alone": alone.copy(), "tdep": np.full((S, M), np.nan), "cur": cur_last.copy(),
        }
        finishing = np.zeros((S, M), dtype=bool)
        if k >= 1:
            d = x - aimed  # delta_k (eq. 2.25)
            drift = np.where(R[..., None], d, drift)
            rec["drift"] = drift.copy()
            w_bar = (x - (dive_from + u_last * dt_last[..., None])) / dt_last[..., None]  # eq. 4.3
            wbars.append(np.where(R[..., None], w_bar, 0.0))
            ingested.append(np.zeros((S, M), dtype=bool))
            finishing = R & final_dive
            status = np.where(finishing, np.where(alone & ~last_leg, _LOST, _ARRIVED), status).astype(np.int8)
            rec["has"] |= finishing
            # the leader folds its own report first (section 4.3)
            own = R[:, lid]
            _fold(own, wbars[k - 1][:, lid], n_est, mu_est, sigma_est)
            ingested[k - 1][:, lid] |= own
        listening = R & ~finishing
        planning = listening[:, lid]

        # -- the leader's plan: adaptive gamma (eq. 4.13), then the law
        if adaptive and k >= 1:
            want = planning & (n_est >= scenario.estimation.min_reports) & (k < sch.n + k_base)
            for s in np.flatnonzero(want).tolist():
                _replan(s, k=k, sch=sch, k_base=k_base, x_ref=x_ref, aimed=aimed[s, lid], gamma_use=gamma_use,
                        replans=replans, mu=mu_est, sigma=sigma_est, scenario=scenario)
        i_next = k + 1 - k_base
        over = planning & (i_next > sch.last)
        irregular |= over  # no stop left while leading: not a synchronous round
        arrival = sch.time(i_next)
        final = i_next == sch.last
        w_lead = _law(strategy, i=i_next, n=sch.n, final_target=targets[lid], x=x[:, lid], t=t_loc[:, lid],
                      arrival=arrival, x_target=targets[lid], t_n=sch.t_n, drift=drift[:, lid], x_ref=x_ref,
                      t0s=sch.t0, t_eps=sch.t_eps)

        # -- who hears the waypoint at t_k (eqs. 3.14, 3.15)
        surfaced = np.ones((S, M), dtype=bool)
        adj = adjacency(x, surfaced, radio_range) if M > 1 else np.zeros((S, M, M), dtype=bool)
        foll = listening.copy()
        foll[:, lid] = False
        if uses_tree:
            adopt = tree_adopters(adj, source=lid, sending=planning, listening=foll, order=wp_order)
        else:
            adopt = flood_adopters(adj, source=lid, sending=planning, listening=foll)
        W = np.broadcast_to(w_lead[:, None, :], (S, M, 2)).copy()
        if uses_tree:  # each relay re-bases the waypoint on itself: W^j = W^p + c_j - c_p (eq. 3.15)
            for j, p in wp_order:
                W[:, j] = (W[:, p] + offsets[j]) - offsets[p]
        else:
            W = (w_lead[:, None, :] + offsets[None]) - offsets[lid]
        W[:, lid] = w_lead

        # -- reports reaching the leader at t_k (section 4.3), folded one at a time (eqs. 4.6, 4.7)
        if k >= 1 and M > 1:
            relays = R
            if rparents:
                reach = reports_on_tree(adj, sink=lid, relays=relays, order=rep_order)
            else:
                reach = reports_flooded(adj, sink=lid, relays=relays, depth=depth)
            reach &= R[:, lid][:, None]
            for r in range(max(1, k - H + 1), k + 1):
                new = reach & ~ingested[r - 1]
                new[:, lid] = False
                if new.any():
                    for m in range(M):
                        if m != lid and new[:, m].any():
                            _fold(new[:, m], wbars[r - 1][:, m], n_est, mu_est, sigma_est)
                    ingested[r - 1] |= new
        if k >= 1:
            has = R[:, lid]
            estimates.append({"has": has, "n": n_est.copy(), "mu": mu_est.copy(), "sigma": sigma_est.copy(),
                              "gamma": gamma_use.copy(), "replanned": replans > 0})
        else:
            estimates.append({"has": np.zeros(S, dtype=bool)})

        # -- the lost: at t_k + window, stop or plan alone (section 5.2.2)
        lost = foll & ~adopt
        rec["lost"] = lost
        at = t_loc + lw
        when = np.maximum(a_true + (at - a_local) / 1.0, T[:, None])
        t_timer = a_local + (when - a_true) * 1.0
        stop_now = lost & on_stop[None, :]
        status = np.where(stop_now, _LOST, status).astype(np.int8)
        rec["has"] |= stop_now
        go_alone = lost & ~on_stop[None, :]
        rec["rejoined"] = adopt & alone
        was_alone = alone
        alone = np.where(adopt, False, np.where(go_alone, True, alone))
        rec["alone"] = alone.copy()
        # alone: the original schedule (only the leader replans), i = k + 1
        i_own = k + 1
        if i_own > base.last_stop:
            irregular |= go_alone.any(axis=1)
        a_own = base.time(min(i_own, base.last_stop))
        f_own = i_own == base.last_stop
        # lost for the last leg only: its waypoint is its own target (theorem 3), as in agents.core
        last_leg = np.where(go_alone, f_own & ~was_alone, last_leg)
        if go_alone.any():
            skips = (a_own - t_timer < MIN_DIVE) & go_alone
            meets = (arrival == a_own) & (final == f_own)
            irregular |= skips.any(axis=1) | (go_alone & ~meets[:, None]).any(axis=1)
            i_arr = np.full((S, M), i_own)
            w_alone = _law(strategy, i=i_arr, n=np.full((S, M), base.n_waypoints), final_target=targets[None],
                           x=x, t=t_timer, arrival=np.full((S, M), a_own), x_target=targets[None],
                           t_n=np.full((S, M), base.t_n), drift=drift, x_ref=starts[None],
                           t0s=np.full((S, M), base.t0), t_eps=np.full((S, M), base.t_eps))
            W = np.where(go_alone[..., None], w_alone, W)

        # -- the dives: u = (W - x) / (t_{k+1} - t), clipped (eq. 2.9); x_{k+1} = x + (u + omega) dt (eq. 2.5)
        diving = adopt | go_alone
        diving[:, lid] |= planning
        t_dep = np.where(go_alone, t_timer, t_loc)  # local time of the decision
        t_dep_true = np.where(go_alone, when, T[:, None])
        arr = np.where(go_alone, a_own, arrival[:, None])
        fin = np.where(go_alone, f_own, final[:, None])
        if diving.any():
            u_req = (W - x) / (arr - t_dep)[..., None]
            u, clipped = _saturate(u_req, u_max)
            rec["has"] |= diving
            rec["tdep"] = np.where(diving, t_dep_true, np.nan)
            local_dep = a_local + (t_dep_true - a_true) * 1.0
            duration = np.maximum(0.0, (arr - local_dep) / 1.0 + 0.0)
            t_surf = t_dep_true + duration
            if k >= n_dives:
                n_dives *= 2
                omega = omegas(n_dives)
            w_k = omega[:, :, k]  # dive k + 1 of every running agent
            x_new = x + (u + w_k) * duration[..., None]
            # all of a seed's dives must end at one instant (synchronous rounds)
            t_next = t_surf[:, lid]
            irregular |= (diving & (t_surf != t_next[:, None])).any(axis=1)
            aimed = np.where(diving[..., None], W, aimed)
            dive_from = np.where(diving[..., None], x, dive_from)
            dt_last = np.where(diving, arr - t_dep, dt_last)
            final_dive = np.where(diving, fin, final_dive)
            u_last = np.where(diving[..., None], u, u_last)
            ureq_last = np.where(diving[..., None], u_req, ureq_last)
            clip_last = np.where(diving, clipped, clip_last)
            cur_last = np.where(diving[..., None], w_k, cur_last)
            x = np.where(diving[..., None], x_new, x)
            until = np.where(diving, arr, until)
            a_true = np.where(diving, t_surf, a_true)
            a_local = np.where(diving, t_surf if resync else until, a_local)
            T = np.where(planning, t_next, T)
        stops.append(rec)
        live &= planning & ~irregular
        k += 1
    return BatchRun(scenario=scenario, seeds=seeds, ids=ids, strategy=strategy, dissemination=dissemination,
                    status=status, irregular=irregular, stops=stops, estimates=estimates)


def _fold(mask: np.ndarray, w: np.ndarray, n: np.ndarray, mu: np.ndarray, sigma: np.ndarray) -> None:
    """Fold w (S, 2) into the estimate where mask, as RecursiveEstimate._fold (eqs. 4.6, 4.7)."""
    idx = np.flatnonzero(mask)
    if not len(idx):
        return
    i = n[idx] + 1
    m, s_, w = mu[idx], sigma[idx], w[idx]
    d = w - m
    sigma[idx] = (1.0 - 1.0 / i)[:, None, None] * (s_ + (d[:, :, None] * d[:, None, :]) / i[:, None, None])
    mu[idx] = (1.0 - 1.0 / i)[:, None] * m + w / i[:, None]
    n[idx] = i


def _replan(s, *, k, sch, k_base, x_ref, aimed, gamma_use, replans, mu, sigma, scenario) -> None:
    """Adaptive gamma for seed s (auvfleet.agents.planner.Planner.maybe_replan): gamma^k (eq. 4.13), schedule anew."""
    from auvfleet.agents.disturbance_set import gamma_k

    est = scenario.estimation
    g = float(gamma_k(mu=mu[s], sigma=sigma[s], k=est.confidence_k))
    if not (g > 0 and np.isfinite(g)):
        return
    i = k - k_base[s]
    t_k = float(sch.t0[s] + i * sch.t_eps[s]) if i <= sch.n[s] else sch.t_target
    try:
        new = waypoint_schedule(t0=t_k, t_target=sch.t_target, epsilon=scenario.mission.epsilon, gamma=g)
    except ScheduleError:
        return
    sch.t0[s], sch.t_eps[s], sch.n[s], sch.t_f[s] = new.t0, new.t_eps, new.n_waypoints, new.t_f
    k_base[s] = k
    x_ref[s] = aimed
    gamma_use[s] = g
    replans[s] += 1


def _tree_order(parents: dict[int, int | None], ids: list[int], col: dict[int, int], root: int) -> list[tuple[int, int]]:
    """(child, parent) column pairs of a tree, parents before children (BFS from the root)."""
    children: dict[int, list[int]] = {}
    for j, p in parents.items():
        if p is not None:
            children.setdefault(p, []).append(j)
    order, frontier = [], [root]
    while frontier:
        nxt = []
        for p in frontier:
            for j in sorted(children.get(p, [])):
                order.append((col[j], col[p]))
                nxt.append(j)
        frontier = nxt
    return order
