"""Zenoh key expressions, all under ``auv/<fleet>/...`` (one fleet per run).

=====================================  ==========  =====================================
key                                    direction   payload
=====================================  ==========  =====================================
``auv/<fleet>/agent/<id>/step``        world->agent  :class:`protocol.messages.Step`
``auv/<fleet>/agent/<id>/ack``         agent->world  :class:`protocol.messages.Ack`
``auv/<fleet>/alive/agent/<id>``       liveliness  token of a live agent process
``auv/<fleet>/alive/world``            liveliness  token of the live world process
``auv/<fleet>/world/progress``         world->any  :class:`protocol.messages.Progress`
``auv/<fleet>/world/view``             world->any  the journal's new lines (observers)
``auv/<fleet>/world/journal``          queryable   the journal so far (observers)
=====================================  ==========  =====================================

The view and journal payloads are UTF-8 text: a first line with the index (from 0)
of the first entry that follows, then one JSON entry per line (world/journal.py),
exactly as events.jsonl holds them. The world publishes the view only while someone
subscribes to it, and never waits for them (auvfleet/view/).

Radio frames between agents never have keys of their own: an agent hands them to
the world inside its :class:`~protocol.messages.Ack` (``Tx`` actions) and the
world's range-gated relay delivers them inside the recipients' ``Step`` messages
(``Rx`` events). So every agent-to-agent byte goes agent -> world relay -> agent.
"""

from __future__ import annotations

import re

__all__ = [
    "KeyError_",
    "validate_fleet",
    "step_key",
    "ack_key",
    "ack_wildcard",
    "agent_token",
    "agent_token_wildcard",
    "world_token",
    "progress_key",
    "view_key",
    "journal_key",
    "agent_id_from_key",
    "fleet_prefix",
    "classify",
]

_FLEET_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


class KeyError_(ValueError):
    """A key expression or fleet name that does not fit the scheme."""


def validate_fleet(fleet: str) -> str:
    """Return *fleet* if it is a valid fleet name (letters, digits, ``_``, ``-``)."""
    if not _FLEET_RE.match(fleet):
        raise KeyError_(f"fleet name {fleet!r} must be 1-64 characters of [A-Za-z0-9_-]")
    return fleet


def step_key(fleet: str, agent_id: int) -> str:
    return f"auv/{fleet}/agent/{int(agent_id)}/step"


def ack_key(fleet: str, agent_id: int) -> str:
    return f"auv/{fleet}/agent/{int(agent_id)}/ack"


def ack_wildcard(fleet: str) -> str:
    return f"auv/{fleet}/agent/*/ack"


def agent_token(fleet: str, agent_id: int) -> str:
    return f"auv/{fleet}/alive/agent/{int(agent_id)}"


def agent_token_wildcard(fleet: str) -> str:
    return f"auv/{fleet}/alive/agent/*"


def world_token(fleet: str) -> str:
    return f"auv/{fleet}/alive/world"


def progress_key(fleet: str) -> str:
    return f"auv/{fleet}/world/progress"


def view_key(fleet: str) -> str:
    return f"auv/{fleet}/world/view"


def journal_key(fleet: str) -> str:
    return f"auv/{fleet}/world/journal"


def agent_id_from_key(key: str) -> int:
    """Return the agent id in ``auv/<fleet>/agent/<id>/...`` or ``.../alive/agent/<id>``."""
    parts = key.split("/")
    for i, part in enumerate(parts[:-1]):
        if part == "agent":
            text = parts[i + 1]
            if text.isdigit():
                return int(text)
            break
    raise KeyError_(f"no agent id in key {key!r}")


def fleet_prefix(fleet: str) -> str:
    """``auv/<fleet>/``: every key of one fleet starts with it."""
    return f"auv/{fleet}/"


_ROLES = {("agent", "step"): "step", ("agent", "ack"): "ack"}


def classify(key: str, fleet: str) -> str:
    """Which key of the scheme `key` is: "step", "ack", "progress", "view", "token", or "other".

    "step" and "ack" need a numeric agent id (``agent/<digits>/step``); anything
    else under the fleet's prefix, or outside it, is "other".
    """
    prefix = fleet_prefix(fleet)
    if not key.startswith(prefix):
        return "other"
    parts = key[len(prefix):].split("/")
    if len(parts) == 3 and parts[1].isdigit():
        return _ROLES.get((parts[0], parts[2]), "other")
    if parts == ["world", "progress"]:
        return "progress"
    if parts == ["world", "view"]:
        return "view"
    if parts[0] == "alive":
        return "token"
    return "other"
