"""What a live Foxglove server spends encoding a run: the SDK's objects against the messages written directly.

Example 3 run in process once; its journal lines are then fed, as the server feeds
them (auvfleet/live_foxglove.py ``Publisher``: each line parsed, its messages made and
logged on the SDK's channels of a context without a server), to a publisher whose
scene builds every message from the Foxglove SDK's objects (``SdkEncoder``, the
reference) and to one that writes them directly (``WireEncoder``, the default),
alternating, a round each. The figure is the CPU time of this thread over the lines
after the header (the part a running fleet waits on), the minimum and median of the
rounds, and their ratio measured in the same run.

Run from the repository root::

    .venv/bin/python -m bench.bench_foxglove [--rounds 15] [--scenario example3] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import Any

from bench.bench_run import load_average


def journal_lines(name: str) -> list[bytes]:
    """The journal of ``name`` (a shipped scenario) run in process, as the world writes its lines."""
    from auvfleet.engine import run_inproc
    from auvfleet.protocol.scenario import load_scenario
    from auvfleet.shipped import resolve
    from auvfleet.world.events import encode_lines

    journal: list[dict[str, Any]] = []
    run_inproc(load_scenario(resolve(name)), journal=journal)
    return encode_lines(journal).splitlines()


def feed_cpu_s(lines: list[bytes], *, sdk: bool) -> tuple[float, int]:
    """This thread's CPU time feeding ``lines`` after the first (the header) to a new publisher; messages logged."""
    import foxglove

    from auvfleet.live_foxglove import Publisher
    from auvfleet.view.source import parse_line
    from auvfleet.scene_encode import SdkEncoder

    pub = Publisher(foxglove.Context())
    if sdk:
        pub.messages.scene._enc = SdkEncoder()
    pub.feed(parse_line(lines[0]), lines[0])
    t0 = time.thread_time()
    for raw in lines[1:]:
        pub.feed(parse_line(raw), raw)
    return time.thread_time() - t0, pub.published


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--scenario", default="example3")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    lines = journal_lines(args.scenario)
    load0 = load_average()
    cpu: dict[str, list[float]] = {"sdk": [], "wire": []}
    counts = {}
    for _ in range(args.rounds):
        for name in ("sdk", "wire"):
            s, counts[name] = feed_cpu_s(lines, sdk=name == "sdk")
            cpu[name].append(s)
    if counts["sdk"] != counts["wire"]:
        raise SystemExit(f"the two made different numbers of messages: {counts}")
    ratios = [a / b for a, b in zip(cpu["sdk"], cpu["wire"])]
    report = {"scenario": args.scenario, "lines": len(lines), "messages": counts["wire"], "load_before": load0,
              "load_after": load_average(),
              **{f"{k}_ms": {"min": min(v) * 1e3, "median": statistics.median(v) * 1e3} for k, v in cpu.items()},
              "ratio_median": statistics.median(ratios)}
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"{args.scenario}: {len(lines)} journal lines, {counts['wire']} messages logged, {args.rounds} rounds "
          f"(load {report['load_before']} before, {report['load_after']} after)")
    for k, label in (("sdk", "SDK objects (reference)"), ("wire", "written directly")):
        print(f"  {label:24s} {report[k + '_ms']['median']:6.1f} ms of CPU (min {report[k + '_ms']['min']:.1f})")
    print(f"  the SDK's objects take {report['ratio_median']:.2f}x the time (median of the rounds' ratios)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
