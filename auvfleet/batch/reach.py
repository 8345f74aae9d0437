"""Who hears whom at one instant, for many seeds at once: boolean matrices and reachability.

Shapes: S seeds, M agents. ``adj[s, i, j]`` is True when agents i and j are both at
the surface and |x_i - x_j| <= r (section 3.1.2, the relay's range gate, computed
as the relay does: ``hypot`` of x_j - x_i). With zero latency every frame of an
instant reaches its receivers within that instant, so dissemination is
reachability over these matrices:

* flooding (eq. 3.14): the leader's frame and every repeat by a follower that adopts
  it reach each surfaced agent in range; the adopters are the listening followers
  connected to the leader through listening followers;
* a spanning tree (eq. 3.15): a frame goes parent to child only, so a follower
  adopts when its whole tree path from the leader is listening and in range;
* reports (section 4.3) flooded down the hop gradient: a relay repeats a report only
  from an agent farther from the leader (in hops of the nominal graph), so a report
  reaches the leader along paths of strictly decreasing depth; up a report tree,
  along the tree path.
"""

from __future__ import annotations

import numpy as np

__all__ = ["adjacency", "flood_adopters", "tree_adopters", "reports_flooded", "reports_on_tree"]


def adjacency(x: np.ndarray, surfaced: np.ndarray, radio_range: float) -> np.ndarray:
    """(S, M, M) links in range between surfaced agents (no self-links)."""
    d = x[:, None, :, :] - x[:, :, None, :]  # [s, i, j] = x_j - x_i, as Relay.transmit
    near = np.hypot(d[..., 0], d[..., 1]) <= radio_range
    near &= surfaced[:, :, None] & surfaced[:, None, :]
    m = x.shape[1]
    near[:, np.arange(m), np.arange(m)] = False
    return near


def flood_adopters(adj: np.ndarray, *, source: int, sending: np.ndarray, listening: np.ndarray) -> np.ndarray:
    """(S, M) listening agents reached by a flood from ``source`` (where ``sending``, (S,))."""
    adopted = adj[:, source, :] & listening & sending[:, None]
    frontier = adopted
    while frontier.any():
        new = (adj & frontier[:, :, None]).any(axis=1) & listening & ~adopted
        adopted = adopted | new
        frontier = new
    return adopted


def tree_adopters(
    adj: np.ndarray, *, source: int, sending: np.ndarray, listening: np.ndarray, order: list[tuple[int, int]]
) -> np.ndarray:
    """(S, M) listening agents reached along the tree; ``order``: (child, parent) pairs, parents first."""
    adopted = np.zeros(listening.shape, dtype=bool)
    tx = np.zeros(listening.shape, dtype=bool)
    tx[:, source] = sending
    for j, p in order:
        adopted[:, j] = tx[:, p] & adj[:, p, j] & listening[:, j]
        tx[:, j] = adopted[:, j]
    return adopted


def reports_flooded(adj: np.ndarray, *, sink: int, relays: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(S, M) agents whose reports reach ``sink`` over relays, depth strictly decreasing hop by hop."""
    reach = np.zeros(relays.shape, dtype=bool)
    reach[:, sink] = relays[:, sink]
    for level in sorted(set(depth.tolist()) - {int(depth[sink])}):
        if level < depth[sink]:
            continue
        group = np.flatnonzero(depth == level)
        shallower = depth < level
        hits = adj[:, group, :] & (reach & shallower[None, :])[:, None, :]
        reach[:, group] = hits.any(axis=2) & relays[:, group]
    return reach


def reports_on_tree(adj: np.ndarray, *, sink: int, relays: np.ndarray, order: list[tuple[int, int]]) -> np.ndarray:
    """(S, M) agents whose reports reach ``sink`` up the report tree (``order``: parents first)."""
    reach = np.zeros(relays.shape, dtype=bool)
    reach[:, sink] = relays[:, sink]
    for j, p in order:
        reach[:, j] = reach[:, p] & adj[:, j, p] & relays[:, j]
    return reach
