"""The Python API (issue 23, item 3; docs/api.md): a lazy ``import auvfleet``, load_scenario, with_overrides,
simulate (in process), Record and its tables.

The Zenoh transport and sweeps have their own files (tests/test_api_zenoh.py, tests/test_api_sweep.py).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

import auvfleet
from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import Scenario, ScenarioError
from auvfleet.protocol.scenario import load_scenario as load_file
from auvfleet.world.record import comparable

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
EXAMPLE3 = EXAMPLES / "example3.toml"
EXAMPLE5 = EXAMPLES / "example5.toml"

HEAVY = ("numpy", "scipy", "pandas", "xarray", "matplotlib", "zenoh", "pydantic", "tqdm", "msgpack", "rich", "typer")


def _modules_after(code: str) -> list[str]:
    """The top-level modules (and auvfleet's) loaded by ``code`` in a fresh interpreter."""
    probe = code + "\nimport sys, json\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120)
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- the import ------------------------------------------------------------------------

def test_import_auvfleet_loads_nothing_heavy() -> None:
    loaded = _modules_after("import auvfleet; assert auvfleet.__version__")
    assert [m for m in loaded if m.split(".")[0] in HEAVY] == []
    assert [m for m in loaded if m.startswith("auvfleet")] == ["auvfleet"]


def test_an_agent_process_import_does_not_pull_the_api() -> None:
    """Every agent process imports auvfleet.agents...: that runs auvfleet/__init__.py, which must stay empty."""
    loaded = set(_modules_after("import auvfleet.agents.core, auvfleet.world.core"))
    pulled = sorted(m for m in loaded if m.split(".")[0] in ("pandas", "xarray", "matplotlib", "tqdm", "zenoh")
                    or m in ("auvfleet.engine", "auvfleet.record", "auvfleet.simulation", "auvfleet.scenarios",
                             "auvfleet.plot", "auvfleet.sweep"))
    assert pulled == []


def test_every_public_name_resolves_and_is_listed() -> None:
    assert auvfleet.__all__[0] == "__version__"
    for name in auvfleet.__all__:
        assert getattr(auvfleet, name) is not None, name
    assert set(auvfleet.__all__) <= set(dir(auvfleet))
    assert auvfleet.Scenario is Scenario and auvfleet.ScenarioError is ScenarioError
    assert callable(auvfleet.sweep) and callable(auvfleet.plot.formation)
    import inspect

    assert list(inspect.signature(auvfleet.sweep).parameters)[:3] == ["scenario", "grid", "seeds"]
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        auvfleet.nope  # noqa: B018


# -- load_scenario ---------------------------------------------------------------------

def test_load_scenario_from_every_kind_of_source() -> None:
    want = load_file(EXAMPLE3)
    text = EXAMPLE3.read_text(encoding="utf-8")
    import tomllib

    assert auvfleet.load_scenario(str(EXAMPLE3)) == want
    assert auvfleet.load_scenario(EXAMPLE3) == want
    assert auvfleet.load_scenario(text) == want
    assert auvfleet.load_scenario(tomllib.loads(text)) == want
    assert auvfleet.load_scenario(want) is want


def test_load_scenario_errors_name_the_source_and_field(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"<dict>: invalid scenario\n  mission: Field required"):
        auvfleet.load_scenario({"name": "x"})
    with pytest.raises(ScenarioError, match=r"<TOML text>: not valid TOML"):
        auvfleet.load_scenario("name = \n[[[")
    bad = tmp_path / "bad.toml"
    bad.write_text(EXAMPLE3.read_text().replace("epsilon = 10.0", "epsilon = -1.0"))
    with pytest.raises(ScenarioError, match=r"bad.toml: invalid scenario\n  mission.epsilon: Input should be greater"):
        auvfleet.load_scenario(bad)
    with pytest.raises(TypeError, match="got int"):
        auvfleet.load_scenario(3)  # type: ignore[arg-type]
    # neither a file nor TOML text: a shipped example's name, where this auvfleet has none
    monkeypatch.setitem(sys.modules, "auvfleet.shipped", None)  # (import of it fails)
    with pytest.raises(FileNotFoundError, match="'no-such-example': no such file, and this auvfleet ships no"):
        auvfleet.load_scenario("no-such-example")


def test_load_scenario_looks_a_bare_name_up_in_the_shipped_examples(monkeypatch: pytest.MonkeyPatch) -> None:
    import types

    asked = []
    fake = types.ModuleType("auvfleet.shipped")

    def resolve(spec: str) -> Path:
        asked.append(spec)
        return EXAMPLE5

    fake.resolve = resolve  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "auvfleet.shipped", fake)
    assert auvfleet.load_scenario("example5") == load_file(EXAMPLE5)
    assert asked == ["example5"]
    assert auvfleet.load_scenario(str(EXAMPLE3)).name == "example3" and asked == ["example5"]  # a file: not asked


