"""Cores are sans-IO: importing them, and running a mission in process,
never loads the ``zenoh`` module. Checked in a fresh interpreter so that other tests'
imports cannot hide a leak.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

CORE_MODULES = [
    "auvfleet.agents.core",
    "auvfleet.agents.diving",
    "auvfleet.agents.succession",
    "auvfleet.agents.modes",
    "auvfleet.agents.control",
    "auvfleet.mission.estimation",
    "auvfleet.mission.schedule",
    "auvfleet.agents.formation.graph",
    "auvfleet.agents.formation.bounds",
    "auvfleet.agents.formation.trees",
    "auvfleet.agents.formation.report",
    "auvfleet.world.core",
    "auvfleet.world.vehicle",
    "auvfleet.world.dives",
    "auvfleet.world.membership",
    "auvfleet.world.facts",
    "auvfleet.world.relay",
    "auvfleet.world.record",
    "auvfleet.world.journal",
    "auvfleet.world.replay",
    "auvfleet.world.events",  # (file I/O, for the CLI and launcher: no zenoh either)
    "auvfleet.world.field",
    "auvfleet.world.ocean",
    "auvfleet.world.field_io",  # (the field's file I/O, for the shells: no zenoh either)
    "auvfleet.protocol.ocean",
    "auvfleet.protocol.codec",
    "auvfleet.protocol.scenario",
    "auvfleet.engine",
]

PROBE = """
import importlib, json, sys
mods = json.loads(sys.argv[1])
for m in mods:
    importlib.import_module(m)
if len(sys.argv) > 2:
    from auvfleet.protocol.scenario import load_scenario
    from auvfleet.engine import run_inproc
    record = run_inproc(load_scenario(sys.argv[2]), seed=1, dissemination="tree-bfs")
    assert record["complete"], record["aborted"]
print(json.dumps(sorted(m for m in sys.modules if m == "zenoh" or m.startswith("zenoh."))))
"""


def zenoh_modules_after(modules: list[str], scenario: Path | None = None) -> list[str]:
    args = [sys.executable, "-c", PROBE, json.dumps(modules)]
    if scenario is not None:
        args.append(str(scenario))
    out = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_core_modules_do_not_import_zenoh() -> None:
    assert zenoh_modules_after(CORE_MODULES) == []


def test_an_inproc_mission_does_not_import_zenoh() -> None:
    assert zenoh_modules_after(["auvfleet.engine"], ROOT / "examples" / "example3.toml") == []


def test_the_probe_can_see_zenoh() -> None:
    """The check is not a tautology: importing zenoh is detected."""
    pytest.importorskip("zenoh")
    assert "zenoh" in zenoh_modules_after(["zenoh"])
