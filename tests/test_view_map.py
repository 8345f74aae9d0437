"""The browser map as a chart, in headless Chromium: axes and scale in metres, the target, a legend of every
colour and marker, positions along each dive, a readable 25-agent page, and ``run --view`` serving the run after.

Checked by content (where the page draws what the record says), with screenshots in
``test-artifacts/`` (tests/test_view_browser.py's fixture and helpers).
"""

from __future__ import annotations

import copy
import json
import math
import signal
import subprocess
import sys
import time
import urllib.request

import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.events import write_record

from .conftest import EXAMPLES, ROOT, pid_alive
from .gyre_check import gyre_at as _gyre_at
from .test_view_browser import ARTIFACTS, _expected_at, _goto, _read_url, _stop, page  # noqa: F401 - the fixture


def grid25(path):
    """A 25-agent scenario: example 3's mission, a 5 x 5 grid 40 m apart led by a1."""
    lines = ['name = "grid25"', "seed = 1", 'strategy = "h1"', 'dissemination = "broadcast"', "", "[mission]",
             "t0 = 0.0", "t_target = 100.0", "epsilon = 10.0", "gamma = 2.5", "u_max = 15.0", "start = [0.0, 0.0]",
             "target = [500.0, 0.0]", "", "[current]", 'model = "normal-per-dive"', "mean = [-1.0, 1.0]",
             "cov = [[0.25, 0.0], [0.0, 0.25]]", "", "[radio]", "range = 90.0", "", "[[agents]]", "id = 1",
             'role = "leader"']
    n = 1
    for i in range(5):
        for j in range(5):
            if (i, j) == (0, 2):
                continue
            n += 1
            lines += ["", "[[agents]]", f"id = {n}", f"offset = [{-40.0 * i}, {40.0 * (j - 2)}]"]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _replay(tmp_path, scn, journal_edit=None, **kw):
    journal: list[dict] = []
    rec = run_inproc(scn, journal=journal, **kw)
    if journal_edit is not None:
        journal = journal_edit(copy.deepcopy(journal))
    run_dir = tmp_path / "run"
    write_record(rec, run_dir, journal)
    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "view", str(run_dir)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, cwd=ROOT)
    return rec, journal, proc


def _screen(page, selector):
    return page.evaluate(f"""(() => {{ const r = document.querySelector("{selector}").getBoundingClientRect();
        return [r.left + r.width / 2, r.top + r.height / 2, r.width]; }})()""")