# -- with_overrides, to_toml -----------------------------------------------------------

def test_with_overrides_is_the_sweeps_override() -> None:
    base = auvfleet.load_scenario(EXAMPLE5)
    changed = base.with_overrides({"mission.epsilon": 10, "radio.range": 120.0, "strategy": "h2"})
    assert changed == load_file(EXAMPLE5, overrides={"mission.epsilon": 10, "radio.range": 120.0, "strategy": "h2"})
    assert (changed.mission.epsilon, changed.radio.range, changed.strategy) == (10.0, 120.0, "h2")
    assert (base.mission.epsilon, base.radio.range, base.strategy) == (20.0, 90.0, "h1")  # unchanged
    assert base.with_overrides({"epsilon": 10}) == base.with_overrides({"mission.epsilon": 10.0})  # --set's short name
    assert changed.with_overrides({}) == changed


@pytest.mark.parametrize(("overrides", "message"), [
    ({"mission.epsilonn": 1}, r"mission.epsilonn: Extra inputs are not permitted"),
    ({"mission.epsilon": -5}, r"mission.epsilon: Input should be greater than 0"),
    ({"strategy": "h3"}, r"strategy: Input should be 'h1' or 'h2'"),
    ({"name.x": 1}, r"cannot set name.x: name is not a table"),
])
def test_with_overrides_errors_name_the_field(overrides: dict, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        auvfleet.load_scenario(EXAMPLE5).with_overrides(overrides)


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.stem)
def test_to_toml_reads_back_equal(path: Path) -> None:
    scn = load_file(path).with_overrides({"mission.epsilon": 7.25, "comms.hold": 0.125})
    assert auvfleet.load_scenario(scn.to_toml()) == scn


# -- simulate (in process) and Record --------------------------------------------------

@pytest.fixture(scope="module")
def rec3() -> auvfleet.Record:
    return auvfleet.simulate(auvfleet.load_scenario(EXAMPLE3), seed=2)


@pytest.fixture(scope="module")
def rec5() -> auvfleet.Record:
    return auvfleet.simulate(EXAMPLE5, seed=7)  # the scenario's seed: a3 and a5 are lost (figure 5.15)


def test_simulate_is_run_inproc(rec3: auvfleet.Record) -> None:
    raw = run_inproc(load_file(EXAMPLE3), seed=2)
    assert rec3.comparable() == comparable(json.loads(json.dumps(raw)))
    h2 = auvfleet.simulate(EXAMPLE3, seed=2, strategy="h2", dissemination="tree-mst")
    assert (h2.strategy, h2.dissemination) == ("h2", "tree-mst")
    assert h2.comparable() == comparable(json.loads(json.dumps(
        run_inproc(load_file(EXAMPLE3), seed=2, strategy="h2", dissemination="tree-mst"))))
    assert auvfleet.simulate(EXAMPLE3, seed=None).seed == load_file(EXAMPLE3).seed


def test_simulate_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError, match=r"unknown strategy 'h9'; choose from \['h1', 'h2'\]"):
        auvfleet.simulate(EXAMPLE3, strategy="h9")
    with pytest.raises(ValueError, match=r"unknown transport 'udp'"):
        auvfleet.simulate(EXAMPLE3, transport="udp")
    far = load_file(EXAMPLE3).with_overrides({"mission.u_max": 0.5})  # the target is out of reach (condition 1)
    with pytest.raises(ScenarioError, match=r"force=True runs it anyway"):
        auvfleet.simulate(far)
    assert auvfleet.simulate(far, force=True).to_dict()["forced"]


def test_record_typed_access(rec3: auvfleet.Record, rec5: auvfleet.Record) -> None:
    raw = rec3.to_dict()
    assert rec3.outcome == raw["outcome"] == "complete" and rec3.seed == 2 and rec3.scenario == "example3"
    assert rec3.schedule == raw["schedule"] and rec3.schedule["n_waypoints"] == 25
    assert rec3.estimate["n_reports"] == raw["estimate"]["n_reports"] > 0
    assert rec3.radio["frames_tx"] == raw["radio"]["frames_tx"] > 0
    assert list(rec3.agents) == [1, 2, 3, 4, 5]
    for i, a in rec3.agents.items():
        ra = raw["agents"][str(i)]
        assert (a.role, a.status, a.final_error, list(a.lost_rounds), a.n_stops) == (
            ra["role"], ra["status"], ra["final_error"], ra["lost_rounds"], len(ra["stops"]))
    lost = {i: a.lost_rounds for i, a in rec5.agents.items() if a.lost_rounds}
    assert sorted(lost) == [3, 5] and all(lost.values())
    assert "complete, 5 agents" in repr(rec3)
    assert rec3["connectivity"] == raw["connectivity"]


