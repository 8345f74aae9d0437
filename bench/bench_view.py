"""The viewer's cost to the mission, and the page's update rate with 100 agents.

1. **Cost of an attached viewer** (example 3's mission phase, record ``mission_s`` and
   ``world_cpu_s``): runs back to back, alternating, with agent 5 left external
   (``--external-agent``) so the bench can start it only once the viewer is attached:
   *bare* (nobody watches), *viewer* (an ``auvfleet view --idle`` process, as ``run --view``
   starts it, subscribed and caught up) and, where Debian's Chromium and Playwright are
   there, *viewer+page* (headless Chromium showing the live page too), *foxglove* (an
   ``auvfleet foxglove --idle`` process, and a WebSocket client subscribed to all its
   channels, on a thread of the idle class: it stands for a Foxglove app, whose own cost is
   not the server's), *foxglove+client* (the same, the client at normal priority, as a
   Foxglove app on the fleet's own machine would be), *foxglove@X* (the server with
   ``--cpu-share X``; 0: no budget). Full speed (``--speed``: paced): the mission takes
   what the messaging allows, the case where a viewer could cost the most. Target: a
   viewer adds under 10 % to the world's CPU over the mission and to the mission's wall
   time, by the ratio of the medians and by the median of the rounds' ratios.
2. **The page's update rate with 100 agents**: the 100-agent grid of bench_fleet
   (21 rounds) run in process, replayed in headless Chromium at 20x: renders a second
   and the time of one render (mean and max: the reducer's state at T, every
   vehicle, track, disc, link and the side panel).

Run from the repository root::

    .venv/bin/python -m bench.bench_view [--repeat 5] [--modes ...] [--scenario example3] [--speed X] [--no-browser] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

from bench.bench_run import cpu_ticks, load_average, steal_share
from auvfleet.protocol import keys
from auvfleet.signals import end_process

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class BenchError(RuntimeError):
    """A benchmark step could not be measured."""


def _browser():
    if not os.path.exists(CHROMIUM):
        return None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None
    return sync_playwright


def _wait_count(url: str, at_least: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url + "journal?from=0", timeout=2) as r:  # noqa: S310 - loopback
                if json.loads(r.read())["count"] >= at_least:
                    return
        except OSError:
            pass
        time.sleep(0.1)
    raise BenchError(f"the viewer at {url} never held {at_least} lines")


def _threads_cpu_ns(pid: int) -> dict[str, int]:
    """A live process's CPU time so far by thread name (ns on a CPU, from /proc/<pid>/task/*/schedstat)."""
    out: dict[str, int] = {}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            name = (task / "comm").read_text().strip()
            ns = int((task / "schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue
        name = "tokio" if name.startswith("tokio") else name
        out[name] = out.get(name, 0) + ns
    return out


def _cpu_s(pid: int) -> float | None:
    """A live process's CPU time so far (user + system), from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _FoxgloveClient:
    """A Foxglove WebSocket client on a thread: subscribes to every channel advertised, counts what arrives."""

    def __init__(self, url: str, *, idle: bool = True) -> None:
        self.url, self.count, self.idle = url, 0, idle
        self.last_at = 0.0  # (monotonic) when the last message came
        self.header = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: __import__("asyncio").run(self._run()), daemon=True)
        self._thread.start()

    async def _run(self) -> None:
        import asyncio

        import websockets

        if self.idle:  # (this thread only: it stands for a Foxglove app, whose own cost is not the server's)
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))

        deadline = time.monotonic() + 60
        while True:
            try:
                ws = await websockets.connect(self.url, subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"],
                                              max_size=None, open_timeout=2)
                break
            except (OSError, websockets.InvalidHandshake):
                if time.monotonic() > deadline:
                    return
                await asyncio.sleep(0.1)
        header = None
        async with ws:
            while not self._stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), timeout=0.2)
                except asyncio.TimeoutError:
                    continue
                except websockets.ConnectionClosed:  # (the server ended)
                    return
                if isinstance(raw, bytes):
                    self.count += 1
                    self.last_at = time.monotonic()
                    if raw[0] == 1 and int.from_bytes(raw[1:5], "little") == header:
                        self.header.set()
                    continue
                msg = json.loads(raw)
                if msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        if ch["topic"] == "/world/header":
                            header = ch["id"]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": ch["id"], "channelId": ch["id"]} for ch in msg["channels"]]}))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


def one_run(mode: str, work: Path, pw: Any = None, *, scenario: str = "example3",
            speed: float | None = None) -> dict[str, Any]:
    """A shipped scenario (example 3) over Zenoh with its last agent started by the bench once the viewer (if any) is
    attached; ``speed``: paced (``run --speed``), else full speed."""
    from auvfleet.launcher import LaunchOptions, launch, view_command
    from auvfleet.protocol.scenario import load_scenario

    from auvfleet.shipped import resolve

    path = Path(resolve(scenario))
    scn = load_scenario(path)
    *_, before, last = sorted(a.id for a in scn.agents)
    out = Path(tempfile.mkdtemp(prefix=f"view-{mode}-", dir=work))
    said: list[str] = []
    opts = LaunchOptions(scenario_path=path, out_dir=out, external=[last], external_timeout=120, speed=speed)
    result: dict[str, Any] = {}
    watch: dict[str, Any] = {}  # the watcher's pid, and its threads' CPU when the world said the mission was done

    def on_progress(progress: dict[str, Any]) -> None:
        if progress.get("done") and "pid" in watch and "done" not in watch:
            watch["done"] = _threads_cpu_ns(watch["pid"])

    th = threading.Thread(target=lambda: result.update(rec=launch(scn, opts, say=said.append,
                                                                  on_progress=on_progress)))
    th.start()
    viewer = agent = browser = session = fox = None
    counted: list[int] = []
    try:
        deadline = time.monotonic() + 60
        start = f"start agent {last}: "
        while not any(s.startswith(start) for s in said) and time.monotonic() < deadline:
            time.sleep(0.02)
        cmd = shlex.split(next(s for s in said if s.startswith(start)).removeprefix(start))
        # once the launcher has started its agents (its zygote ends what it finds under the fleet's name)
        run: dict[str, Any] = {}
        while f"agent-{before}" not in run.get("pids", {}) and time.monotonic() < deadline:
            time.sleep(0.02)
            try:
                run = json.loads((out / "run.json").read_text())
            except (OSError, ValueError):
                pass
        if mode in ("subscriber", "connected"):  # a Zenoh session in this process: the world's side of the cost alone
            import zenoh

            from auvfleet.protocol.zenoh_config import make_config

            session = zenoh.open(make_config(mode="client", connect=[run["endpoint"]]))
            sub = session.declare_subscriber(
                keys.view_key(run["fleet"]) if mode == "subscriber" else "auv/nobody/here",
                lambda sample: counted.append(len(sample.payload)))
        elif mode in ("foxglove", "foxglove+client") or mode.startswith("foxglove@"):
            # auvfleet foxglove (as run --foxglove starts it; foxglove@X: with --cpu-share X) and a client subscribed to all
            from auvfleet.launcher import foxglove_command
            from auvfleet.protocol.zenoh_config import free_loopback_port

            port = free_loopback_port()
            cmd_fox = foxglove_command(run["endpoint"], run["fleet"], port=port) + (
                ["--cpu-share", mode.partition("@")[2]] if "@" in mode else [])
            viewer = subprocess.Popen(cmd_fox, stdout=open(out / "foxglove.out", "wb"), stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)
            fox = _FoxgloveClient(f"ws://127.0.0.1:{port}", idle=mode != "foxglove+client")
            fox.header.wait(60)  # subscribed, and caught up with the header
            if not fox.header.is_set():
                raise BenchError("foxglove: the client never got the header")
        elif mode != "bare":
            from auvfleet.protocol.zenoh_config import free_loopback_port

            port = free_loopback_port()
            viewer = subprocess.Popen(view_command(run["endpoint"], run["fleet"], port=port), stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, start_new_session=True)
            url = f"http://127.0.0.1:{port}/"
            _wait_count(url, 1, 60)  # subscribed, and caught up with the header
            if mode == "viewer+page":
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
                page = browser.new_page()
                page.goto(url)
                page.wait_for_function("auvView.S.n >= 1", timeout=30_000)
        watched_from = _threads_cpu_ns(viewer.pid) if viewer is not None else {}
        if viewer is not None:
            watch["pid"] = viewer.pid
        agent = subprocess.Popen(cmd, stdout=open(out / f"agent-{last}.out", "wb"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True)
        th.join(timeout=120)
        ended_at = time.monotonic()
        if viewer is not None:  # (the watcher's CPU from the last agent's start to the run's end: the mission and its tail)
            to = _threads_cpu_ns(viewer.pid)
            watched = {k: (v - watched_from.get(k, 0)) / 1e6 for k, v in to.items()}
            result["watcher_ms"] = {k: round(v, 2) for k, v in sorted(watched.items()) if v > 0}
            if "done" in watch:  # (to the world's last progress message: the mission itself)
                inside = {k: (v - watched_from.get(k, 0)) / 1e6 for k, v in watch["done"].items()}
                result["mission_watcher_ms"] = round(sum(inside.values()), 2)
                result["mission_watcher_threads"] = {k: round(v, 2) for k, v in sorted(inside.items()) if v > 0}
        if th.is_alive() or "rec" not in result:
            raise BenchError(f"{mode}: the run did not end; agent {last}: {(out / f'agent-{last}.out').read_text()[-800:]}")
        rec = result["rec"]
        if not rec["complete"]:
            raise BenchError(f"{mode}: {rec.get('aborted')}")
        fig = {"mode": mode, "mission_s": rec["mission_s"], "world_cpu_s": rec["world_cpu_s"]}

        said_put = re.search(r"view: (\d+) chunks published \(([\d.]+) ms putting them; (\d+) journal queries "
                             r"answered; the feed's thread ([\d.]+) ms of CPU", (out / "world.log").read_text())
        if said_put:
            fig["view_puts"], fig["view_put_ms"] = int(said_put[1]), float(said_put[2])
            fig["view_queries"], fig["feed_cpu_ms"] = int(said_put[3]), float(said_put[4])
            # the feed thread's share of the world's CPU, measured within this one run (its worker's part of
            # sending the chunks is not in it; the thread's CPU includes the catch-up before the mission)
            fig["feed_cpu_share"] = fig["feed_cpu_ms"] / 1e3 / rec["world_cpu_s"]
        if viewer is not None:
            fig["viewer_cpu_s"] = _cpu_s(viewer.pid)
            fig["watcher_mission_ms"] = round(sum(result.get("watcher_ms", {}).values()), 2)
            fig["watcher_threads_ms"] = result.get("watcher_ms", {})
            if "mission_watcher_ms" in result:
                fig["watcher_in_mission_ms"] = result["mission_watcher_ms"]
                fig["watcher_in_mission_threads_ms"] = result["mission_watcher_threads"]
        if fox is not None:  # (once nothing more comes for 0.5 s: the server catches up after the mission)
            seen, quiet_from = fox.count, time.monotonic()
            while time.monotonic() - quiet_from < 0.5 and time.monotonic() - ended_at < 20:
                time.sleep(0.05)
                if fox.count != seen:
                    seen, quiet_from = fox.count, time.monotonic()
            fig["foxglove_messages"] = fox.count
            fig["foxglove_lag_s"] = round(max(0.0, fox.last_at - ended_at), 3)  # the last message after the run's end
            held = re.findall(r"after holding ([\d.]+) s", (out / "foxglove.out").read_text(errors="replace"))
            fig["foxglove_held_s"] = sum(float(h) for h in held)  # (the server's own word: behind the fleet so long)
        if session is not None:
            fig["received"] = len(counted)
        if mode == "viewer+page":
            fig["page_entries"] = page.evaluate("auvView.S.n")
        return fig
    finally:
        th.join(timeout=60)
        for p in (agent, viewer):
            end_process(p)
        if browser is not None:
            browser.close()
        if fox is not None:
            fox.close()
        if session is not None:
            sub.undeclare()
            session.close()


def page_rate(n: int, work: Path, pw: Any, *, seconds: float = 4.0) -> dict[str, Any]:
    """Replay of the n-agent grid at 20x in headless Chromium: renders a second and ms a render."""
    from auvfleet.engine import run_inproc
    from bench.bench_fleet import grid_scenario
    from auvfleet.world.events import write_record

    journal: list[dict[str, Any]] = []
    rec = run_inproc(grid_scenario(n, dissemination="broadcast"), journal=journal)
    run_dir = work / f"grid{n}"
    write_record(rec, run_dir, journal)
    from auvfleet.protocol.zenoh_config import free_loopback_port

    port = free_loopback_port()
    viewer = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "view", str(run_dir), "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                              start_new_session=True)
    try:
        _wait_count(f"http://127.0.0.1:{port}/", len(journal), 60)
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1300, "height": 800})
            t0 = time.perf_counter()
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_function(f"auvView.S.n === {len(journal)}", timeout=60_000)
            loaded_s = time.perf_counter() - t0
            page.select_option("#speed", "20")
            page.evaluate("auvView.view.stats.renders = 0; auvView.view.stats.maxRenderMs = 0")
            page.click("#play")
            t0 = time.perf_counter()
            samples = []
            while time.perf_counter() - t0 < seconds:
                time.sleep(0.1)
                samples.append(page.evaluate("auvView.view.stats.renderMs"))
            stats = page.evaluate("auvView.view.stats")
            wall = time.perf_counter() - t0
            return {"agents": n, "entries": len(journal), "journal_bytes": (run_dir / "events.jsonl").stat().st_size,
                    "load_s": loaded_s, "renders_per_s": stats["renders"] / wall,
                    "render_ms_mean": statistics.fmean(samples), "render_ms_max": stats["maxRenderMs"]}
        finally:
            browser.close()
    finally:
        viewer.send_signal(signal.SIGTERM)
        try:
            viewer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            viewer.kill()
            viewer.wait(timeout=5)


def summarize(figs: list[dict[str, Any]], modes: list[str], *, load_before: Any = None,
              load_after: Any = None) -> dict[str, Any]:
    """Medians by mode and what each mode costs against ``bare``, in the world's CPU over the mission.

    The world's CPU time (the record's ``world_cpu_s``: process time of all its threads
    from the mission's start to its end) is the figure: the wall time of a 0.2 s mission
    on a shared machine moves by 2-5x from run to run. Two ratios: of the medians, and
    the median of each round's ratio (a round runs every mode back to back, so a load
    that drifts during the bench cancels out of it).
    """
    med = {m: {k: statistics.median(f[k] for f in figs if f["mode"] == m) for k in ("mission_s", "world_cpu_s")}
           for m in modes}
    others = [m for m in modes if m != "bare"]
    cost = {m: med[m]["mission_s"] / med["bare"]["mission_s"] - 1 for m in others}
    cpu_cost = {m: med[m]["world_cpu_s"] / med["bare"]["world_cpu_s"] - 1 for m in others}
    bare = {f["round"]: f["world_cpu_s"] for f in figs if f["mode"] == "bare"}
    paired = {m: statistics.median(f["world_cpu_s"] / bare[f["round"]] - 1 for f in figs
                                   if f["mode"] == m and f["round"] in bare) for m in others}
    bare_wall = {f["round"]: f["mission_s"] for f in figs if f["mode"] == "bare"}
    paired_wall = {m: statistics.median(f["mission_s"] / bare_wall[f["round"]] - 1 for f in figs
                                        if f["mode"] == m and f["round"] in bare_wall) for m in others}
    share = {m: statistics.median(f["feed_cpu_share"] for f in figs if f["mode"] == m and "feed_cpu_share" in f)
             for m in others if any(f["mode"] == m and f.get("view_puts") for f in figs)}
    return {"feed_cpu_share": share, "load_before": load_before, "load_after": load_after, "runs": figs, "median": med, "cost": cost,
            "world_cpu_cost": cpu_cost, "paired_cpu_cost": paired, "paired_wall_cost": paired_wall,
            "target_met": {m: max(cpu_cost[m], paired[m]) < 0.10 for m in others},
            "wall_target_met": {m: max(cost[m], paired_wall[m]) < 0.10 for m in others}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-browser", action="store_true")
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--scenario", default="example3", help="a shipped scenario (its last agent started by the bench)")
    ap.add_argument("--speed", type=float, default=None, help="paced at X times wall time (default: full speed)")
    ap.add_argument("--modes", default="bare,subscriber,viewer,viewer+page,foxglove",
                    help="of bare, connected (a Zenoh session in the bench, subscribed elsewhere), subscriber (to the view), "
                         "viewer, viewer+page, foxglove, foxglove+client, foxglove@X (its --cpu-share X; 0: no limit)")
    args = ap.parse_args(argv)
    sp = None if args.no_browser else _browser()
    modes = [m for m in args.modes.split(",") if m != "viewer+page" or sp is not None]
    if "bare" not in modes:
        raise SystemExit("--modes: bare is what the others are compared with")
    figs: list[dict[str, Any]] = []
    rate = None
    load0, ticks0 = load_average(), cpu_ticks()
    with tempfile.TemporaryDirectory(prefix="bench-view-") as tmp:
        work = Path(tmp)
        ctx = sp() if sp is not None else None
        pw = ctx.__enter__() if ctx is not None else None
        try:
            for r in range(args.repeat):
                for mode in modes:
                    figs.append({**one_run(mode, work, pw, scenario=args.scenario, speed=args.speed), "round": r})
            if pw is not None:
                rate = page_rate(args.agents, work, pw)
        finally:
            if ctx is not None:
                ctx.__exit__(None, None, None)
    report = summarize(figs, modes, load_before=load0, load_after=load_average())
    report["steal"] = steal_share(ticks0, cpu_ticks())
    report["page"] = rate
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"{args.scenario}{f' at --speed {args.speed:g}' if args.speed else ''}, mission phase, {args.repeat} rounds of {', '.join(modes)} "
          f"(load {report['load_before']} before, {report['load_after']} after"
          + (f"; the host took {report['steal'] * 100:.1f} % of the CPU time as steal" if report["steal"] is not None
             else "") + ")")
    for m in modes:
        cpu = [f["world_cpu_s"] * 1000 for f in figs if f["mode"] == m]
        line = (f"  {m:12s} world cpu {report['median'][m]['world_cpu_s'] * 1000:6.1f} ms "
                f"({min(cpu):.1f}-{max(cpu):.1f})  mission {report['median'][m]['mission_s'] * 1000:6.1f} ms")
        if m in report["world_cpu_cost"]:
            line += (f"  world cpu {report['world_cpu_cost'][m] * 100:+.1f} % (medians), "
                     f"{report['paired_cpu_cost'][m] * 100:+.1f} % (median of rounds); wall {report['cost'][m] * 100:+.1f} "
                     f"/ {report['paired_wall_cost'][m] * 100:+.1f} %")
        if m in report["feed_cpu_share"]:
            line += f"; the feed's thread {report['feed_cpu_share'][m] * 100:.1f} % of the world's CPU (within each run)"
        print(line)
        watched = [f for f in figs if f["mode"] == m and "watcher_mission_ms" in f]
        if watched:
            names = sorted({k for f in watched for k in f["watcher_threads_ms"]})
            per = ", ".join(f"{k} {statistics.median(f['watcher_threads_ms'].get(k, 0.0) for f in watched):.1f}"
                            for k in names)
            inside = [f["watcher_in_mission_ms"] for f in watched if "watcher_in_mission_ms" in f]
            print(f"  {'':12s} the watcher's CPU from the mission's start to the run's end: "
                  f"{statistics.median(f['watcher_mission_ms'] for f in watched):.1f} ms, median ({per})"
                  + (f"; to the mission's end (the world's last progress) {statistics.median(inside):.1f} ms"
                     if inside else ""))
        fox = [f for f in figs if f["mode"] == m and "foxglove_messages" in f]
        if fox:
            print(f"  {'':12s} the client got {min(f['foxglove_messages'] for f in fox)}-"
                  f"{max(f['foxglove_messages'] for f in fox)} messages, the last "
                  f"{statistics.median(f['foxglove_lag_s'] for f in fox) * 1000:.0f} ms after the run's end (median; "
                  f"max {max(f['foxglove_lag_s'] for f in fox) * 1000:.0f} ms); the server held back "
                  f"{statistics.median(f['foxglove_held_s'] for f in fox):.2f} s while the fleet ran (median; max "
                  f"{max(f['foxglove_held_s'] for f in fox):.2f} s)")
    for m in (m for m in modes if m != "bare"):
        print(f"  target: {m} adds < 10 % to the world's CPU over the mission (both ways) -> "
              f"{'met' if report['target_met'][m] else 'MISSED'}; to the mission's wall time -> "
              f"{'met' if report['wall_target_met'][m] else 'MISSED'}")
    if rate:
        print(f"page, {rate['agents']} agents ({rate['entries']} entries, {rate['journal_bytes'] / 1e6:.1f} MB): "
              f"loaded in {rate['load_s']:.2f} s, {rate['renders_per_s']:.0f} renders/s at 20x, "
              f"{rate['render_ms_mean']:.1f} ms a render (max {rate['render_ms_max']:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
