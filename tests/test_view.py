"""The viewer's data path: the journal for observers, merged in order; the record never changes for it.

Over real Zenoh on loopback (bounded in time, every process cleaned up): a run of
example 3 with the viewer attached, and one with a deliberately slow viewer, give the
record of a run without one; the viewer ends up holding the whole journal.
"""

from __future__ import annotations

import json
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from auvfleet.engine import run_inproc
from auvfleet.launcher import LaunchOptions, launch
from auvfleet.view.source import JournalLines, load_run
from auvfleet.protocol import keys
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.events import read_events
from auvfleet.world.observe import parse_chunk
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, pid_alive


def test_journal_lines_merge_in_order_skip_overlaps_and_hold_what_comes_after_a_gap():
    j = JournalLines(mode="live")
    assert not j.merge(0, ["a", "b"])
    assert not j.merge(1, ["b", "c"])  # overlap: only "c" is new
    assert j.merge(5, ["f"])  # 3 and 4 were lost on the way: held, a gap
    assert j.since(0) == ["a", "b", "c"] and j.gap()
    assert not j.merge(3, ["d", "e"])  # the catch-up fills the gap and the held chunk follows
    assert j.since(0) == ["a", "b", "c", "d", "e", "f"] and not j.gap()
    assert j.since(4, limit=1) == ["e"] and j.dropped_chunks == 1


def test_a_reader_waiting_on_the_journal_wakes_for_new_lines_and_pokes_not_for_overlaps():
    j = JournalLines(mode="live")
    j.merge(0, ["a"])
    assert j.wait_beyond(0, timeout=5.0)  # (already more than 0: at once)
    t0 = time.monotonic()
    assert not j.wait_beyond(1, timeout=0.2) and time.monotonic() - t0 >= 0.19  # nothing came: the timeout
    woke: list = []

    def wait() -> None:
        t = time.monotonic()
        woke.append((j.wait_beyond(1, timeout=10.0), time.monotonic() - t))

    for act, want in ((lambda: j.merge(1, ["b"]), True), (lambda: j.poke(), False), (lambda: j.merge(0, ["a"]), None)):
        woke.clear()
        th = threading.Thread(target=wait)
        th.start()
        time.sleep(0.2)
        act()
        th.join(timeout=1.0 if want is not None else 0.5)
        if want is None:  # an overlap adds nothing: the reader sleeps on
            assert th.is_alive() and not woke
            j.poke()
            th.join(timeout=5)
        else:
            assert woke and woke[0][0] is want and woke[0][1] < 5.0, woke
        assert not th.is_alive()
        if want:
            j = JournalLines(mode="live")  # (afresh: one line again)
            j.merge(0, ["a"])


def test_a_chunk_is_its_first_index_then_lines():
    assert parse_chunk(b'7\n{"kind":"a"}\n{"kind":"b"}\n') == (7, ['{"kind":"a"}', '{"kind":"b"}'])
    for bad in (b"x\n{}", b"-1\n{}", b"\xff\n"):
        with pytest.raises(ValueError):
            parse_chunk(bad)


def test_keys_of_the_view():
    assert keys.view_key("f") == "auv/f/world/view" and keys.journal_key("f") == "auv/f/world/journal"
    assert keys.classify("auv/f/world/view", "f") == "view"


def _get_json(url: str, timeout: float = 2.0) -> dict:
    with urllib.request.urlopen(url, timeout=timeout) as r:  # noqa: S310 - loopback only
        return json.loads(r.read())


def _wait_url(said: list[str], deadline: float) -> str:
    while time.monotonic() < deadline:
        for line in said:
            if line.startswith("view: "):
                return line.removeprefix("view: ")
        time.sleep(0.05)
    raise AssertionError(f"the launcher never said the viewer's URL: {said}")


def test_the_record_is_the_same_with_a_viewer_attached_and_the_viewer_has_every_line(tmp_path):
    path = EXAMPLES / "example3.toml"
    scn = load_scenario(path)
    said: list[str] = []
    viewers: list = []
    seen: list[int] = []
    opts = LaunchOptions(scenario_path=path, out_dir=tmp_path, speed=10.0, view_port=0)
    result: dict = {}

    def run() -> None:
        result["rec"] = launch(scn, opts, say=said.append, viewer=viewers)

    th = threading.Thread(target=run)
    th.start()
    try:
        url = _wait_url(said, time.monotonic() + 60)
        deadline = time.monotonic() + 60
        while th.is_alive() and time.monotonic() < deadline:  # watch it while the mission runs
            try:
                seen.append(_get_json(url + "journal?from=0")["count"])
            except OSError:
                pass  # (still starting)
            time.sleep(0.3)
        th.join(timeout=60)
        rec = result["rec"]
        assert rec["complete"] and rec["outcome"] == "complete"
        assert comparable(rec) == comparable(run_inproc(scn))
        assert "view" not in " ".join(rec["processes"])  # the viewer is not one of the fleet's
        # it followed the run live (the count grew while the mission ran) and holds it all in the end
        grew = [n for n in seen if 0 < n]
        assert len(set(grew)) >= 3, seen
        entries, _ = read_events(tmp_path / "events.jsonl")
        deadline = time.monotonic() + 20
        while True:
            got = _get_json(url + "journal?from=0")
            if got["count"] == len(entries) or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert got["entries"] == entries
    finally:
        th.join(timeout=60)
        for v in viewers:
            v.terminate()
            v.wait(timeout=10)
    assert all(not pid_alive(v.pid) for v in viewers)


