"""Security profiles, credentials and the access-control list, without processes.

The ACL's effect is proven over real Zenoh from the receiving side in
tests/test_secure_processes.py; here: what the list says, what the files are, and
what the configuration of a session holds.
"""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest

from auvfleet.cli import _secure_default
from auvfleet.credentials import identities, make_credentials
from auvfleet.protocol import keys
from auvfleet.protocol.security import (
    OBSERVER, ROUTER, WORLD, Security, SecurityError, access_control, agent_identity, read_manifest,
)
from auvfleet.protocol.zenoh_config import InvalidEndpoint, exposure_warning, make_config, validate_endpoint

FLEET = "f1"
IDS = [1, 2, 3]


def _policy(acl: dict, identity: str) -> list[dict]:
    """The rules of ``identity``'s policy."""
    by_id = {r["id"]: r for r in acl["rules"]}
    (policy,) = [p for p in acl["policies"] if p["subjects"] == [identity]]
    return [by_id[r] for r in policy["rules"]]


def _allowed(acl: dict, identity: str, flow: str, message: str) -> set[str]:
    return {k for r in _policy(acl, identity) if flow in r["flows"] and message in r["messages"] for k in r["key_exprs"]}


@pytest.mark.parametrize("scheme,field", [("tls", "cert_common_names"), ("usrpwd", "usernames")])
def test_acl_default_deny_and_one_subject_per_identity(scheme: str, field: str) -> None:
    acl = access_control(scheme=scheme, fleet=FLEET, agent_ids=IDS)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert set(subjects) == {WORLD, OBSERVER, *(agent_identity(i) for i in IDS)}
    for name, s in subjects.items():
        assert s == {"id": name, field: [name]}


def test_acl_an_agent_speaks_only_for_itself() -> None:
    acl = access_control(scheme="tls", fleet=FLEET, agent_ids=IDS)
    for i in IDS:
        name = agent_identity(i)
        assert _allowed(acl, name, "ingress", "put") == {keys.ack_key(FLEET, i)}
        assert _allowed(acl, name, "ingress", "delete") == set()
        assert _allowed(acl, name, "ingress", "declare_subscriber") == {keys.step_key(FLEET, i)}
        assert _allowed(acl, name, "ingress", "liveliness_token") == {keys.agent_token(FLEET, i)}
        assert _allowed(acl, name, "ingress", "declare_liveliness_subscriber") == {keys.world_token(FLEET)}
        assert _allowed(acl, name, "egress", "put") == {keys.step_key(FLEET, i)}  # it reads its own steps only
        assert _allowed(acl, name, "ingress", "query") == _allowed(acl, name, "ingress", "declare_queryable") == set()


def test_acl_the_world_steers_and_the_observer_only_reads() -> None:
    acl = access_control(scheme="tls", fleet=FLEET, agent_ids=IDS)
    assert _allowed(acl, WORLD, "ingress", "put") == {*(keys.step_key(FLEET, i) for i in IDS), keys.progress_key(FLEET),
                                                      keys.view_key(FLEET)}
    assert _allowed(acl, WORLD, "egress", "put") == {keys.ack_key(FLEET, i) for i in IDS}
    assert _allowed(acl, WORLD, "ingress", "liveliness_token") == {keys.world_token(FLEET)}
    # the world answers the journal (auvfleet view), and only that
    journal = {keys.journal_key(FLEET)}
    assert _allowed(acl, WORLD, "ingress", "declare_queryable") == _allowed(acl, WORLD, "ingress", "reply") == journal
    assert _allowed(acl, WORLD, "egress", "query") == journal
    for message in ("put", "delete", "liveliness_token", "declare_queryable", "reply"):
        assert _allowed(acl, OBSERVER, "ingress", message) == set(), message
    assert _allowed(acl, OBSERVER, "ingress", "declare_subscriber") == {keys.fleet_prefix(FLEET) + "**"}
    assert _allowed(acl, OBSERVER, "ingress", "query") == journal  # the only thing it may ask, and it says nothing
    assert _allowed(acl, OBSERVER, "egress", "put") == {keys.fleet_prefix(FLEET) + "**"}
    assert _allowed(acl, OBSERVER, "egress", "query") == set()  # it is asked nothing


