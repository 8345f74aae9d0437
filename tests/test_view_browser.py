"""The viewer in a real browser: headless Chromium (Debian's, driven by Playwright) on the live page and a replay.

Skipped, with the reason, only where Chromium or Playwright cannot be had (.ci/run
installs Debian's chromium when it is missing). Screenshots are saved to
``test-artifacts/`` (or $AUVFLEET_ARTIFACTS).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from auvfleet.engine import run_inproc
from auvfleet.signals import end_process
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.events import write_record

from .conftest import EXAMPLES, ROOT, pid_alive

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = Path(os.environ.get("AUVFLEET_ARTIFACTS", ROOT / "test-artifacts"))
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture
def page(tmp_path):
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install -y chromium; .ci/run does)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        pytest.skip(f"the playwright package is not installed ({exc})")
    with sync_playwright() as pw:
        browser = pw.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"), executable_path=CHROMIUM, args=FLAGS, headless=True,
            viewport={"width": 1300, "height": 800},
        )
        try:
            pg = browser.new_page()
            errors: list[str] = []
            pg.on("pageerror", lambda e: errors.append(str(e)))
            yield pg
            assert not errors, errors
        finally:
            browser.close()


def _read_url(proc: subprocess.Popen, lines: list[str], timeout: float) -> str:
    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in lines:
            if line.startswith("view: http://127.0.0.1:"):
                return line.removeprefix("view: ")
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f"no viewer URL said: {lines}")


def _goto(page, url: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while True:  # the viewer process may still be starting
        try:
            page.goto(url, timeout=5000)
            return
        except Exception:  # noqa: BLE001 - playwright's error for a refused connection
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)


def _stop(proc: subprocess.Popen) -> None:
    end_process(proc, sig=signal.SIGINT, grace=20)


def test_live_page_of_example3_over_zenoh_shows_five_vehicles_time_and_a_killed_follower(page, tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / "example3.toml"), "--view", "--speed", "4",
         "--out", str(run_dir), "--no-plots"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, cwd=ROOT,
    )
    lines: list[str] = []
    try:
        url = _read_url(proc, lines, 60)
        _goto(page, url)
        page.wait_for_function("document.body.dataset.vehicles === '5' && document.querySelectorAll('g.vehicle').length === 5",
                               timeout=30_000)
        t1 = float(page.evaluate("document.body.dataset.t"))
        page.wait_for_function(f"+document.body.dataset.t > {t1} + 4", timeout=20_000)  # virtual time advances
        assert page.evaluate("auvView.S.mode") == "live"
        pids = json.loads((run_dir / "run.json").read_text())["pids"]
        os.kill(pids["agent-5"], signal.SIGKILL)  # a follower
        page.wait_for_selector("g.vehicle[data-agent='5'][data-status='dead']", state="attached", timeout=20_000)
        drawn = {v["agent"]: v for v in page.evaluate("auvView.drawn()")}
        assert set(drawn) == {1, 2, 3, 4, 5} and drawn[5]["status"] == "dead"
        assert all(drawn[i]["status"] != "dead" for i in (1, 2, 3, 4))
        assert "a5" in page.inner_text("#agents") and "dead" in page.inner_text("#agents")
        # smoothly (not a round, 4 s, at a time), the vehicles diving between their surfacings
        samples = []
        for _ in range(40):
            samples.append(page.evaluate("[+document.body.dataset.t, [...document.querySelectorAll('g.vehicle')]"
                                         ".map(g => g.dataset.surfaced), document.getElementById('instant').textContent,"
                                         " document.getElementById('frames').innerText]"))
            time.sleep(0.05)
        times = sorted({round(t, 3) for t, _, _, _ in samples})
        inside = {}  # the times shown strictly inside a round (between two surfacings, 4 s apart)
        for t in times:
            if t % 4 > 0.2:
                inside.setdefault(t // 4, []).append(t)
        assert any(len(v) >= 2 for v in inside.values()), times
        assert any("false" in surf for t, surf, _, _ in samples if t % 4 > 0.2)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "view-live-example3.png"))
        deadline = time.monotonic() + 60
        while not any("replays it until Ctrl-C" in x for x in lines):  # the run is over: the page stays
            assert proc.poll() is None and time.monotonic() < deadline, lines
            time.sleep(0.1)
        # the radio line of each instant shown: that instant's counters, or that they are still coming
        journal = [json.loads(x) for x in (run_dir / "events.jsonl").read_text().splitlines()]
        totals = [e for e in journal if e["kind"] == "totals"]
        for _, _, instant, frames in samples:
            radio = [x for x in frames.splitlines() if x.startswith("radio: ")]
            if instant == "-" or not radio or "counting" in radio[0]:
                continue
            ti = float(instant)
            now = [e for e in totals if e["t"] == ti][-1]["radio"]
            was = ([e for e in totals if e["t"] < ti] or [{"radio": {}}])[-1]["radio"]
            assert radio[0].startswith(f"radio: {now['frames_tx'] - was.get('frames_tx', 0)} frames sent, "), (ti, radio)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 3  # degraded: the follower died, the mission ran to its end
    finally:
        _stop(proc)
    record = json.loads((run_dir / "summary.json").read_text())
    assert record["agents"]["5"]["status"] == "dead"
    for name, p in record["processes"].items():
        assert not pid_alive(p["pid"]), name


def _expected_at(agent: dict, t: float) -> tuple[float, float]:
    """The true position at t from the record's stops: surfaced until t_depart, then a straight dive (eq. 2.9)."""
    stops = agent["stops"]
    i = max(n for n, s in enumerate(stops) if s["t"] <= t)
    s = stops[i]
    dep = s["t_depart"]
    if i + 1 == len(stops) or dep is None or t <= dep:
        return tuple(s["x"])
    nxt = stops[i + 1]
    f = (t - dep) / (nxt["t"] - dep)
    return (s["x"][0] + (nxt["x"][0] - s["x"][0]) * f, s["x"][1] + (nxt["x"][1] - s["x"][1]) * f)