def test_a_slow_viewer_is_dropped_not_waited_for(tmp_path):
    """A subscriber whose callback takes 0.5 s a chunk: the world never waits, the record is the same."""
    import zenoh

    from auvfleet.protocol.zenoh_config import make_config

    path = EXAMPLES / "example3.toml"
    scn = load_scenario(path)
    opts = LaunchOptions(scenario_path=path, out_dir=tmp_path, speed=25.0)
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(rec=launch(scn, opts, say=lambda s: None)))
    th.start()
    got: list[int] = []
    session = None
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "run.json").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        run = json.loads((tmp_path / "run.json").read_text())

        def slow(sample) -> None:
            got.append(parse_chunk(sample.payload.to_bytes())[0])
            time.sleep(0.5)

        session = zenoh.open(make_config(mode="client", connect=[run["endpoint"]]))
        sub = session.declare_subscriber(keys.view_key(run["fleet"]), slow)
        th.join(timeout=90)
        assert not th.is_alive()
        rec = result["rec"]
        # the mission took its paced 4 s, not the 0.5 s x chunks a world waiting on this viewer would
        assert rec["mission_s"] < 12, rec["mission_s"]
        assert comparable(rec) == comparable(run_inproc(scn))
        sub.undeclare()
    finally:
        th.join(timeout=60)
        if session is not None:
            session.close()
    entries, _ = read_events(tmp_path / "events.jsonl")
    published = int(_published(tmp_path / "world.log"))
    assert got, "the slow viewer received nothing: it was never attached"
    assert len(got) < published, (len(got), published)  # it could not keep up: chunks were dropped for it


def _published(world_log: Path) -> str:
    import re

    m = re.search(r"view: (\d+) chunks published \(", world_log.read_text())
    assert m, "the world says how many view chunks it published"
    return m[1]


def test_a_replay_reads_the_run_directory(tmp_path):
    from auvfleet.world.events import write_record

    journal: list[dict] = []
    rec = run_inproc(load_scenario(EXAMPLES / "example1.toml"), journal=journal)
    write_record(rec, tmp_path, journal)
    j = load_run(tmp_path)
    assert j.mode == "replay" and "complete" in j.status
    assert [json.loads(x) for x in j.since(0)] == json.loads(json.dumps(journal))


def test_a_frozen_observer_never_blocks_the_feed():
    """40 MB put on a feed whose only subscriber is frozen: dropped at once (with BLOCK: 5 s a put, measured)."""
    import zenoh

    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import free_loopback_port, loopback_endpoint, make_config

    endpoint = loopback_endpoint(free_loopback_port())
    release = threading.Event()
    got: list[int] = []

    def frozen(sample) -> None:
        got.append(1)
        release.wait(20)

    with Bus(make_config(mode="router", listen=[endpoint])) as world:
        feed = world.declare_feed("auv/t/world/view")
        assert not feed.wanted  # nobody subscribes: a run without a viewer puts nothing
        viewer = zenoh.open(make_config(mode="client", connect=[endpoint]))
        try:
            sub = viewer.declare_subscriber("auv/t/world/view", frozen)
            deadline = time.monotonic() + 5
            while not feed.wanted and time.monotonic() < deadline:
                time.sleep(0.01)
            assert feed.wanted
            t0 = time.monotonic()
            for _ in range(600):
                feed.put(b"x" * 65_000)
            elapsed = time.monotonic() - t0
            assert elapsed < 2.0, f"600 puts took {elapsed:.1f} s: the feed waited for a frozen subscriber"
            release.set()
            sub.undeclare()
            deadline = time.monotonic() + 5
            while feed.wanted and time.monotonic() < deadline:
                time.sleep(0.01)
            assert not feed.wanted  # it went: the world stops putting
        finally:
            release.set()
            viewer.close()


def test_the_feed_is_not_wanted_by_its_own_sessions_wildcard_subscriber():
    """The world subscribes to auv/<fleet>/** itself: that must not count as a viewer (a run nobody watches puts nothing)."""
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import free_loopback_port, loopback_endpoint, make_config

    endpoint = loopback_endpoint(free_loopback_port())
    with Bus(make_config(mode="router", listen=[endpoint])) as world:
        world.subscribe("auv/t/**", "fleet", remote_only=True)
        feed = world.declare_feed("auv/t/world/view")
        time.sleep(0.3)
        assert not feed.wanted


def test_view_refuses_what_it_cannot_watch(tmp_path):
    import subprocess
    import sys

    from .conftest import ROOT

    def view(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "auvfleet.cli", "view", *args], capture_output=True, text=True,
                              timeout=60, cwd=ROOT)

    done = view("nowhere")
    assert done.returncode == 2 and "not a run directory" in done.stderr
    done = view(str(tmp_path))  # a directory without events.jsonl
    assert done.returncode == 2 and "no events.jsonl" in done.stderr
