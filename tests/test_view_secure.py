"""The viewer of a secure fleet: ``auvfleet run --secure ... --view`` as the observer identity.

Over real Zenoh on loopback (bounded in time, every process cleaned up): the record is
the plain in-process one, and a websocket client of the viewer's page receives the
journal live, while the mission runs, through the router's access control: the live
view (``world/view``, put by the world) and the catch-up query (``world/journal``,
answered by the world), with the world as the router (trusted) and as a client of the
launcher's router (under the ACL itself). What the observer may not do is in
tests/test_secure_processes.py (its forged puts vanish) and tests/test_security.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest

from auvfleet.engine import run_inproc
from auvfleet.launcher import LaunchOptions, launch
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.events import read_events
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, ROOT, pid_alive
from .test_view import _wait_url


def _follow(url: str, got: list[tuple[float, dict]], stop: threading.Event) -> None:
    """A real websocket client of the page's feed: every message, with when it came."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    ws_url = "ws://" + url.removeprefix("http://").rstrip("/") + "/ws"
    deadline = time.monotonic() + 30
    while not stop.is_set():
        try:
            with connect(ws_url, open_timeout=2, max_size=None) as ws:
                while not stop.is_set():
                    try:
                        got.append((time.monotonic(), json.loads(ws.recv(timeout=0.2))))
                    except TimeoutError:
                        continue
                return
        except (OSError, ConnectionClosed):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)  # (the page is still starting)


@pytest.mark.parametrize("secure,router", [("tls", "world"), ("tls", "launcher"), ("usrpwd", "launcher")])
def test_a_secure_run_with_a_viewer_gives_the_plain_record_and_the_page_its_journal_live(tmp_path, secure, router):
    path = EXAMPLES / "example3.toml"
    scn = load_scenario(path)
    said: list[str] = []
    viewers: list = []
    opts = LaunchOptions(scenario_path=path, out_dir=tmp_path, speed=10.0, view_port=0, secure=secure, router=router)
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(rec=launch(scn, opts, say=said.append, viewer=viewers)))
    th.start()
    messages: list[tuple[float, dict]] = []
    stop = threading.Event()
    follower = None
    try:
        url = _wait_url(said, time.monotonic() + 60)
        follower = threading.Thread(target=_follow, args=(url, messages, stop), daemon=True)
        follower.start()
        th.join(timeout=90)
        assert not th.is_alive(), "the run did not end"
        ended = time.monotonic()
        rec = result["rec"]
        assert rec["outcome"] == "complete", rec.get("aborted")
        assert comparable(rec) == comparable(run_inproc(scn))  # as without a viewer, or without security
        assert rec["security"]["scheme"] == secure
        entries, _ = read_events(tmp_path / "events.jsonl")
        deadline = time.monotonic() + 20
        while sum(len(m["entries"]) for _, m in messages) < len(entries) and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        stop.set()
        th.join(timeout=60)
        if follower is not None:
            follower.join(timeout=10)
        for v in viewers:
            v.terminate()
            v.wait(timeout=10)
    assert all(not pid_alive(v.pid) for v in viewers)
    view_log = (tmp_path / "view.log").read_text()
    assert "live source stopped" not in view_log and "Traceback" not in view_log, view_log[-2000:]
    # the page was sent every line of the journal once, in order (each message goes on from the last)
    sent: list[dict] = []
    for _, m in messages:
        assert m["from"] == len(sent), (m["from"], len(sent))
        sent += m["entries"]
    assert sent == entries
    # ... and live, from the fleet through the router (not read back from the run directory at the end):
    # stops of the mission came in several messages before the mission was over
    live = [m for t, m in messages if t < ended and m["status"].startswith("live: fleet")
            and any(e["kind"] == "stop" for e in m["entries"])]
    assert len(live) >= 3, [(round(t - ended, 2), m["status"], len(m["entries"])) for t, m in messages]


def test_view_with_the_credentials_of_no_fleet_is_refused_at_once(tmp_path):
    done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "view", "tls/127.0.0.1:7447", "--secure", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2 and "security.json" in done.stderr and "credentials directory" in " ".join(done.stderr.split())


def test_auvfleet_view_endpoint_secure_scheme_credentials_follows_a_secure_run(tmp_path):
    """``auvfleet view ENDPOINT --secure tls --credentials OUT/credentials``, started by hand beside a secure run."""
    import urllib.request

    from auvfleet.protocol.zenoh_config import free_loopback_port

    path = EXAMPLES / "example3.toml"
    scn = load_scenario(path)
    opts = LaunchOptions(scenario_path=path, out_dir=tmp_path, speed=10.0, secure="tls")
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(rec=launch(scn, opts, say=lambda s: None)))
    th.start()
    viewer = None
    counts: list[int] = []
    try:
        deadline = time.monotonic() + 60
        run: dict = {}
        while "world" not in run.get("pids", {}) and time.monotonic() < deadline:
            time.sleep(0.05)
            try:
                run = json.loads((tmp_path / "run.json").read_text())
            except (OSError, ValueError):
                pass
        port = free_loopback_port()
        viewer = subprocess.Popen(
            [sys.executable, "-m", "auvfleet.cli", "view", run["endpoint"], "--secure", "tls",
             "--credentials", str(tmp_path / "credentials"), "--port", str(port)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT, start_new_session=True)
        while th.is_alive() and time.monotonic() < deadline + 60:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/journal?from=0", timeout=2) as r:  # noqa: S310
                    got = json.loads(r.read())
                if got["status"].startswith("live: fleet"):
                    counts.append(got["count"])
            except OSError:
                pass  # (still starting)
            time.sleep(0.3)
        th.join(timeout=60)
        assert result["rec"]["outcome"] == "complete"
    finally:
        th.join(timeout=60)
        if viewer is not None:
            viewer.terminate()
            out, _ = viewer.communicate(timeout=10)
    assert len(set(c for c in counts if c > 0)) >= 3, (counts, out[-2000:])  # it followed the mission as it ran
    # the wrong scheme for the credentials is refused at once
    done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "view", run["endpoint"], "--secure", "usrpwd",
                           "--credentials", str(tmp_path / "credentials")], capture_output=True, text=True, timeout=60,
                          cwd=ROOT)
    assert done.returncode == 2 and "are tls's" in done.stderr, done.stderr
