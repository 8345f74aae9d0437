"""auvfleet.protocol.scenario: errors name the file, the field and the reason; examples 1-5 load."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import ScenarioError, load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
BASE = (EXAMPLES / "example3.toml").read_text()


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def edit(old: str, new: str) -> str:
    assert old in BASE, f"example3.toml no longer contains {old!r}"
    return BASE.replace(old, new, 1)


#: (case, TOML text, what the message must say: the field and the reason)
BAD = [
    ("bad-toml", "name = 'x'\n[mission\n", ["not valid TOML", "line 2"]),
    ("missing-t-target", edit("t_target = 100.0\n", ""), ["mission.t_target", "required"]),
    ("two-leaders", edit("id = 2\n", 'id = 2\nrole = "leader"\n'), ["leader", "[1, 2]"]),
    ("duplicate-ids", edit("id = 3\n", "id = 2\n"), ["unique", "[2]"]),
    ("follower-without-offset", edit("offset = [-50.0, -50.0]\n", ""), ["agent 3", "offset"]),
    ("negative-epsilon", edit("epsilon = 10.0", "epsilon = -10.0"), ["mission.epsilon", "greater than 0"]),
    ("zero-gamma", edit("\ngamma = 2.5\n", "\ngamma = 0.0\n"), ["mission.gamma", "greater than 0"]),
    ("nan-epsilon", edit("epsilon = 10.0", "epsilon = nan"), ["mission.epsilon", "finite"]),
    ("non-psd-cov", edit("cov = [[0.25, 0.0], [0.0, 0.25]]", "cov = [[0.25, 1.0], [1.0, 0.25]]"), ["current", "positive semi-definite"]),
    ("negative-variance", edit("cov = [[0.25, 0.0], [0.0, 0.25]]", "cov = [[-0.25, 0.0], [0.0, 0.25]]"), ["current", "positive semi-definite"]),
    ("asymmetric-cov", edit("cov = [[0.25, 0.0], [0.0, 0.25]]", "cov = [[0.25, 0.1], [0.0, 0.25]]"), ["current", "symmetric"]),
    ("agent-non-psd-cov", edit("offset = [-50.0, -50.0]\n", 'offset = [-50.0, -50.0]\ncurrent = { model = "normal-per-dive", cov = [[1.0, 2.0], [2.0, 1.0]] }\n'),
     ["agents.2.current", "positive semi-definite"]),
    ("unknown-field", edit("[radio]", "[radio]\nrnage = 3.0"), ["radio.rnage", "not permitted"]),
    ("t-target-before-t0", edit("t_target = 100.0", "t_target = -1.0"), ["mission", "t_target", "after t0"]),
    ("unknown-strategy", edit('strategy = "h1"', 'strategy = "h3"'), ["strategy", "'h1' or 'h2'"]),
    ("unknown-dissemination", edit('dissemination = "broadcast"', 'dissemination = "gossip"'), ["dissemination"]),
    ("agent-id-0", edit("id = 5\n", "id = 0\n"), ["agents.4.id", "greater than or equal to 1"]),
    ("offset-and-start", edit("offset = [-50.0, 50.0]\n", "offset = [-50.0, 50.0]\nstart = [1.0, 2.0]\n"), ["agents.1", "offset or start"]),
    ("radio-loss-1", edit("range = 90.0", "range = 90.0\nloss = 1.0"), ["radio.loss", "less than 1"]),
    ("wrong-type", edit("u_max = 15.0", 'u_max = "fast"'), ["mission.u_max", "number"]),
]


@pytest.mark.parametrize(("case", "text", "says"), BAD, ids=[c[0] for c in BAD])
def test_bad_scenario_names_file_field_and_reason(tmp_path: Path, case: str, text: str, says: list[str]) -> None:
    path = write(tmp_path, case, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg  # the file
    for part in says:  # the field and the reason
        assert part in msg, f"{part!r} not in {msg!r}"
    assert isinstance(info.value, ValueError)


def test_unreadable_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match=r"nope\.toml.*cannot read"):
        load_scenario(missing)


def test_parse_scenario_names_its_source() -> None:
    with pytest.raises(ScenarioError, match=r"^inline: invalid scenario\n  mission: Field required"):
        parse_scenario({"name": "x"}, source="inline")


def test_schedule_without_waypoint_is_refused_at_load(tmp_path: Path) -> None:
    path = write(tmp_path, "no-waypoint", edit("epsilon = 10.0", "epsilon = 1000.0"))  # t_eps = 400 s > 100 s
    with pytest.raises(ScenarioError, match="epsilon|gamma|t_eps"):
        load_scenario(path)


def test_disconnected_tree_is_refused_with_the_dissemination_named(tmp_path: Path) -> None:
    # at r = 60 m the chevron's 70.7 m links are gone: no spanning tree from the leader
    scn = load_scenario(write(tmp_path, "cut", edit("range = 90.0", "range = 60.0")))
    with pytest.raises(ScenarioError, match="tree-bfs.*cannot be reached"):
        run_inproc(scn, dissemination="tree-bfs")


# --- the examples ---------------------------------------------------------------------------------


@pytest.mark.parametrize("i", [1, 2, 3, 4, 5])
def test_examples_load(i: int) -> None:
    scn = load_scenario(EXAMPLES / f"example{i}.toml")
    assert scn.name == f"example{i}"
    assert scn.current.model == "normal-per-dive"
    assert scn.current.mean == (-1.0, 1.0)
    assert scn.current.cov == ((0.25, 0.0), (0.0, 0.25))  # Sigma = 0.5^2 I
    m = scn.mission
    if i <= 2:
        assert scn.ids == [1] and (m.epsilon, m.t_target, m.target) == (20.0, 140.0, (500.0, 500.0))
        assert m.gamma == (2.5 if i == 1 else 1.0)
    else:
        assert scn.ids == [1, 2, 3, 4, 5] and scn.leader_id == 1
        assert (m.t_target, m.target, scn.radio.range) == (100.0, (500.0, 0.0), 90.0)
        assert (m.epsilon, m.gamma) == {3: (10.0, 2.5), 4: (10.0, 1.5), 5: (20.0, 1.5)}[i]


def test_formation_geometry_of_figure_5_5() -> None:
    scn = load_scenario(EXAMPLES / "example3.toml")
    assert [scn.offset(i) for i in scn.ids] == [(0.0, 0.0), (-50.0, 50.0), (-50.0, -50.0), (-100.0, 100.0), (-100.0, -100.0)]
    # x_0^j = x_0^L + c_Lj and x_target^j = x_target^L + c_Lj (section 3.2.1)
    assert scn.start(5) == (-100.0, -100.0)
    assert scn.target(4) == (400.0, 100.0)
    d = [math.dist(scn.offset(a), scn.offset(b)) for a in scn.ids for b in scn.ids if a < b]
    assert min(d) == pytest.approx(50 * math.sqrt(2))


def test_absolute_start_becomes_an_offset() -> None:
    scn = parse_scenario({
        "name": "abs", "mission": {"t_target": 10.0, "epsilon": 1.0, "gamma": 1.0, "u_max": 5.0,
                                   "start": [10.0, 10.0], "target": [20.0, 10.0]},
        "agents": [{"id": 7, "role": "leader"}, {"id": 9, "start": [13.0, 14.0]}],
    })
    assert scn.offset(9) == (3.0, 4.0)
    assert scn.target(9) == (23.0, 14.0)
    with pytest.raises(KeyError, match="unknown agent 8"):
        scn.agent(8)


def test_lone_agent_defaults_to_leader() -> None:
    scn = parse_scenario({"name": "solo", "mission": {"t_target": 10.0, "epsilon": 1.0, "gamma": 1.0, "u_max": 5.0,
                                                        "target": [5.0, 0.0]}})
    assert scn.ids == [1] and scn.leader_id == 1


def test_overrides_apply_before_validation() -> None:
    scn = load_scenario(EXAMPLES / "example4.toml", overrides={"mission.epsilon": 20.0, "comms.hold": 1.0})
    assert scn.mission.epsilon == 20.0 and scn.comms.hold == 1.0
    with pytest.raises(ScenarioError, match="mission.epsilon"):
        load_scenario(EXAMPLES / "example4.toml", overrides={"mission.epsilon": -1.0})


def test_hold_as_long_as_t_eps_is_refused(tmp_path: Path) -> None:
    path = write(tmp_path, "long-hold", edit("range = 90.0", "range = 90.0\n\n[comms]\nhold = 4.0"))
    with pytest.raises(ScenarioError, match=r"comms.hold .* must be shorter than t_eps = 4 s"):
        load_scenario(path)


@pytest.mark.parametrize("agents, why", [
    ([{"id": 1, "role": "leader"}, {"id": 1, "offset": [1.0, 0.0]}], "unique"),
    ([{"id": 1, "role": "leader"}, {"id": 2, "role": "leader", "offset": [1.0, 0.0]}], "exactly one"),
    ([{"id": 1, "role": "leader"}, {"id": 2}], "needs offset"),
])
def test_formation_errors_name_the_agents_field(agents, why) -> None:
    data = {"name": "x", "mission": {"t_target": 10.0, "epsilon": 1.0, "gamma": 1.0, "u_max": 1.0, "target": [1.0, 0.0]},
            "agents": agents}
    with pytest.raises(ScenarioError, match=rf"(?s)\n  agents: .*{why}"):
        parse_scenario(data, source="inline")


def test_offsets_in_one_pass_equal_offset_per_agent():
    """Scenario.offsets() (one pass over the agents) is offset(i) for every i, leader at zero, starts relative."""
    from auvfleet.protocol.scenario import AgentSpec

    scn = load_scenario(EXAMPLES / "example3.toml")
    assert scn.offsets() == {i: scn.offset(i) for i in scn.ids}
    assert list(scn.offsets()) == scn.ids and scn.offsets()[scn.leader_id] == (0.0, 0.0)
    other = scn.model_copy(update={"agents": [AgentSpec(id=7, role="leader"), AgentSpec(id=9, start=(5.0, 1.0))]})
    sx, sy = other.mission.start
    assert other.offsets() == {7: (0.0, 0.0), 9: (5.0 - sx, 1.0 - sy)} == {i: other.offset(i) for i in (7, 9)}


def test_a_preloaded_scenario_is_returned_only_for_the_same_text(tmp_path: Path, monkeypatch) -> None:
    import auvfleet.protocol.scenario as sc

    monkeypatch.setattr(sc, "_PRELOADED", {})
    path = tmp_path / "s.toml"
    text = (Path(__file__).resolve().parents[1] / "examples" / "example3.toml").read_text()
    path.write_text(text)
    pre = sc.preload_scenario(path)
    assert load_scenario(path) is pre  # no second parse
    assert load_scenario(path, overrides={"mission.epsilon": 9.0}) is not pre  # overrides always parse
    path.write_text(text.replace("epsilon = 10.0", "epsilon = 9.0"))
    changed = load_scenario(path)
    assert changed is not pre and changed.mission.epsilon == 9.0 != pre.mission.epsilon
    path.write_text(text)
    assert load_scenario(path) is pre  # the same bytes again
