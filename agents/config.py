"""What one agent knows before the mission: derived from the scenario, no I/O.

Every agent derives the same schedule and, for tree dissemination, the same
spanning tree of the nominal formation graph (eq. 3.15; docs/architecture.md, "Layers").
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from auvfleet.mission.schedule import Schedule, waypoint_schedule
from auvfleet.protocol.scenario import Scenario, ScenarioError

__all__ = [
    "AgentConfig", "dissemination_tree", "hop_depths", "nominal_positions", "report_children", "report_patience",
    "succession_order", "tree_range",
]


def nominal_positions(scenario: Scenario) -> np.ndarray:
    """(M, 2) nominal formation positions c_Lj, one row per agent in ``scenario.ids`` order."""
    offsets = scenario.offsets()
    return np.array([offsets[i] for i in scenario.ids], dtype=float).reshape(-1, 2)


def report_children(
    scenario: Scenario, agent_id: int, *, tree: dict[int, int | None] | None, depth: dict[int, int] | None = None
) -> tuple[int, ...]:
    """The agents whose reports agent_id waits for before relaying its own (one frame per round).

    Along a tree: its children. Flooded: its neighbours in the nominal graph that are one
    hop farther from the leader.
    """
    if tree is not None:
        return tuple(sorted(j for j, p in tree.items() if p == agent_id))
    ids = scenario.ids
    if len(ids) == 1:
        return ()
    depth = depth if depth is not None else hop_depths(scenario)
    positions = nominal_positions(scenario)
    me = ids.index(agent_id)
    d = positions - positions[me]
    dist = np.hypot(d[:, 0], d[:, 1])
    r = min(scenario.radio.range, 1e12)
    deeper = [n for n, j in enumerate(ids) if n != me and dist[n] <= r and depth[j] == depth[agent_id] + 1]  # eq. 3.1
    # wait for the links eq. 3.19 keeps in range (|c_ij| + 2 eps <= r); the others may break
    sure = [n for n in deeper if dist[n] + 2 * scenario.mission.epsilon <= r]
    return tuple(sorted(ids[n] for n in (sure or deeper)))


def hop_depths(scenario: Scenario, *, root: int | None = None, gone: frozenset[int] = frozenset()) -> dict[int, int]:
    """Hops from the leader (or ``root``) in the nominal formation graph at the radio range (BFS).

    Agents the leader cannot reach get depth M (farther than anyone reachable); so do
    the agents in ``gone`` (no path runs through them: leaders presumed lost, issue 12).
    """
    from .formation.graph import hop_levels, range_adjacency

    ids = scenario.ids
    if len(ids) == 1:
        return {ids[0]: 0}
    positions = nominal_positions(scenario)
    adj = range_adjacency(positions, radio_range=min(scenario.radio.range, 1e12))
    if gone:
        out = [n for n, i in enumerate(ids) if i in gone]
        adj[out, :] = False
        adj[:, out] = False
    hops = hop_levels(adj, ids.index(scenario.leader_id if root is None else root))
    return {i: (int(h) if h >= 0 and i not in gone else len(ids)) for i, h in zip(ids, hops.tolist())}


def report_patience(tree: dict[int, int | None] | None, depth: dict[int, int]) -> dict[int, int]:
    """How long (in end-of-instant slots) each agent waits for its report children.

    The deepest agents give up first and the leader's neighbours last, so a frame sent
    by an agent that stopped waiting still finds its parent waiting, and each agent
    sends one report frame per round (TAG's depth-ordered slots, Madden et al. 2002).
    Depth is the agent's depth in the report tree, or its hop depth when reports are
    flooded; agents the leader cannot reach wait least.
    """
    from .formation.trees import tree_depth

    level = tree_depth(tree) if tree is not None else {i: d for i, d in depth.items() if d < len(depth)}
    deepest = max(level.values(), default=0)
    return {i: deepest - level[i] if i in level else 0 for i in depth}


def tree_range(scenario: Scenario) -> float:
    """The longest link a dissemination tree may use: r, or r - 2 eps with ``comms.tree_links = "sure"``."""
    r = scenario.radio.range
    if scenario.comms.tree_links == "sure":
        r -= 2 * scenario.mission.epsilon
    return r


def dissemination_tree(
    scenario: Scenario, kind: str, *, root: int | None = None, among: list[int] | None = None
) -> dict[int, int | None]:
    """Parent of each agent in the BFS or MST spanning tree of the nominal graph (eq. 3.15), rooted at the leader (or ``root``).

    The graph has the links no longer than :func:`tree_range`, between all agents or
    only those ``among`` (a successor's part of the formation, issue 12). Raises
    ScenarioError when they do not connect them.
    """
    from .formation.checks import FormationDisconnected
    from .formation.trees import spanning_tree

    ids = scenario.ids
    positions = nominal_positions(scenario)
    r = tree_range(scenario)
    sure = scenario.comms.tree_links == "sure"
    if r <= 0:
        raise ScenarioError(
            f"{scenario.name}: comms.tree_links = \"sure\" leaves no link: r - 2 eps = {r:g} m"
        )
    if among is not None:
        from .formation.graph import hop_levels, range_adjacency

        # the part of those agents the root reaches over the tree's links
        keep = [n for n, i in enumerate(ids) if i in set(among)]
        ids, positions = [ids[n] for n in keep], positions[keep]
        root_id = scenario.leader_id if root is None else root
        reach = hop_levels(range_adjacency(positions, radio_range=min(r, 1e12)), ids.index(root_id)) >= 0
        ids, positions = [i for i, ok in zip(ids, reach.tolist()) if ok], positions[reach]
    try:
        return spanning_tree(ids, positions, radio_range=r, root=scenario.leader_id if root is None else root, kind=kind)
    except FormationDisconnected as exc:
        how = f' with comms.tree_links = "sure" (links up to r - 2 eps = {r:g} m)' if sure else ""
        raise ScenarioError(f"{scenario.name}: dissemination tree-{kind}{how}: {exc}") from None


def succession_order(scenario: Scenario) -> tuple[int, ...]:
    """Ranks of leadership (issue 12): the leader (rank 0), then ``leadership.succession``.

    By default the followers by hop depth from the leader in the nominal graph, then by id.
    """
    lead = scenario.leadership
    if lead is not None and lead.succession is not None:
        return (scenario.leader_id, *lead.succession)
    depth = _formation_facts(scenario, scenario.dissemination)["depth"]
    followers = sorted((i for i in scenario.ids if i != scenario.leader_id), key=lambda i: (depth[i], i))
    return (scenario.leader_id, *followers)


_SHARED: "OrderedDict[tuple[int, str, int | None, frozenset[int]], tuple[Scenario, dict]]" = OrderedDict()


def _formation_facts(
    scenario: Scenario, dissemination: str, root: int | None = None, gone: frozenset[int] = frozenset()
) -> dict:
    """Tree and hop depths of the nominal formation: the same for every agent of a run.

    Rooted at the scenario's leader, or at ``root`` (a successor, issue 12) over the
    agents it can reach without those in ``gone`` (the leaders ranked before it, which
    its followers presume lost): its trees then span its connected part of the
    formation, and agents outside have no parent in them. Memoised for the last few
    scenarios and roots, so building M agents in one process (the in-process engine)
    costs these graph computations once, not M times.
    """
    key = (id(scenario), dissemination, root, gone)
    hit = _SHARED.get(key)
    if hit is not None and hit[0] is scenario:
        return hit[1]
    depth = hop_depths(scenario, root=root, gone=gone)
    among = None
    if gone:
        among = [i for i in scenario.ids if depth[i] < len(scenario.ids)]
    parents = None
    if dissemination.startswith("tree") and len(scenario.agents) > 1:
        parents = dissemination_tree(scenario, dissemination.split("-", 1)[1], root=root, among=among)
    routing = scenario.comms.report_routing
    if routing == "auto":
        routing = "tree" if parents is not None else "flood"
    report_parents = None
    if routing == "tree" and len(scenario.agents) > 1:
        report_parents = parents if parents is not None else dissemination_tree(scenario, "bfs", root=root, among=among)
    facts = {
        "parents": parents, "report_parents": report_parents, "depth": depth,
        "report_patience": report_patience(report_parents, depth),
    }
    _SHARED[key] = (scenario, facts)
    while len(_SHARED) > 16:
        _SHARED.popitem(last=False)
    return facts


@dataclass(frozen=True)
class AgentConfig:
    agent_id: int
    leader_id: int
    ids: tuple[int, ...]
    offsets: dict[int, tuple[float, float]]
    x_0: tuple[float, float]
    x_target: tuple[float, float]
    schedule: Schedule
    strategy: str
    dissemination: str
    u_max: float
    epsilon: float
    gamma: float
    listen_window: float
    hold: float
    resend_interval: float
    report_history: int
    on_lost: str
    parent: int | None = None
    children: tuple[int, ...] = ()
    depth: dict[int, int] = field(default_factory=dict)  # hops from the leader (nominal graph)
    report_children: tuple[int, ...] = ()  # whose reports to wait for before relaying
    report_patience: int = 0  # end-of-instant slots to wait for them (report_patience())
    report_parent: int | None = None  # where reports go when they travel up a tree
    tree_parent: dict[int, int | None] = field(default_factory=dict)  # the whole report tree, if any
    adaptive: bool = False
    confidence_k: float = 2.0
    min_reports: int = 10
    #: leadership succession (issue 12): the ranks (the scenario's leader first) and the
    #: rounds without a waypoint after which the next takes over; 0: off (the thesis)
    succession: tuple[int, ...] = ()
    takeover_rounds: int = 0
    max_frame_bytes: int = 0  # the modem's longest frame (radio.max_frame_bytes; 0: no limit)
    #: where roles rooted at a successor are derived from (the nominal formation graph)
    scenario: Scenario | None = field(default=None, compare=False, repr=False)

    @property
    def is_leader(self) -> bool:
        return self.agent_id == self.leader_id

    @property
    def succession_on(self) -> bool:
        return self.takeover_rounds > 0 and len(self.ids) > 1

    @cached_property
    def _ranks(self) -> dict[int, int]:
        return {i: n for n, i in enumerate(self.succession)}

    def rank(self, agent_id: int) -> int:
        """Position in the succession order (0: the scenario's leader; unlisted: after everyone)."""
        return self._ranks.get(agent_id, len(self.succession))

    @property
    def uses_tree(self) -> bool:
        """Waypoints travel along the spanning tree (eq. 3.15)."""
        return self.dissemination.startswith("tree")

    @property
    def reports_on_tree(self) -> bool:
        """Reports travel up a tree (else they are flooded towards the leader)."""
        return bool(self.tree_parent)

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, agent_id: int, *, strategy: str | None = None, dissemination: str | None = None
    ) -> "AgentConfig":
        scenario.agent(agent_id)  # raises KeyError naming the unknown agent
        strategy = strategy or scenario.strategy
        dissemination = dissemination or scenario.dissemination
        m = scenario.mission
        schedule = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma)
        parent: int | None = None
        children: tuple[int, ...] = ()
        facts = _formation_facts(scenario, dissemination)
        parents: dict[int, int | None] | None = facts["parents"]
        if parents is not None:
            parent = parents[agent_id]
            children = tuple(sorted(j for j, p in parents.items() if p == agent_id))
        return cls(
            agent_id=agent_id,
            leader_id=scenario.leader_id,
            ids=tuple(scenario.ids),
            offsets=scenario.offsets(),
            x_0=scenario.start(agent_id),
            x_target=scenario.target(agent_id),
            schedule=schedule,
            strategy=strategy,
            dissemination=dissemination,
            u_max=m.u_max,
            epsilon=m.epsilon,
            gamma=m.gamma,
            listen_window=scenario.comms.listen_window,
            hold=scenario.comms.hold,
            resend_interval=scenario.comms.resend_interval,
            report_history=scenario.comms.report_history,
            on_lost=scenario.on_lost_for(agent_id),
            parent=parent,
            children=children,
            depth=facts["depth"],
            report_children=report_children(scenario, agent_id, tree=facts["report_parents"], depth=facts["depth"]),
            report_patience=facts["report_patience"][agent_id],
            report_parent=(facts["report_parents"] or {}).get(agent_id),
            tree_parent=dict(facts["report_parents"] or {}),
            adaptive=scenario.estimation.adaptive,
            confidence_k=scenario.estimation.confidence_k,
            min_reports=scenario.estimation.min_reports,
            succession=succession_order(scenario) if scenario.leadership is not None else (),
            takeover_rounds=scenario.leadership.takeover_rounds if scenario.leadership is not None else 0,
            max_frame_bytes=scenario.radio.max_frame_bytes,
            scenario=scenario,
        )
