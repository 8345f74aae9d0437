"""Who may say what on a fleet's router: security profiles and the access-control list.

A fleet runs plain (``tcp/`` links, anyone who reaches the router may put anything on
any key) or with one of Zenoh's own two security schemes, both through one code path,
a :class:`Security` profile handed to :func:`protocol.zenoh_config.make_config`:

``tls``
    Every link is ``tls/HOST:PORT`` with mutual TLS: one private CA per run, one
    certificate per process (made by :mod:`auvfleet.credentials`), each process known
    to the router by its certificate's common name. Links are encrypted.
``usrpwd``
    Links stay ``tcp/`` (clear text) and every client logs in with its own user name
    and password; the router holds the dictionary. For where TLS is not wanted.

Identities (certificate common names, or user names) are :data:`WORLD`, ``agent-N``
(:func:`agent_identity`), :data:`OBSERVER` and :data:`ROUTER`. The router enforces
:func:`access_control` (default deny) on every client link; a denied message is
dropped by the router without an error to anyone, so the receiving side is where its
absence shows (docs/zenoh.md, fact 10). Only clients fall under the ACL: a
session that *is* the router (the world of a local run) is trusted as the router is.

The credential files of a run live in one directory (:func:`identity_dir`)::

    DIR/ca.pem                      the CA's certificate (public)
    DIR/<identity>/cert.pem         tls: the identity's certificate
    DIR/<identity>/key.pem          tls: its private key (0600)
    DIR/<identity>/password         usrpwd: its password (0600)
    DIR/hub/acl.json                the router's access-control list (public)
    DIR/hub/passwords               usrpwd: the router's ``user:password`` dictionary (0600)
    DIR/security.json               scheme, fleet and agent ids the material was made for

so that a docker service mounts ``ca.pem`` and its own directory only (and the
router ``hub/``). This module is pure (no zenoh, no cryptography): it reads files
and returns configuration entries.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from . import keys

__all__ = [
    "OBSERVER",
    "ROUTER",
    "SCHEMES",
    "WORLD",
    "Scheme",
    "Security",
    "SecurityError",
    "access_control",
    "agent_identity",
    "identity_dir",
    "link_protocol",
    "read_manifest",
]

Scheme = Literal["tls", "usrpwd"]
SCHEMES: tuple[Scheme, ...] = ("tls", "usrpwd")

WORLD = "world"
OBSERVER = "observer"
ROUTER = "router"
HUB = "hub"  # the router's own material, in whichever process hosts the router
MANIFEST = "security.json"


class SecurityError(ValueError):
    """Credential material that is missing, unreadable or does not fit the request."""


def agent_identity(agent_id: int) -> str:
    """The identity (certificate common name, user name) of agent ``agent_id``: ``agent-N``."""
    return f"agent-{int(agent_id)}"


def identity_dir(directory: Path, identity: str) -> Path:
    """Where one identity's own files are: ``DIR/<identity>``."""
    return Path(directory) / identity


def link_protocol(security: Security | None) -> str:
    """The endpoint protocol a session with this profile uses: ``tls`` or ``tcp``."""
    return "tls" if security is not None and security.scheme == "tls" else "tcp"


def read_manifest(directory: Path) -> dict[str, Any]:
    """``DIR/security.json``: ``{"scheme", "fleet", "agents"}`` of the material in DIR."""
    path = Path(directory) / MANIFEST
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SecurityError(f"{path}: no such file; is {directory} a credentials directory "
                            f"(auvfleet credentials, or auvfleet compose --secure)?") from None
    except (OSError, ValueError) as err:
        raise SecurityError(f"{path}: unreadable: {err}") from None
    if manifest.get("scheme") not in SCHEMES:
        raise SecurityError(f"{path}: scheme {manifest.get('scheme')!r} is not one of {', '.join(SCHEMES)}")
    return manifest


def _rule(rule_id: str, messages: Sequence[str], flow: str, key_exprs: Iterable[str]) -> dict[str, Any]:
    return {"id": rule_id, "messages": list(messages), "flows": [flow], "permission": "allow",
            "key_exprs": sorted(set(key_exprs))}