def test_replay_mid_dive_axes_scale_target_legend(page, tmp_path):
    scn = load_scenario(EXAMPLES / "example3.toml")
    rec, journal, proc = _replay(tmp_path, scn)
    try:
        _goto(page, _read_url(proc, [], 60))
        page.wait_for_function(f"auvView.S.n === {len(journal)}", timeout=30_000)
        assert page.locator("#follow-box").is_hidden()  # no live-only control in a replay
        # mid-dive (2.6 s after the surfacing at 48): where the straight dive puts each, and diving
        page.locator("#slider").fill("50.6")
        page.wait_for_function("+document.body.dataset.t === 50.6", timeout=5_000)
        drawn = {v["agent"]: v for v in page.evaluate("auvView.drawn()")}
        for aid, a in rec["agents"].items():
            x, y = _expected_at(a, 50.6)
            assert (drawn[int(aid)]["x"], drawn[int(aid)]["y"]) == (pytest.approx(x, abs=1e-6), pytest.approx(y, abs=1e-6))
            stop = max((s for s in a["stops"] if s["t"] <= 50.6), key=lambda s: s["t"])
            assert (x, y) != tuple(stop["x"])  # (it moved since the stop)
        assert page.evaluate("[...document.querySelectorAll('g.vehicle')].map(g => g.dataset.surfaced)") == ["false"] * 5
        rows = page.locator("#agents tbody tr").all_inner_texts()
        assert all("diving" in r and "surfaced" not in r for r in rows), rows
        for r in rows:  # no word twice ("lost, surfaced, lost")
            words = r.split("\t")[1].split(", ")
            assert len(words) == len(set(words)), r
        # at the surfacing itself: surfaced
        page.locator("#slider").fill("48")
        page.wait_for_function("+document.body.dataset.t === 48", timeout=5_000)
        assert "true" in page.evaluate("[...document.querySelectorAll('g.vehicle')].map(g => g.dataset.surfaced)")
        # the scale bar is as long on screen as its metres are between two vehicles
        drawn = {v["agent"]: v for v in page.evaluate("auvView.drawn()")}
        p1, p4 = _screen(page, "g.vehicle[data-agent='1'] circle"), _screen(page, "g.vehicle[data-agent='4'] circle")
        px_per_m = math.dist(p1[:2], p4[:2]) / math.dist((drawn[1]["x"], drawn[1]["y"]), (drawn[4]["x"], drawn[4]["y"]))
        metres = float(page.evaluate("document.getElementById('layer-scale').dataset.metres"))
        bar = _screen(page, "#layer-scale path")[2]
        assert bar == pytest.approx(metres * px_per_m, rel=0.03)
        label = page.text_content("#layer-scale text")
        assert label == (f"{metres / 1000:g} km" if metres >= 1000 else f"{metres:g} m")
        # the axes: x labels in metres, increasing left to right, each at its x on screen
        ticks = page.evaluate("[...document.querySelectorAll('.axis-x')].map(t => [+t.textContent, t.getBoundingClientRect().left])")
        assert len(ticks) >= 3 and [v for v, _ in ticks] == sorted(v for v, _ in ticks)
        (v0, s0), (v1, s1) = ticks[0], ticks[-1]
        assert (s1 - s0) / (v1 - v0) == pytest.approx(px_per_m, rel=0.03)
        assert "(m)" in page.text_content("#layer-grid .axis-caption")
        # the target, where the mission says
        target = list(journal[0]["scenario"]["mission"]["target"])
        g = page.locator("g.target")
        assert [float(g.get_attribute("data-x")), float(g.get_attribute("data-y"))] == target
        tc = _screen(page, "g.target circle")
        assert (tc[0] - p1[0]) / px_per_m == pytest.approx(target[0] - drawn[1]["x"], abs=1.0)
        # the legend names every colour and marker drawn
        legend = page.inner_text("#legend")
        for word in ("leader", "follower", "diving", "surfaced", "lost", "dead", "waypoint", "eps", "track",
                     "radio link", "estimate", "target", "scale bar"):
            assert word in legend, word
        used = set(page.evaluate("[...document.querySelectorAll('#map g.vehicle circle')].flatMap(c => "
                                 "[c.getAttribute('fill'), c.getAttribute('stroke')])"))
        shown = set(page.evaluate("[...document.querySelectorAll('#legend circle')].flatMap(c => "
                                  "[c.getAttribute('fill'), c.getAttribute('stroke')])"))
        assert used <= shown, used - shown
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.locator("#slider").fill("50.6")
        page.screenshot(path=str(ARTIFACTS / "view-map-example3-t50.6.png"))
    finally:
        _stop(proc)


def test_replay_of_a_geo_referenced_run_has_lat_lon_axes(page, tmp_path):
    def geo(journal):
        journal[0]["scenario"]["frame"] = {"origin": {"lat": 43.2, "lon": 5.3}}  # made up (the frame of a scenario)
        return journal

    _, journal, proc = _replay(tmp_path, load_scenario(EXAMPLES / "example3.toml"), geo)
    try:
        _goto(page, _read_url(proc, [], 60))
        page.wait_for_function(f"auvView.S.n === {len(journal)}", timeout=30_000)
        lons = page.evaluate("[...document.querySelectorAll('.axis-x')].map(t => t.textContent)")
        lats = page.evaluate("[...document.querySelectorAll('.axis-y')].map(t => t.textContent)")
        assert all(v.endswith("°") for v in lons + lats)
        # x = 0 is the origin's longitude, y = 0 its latitude (ticks fall on round metres)
        assert any(abs(float(v[:-1]) - 5.3) < 1e-9 for v in lons), lons
        assert any(abs(float(v[:-1]) - 43.2) < 1e-9 for v in lats), lats
        # 100 m east is 100 / (R cos 43.2 deg) rad of longitude (the flat local frame, auvfleet.scene.flat_latlon)
        from auvfleet.scene import flat_latlon

        to_latlon = flat_latlon((43.2, 5.3))
        for text in lons:
            x = next(x for x in range(-1000, 1001, 10) if abs(to_latlon(x, 0)[1] - float(text[:-1])) < 6e-6)
            assert x % 50 == 0, (text, x)
        assert "latitude" in page.text_content("#layer-grid .axis-caption")
    finally:
        _stop(proc)


