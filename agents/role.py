"""An agent's role in the formation as state: who leads, and how frames travel from it.

The scenario fixes the first leader, but the role can change at a round (issue 12: a
successor takes over when the leader is gone, and steps down when a higher-ranked
leader is heard). So :class:`Role` holds everything the agent derives from "who
leads": the dissemination tree rooted at that leader (eq. 3.15: parent, children),
hop depths from it (reports are flooded down the hop gradient), and the report
tree (report parent, report children, patience slots). A change of leader builds a
new Role (:meth:`Role.rooted_at`) instead of threading flags through the handlers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .config import AgentConfig, _formation_facts, report_children

__all__ = ["Role"]


@dataclass(frozen=True)
class Role:
    """This agent's place in the formation led by ``leader_id``."""

    agent_id: int
    leader_id: int
    parent: int | None = None  # in the dissemination tree (eq. 3.15), if any
    children: tuple[int, ...] = ()
    depth: dict[int, int] = field(default_factory=dict)  # hops from the leader (nominal graph)
    report_children: tuple[int, ...] = ()  # whose reports to wait for before relaying
    report_patience: int = 0
    report_parent: int | None = None
    tree_parent: dict[int, int | None] = field(default_factory=dict)  # the whole report tree, if any

    @property
    def is_leader(self) -> bool:
        return self.agent_id == self.leader_id

    @property
    def reports_on_tree(self) -> bool:
        """Reports travel up a tree (else they are flooded towards the leader)."""
        return bool(self.tree_parent)

    @classmethod
    def initial(cls, cfg: AgentConfig) -> "Role":
        """The role the scenario gives (its leader leads): read from the configuration as derived."""
        return cls(
            agent_id=cfg.agent_id, leader_id=cfg.leader_id, parent=cfg.parent, children=cfg.children,
            depth=cfg.depth, report_children=cfg.report_children, report_patience=cfg.report_patience,
            report_parent=cfg.report_parent, tree_parent=cfg.tree_parent,
        )

    @classmethod
    def rooted_at(cls, cfg: AgentConfig, leader_id: int) -> "Role":
        """The role in the formation led by ``leader_id``: trees and depths rebuilt with it as the root.

        The same nominal graph and rules as at the start (agents.config), without the
        agents ranked before it (its followers presume them lost: no path runs through
        them), so every agent that follows the same leader derives the same tree.
        """
        if leader_id == cfg.leader_id:
            return cls.initial(cfg)
        scn = cfg.scenario
        if scn is None:
            raise ValueError(f"agent {cfg.agent_id}: a role rooted at {leader_id} needs the scenario in its configuration")
        gone = frozenset(cfg.succession[: cfg.rank(leader_id)])
        facts = _formation_facts(scn, cfg.dissemination, leader_id, gone)
        me = cfg.agent_id
        parents = facts["parents"]
        rparents = facts["report_parents"]
        return cls(
            agent_id=me,
            leader_id=leader_id,
            parent=parents.get(me) if parents is not None else None,
            children=tuple(sorted(j for j, p in parents.items() if p == me)) if parents is not None else (),
            depth=facts["depth"],
            report_children=report_children(scn, me, tree=rparents, depth=facts["depth"]),
            report_patience=facts["report_patience"].get(me, 0),
            report_parent=(rparents or {}).get(me),
            tree_parent=dict(rparents or {}),
        )