def test_replay_scrubbed_to_50_s_draws_the_records_positions_and_lists_the_frames(page, tmp_path):
    journal: list[dict] = []
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"), journal=journal)
    run_dir = tmp_path / "run"
    write_record(rec, run_dir, journal)
    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "view", str(run_dir)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                            cwd=ROOT)
    lines: list[str] = []
    try:
        url = _read_url(proc, lines, 60)
        _goto(page, url)
        page.wait_for_function(f"auvView.S.n === {len(journal)}", timeout=30_000)
        assert page.evaluate("auvView.S.mode") == "replay"
        page.locator("#slider").fill("50")  # scrub with the slider, as a user does
        page.wait_for_function("+document.body.dataset.t === 50", timeout=5_000)
        drawn = {v["agent"]: v for v in page.evaluate("auvView.drawn()")}
        assert set(drawn) == {1, 2, 3, 4, 5}
        for aid, a in rec["agents"].items():
            x, y = _expected_at(a, 50.0)
            assert drawn[int(aid)]["x"] == pytest.approx(x, abs=1e-6), aid
            assert drawn[int(aid)]["y"] == pytest.approx(y, abs=1e-6), aid
        # the frames exchanged at the instant (the last one at or before t = 50), listed beside the map
        instant = max(e["t"] for e in journal if e["kind"] == "actions" and e["t"] <= 50)
        want = [f"a{e['agent']}: {' '.join(e['out'])}" for e in journal if e["kind"] == "actions" and e["t"] == instant]
        listed = page.locator("#frames .frame").all_inner_texts()
        assert listed[: len(want)] == want and float(page.inner_text("#instant")) == instant
        # and the radio frames of that instant: the counters at its end less those at the end of the one before
        totals = [e for e in journal if e["kind"] == "totals"]
        now = [e for e in totals if e["t"] == instant][-1]["radio"]
        was = ([e for e in totals if e["t"] < instant] or [{"radio": {}}])[-1]["radio"]
        sent = now.get("frames_tx", 0) - was.get("frames_tx", 0)
        assert sent > 0 and listed[len(want)].startswith(f"radio: {sent} frames sent, ")
        # scrubbing back moves them back: at t = 0 they are at their starts
        page.locator("#slider").fill("0")
        page.wait_for_function("+document.body.dataset.t === 0", timeout=5_000)
        drawn0 = {v["agent"]: v for v in page.evaluate("auvView.drawn()")}
        assert all((drawn0[int(i)]["x"], drawn0[int(i)]["y"]) == tuple(a["stops"][0]["x"]) for i, a in rec["agents"].items())
        page.locator("#slider").fill("50")
        page.wait_for_function("+document.body.dataset.t === 50", timeout=5_000)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "view-replay-example3-t50.png"))
    finally:
        _stop(proc)


def test_replay_shows_an_agent_dead_then_restarted_and_resynced(page, tmp_path):
    rec_journal: list[dict] = []
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"), kill={3: 30.0}, revive={3: (45.0, "restart")},
                     journal=rec_journal)
    (back,) = rec["agents"]["3"]["rejoins"]
    run_dir = tmp_path / "run"
    write_record(rec, run_dir, rec_journal)
    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "view", str(run_dir)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                            cwd=ROOT)
    try:
        _goto(page, _read_url(proc, [], 60))
        page.wait_for_function(f"auvView.S.n === {len(rec_journal)}", timeout=30_000)
        a3 = "g.vehicle[data-agent='3']"
        page.locator("#slider").fill("40")
        page.wait_for_selector(f"{a3}[data-status='dead']", state="attached", timeout=5_000)
        page.locator("#slider").fill(str(back["t"] + 2))
        page.wait_for_selector(f"{a3}[data-status='running']", state="attached", timeout=5_000)
        row = page.locator("#agents tr", has_text="a3").inner_text()
        assert "restarted x1" in row
        assert f"a3 resynced (k={back['k']})" in page.inner_text("#events")
    finally:
        _stop(proc)