def test_a_25_agent_page_is_readable(page, tmp_path):
    scn = load_scenario(grid25(tmp_path / "grid25.toml"))
    assert len(scn.agents) == 25
    _, journal, proc = _replay(tmp_path, scn)
    try:
        _goto(page, _read_url(proc, [], 60))
        page.wait_for_function(f"auvView.S.n === {len(journal)}", timeout=30_000)
        page.locator("#slider").fill("30")
        page.wait_for_function("+document.body.dataset.t === 30", timeout=5_000)
        assert page.locator("g.vehicle").count() == 25
        # labels: only the leader's shown, the others on hover (each has its tooltip too)
        shown = page.evaluate("[...document.querySelectorAll('g.vehicle .label')].filter(t => "
                              "getComputedStyle(t).display !== 'none').map(t => t.textContent)")
        assert shown == ["a1"], shown
        page.locator("g.vehicle[data-agent='17'] circle").first.hover(force=True)
        assert page.locator("g.vehicle[data-agent='17'] .label").is_visible()
        assert page.locator("g.vehicle[data-agent='17'] title").text_content().startswith("a17: ")
        # the side panel stays inside the window and scrolls
        box = page.evaluate("(() => { const a = document.querySelector('aside'), r = a.getBoundingClientRect();"
                            " return [r.bottom, innerHeight, a.scrollHeight, a.clientHeight]; })()")
        assert box[0] <= box[1] and box[2] > box[3], box
        page.locator("aside").evaluate("a => a.scrollTo(0, a.scrollHeight)")
        assert page.locator("#agents tbody tr", has_text="a25").is_visible()
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "view-map-grid25-t30.png"))
    finally:
        _stop(proc)


def test_run_view_answers_at_once_and_replays_the_run_until_ctrl_c(page, tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / "example3.toml"), "--view",
                             "--out", str(run_dir), "--no-plots"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                            cwd=ROOT)
    lines: list[str] = []
    try:
        url = _read_url(proc, lines, 90)
        t0 = time.monotonic()
        with urllib.request.urlopen(url, timeout=1.0) as r:  # noqa: S310 - loopback: it answers as it is said
            assert r.status == 200
        assert time.monotonic() - t0 < 1.0
        deadline = time.monotonic() + 90
        while not any("replays it until Ctrl-C" in x for x in lines):
            assert proc.poll() is None and time.monotonic() < deadline, lines
            time.sleep(0.1)
        said = [x for x in lines if "replays it until Ctrl-C" in x][0]
        assert said == f"view: the run is over; {url} replays it until Ctrl-C"
        time.sleep(2.0)
        assert proc.poll() is None  # still serving
        _goto(page, url)
        entries = [json.loads(x) for x in (run_dir / "events.jsonl").read_text().splitlines()]
        page.wait_for_function(f"auvView.S.n === {len(entries)}", timeout=30_000)
        page.wait_for_function("auvView.S.mode === 'replay'", timeout=10_000)
        assert page.locator("#follow-box").is_hidden()
        page.locator("#slider").fill("50")
        page.wait_for_function("+document.body.dataset.t === 50", timeout=5_000)
        assert page.locator("g.vehicle").count() == 5
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        _stop(proc)
    record = json.loads((run_dir / "summary.json").read_text())
    for name, p in record["processes"].items():
        assert not pid_alive(p["pid"]), name