def access_control(*, scheme: Scheme, fleet: str, agent_ids: Sequence[int]) -> dict[str, Any]:
    """The router's ``access_control`` configuration for one fleet: default deny.

    Ingress is what a client may send the router, egress what the router may send it
    (a declaration must be covered by a rule's key expression, not only meet it):

    - ``world``: put on every ``agent/N/step`` and ``world/progress``; subscribe to
      the whole fleet (it counts refused inputs) and receive the acks; hold
      ``alive/world``; watch (and receive) the agents' tokens.
    - ``agent-N``: subscribe to ``agent/N/step`` (and receive it), put on
      ``agent/N/ack``, hold ``alive/agent/N``, watch ``alive/world``; nothing else.
    - ``observer``: subscribe to and receive everything of the fleet (puts,
      tokens), query the world's journal (``world/journal``, ``auvfleet view``) and
      receive its replies; publish nothing, hold no token, answer no query.
    - the world also publishes its view (``world/view``) and answers the journal
      queryable (``auvfleet view`` is fed by both; world/view_feed.py).

    The world and the agents also learn of the fleet's subscriptions (egress
    ``declare_subscriber``, no data): a client that does not know of a matching
    subscriber drops its own put before sending it (measured: without this, the
    acks of 1-2 agents of example 3 never left them, and the run aborted).

    Subjects are certificate common names (``tls``) or user names (``usrpwd``).
    """
    if scheme not in SCHEMES:
        raise SecurityError(f"scheme {scheme!r} is not one of {', '.join(SCHEMES)}")
    keys.validate_fleet(fleet)
    everything = keys.fleet_prefix(fleet) + "**"
    steps = [keys.step_key(fleet, i) for i in agent_ids]
    acks = [keys.ack_key(fleet, i) for i in agent_ids]
    progress = keys.progress_key(fleet)
    view, journal = keys.view_key(fleet), keys.journal_key(fleet)
    watch = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
    receive = ["put", "delete", "liveliness_token", "reply"]
    rules = [
        _rule("world-in", ["put"], "ingress", [*steps, progress, view]),
        _rule("world-watch", watch, "ingress", [everything]),
        _rule("world-token", ["liveliness_token"], "ingress", [keys.world_token(fleet)]),
        _rule("world-serve", ["declare_queryable", "reply"], "ingress", [journal]),
        _rule("world-out", ["put"], "egress", acks),
        _rule("world-tokens", ["liveliness_token", "reply"], "egress", [keys.agent_token_wildcard(fleet)]),
        _rule("world-asked", ["query"], "egress", [journal]),
        _rule("subscriptions", ["declare_subscriber"], "egress", [everything]),
        _rule("observer-watch", watch, "ingress", [everything]),
        _rule("observer-ask", ["query"], "ingress", [journal]),
        _rule("observer-out", receive, "egress", [everything]),
    ]
    subjects = [_subject(scheme, WORLD), _subject(scheme, OBSERVER)]
    policies = [{"id": WORLD, "rules": ["world-in", "world-watch", "world-token", "world-serve", "world-out",
                                        "world-tokens", "world-asked", "subscriptions"],
                 "subjects": [WORLD]},
                {"id": OBSERVER, "rules": ["observer-watch", "observer-ask", "observer-out"], "subjects": [OBSERVER]}]
    for i in agent_ids:
        name = agent_identity(i)
        rules += [
            _rule(f"{name}-in", ["put"], "ingress", [keys.ack_key(fleet, i)]),
            _rule(f"{name}-sub", ["declare_subscriber"], "ingress", [keys.step_key(fleet, i)]),
            _rule(f"{name}-token", ["liveliness_token"], "ingress", [keys.agent_token(fleet, i)]),
            _rule(f"{name}-watch", ["declare_liveliness_subscriber", "liveliness_query"], "ingress",
                  [keys.world_token(fleet)]),
            _rule(f"{name}-out", ["put"], "egress", [keys.step_key(fleet, i)]),
            _rule(f"{name}-world", ["liveliness_token", "reply"], "egress", [keys.world_token(fleet)]),
        ]
        subjects.append(_subject(scheme, name))
        policies.append({"id": name, "rules": [*(f"{name}-{r}" for r in ("in", "sub", "token", "watch", "out", "world")),
                                               "subscriptions"],
                         "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _subject(scheme: Scheme, identity: str) -> dict[str, Any]:
    name = "cert_common_names" if scheme == "tls" else "usernames"
    return {"id": identity, name: [identity]}


def _read_secret(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8").strip()
    except OSError as err:
        raise SecurityError(f"{path}: cannot read it: {err.strerror or err}") from None
    if not text:
        raise SecurityError(f"{path}: empty")
    return text


def _existing(path: Path) -> str:
    if not path.is_file():
        raise SecurityError(f"{path}: no such file")
    return str(path)


@dataclass(frozen=True)
class Security:
    """One process's security profile: the scheme, its own credentials, and the router's.

    Build it with :meth:`load` from a credentials directory. ``hub_acl`` and
    ``hub_passwords`` are set only for a process that hosts the router.

    Attributes
    ----------
    scheme : {"tls", "usrpwd"}
    identity : str
        ``world``, ``agent-N``, ``observer`` or ``router``.
    ca, cert, key : str or None
        tls: paths of the CA certificate and of this identity's certificate and key.
    user, password : str or None
        usrpwd: this identity's login (a router needs none).
    hub_acl : dict or None
        The ``access_control`` section of a router.
    hub_passwords : str or None
        usrpwd: path of a router's ``user:password`` dictionary.
    """

    scheme: Scheme
    identity: str
    ca: str | None = None
    cert: str | None = None
    key: str | None = None
    user: str | None = None
    password: str | None = field(default=None, repr=False)  # (never in a log or traceback)
    hub_acl: dict[str, Any] | None = None
    hub_passwords: str | None = None

    @classmethod
    def load(cls, directory: Path | str, identity: str, *, hub: bool = False) -> Security:
        """The profile of ``identity`` from credentials directory ``directory``.

        ``hub``: this process hosts the fleet's router (``auvfleet router``, or a world
        with ``--listen``): also load the access-control list and, for usrpwd, the
        password dictionary from ``DIR/hub``.

        Raises
        ------
        SecurityError
            If a file this identity needs is missing or unreadable.
        """
        directory = Path(directory)
        scheme: Scheme = read_manifest(directory)["scheme"]
        own = identity_dir(directory, identity)
        values: dict[str, Any] = {"scheme": scheme, "identity": identity}
        if scheme == "tls":
            values.update(ca=_existing(directory / "ca.pem"), cert=_existing(own / "cert.pem"),
                          key=_existing(own / "key.pem"))
        elif not hub:  # a router logs in nowhere
            values.update(user=identity, password=_read_secret(own / "password"))
        if hub:
            acl_path = directory / HUB / "acl.json"
            try:
                values["hub_acl"] = json.loads(acl_path.read_text(encoding="utf-8"))
            except (OSError, ValueError) as err:
                raise SecurityError(f"{acl_path}: the router's access-control list is unreadable: {err}") from None
            if scheme == "usrpwd":
                values["hub_passwords"] = _existing(directory / HUB / "passwords")
        return cls(**values)

    @property
    def protocol(self) -> str:
        """``tls`` or ``tcp``: the protocol of every endpoint of this profile."""
        return link_protocol(self)

    def config_entries(self, *, mode: str) -> dict[str, Any]:
        """The zenoh configuration entries (``path -> value``) of this profile for a session in `mode`.

        tls: the CA, this identity's certificate and key both to listen and to connect,
        mutual TLS, names verified on connect. usrpwd: the login (clients) or the
        dictionary (a router). A router gets its access-control list.
        """
        entries: dict[str, Any] = {}
        if self.scheme == "tls":
            tls = "transport/link/tls/"
            entries.update({
                tls + "root_ca_certificate": self.ca,
                tls + "enable_mtls": True,
                tls + "verify_name_on_connect": True,
                tls + "listen_certificate": self.cert,
                tls + "listen_private_key": self.key,
                tls + "connect_certificate": self.cert,
                tls + "connect_private_key": self.key,
            })
        else:
            if self.user is not None:
                entries["transport/auth/usrpwd/user"] = self.user
                entries["transport/auth/usrpwd/password"] = self.password
            if self.hub_passwords is not None:
                entries["transport/auth/usrpwd/dictionary_file"] = self.hub_passwords
        if mode == "router":
            if self.hub_acl is None:
                raise SecurityError(f"{self.identity}: a secure router needs its access-control list "
                                    f"(Security.load(..., hub=True))")
            entries["access_control"] = self.hub_acl
        elif self.hub_acl is not None:
            raise SecurityError(f"{self.identity}: a {mode} session does not enforce an access-control list")
        return entries
