"""The shipped scenarios (auvfleet.shipped) and ``auvfleet examples``: names, resolving, copying, the grid."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from auvfleet import shipped
from auvfleet.cli import app
from auvfleet.engine import run_inproc
from auvfleet.plan import plan_scenario
from auvfleet.protocol.scenario import load_scenario

from .conftest import EXAMPLES

runner = CliRunner()
NAMES = sorted(p.stem for p in EXAMPLES.glob("*.toml"))


def test_every_example_file_ships() -> None:
    assert shipped.names() == NAMES and "grid25" in NAMES and "example3" in NAMES
    for name in NAMES:
        assert shipped.path_of(name).read_bytes() == (EXAMPLES / f"{name}.toml").read_bytes()


def test_resolve(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert shipped.resolve("example3") == shipped.path_of("example3")
    assert shipped.resolve("example3.toml") == shipped.path_of("example3")
    own = tmp_path / "example3.toml"  # a file of that name here is the user's, not the shipped one
    own.write_text("x", encoding="utf-8")
    assert shipped.resolve("example3.toml") == Path("example3.toml")
    assert shipped.resolve(own) == own
    for bad in ("example9", "sub/example3", "sub/example3.toml", ""):
        with pytest.raises(FileNotFoundError, match="shipped: example1, ") as err:
            shipped.resolve(bad)
        assert "grid25" in str(err.value)


def test_descriptions_are_one_line_each() -> None:
    described = shipped.describe()
    assert list(described) == NAMES
    assert all(text and "\n" not in text for text in described.values())


def test_copy_refuses_to_overwrite(tmp_path: Path) -> None:
    written = shipped.copy_examples(tmp_path / "new")
    assert sorted(p.name for p in written) == sorted([f"{n}.toml" for n in NAMES] + ["gyre.nc"])  # (and its field)
    (tmp_path / "new" / "example3.toml").write_text("edited", encoding="utf-8")
    with pytest.raises(shipped.ShippedExists, match="--overwrite"):
        shipped.copy_examples(tmp_path / "new")
    assert (tmp_path / "new" / "example3.toml").read_text(encoding="utf-8") == "edited"
    shipped.copy_examples(tmp_path / "new", overwrite=True)
    assert (tmp_path / "new" / "example3.toml").read_bytes() == (EXAMPLES / "example3.toml").read_bytes()
    (tmp_path / "file").write_text("", encoding="utf-8")
    with pytest.raises(NotADirectoryError):
        shipped.copy_examples(tmp_path / "file")


def test_the_examples_command(tmp_path: Path) -> None:
    res = runner.invoke(app, ["examples"], env={"COLUMNS": "400"})
    assert res.exit_code == 0
    assert [line.split()[0] for line in res.output.splitlines()] == NAMES
    res = runner.invoke(app, ["examples", "copy", str(tmp_path / "d")])
    assert res.exit_code == 0 and len(res.output.split()) == len(NAMES) + 1  # the scenarios and gyre.nc
    res = runner.invoke(app, ["examples", "copy", str(tmp_path / "d")], env={"COLUMNS": "400"})
    assert res.exit_code == 2 and res.output.count("\n") == 1 and "--overwrite" in res.output


def test_a_scenario_argument_takes_a_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["plan", "example4", "--json"])
    assert res.exit_code == 0 and '"n_waypoints": 15' in res.output
    res = runner.invoke(app, ["run", "nowhere"], env={"COLUMNS": "400"})
    assert res.exit_code == 2 and "no shipped scenario of that name" in res.output and res.output.count("\n") == 1


def test_version() -> None:
    from importlib.metadata import version

    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == f"auvfleet {version('auvfleet')}"


def test_grid25_is_a_5x5_formation_a_tree_can_fly() -> None:
    scn = load_scenario(shipped.path_of("grid25"))
    offsets = sorted(tuple(a.offset or (0.0, 0.0)) for a in scn.agents)
    assert len(offsets) == 25 and offsets == sorted((-50.0 * r, 50.0 * c) for r in range(5) for c in range(-2, 3))
    p = plan_scenario(scn)
    assert p["errors"] == [] and p["warnings"] == []
    assert p["formation"]["components"] == 1
    for kind in ("bfs", "mst"):
        assert len(p["trees"][kind]["links"]) == 24 and p["trees"][kind]["unsure_links"] == []
    rec = run_inproc(scn, seed=1)
    assert rec["outcome"] == "complete" and rec["dissemination"] == "tree-mst"
    assert {a["status"] for a in rec["agents"].values()} == {"arrived"}
    assert all(not a["lost_rounds"] for a in rec["agents"].values())


@pytest.mark.skipif(os.environ.get("AUVFLEET_WHEEL") is not None, reason="the installed wheel is tested instead")
def test_py_typed_ships() -> None:
    from importlib import resources

    assert resources.files("auvfleet").joinpath("py.typed").is_file()
