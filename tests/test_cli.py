"""The command line as a user runs it: plan, run --transport inproc, plot, errors."""

from __future__ import annotations

import json
import math

from typer.testing import CliRunner

from auvfleet.cli import app

from .conftest import EXAMPLES

runner = CliRunner()


def test_plan_json_has_the_summary_schedule_keys():
    res = runner.invoke(app, ["plan", str(EXAMPLES / "example1.toml"), "--json"])
    assert res.exit_code == 0, res.output
    p = json.loads(res.stdout)
    assert p["schedule"] == {"t_eps": 8.0, "n_waypoints": 17, "t_f": 4.0}
    r = p["reachability"]
    assert r["condition1"] and r["condition2"] and r["condition3"]
    # condition 2 (eq. 2.32): |x_T - x_0| / (t_N - t_0) + gamma H_16
    h16 = sum(1 / i for i in range(1, 17))
    assert math.isclose(r["h1_bound"], math.hypot(500, 500) / 136 + 2.5 * h16)
    assert [row["k"] for row in p["gamma_table"]] == [1.0, 2.0, 3.0]
    assert math.isclose(p["gamma_table"][1]["gamma"], 2**0.5 + 1)


def test_plan_prints_graph_bounds_and_warns(tmp_path):
    res = runner.invoke(app, ["plan", str(EXAMPLES / "example5.toml")])
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "edges [[1, 2], [1, 3], [2, 4], [3, 5]]" in out
    assert "1 connected component" in out
    assert "eps < 35.3553" in out and "eps <= 9.6447" in out
    assert "breaks the range bound" in out


def test_plan_refuses_an_unreachable_target(tmp_path):
    text = (EXAMPLES / "example1.toml").read_text().replace("u_max = 14.0", "u_max = 3.0")
    path = tmp_path / "slow.toml"
    path.write_text(text)
    res = runner.invoke(app, ["plan", str(path)])
    assert res.exit_code == 2
    assert "target unreachable: condition 1" in res.output


def test_invalid_scenario_is_refused_with_file_and_field(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text((EXAMPLES / "example3.toml").read_text().replace("gamma = 2.5", "gamma = -2.5"))
    res = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "r")])
    assert res.exit_code == 2
    assert str(path) in res.output and "mission.gamma" in res.output
    assert not (tmp_path / "r").exists()  # refused before anything started


def test_run_inproc_writes_record_and_figures_then_plot_redraws(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["run", str(EXAMPLES / "example3.toml"), "--transport", "inproc",
                              "--strategy", "h2", "--dissemination", "tree-mst", "--out", str(out)])
    assert res.exit_code == 0, res.output
    rec = json.loads((out / "summary.json").read_text())
    assert (rec["strategy"], rec["dissemination"], rec["transport"]) == ("h2", "tree-mst", "inproc")
    assert {p.name for p in out.glob("*.png")} == {"formation.png", "controls.png", "disturbance.png"}
    for p in out.glob("*.png"):
        p.unlink()
    res = runner.invoke(app, ["plot", str(out)])
    assert res.exit_code == 0
    assert {p.name for p in out.glob("*.png")} == {"formation.png", "controls.png", "disturbance.png"}


def test_plan_names_the_tree_links_that_may_break(tmp_path):
    # Example 3's chevron: every tree link is 70.7 m, longer than r - 2 eps = 70 m.
    text = (EXAMPLES / "example3.toml").read_text()
    assert 'dissemination = "broadcast"' in text
    res = runner.invoke(app, ["plan", str(EXAMPLES / "example3.toml"), "--json"])
    p = json.loads(res.stdout)
    assert p["trees"]["bfs"]["links"] == [[1, 2], [1, 3], [2, 4], [3, 5]]
    assert len(p["trees"]["bfs"]["unsure_links"]) == 4
    assert not any("tree link" in w for w in p["warnings"])  # broadcast: no tree in use
    path = tmp_path / "tree.toml"
    path.write_text(text.replace('dissemination = "broadcast"', 'dissemination = "tree-bfs"'))
    res = runner.invoke(app, ["plan", str(path)])
    assert res.exit_code == 0, res.output
    assert "tree-bfs: 4 links, 4 longer than r - 2 eps" in res.stdout
    assert "4 tree link(s) longer than r - 2 eps = 70 m (1-2, 1-3, 2-4, 3-5)" in res.stdout
    # with eps = 5 every link is sure (70.7 + 10 <= 90): no warning
    path.write_text(path.read_text().replace("epsilon = 10.0", "epsilon = 5.0"))
    p = json.loads(runner.invoke(app, ["plan", str(path), "--json"]).stdout)
    assert p["trees"]["bfs"]["unsure_links"] == [] and not any("tree link" in w for w in p["warnings"])


def test_plan_refuses_a_tree_that_cannot_be_built(tmp_path):
    path = tmp_path / "sure.toml"
    text = (EXAMPLES / "example3.toml").read_text().replace('dissemination = "broadcast"', 'dissemination = "tree-mst"')
    path.write_text(text.replace("[radio]", '[comms]\ntree_links = "sure"\n\n[radio]'))
    res = runner.invoke(app, ["plan", str(path)])
    assert res.exit_code == 2
    assert 'dissemination tree-mst with comms.tree_links = "sure" (links up to r - 2 eps = 70 m)' in res.output


def test_the_world_needs_a_router_to_connect_to_or_to_be(tmp_path):
    res = runner.invoke(app, ["world", str(EXAMPLES / "example3.toml"), "--fleet", "f1", "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "--connect" in res.output and "--listen" in res.output


def test_a_timeout_that_is_not_a_positive_number_is_refused(tmp_path):
    res = runner.invoke(app, ["run", str(EXAMPLES / "example1.toml"), "--startup-timeout", "0", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--startup-timeout must be a positive number" in res.output
    res = runner.invoke(app, ["world", str(EXAMPLES / "example3.toml"), "--fleet", "f1", "--out", str(tmp_path),
                              "--listen", "tcp/127.0.0.1:7447", "--startup-timeout", "-5"])
    assert res.exit_code == 2 and "--startup-timeout must be a positive number" in res.output
    assert not (tmp_path / "summary.json").exists()


def test_the_default_start_up_allowance_grows_with_the_fleet(tmp_path):
    """30 s for a small fleet; a 100-agent fleet on 2 cores gets the 45 s it was measured to need, and more."""
    from auvfleet.launcher import LaunchOptions, agent_command
    from auvfleet.world.shell import default_startup_timeout

    assert default_startup_timeout(1, cores=2) == 31.0
    assert default_startup_timeout(100, cores=2) == 130.0 > 45.0
    assert default_startup_timeout(100, cores=8) < default_startup_timeout(100, cores=2)
    opts = LaunchOptions(scenario_path=EXAMPLES / "example3.toml", out_dir=tmp_path)
    cmd = agent_command(opts, 2, endpoint="tcp/127.0.0.1:7447", fleet="f1", world_timeout=130.0)
    assert cmd[cmd.index("--world-timeout") + 1] == "130"
    assert "--world-timeout" not in agent_command(opts, 2, endpoint="tcp/127.0.0.1:7447", fleet="f1")
