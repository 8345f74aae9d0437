"""Mission math both sides use: the world (it simulates and records the mission) and the
agents (they fly it). Neither side's code: ``world/`` and ``agents/`` both import it, and
it imports neither (tests/test_layout.py).

* :mod:`mission.schedule`: the waypoint schedule, eqs. 2.19-2.23 (t_eps = eps / gamma, the
  stops, the final approach); part of the mission's contract, as the scenario is;
* :mod:`mission.estimation`: the disturbance estimate, eqs. 4.3-4.7 (the recursive
  estimator the leader keeps) and its errors against the truth (section 5.1.2), which
  the record states.
"""