def test_acl_refuses_unknown_scheme_and_bad_fleet() -> None:
    with pytest.raises(SecurityError, match="scheme"):
        access_control(scheme="ssh", fleet=FLEET, agent_ids=IDS)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="fleet"):
        access_control(scheme="tls", fleet="a/b", agent_ids=IDS)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_tls_credentials_one_certificate_per_identity_private_keys_0600(tmp_path: Path) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    d = make_credentials(tmp_path / "c", scheme="tls", fleet=FLEET, agent_ids=IDS, hosts=["auv.example", "10.0.0.5"])
    assert _mode(d) == 0o700
    assert read_manifest(d) == {"scheme": "tls", "fleet": FLEET, "agents": IDS}
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    assert not (d / "ca.key").exists() and not list(d.glob("**/ca*key*"))  # nothing more is ever signed
    for identity in identities(IDS):
        own = d / identity
        assert _mode(own) == 0o700 and _mode(own / "key.pem") == 0o600 and _mode(own / "cert.pem") == 0o644
        cert = x509.load_pem_x509_certificate((own / "cert.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == identity
        cert.verify_directly_issued_by(ca)
        assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey) and cert.public_key().curve.name == "secp256r1"
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert {"localhost", identity, "auv.example"} <= set(sans.get_values_for_type(x509.DNSName))
        assert {str(a) for a in sans.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.0.0.5"}
    acl = json.loads((d / "hub" / "acl.json").read_text())
    assert acl == access_control(scheme="tls", fleet=FLEET, agent_ids=IDS)
    with pytest.raises(SecurityError, match="already holds"):
        make_credentials(d, scheme="tls", fleet=FLEET, agent_ids=IDS)


def test_usrpwd_credentials_a_password_each_and_the_router_dictionary(tmp_path: Path) -> None:
    d = make_credentials(tmp_path / "c", scheme="usrpwd", fleet=FLEET, agent_ids=IDS)
    passwords = {}
    assert not (d / ROUTER / "password").exists()  # the router logs in nowhere
    for identity in set(identities(IDS)) - {ROUTER}:
        path = d / identity / "password"
        assert _mode(path) == 0o600 and not (d / identity / "key.pem").exists()
        passwords[identity] = path.read_text().strip()
    assert len(set(passwords.values())) == len(passwords) and all(len(p) >= 24 for p in passwords.values())
    dictionary = d / "hub" / "passwords"
    assert _mode(dictionary) == 0o600
    assert dict(line.split(":", 1) for line in dictionary.read_text().splitlines()) == passwords


def test_profile_entries_tls_client_and_router(tmp_path: Path) -> None:
    d = make_credentials(tmp_path / "c", scheme="tls", fleet=FLEET, agent_ids=IDS)
    agent = Security.load(d, agent_identity(2))
    entries = agent.config_entries(mode="client")
    assert entries["transport/link/tls/enable_mtls"] is True
    assert entries["transport/link/tls/connect_private_key"] == str(d / "agent-2" / "key.pem")
    assert entries["transport/link/tls/root_ca_certificate"] == str(d / "ca.pem")
    assert "access_control" not in entries
    with pytest.raises(SecurityError, match="access-control list"):
        agent.config_entries(mode="router")
    hub = Security.load(d, ROUTER, hub=True)
    assert hub.config_entries(mode="router")["access_control"]["default_permission"] == "deny"
    conf = make_config(mode="router", listen=["tls/127.0.0.1:0"], security=hub)
    get = lambda key: json.loads(conf.get_json(key))  # noqa: E731
    assert get("access_control/enabled") is True
    assert get("transport/link/tls/listen_certificate") == str(d / "router" / "cert.pem")
    assert get("qos/network")[0]["overwrite"]["congestion_control"] == "drop"  # kept


def test_profile_entries_usrpwd(tmp_path: Path) -> None:
    d = make_credentials(tmp_path / "c", scheme="usrpwd", fleet=FLEET, agent_ids=IDS)
    world = Security.load(d, WORLD)
    assert world.password and world.password not in repr(world)
    conf = make_config(mode="client", connect=["tcp/127.0.0.1:7447"], security=world)
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "world"
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) == (d / "world" / "password").read_text().strip()
    hub = Security.load(d, WORLD, hub=True)  # the world as its fleet's router
    entries = hub.config_entries(mode="router")
    assert entries["transport/auth/usrpwd/dictionary_file"] == str(d / "hub" / "passwords")


def test_load_names_the_missing_file(tmp_path: Path) -> None:
    with pytest.raises(SecurityError, match="security.json"):
        Security.load(tmp_path, WORLD)
    d = make_credentials(tmp_path / "c", scheme="tls", fleet=FLEET, agent_ids=IDS)
    (d / "agent-3" / "key.pem").unlink()
    with pytest.raises(SecurityError, match="agent-3/key.pem"):
        Security.load(d, agent_identity(3))
    with pytest.raises(SecurityError, match="agent-9/cert.pem"):
        Security.load(d, agent_identity(9))


def test_endpoints_follow_the_profile(tmp_path: Path) -> None:
    assert validate_endpoint("tls/router:7447", role="connect") == "tls/router:7447"
    with pytest.raises(InvalidEndpoint, match="tcp/HOST:PORT or tls/HOST:PORT"):
        validate_endpoint("udp/127.0.0.1:7447", role="connect")
    d = make_credentials(tmp_path / "c", scheme="tls", fleet=FLEET, agent_ids=IDS)
    agent = Security.load(d, agent_identity(1))
    with pytest.raises(InvalidEndpoint, match="with security 'tls' uses tls/HOST:PORT"):
        make_config(mode="client", connect=["tcp/127.0.0.1:7447"], security=agent)
    with pytest.raises(InvalidEndpoint, match="without security uses tcp/HOST:PORT"):
        make_config(mode="client", connect=["tls/127.0.0.1:7447"])


@pytest.mark.parametrize("listen,warns", [
    (["tcp/0.0.0.0:7447"], True), (["tcp/[::]:7447"], True), (["tcp/192.168.1.4:7447"], True),
    (["tcp/auv.example:7447"], True), (["tcp/127.0.0.1:7447"], False), (["tcp/localhost:7447"], False),
    (["tcp/[::1]:7447"], False),
])
def test_exposure_warning_names_the_risk(listen: list[str], warns: bool) -> None:
    warning = exposure_warning(listen, None)
    assert (warning is not None) == warns
    if warns:
        assert listen[0] in warning and "steer the fleet" in warning and "--secure" in warning
    assert exposure_warning(listen, Security(scheme="usrpwd", identity=ROUTER)) is None


@pytest.mark.parametrize("argv,expected", [
    (["auvfleet", "run", "x.toml", "--secure"], ["auvfleet", "run", "x.toml", "--secure", "tls"]),
    (["auvfleet", "run", "--secure", "x.toml"], ["auvfleet", "run", "--secure", "tls", "x.toml"]),
    (["auvfleet", "run", "x.toml", "--secure", "usrpwd"], ["auvfleet", "run", "x.toml", "--secure", "usrpwd"]),
    (["auvfleet", "compose", "x.toml", "--secure", "-o", "f"], ["auvfleet", "compose", "x.toml", "--secure", "tls", "-o", "f"]),
    (["auvfleet", "agent", "x.toml", "--secure", "dir"], ["auvfleet", "agent", "x.toml", "--secure", "dir"]),
])
def test_bare_secure_means_tls(argv: list[str], expected: list[str]) -> None:
    assert _secure_default(argv) == expected


def test_plain_compose_warns_and_secure_compose_needs_a_file(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from auvfleet.cli import app

    runner = CliRunner()
    plain = runner.invoke(app, ["compose", "examples/example3.toml", "-o", str(tmp_path / "c.yaml")])
    assert plain.exit_code == 0 and "warning" in plain.output and "steer the fleet" in plain.output
    secure = runner.invoke(app, ["compose", "examples/example3.toml", "--secure", "tls"])
    assert secure.exit_code == 2 and "-o FILE" in secure.output
    secure = runner.invoke(app, ["compose", "examples/example3.toml", "--secure", "usrpwd", "-o", str(tmp_path / "s.yaml")])
    assert secure.exit_code == 0 and "warning" not in secure.output
    assert read_manifest(tmp_path / "credentials") == {"scheme": "usrpwd", "fleet": "example3", "agents": [1, 2, 3, 4, 5]}
    again = runner.invoke(app, ["compose", "examples/example3.toml", "--secure", "usrpwd", "-o", str(tmp_path / "s.yaml")])
    assert again.exit_code == 2 and "the file exists" in again.output  # (issue 24: nothing replaced unasked)
    beside = runner.invoke(app, ["compose", "examples/example3.toml", "--secure", "usrpwd", "-o", str(tmp_path / "t.yaml")])
    assert beside.exit_code == 2 and "credentials: the directory is not empty" in " ".join(beside.output.split())


def test_secure_inproc_is_refused() -> None:
    from typer.testing import CliRunner

    from auvfleet.cli import app

    result = CliRunner().invoke(app, ["run", "examples/example1.toml", "--transport", "inproc", "--secure", "tls"])
    assert result.exit_code == 2 and "--secure needs --transport zenoh" in result.output


def test_committed_secure_compose_file_equals_a_fresh_generation() -> None:
    from auvfleet.compose import compose_yaml
    from auvfleet.protocol.scenario import load_scenario

    root = Path(__file__).resolve().parents[1]
    scenario = Path("examples/example3.toml")
    fresh = compose_yaml(load_scenario(root / scenario), scenario_path=scenario, secure="tls",
                         file="docker/compose.secure.yaml")
    assert (root / "docker" / "compose.secure.yaml").read_text(encoding="utf-8") == fresh
