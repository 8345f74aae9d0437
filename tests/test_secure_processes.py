"""A secure fleet over real Zenoh: who may say what, proven at the receiving side.

Every outside client is its own process with its own session (tests/secure_client.py).
A denied publication vanishes at the router without an error to anyone
(docs/zenoh.md, fact 10), so each test looks for it where it would have arrived: listeners with
every identity that may read the key, the world's count of every input it sees on
the fleet's keys (``rejections.by_key``), the agents' refusals, and the record.
Each denial is paired with an allowed control from the same client, so a client
that merely failed to send cannot pass for a denied one.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from auvfleet.credentials import make_credentials
from auvfleet.engine import run_inproc
from auvfleet.launcher import LaunchOptions, launch
from auvfleet.protocol.scenario import load_scenario
from auvfleet.protocol.zenoh_config import free_loopback_port
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, ROOT, pid_alive, threads_of

CLIENT = Path(__file__).with_name("secure_client.py")
FLEET = "sec1"


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _strip(rec: dict) -> dict:
    c = comparable(rec)
    c.pop("rejected_inputs", None)
    return c


def _client(*args: str) -> list[str]:
    return [sys.executable, str(CLIENT), *args]


def _result(proc: subprocess.Popen[str], timeout: float) -> dict[str, Any]:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


def _wait_ready(proc: subprocess.Popen[str], timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    line = ""
    while time.monotonic() < deadline:
        line = proc.stderr.readline()  # type: ignore[union-attr]
        if line.strip() == "ready" or not line:
            break
    assert line.strip() == "ready", f"listener not ready: {line!r} (rc {proc.poll()})"


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10)


# --------------------------------------------------------------------------- #
# (1) the access-control matrix, on a router of its own
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("scheme", ["tls", "usrpwd"])
def test_each_identity_reaches_exactly_what_the_acl_allows(tmp_path: Path, scheme: str) -> None:
    creds = make_credentials(tmp_path / "creds", scheme=scheme, fleet=FLEET, agent_ids=[1, 2, 3])
    foreign = make_credentials(tmp_path / "foreign", scheme=scheme, fleet=FLEET, agent_ids=[1, 2, 3])
    proto = "tls" if scheme == "tls" else "tcp"
    port = free_loopback_port()
    endpoint = f"{proto}/127.0.0.1:{port}"
    p = f"auv/{FLEET}/"
    procs: list[subprocess.Popen] = []
    try:
        router = subprocess.Popen(
            [sys.executable, "-m", "auvfleet.cli", "router", "--listen", endpoint, "--secure", str(creds)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
        )
        procs.append(router)
        listen_as = {
            "observer": ["--sub", p + "**", "--tokens", p + "alive/**"],
            "world": ["--sub", p + "**", "--tokens", p + "alive/**"],
            "agent-3": ["--sub", p + "agent/3/step", "--tokens", p + "alive/world"],
        }
        listeners = {}
        for name, subs in listen_as.items():
            listeners[name] = subprocess.Popen(
                _client("listen", endpoint, "--as", name, "--dir", str(creds), "--seconds", "14",
                        "--timeout-ms", "15000", *subs),
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            )
            procs.append(listeners[name])
        for proc in listeners.values():
            _wait_ready(proc)

        def put(*pairs: tuple[str, str]) -> list[str]:
            return [arg for key, text in pairs for arg in ("--put", f"{p}{key}={text}")]

        attacks = {
            # agent 2 speaks for agent 3, steers itself and the fleet, and plays agent 3 alive;
            # its own ack and token are the controls (allowed)
            "agent-2": ["--as", "agent-2", *put(("agent/3/ack", "a2-ack3"), ("agent/2/step", "a2-step2"),
                                                ("agent/3/step", "a2-step3"), ("world/progress", "a2-progress"),
                                                ("agent/2/ack", "a2-ack2-allowed")),
                        "--declare", p + "alive/agent/3", "--declare", p + "alive/agent/2"],
            # the world steers agent 3 and publishes progress (controls for the listeners)
            "world": ["--as", "world", *put(("agent/3/step", "world-step3-allowed"),
                                            ("world/progress", "world-progress-allowed"),
                                            ("world/view", "world-view-allowed"))],
            # the observer publishes nothing (not even a forged view: it may only subscribe and query the journal)
            "observer": ["--as", "observer", *put(("world/progress", "obs-progress"), ("agent/1/step", "obs-step1"),
                                                  ("agent/2/ack", "obs-ack2"), ("world/view", "obs-view")),
                         "--declare", p + "alive/agent/1", "--declare", p + "alive/world"],
            # no credentials
            "none": ["--as", "none", *put(("agent/3/step", "none-step3"), ("agent/2/ack", "none-ack2"))],
            "wrong-ca" if scheme == "tls" else "wrong-password": (
                ["--as", "agent-2", "--dir", str(foreign)] if scheme == "tls" else
                ["--as", "agent-2", "--password", "not-the-password"]
            ) + put(("agent/3/step", "bad-step3"), ("agent/2/ack", "bad-ack2")),
            "plain": ["--plain", *put(("agent/3/step", "plain-step3"), ("agent/2/ack", "plain-ack2"))],
        }
        attackers = {}
        for name, args in attacks.items():
            args = args if "--dir" in args or "--plain" in args else [*args, "--dir", str(creds)]
            attackers[name] = subprocess.Popen(_client("attack", endpoint, *args, "--timeout-ms", "2000"),
                                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            procs.append(attackers[name])
        sent = {name: _result(proc, 40) for name, proc in attackers.items()}
        heard = {name: _result(proc, 40) for name, proc in listeners.items()}
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=10) == 0, router.stdout.read()  # type: ignore[union-attr]
    finally:
        _stop(procs)

    for name in ("agent-2", "world", "observer"):
        assert sent[name]["opened"], sent[name]
    # without valid credentials no session is opened at all (plain tcp to a tls port, no
    # certificate, a certificate of another CA; usrpwd: no login, a wrong password)
    for name in attacks.keys() - {"agent-2", "world", "observer"}:
        if scheme == "usrpwd" and name == "plain":
            continue  # (with usrpwd, "plain" is "none": both have no login)
        assert sent[name] == {"opened": False, "error": sent[name].get("error")}, (name, sent[name])
    assert not sent["plain"]["opened"]

    payloads = {name: {s for _k, s in h["samples"]} for name, h in heard.items()}
    tokens = {name: {k for k, kind in h["tokens"] if kind == "put"} for name, h in heard.items()}
    # the controls arrived: so each client did send, and each listener could hear
    assert _sha("a2-ack2-allowed") in payloads["world"] and _sha("a2-ack2-allowed") in payloads["observer"]
    assert _sha("world-step3-allowed") in payloads["agent-3"] and _sha("world-step3-allowed") in payloads["observer"]
    assert _sha("world-progress-allowed") in payloads["observer"]
    assert _sha("world-view-allowed") in payloads["observer"]  # the viewer's feed, through the ACL
    assert p + "alive/agent/2" in tokens["world"] and p + "alive/agent/2" in tokens["observer"]
    # everything else vanished at the router: no listener, of any identity, received it
    allowed = {_sha(t) for t in ("a2-ack2-allowed", "world-step3-allowed", "world-progress-allowed", "world-view-allowed")}
    for name, got in payloads.items():
        assert got <= allowed, f"{name} received a denied publication: {got - allowed}"
    for name, got in tokens.items():
        assert got <= {p + "alive/agent/2"}, f"{name} saw a denied liveliness token: {got}"


# --------------------------------------------------------------------------- #
# (2) the attack of issue 13 on a running mission
# --------------------------------------------------------------------------- #


def _start(path: Path, out: Path, result: dict, **kw: Any) -> threading.Thread:
    scn = load_scenario(path)
    opts = LaunchOptions(scenario_path=path, out_dir=out, **kw)
    runner = threading.Thread(target=lambda: result.update(rec=launch(scn, opts, say=lambda s: None)), daemon=True)
    runner.start()
    deadline = time.monotonic() + 60
    log = out / "world.log"
    while not (log.exists() and "mission starts" in log.read_text()):
        assert time.monotonic() < deadline, "mission did not start"
        assert runner.is_alive(), "the run ended before the mission started"
        time.sleep(0.05)
    return runner


@pytest.mark.parametrize("secure", [None, "tls", "usrpwd"])
def test_forged_steps_and_acks_with_agent_2s_identity_change_nothing(tmp_path: Path, secure: str | None) -> None:
    """Plain: the forgery works (the record changes: the attack is real). Secure: nothing reaches anyone."""
    path = EXAMPLES / "example3.toml"
    result: dict = {}
    runner = _start(path, tmp_path, result, speed=10.0, secure=secure)  # 100 s of mission in 10 s
    info = json.loads((tmp_path / "run.json").read_text())
    ident = ["--plain"] if secure is None else ["--as", "agent-2", "--dir", str(tmp_path / "credentials")]
    procs: list[subprocess.Popen] = []
    try:
        forger = subprocess.Popen(_client("forge", info["endpoint"], "--fleet", info["fleet"], "--seconds", "20", *ident),
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(forger)
        observe = None
        if secure is not None:
            observe = subprocess.Popen(
                [sys.executable, "-m", "auvfleet.cli", "observe", info["endpoint"], "--secure",
                 str(tmp_path / "credentials")],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
            )
            procs.append(observe)
            # and a client without credentials tries the same during the mission
            nobody = subprocess.run(
                _client("attack", info["endpoint"], "--as", "none", "--dir", str(tmp_path / "credentials"),
                        "--put", f"auv/{info['fleet']}/agent/3/ack=x", "--timeout-ms", "1000"),
                capture_output=True, text=True, timeout=30,
            )
            assert json.loads(nobody.stdout)["opened"] is False, nobody.stdout
        forged = _result(forger, 60)
        runner.join(timeout=60)
        assert not runner.is_alive(), "the run did not finish"
        watched = observe.communicate(timeout=20)[0] if observe is not None else ""
    finally:
        _stop(procs)
    rec = result["rec"]
    assert forged["opened"] and forged["forged_acks"] > 1000
    by_key = rec["rejections"]["by_key"]
    if secure is None:  # the issue as reported: agent 2 took the forged step, the world the forged acks
        assert forged["forged_steps"] > 0
        assert _strip(rec) != _strip(run_inproc(load_scenario(path)))
        assert by_key.get("agent/2/step") and by_key.get("agent/3/ack")
        return
    # agent 2's identity may read its own steps: it saw them and forged each next one
    assert forged["forged_steps"] > 10
    assert rec["outcome"] == "complete" and rec["security"]["scheme"] == secure
    assert _strip(rec) == _strip(run_inproc(load_scenario(path)))
    # the world sees every input on the fleet's keys (it is the router): none of the forgeries came
    assert "agent/2/step" not in by_key and "agent/3/ack" not in by_key, by_key
    assert rec["rejections"]["by_agent"].get("2", 0) == 0  # nor did agent 2 have any to refuse
    # the observer followed the mission to its end
    lines = watched.splitlines()
    assert lines[0].startswith(f"observing fleet {info['fleet']}") and "as observer" in lines[0], watched
    assert any(line.startswith("t = ") for line in lines) and lines[-1].endswith("done"), watched
    assert observe.returncode == 0
    for name, p in rec["processes"].items():
        assert not pid_alive(p["pid"]), f"{name} is still running"


# --------------------------------------------------------------------------- #
# (3) secure and plain runs give the same record
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("secure,router", [("tls", "world"), ("usrpwd", "world"), ("tls", "launcher"),
                                           ("usrpwd", "launcher")])
def test_secure_run_gives_the_plain_record(tmp_path: Path, secure: str, router: str) -> None:
    path = EXAMPLES / "example3.toml"
    scn = load_scenario(path)
    rec = launch(scn, LaunchOptions(scenario_path=path, out_dir=tmp_path, secure=secure, router=router),
                 say=lambda s: None)
    assert rec["outcome"] == "complete", rec.get("aborted")
    assert comparable(rec) == comparable(run_inproc(scn))  # = a plain run's (tests/test_processes.py)
    assert rec["security"]["scheme"] == secure and 0 < rec["security"]["credentials_s"] < 2
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["endpoint"].startswith("tls/" if secure == "tls" else "tcp/")
    secrets = [f for f in (tmp_path / "credentials").rglob("*") if f.name in ("key.pem", "password", "passwords")]
    assert len(secrets) == len(scn.ids) + 3  # tls: world, observer, router; usrpwd: world, observer, dictionary
    for f in secrets:
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    for name, p in rec["processes"].items():
        assert not pid_alive(p["pid"]), f"{name} is still running"


# --------------------------------------------------------------------------- #
# (4) the secure compose file's services as local processes
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("scheme", ["tls", "usrpwd"])
def test_secure_compose_services_complete_the_mission_each_with_only_its_own_key(tmp_path: Path, scheme: str) -> None:
    import yaml

    from .test_compose import _localize, _tail

    compose_file = tmp_path / "docker" / "compose.secure.yaml"
    compose_file.parent.mkdir()
    os.symlink(ROOT / "examples", tmp_path / "examples")  # the compose file's ../examples/
    done = subprocess.run(
        [sys.executable, "-m", "auvfleet.cli", "compose", "examples/example3.toml", "--secure", scheme,
         "-o", str(compose_file)], capture_output=True, text=True, cwd=ROOT, timeout=60,
    )
    assert done.returncode == 0, done.stderr
    services = yaml.safe_load(compose_file.read_text())["services"]
    creds = compose_file.parent / "credentials"

    # each service mounts only its own secret (and the router the dictionary of usrpwd)
    for name, svc in services.items():
        sources = [compose_file.parent / m["source"] for m in svc.get("volumes", []) if m["type"] == "bind"]
        assert all(m["read_only"] for m in svc.get("volumes", []) if m["type"] == "bind")
        secrets = {f.relative_to(creds).as_posix() for s in sources if s.is_relative_to(creds)
                   for f in ([s] if s.is_file() else s.rglob("*")) if f.name in ("key.pem", "password", "passwords")}
        own = {f"{name}/key.pem"} if scheme == "tls" else ({"hub/passwords"} if name == "router" else {f"{name}/password"})
        assert secrets == own, (name, secrets)

    port = free_loopback_port()
    runs_dir = tmp_path / "volume-runs"
    runs_dir.mkdir()
    proto = "tls" if scheme == "tls" else "tcp"
    procs: dict[str, subprocess.Popen] = {}
    outputs: dict[str, Path] = {}
    files = []

    def localize(arg: str, svc: dict) -> str:
        if arg.startswith("tls/") or arg.startswith("tcp/"):
            assert arg.startswith(proto + "/"), arg
            return f"{proto}/127.0.0.1:{port}"  # the router's certificate is valid for 127.0.0.1 too
        for mount in svc.get("volumes", []):
            if mount["type"] == "bind" and (arg == mount["target"] or arg.startswith(mount["target"] + "/")):
                return str((compose_file.parent / mount["source"]).resolve()) + arg[len(mount["target"]):]
        if arg == "/credentials":  # the directory the service's own mounts make up
            own = tmp_path / "mounts" / svc["command"][0] / str(len(procs))
            for mount in svc["volumes"]:
                if mount["target"].startswith("/credentials/"):
                    dst = own / mount["target"].removeprefix("/credentials/")
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    os.symlink((compose_file.parent / mount["source"]).resolve(), dst)
            return str(own)
        return _localize(arg, mounts=svc.get("volumes", []), runs_dir=runs_dir, port=port, hosts=set())

    def start(name: str) -> None:
        svc = services[name]
        args = [localize(a, svc) for a in svc["command"]]
        outputs[name] = tmp_path / f"{name}.out"
        fh = open(outputs[name], "wb")
        files.append(fh)
        procs[name] = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", *args], cwd=tmp_path,
                                       env={**os.environ, **svc["environment"]}, stdin=subprocess.DEVNULL,
                                       stdout=fh, stderr=subprocess.STDOUT)

    def logs() -> str:
        return "\n".join(f"--- {n}\n{_tail(p)}" for n, p in outputs.items())

    try:
        start("router")
        time.sleep(0.5)
        for name in services:
            if name != "router":
                start(name)
        assert procs["world"].wait(timeout=60) == 0, logs()
        for name in services:
            if name.startswith("agent-"):
                assert procs[name].wait(timeout=10) == 0, f"{name}\n{logs()}"
        procs["router"].send_signal(signal.SIGTERM)
        try:
            code = procs["router"].wait(timeout=10)
        except subprocess.TimeoutExpired:  # (seen once in a loaded CI run: say where its threads wait)
            pytest.fail(f"the router still ran 10 s after SIGTERM; its threads: {threads_of(procs['router'].pid)}"
                        f"\n{logs()}")
        assert code == 0, logs()
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
        for fh in files:
            fh.close()
    assert "warning" not in outputs["router"].read_text().lower()  # (listening on 0.0.0.0, secured)
    record = json.loads((runs_dir / "example3" / "summary.json").read_text())
    assert record["complete"] is True
    assert all(a["status"] == "arrived" for a in record["agents"].values())