def test_a_current_field_is_drawn_where_and_as_it_flows(page, tmp_path):
    """``auvfleet view RUN_DIR --field GRID.json``: an arrow at each grid point, along (u, v), scaled alike."""
    xs, ys = [-100.0 + 100 * i for i in range(7)], [-150.0 + 75 * j for j in range(5)]
    u = [[-0.002 * y for x in xs] for y in ys]  # a made-up eddy about the origin
    v = [[0.002 * x if (x, y) != (0.0, 0.0) else None for x in xs] for y in ys]
    grid = tmp_path / "field.json"
    grid.write_text(json.dumps({"x": xs, "y": ys, "u": u, "v": v}), encoding="utf-8")
    journal: list[dict] = []
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"), journal=journal)
    write_record(rec, tmp_path / "run", journal)
    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "view", str(tmp_path / "run"), "--field", str(grid)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                            cwd=ROOT)
    try:
        _goto(page, _read_url(proc, [], 60))
        page.wait_for_function("document.querySelectorAll('path.current').length > 0", timeout=30_000)
        arrows = page.evaluate("[...document.querySelectorAll('path.current')].map(p => [+p.dataset.x, +p.dataset.y,"
                               " p.getAttribute('d')])")
        want = {(x, y): (u[j][i], v[j][i]) for j, y in enumerate(ys) for i, x in enumerate(xs) if v[j][i] is not None}
        assert {(x, y) for x, y, _ in arrows} == set(want)
        speed = max(math.hypot(*w) for w in want.values())
        for x, y, d in arrows:
            (x0, y0), (x1, y1) = [tuple(map(float, p.split(","))) for p in d[1:].split("M")[0].split("L")]
            assert (x0, -y0) == pytest.approx((x, y))
            wu, wv = want[(x, y)]
            k = 0.8 * 75 / speed  # (the fastest arrow is 0.8 of the smaller grid step)
            assert (x1 - x0, -y1 + y0) == (pytest.approx(wu * k, abs=1e-6), pytest.approx(wv * k, abs=1e-6))
        assert page.locator("#legend-field").is_visible()
        assert float(page.inner_text("#legend-field-speed")) == pytest.approx(speed, abs=0.005)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "view-map-field.png"))
    finally:
        _stop(proc)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"x": [0, 1], "y": [0, 1], "u": [[0, 0]], "v": [[0, 0], [0, 0]]}))
    done = subprocess.run([sys.executable, "-m", "auvfleet.cli", "view", str(tmp_path / "run"), "--field", str(bad)],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2 and "u is not 2 rows of 2" in done.stdout + done.stderr and "Traceback" not in done.stderr


def test_the_scenario_s_own_field_is_drawn_at_the_page_s_time(page, tmp_path):
    """A field scenario (example3-gyre) replayed with no --field: the page draws the run's own field, asked again as
    its time moves; each arrow along omega(x, t) at the run's launch, as the file says by xarray's interpolation."""
    pytest.importorskip("xarray")
    rec, journal, proc = _replay(tmp_path, load_scenario(EXAMPLES / "example3-gyre.toml"))
    try:
        _goto(page, _read_url(proc, [], 60))
        page.wait_for_function(f"auvView.S.n === {len(journal)}", timeout=30_000)
        seen = {}
        for t in (20.0, 80.0):
            page.evaluate(f"auvView.seek({t})")
            page.wait_for_function(f"+document.getElementById('layer-field').dataset.t === {t}", timeout=30_000)
            arrows = page.evaluate("[...document.querySelectorAll('path.current')].map(p => [+p.dataset.x, "
                                   "+p.dataset.y, +p.dataset.u, +p.dataset.v, p.getAttribute('d')])")
            assert len(arrows) >= 100
            xs, ys = sorted({a[0] for a in arrows}), sorted({a[1] for a in arrows})
            # over the mission's box: every start and the target inside it
            assert xs[0] < -100 and xs[-1] > 500 and ys[0] < -100 and ys[-1] > 100
            speed = max(math.hypot(a[2], a[3]) for a in arrows)
            k = 0.8 * min(xs[1] - xs[0], ys[1] - ys[0]) / speed
            for x, y, u, v, d in arrows:  # each drawn along its own (u, v), scaled alike
                (x0, y0), (x1, y1) = [tuple(map(float, p.split(","))) for p in d[1:].split("M")[0].split("L")]
                assert (x0, -y0) == pytest.approx((x, y))
                assert (x1 - x0, y0 - y1) == (pytest.approx(u * k, abs=1e-6), pytest.approx(v * k, abs=1e-6))
            for x, y, u, v, _ in arrows[::37]:  # a few grid points: the file's values there and then
                assert (u, v) == (pytest.approx(_gyre_at(rec, x, y, t)[0], abs=1e-5),
                                  pytest.approx(_gyre_at(rec, x, y, t)[1], abs=1e-5)), (x, y, t)
            assert float(page.inner_text("#legend-field-speed")) == pytest.approx(speed, abs=0.005)
            assert f"at t = {t:g} s" in page.inner_text("#legend-field")
            seen[t] = {(a[0], a[1]): (a[2], a[3]) for a in arrows}
        assert seen[20.0].keys() == seen[80.0].keys() and seen[20.0] != seen[80.0]  # (the gyre moves in time)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "view-map-gyre.png"))
    finally:
        _stop(proc)


def test_no_field_is_drawn_for_a_scenario_without_one(page, tmp_path):
    rec, journal, proc = _replay(tmp_path, load_scenario(EXAMPLES / "example3.toml"))
    try:
        url = _read_url(proc, [], 60)
        _goto(page, url)
        page.wait_for_function(f"auvView.S.n === {len(journal)}", timeout=30_000)
        with urllib.request.urlopen(url + "field?t=10", timeout=10) as r:  # noqa: S310 - the test's own viewer
            assert json.loads(r.read()) is None
        assert page.locator("path.current").count() == 0 and page.locator("#legend-field").is_hidden()
    finally:
        _stop(proc)
