"""An agent that misses only the last waypoint of the schedule knows it (its own target): it ends arrived, the round lost.

Example 3 with t_target = 103 s (a final approach of t_f = 3 s after t_N = 100 s) and agent
3's radio out around t_N: agents 3 and 5 (which hears the leader only through 3) get no
waypoint for the final approach, fly it alone to their own targets (theorem 3: the very
waypoint the leader would have sent, W^j = x_target + c_Lj) and end within eps.
"""

from __future__ import annotations

from auvfleet import engine
from auvfleet.sweep.grid import SweepPoint
from auvfleet.sweep.rows import mission_row
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import comparable

from .conftest import EXAMPLES
from .test_doc_agent import _inproc

_OUTAGE = "[radio]\nrange = 90.0\noutages = [{agent = 3, from = 99.5, to = 100.5}]\n"


def _scenario(tmp_path):
    text = (EXAMPLES / "example3.toml").read_text()
    text = text.replace("t_target = 100.0", "t_target = 103.0").replace("[radio]\nrange = 90.0\n", _OUTAGE)
    path = tmp_path / "final_leg.toml"
    path.write_text(text)
    return path


def test_missing_only_the_final_approach_waypoint_ends_arrived_with_the_round_lost(tmp_path):
    rec = engine.run_inproc(load_scenario(_scenario(tmp_path)))
    last = rec["schedule"]["n_waypoints"] + 1
    for i in ("3", "5"):
        a = rec["agents"][i]
        assert a["lost_rounds"] == [last - 1] and a["status"] == "arrived" and a["reached"]
        assert a["stops"][-1]["k"] == last and a["stops"][-1]["alone"]  # flown alone, as recorded
        assert a["stops"][-1]["waypoint"] == a["target"]  # the waypoint it knew: its target
    assert all(rec["agents"][i]["lost_rounds"] == [] for i in ("1", "2", "4"))
    # the sweep counts the round as lost (README, "Sweeps")
    row = mission_row(rec, point=SweepPoint(index=0, values={}, overrides={}, strategy="h1", dissemination="broadcast"), seed=1)
    assert row["any_lost"] == 1 and row["lost_ids"] == "3;5"


def test_lost_before_the_last_leg_still_ends_lost(tmp_path):
    path = _scenario(tmp_path)
    path.write_text(path.read_text().replace("from = 99.5, to = 100.5", "from = 95.5, to = 100.5"))
    rec = engine.run_inproc(load_scenario(path))
    a = rec["agents"]["3"]
    assert a["lost_rounds"][0] < rec["schedule"]["n_waypoints"] and a["status"] == "lost"


def test_doc_agent_records_it_the_same_way(tmp_path):
    path = _scenario(tmp_path)
    assert comparable(_inproc(path, 3)) == comparable(_inproc(path, None))