def test_stops_table_is_the_records_stops(rec5: auvfleet.Record) -> None:
    df = rec5.stops()
    raw = rec5.to_dict()
    from auvfleet.record import STOP_COLUMNS

    assert list(df.columns) == list(STOP_COLUMNS)
    assert len(df) == sum(len(a["stops"]) for a in raw["agents"].values())
    for (i, k), row in df.set_index(["agent", "k"]).iterrows():
        a = raw["agents"][str(i)]
        s = next(s for s in a["stops"] if s["k"] == k)
        assert (row.t, row.x, row.y, row.status, row.lost) == (s["t"], *s["x"], a["status"], s["lost"])
        for col, key in (("waypoint", "waypoint"), ("drift", "drift"), ("u", "u")):
            got = (row[f"{col}_x"], row[f"{col}_y"])
            assert got == tuple(s[key]) if s[key] is not None else all(math.isnan(v) for v in got)
    assert df["lost"].sum() == sum(len(a["lost_rounds"]) for a in raw["agents"].values()) > 0


def test_to_xarray_is_agent_by_stop(rec5: auvfleet.Record) -> None:
    ds = rec5.to_xarray()
    df = rec5.stops()
    assert ds["x"].dims == ("agent", "stop") and list(ds["agent"].values) == [1, 2, 3, 4, 5]
    assert list(ds["stop"].values) == sorted(df["k"].unique())
    assert ds["x"].attrs["units"] == "m" and ds["u_x"].attrs["units"] == "m/s" and ds["t"].attrs["units"] == "s"
    for row in df.itertuples():
        assert ds["y"].sel(agent=row.agent, stop=row.k).item() == row.y
        assert bool(ds["lost"].sel(agent=row.agent, stop=row.k)) == row.lost
    assert int(ds["x"].notnull().sum()) == len(df)  # the stops an agent did not make are NaN
    assert list(ds["status"].values) == [a.status for a in rec5.agents.values()]


def test_save_and_load_round_trip(rec3: auvfleet.Record, tmp_path: Path) -> None:
    path = rec3.save(tmp_path / "run")
    assert path == tmp_path / "run" / "summary.json"
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["events.jsonl", "summary.json"]
    back = auvfleet.Record.load(tmp_path / "run")
    assert back == rec3 and back.to_dict() == rec3.to_dict()
    # what `auvfleet record` rebuilds from the saved journal is this record
    from auvfleet.world.events import rebuild_run

    rebuilt, _ = rebuild_run(tmp_path / "run")
    assert comparable(json.loads(json.dumps(rebuilt))) == rec3.comparable()


def test_simulate_out_writes_the_run_directory(tmp_path: Path) -> None:
    rec = auvfleet.simulate(EXAMPLE3, seed=3, out=tmp_path / "r")
    assert auvfleet.Record.load(tmp_path / "r") == rec
    assert (tmp_path / "r" / "events.jsonl").stat().st_size > 0


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"summary.json: no such file"):
        auvfleet.Record.load(tmp_path)
    (tmp_path / "summary.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"summary.json: not valid JSON"):
        auvfleet.Record.load(tmp_path)
    (tmp_path / "summary.json").write_text("[]")
    with pytest.raises(ValueError, match=r"summary.json: Record: not a run record"):
        auvfleet.Record.load(tmp_path)


def test_to_toml_keeps_aliases_per_agent_tables_and_sections() -> None:
    text = EXAMPLE3.read_text(encoding="utf-8") + """
[leadership]
takeover_rounds = 2
succession = [3, 2]

[[radio.outages]]
agent = 2
from = 10.0
to = 30.5
"""
    scn = auvfleet.load_scenario(text)
    scn = scn.with_overrides({"gps.noise_std": 0.5, "vehicle.heading": 0.25})
    assert scn.radio.outages[0].start == 10.0 and scn.leadership.succession == [3, 2]
    toml = scn.to_toml()
    assert "from = 10.0" in toml and "None" not in toml
    assert auvfleet.load_scenario(toml) == scn
    back = auvfleet.simulate(toml, seed=1).comparable()
    assert back == auvfleet.simulate(scn, seed=1).comparable()
