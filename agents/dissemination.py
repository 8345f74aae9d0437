"""The dissemination scheme: how a waypoint leaves the leader and how followers pass it on.

A part of the agent core, built for the role it has (:class:`agents.role.Role`): a
change of leader builds the scheme anew, along the tree rooted at the new leader.

* :class:`Flooding` (eq. 3.14): every frame is broadcast, and each follower repeats
  the leader's waypoint once (its basis stays the origin's).
* :class:`TreeDissemination` (eq. 3.15): frames go to the children of the spanning
  tree; each follower re-bases the waypoint on itself (W^j) for its own children.
"""

from __future__ import annotations

import numpy as np

from auvfleet.protocol.codec import encode
from auvfleet.protocol.messages import Tx, WaypointFrame

from .config import AgentConfig
from .role import Role

__all__ = ["Flooding", "TreeDissemination", "dissemination_for"]


def _vec(v: np.ndarray) -> tuple[float, float]:
    return (float(v[0]), float(v[1]))


class Flooding:
    """Broadcast, repeated once per (round, origin) by every follower (eq. 3.14)."""

    def send(self, frame: WaypointFrame) -> tuple[Tx, ...]:
        return (Tx(dst=None, data=encode(frame)),)

    def relay(self, frame: WaypointFrame, *, me: int, w_j: np.ndarray) -> tuple[Tx, ...]:
        return (Tx(dst=None, data=encode(frame.model_copy(update={"src": me}))),)


class TreeDissemination:
    """Along the spanning tree rooted at the leader: to this agent's children (eq. 3.15)."""

    def __init__(self, children: tuple[int, ...]) -> None:
        self.children = children

    def send(self, frame: WaypointFrame) -> tuple[Tx, ...]:
        data = encode(frame)
        return tuple(Tx(dst=c, data=data) for c in self.children)

    def relay(self, frame: WaypointFrame, *, me: int, w_j: np.ndarray) -> tuple[Tx, ...]:
        if not self.children:
            return ()
        data = encode(frame.model_copy(update={"src": me, "basis": me, "w": _vec(w_j)}))
        return tuple(Tx(dst=c, data=data) for c in self.children)


def dissemination_for(cfg: AgentConfig, role: Role) -> Flooding | TreeDissemination:
    """The scheme of the scenario, for this role (the tree rooted at its leader)."""
    return TreeDissemination(role.children) if cfg.uses_tree else Flooding()
