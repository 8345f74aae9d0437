"""Tests for auvfleet.world.unicycle: the unicycle of thesis section 1.4.2 (eqs. 1.14-1.19).

Each result three ways where it applies: closed forms (A(th), the heading's
tan(e/2) decay, the integrator's stop), defining properties (A A^-1 = I, bounds
never exceeded, the heading turns towards u^C, an independent ODE solve of
eq. 1.14 for the centre), and the thesis's own numbers (example 1's legs).
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from auvfleet.world.unicycle import (
    DiveStats,
    UnicycleParams,
    UnicycleState,
    _demanded,
    decoupled_controls,
    decoupling_matrix,
    initial_state,
    integrate_dive,
    integrator_dive,
)

PROPERTY = settings(max_examples=60, deadline=None, derandomize=True)

angles = st.floats(-math.pi, math.pi, allow_nan=False)
offsets = st.floats(0.05, 5.0)
components = st.floats(-3.0, 3.0, allow_nan=False)
vectors = st.tuples(components, components)
currents = st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))


def wrap(angle: float) -> float:
    return math.remainder(angle, 2.0 * math.pi)


def generous(l: float, u_c, *, dt: float = 0.05) -> UnicycleParams:
    """Bounds that |u1| <= |u^C| and |u2| <= |u^C|/l can never reach."""
    speed = math.hypot(*u_c)
    return UnicycleParams(l=l, u1_max=1.01 * speed + 0.01, u2_max=1.01 * speed / l + 0.01, dt=dt)


def reference_stop(state: UnicycleState, *, u_c, w, duration, params):
    """Eq. 1.14 for the centre with clipped eq.-1.16 controls, by scipy, then p."""
    l = params.l
    cx, cy = state.centre(l=l)

    def rhs(_t, y):
        th = y[2]
        u1, u2 = np.linalg.solve(decoupling_matrix(th, l=l), np.asarray(u_c, float))
        u1 = float(np.clip(u1, -params.u1_max, params.u1_max))
        u2 = float(np.clip(u2, -params.u2_max, params.u2_max))
        return [u1 * math.cos(th) + w[0], u1 * math.sin(th) + w[1], u2]

    sol = solve_ivp(
        rhs, (0.0, duration), [cx, cy, state.theta],
        method="DOP853", rtol=1e-10, atol=1e-10, max_step=0.05,
    )
    x1, x2, th = sol.y[:, -1]
    return np.array([x1 + l * math.cos(th), x2 + l * math.sin(th)]), th


# --- decoupling matrix, eq. 1.16 ------------------------------------------------


def test_decoupling_matrix_closed_form():
    np.testing.assert_allclose(decoupling_matrix(0.0, l=0.5), [[1.0, 0.0], [0.0, 0.5]])
    np.testing.assert_allclose(
        decoupling_matrix(math.pi / 2, l=2.0), [[0.0, -2.0], [1.0, 0.0]], atol=1e-15
    )


@PROPERTY
@given(theta=angles, l=offsets)
def test_decoupling_matrix_det_is_l_and_inverse_is_identity(theta, l):
    a = decoupling_matrix(theta, l=l)
    assert np.linalg.det(a) == pytest.approx(l, rel=1e-12)
    # Columns of A^-1 are the decoupled controls of the unit vectors.
    a_inv = np.column_stack(
        [decoupled_controls(e, theta=theta, l=l) for e in ([1.0, 0.0], [0.0, 1.0])]
    )
    np.testing.assert_allclose(a @ a_inv, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(a_inv @ a, np.eye(2), atol=1e-12)


@PROPERTY
@given(u_c=vectors, theta=angles, l=offsets)
def test_decoupled_controls_reproduce_u_c(u_c, theta, l):
    u = decoupled_controls(u_c, theta=theta, l=l)
    np.testing.assert_allclose(decoupling_matrix(theta, l=l) @ u, u_c, atol=1e-12)
    # Closed form: u1 is u^C along the heading, u2 is u^C across it over l.
    heading = np.array([math.cos(theta), math.sin(theta)])
    across = np.array([-math.sin(theta), math.cos(theta)])
    assert u[0] == pytest.approx(heading @ u_c, abs=1e-12)
    assert u[1] == pytest.approx((across @ u_c) / l, abs=1e-12)
    # The integrator's scalar path agrees with the solve.
    scalar = _demanded(*u_c, math.cos(theta), math.sin(theta), l)
    np.testing.assert_allclose(scalar, u, atol=1e-12)


@pytest.mark.parametrize("l", [0.0, -1.0, math.nan, math.inf])
def test_decoupled_controls_rejects_singular_offset(l):
    with pytest.raises(ValueError, match="l must be positive"):
        decoupled_controls([1.0, 0.0], theta=0.0, l=l)


# --- parameters and state --------------------------------------------------------


@pytest.mark.parametrize("field", ["l", "u1_max", "u2_max", "dt"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, -math.inf])
def test_invalid_params_name_the_field(field, bad):
    values = dict(l=0.5, u1_max=2.0, u2_max=1.0, dt=0.05)
    values[field] = bad
    with pytest.raises(ValueError, match=rf"UnicycleParams\.{field} "):
        UnicycleParams(**values)


def test_params_reject_non_numbers():
    with pytest.raises(ValueError, match=r"UnicycleParams\.dt "):
        UnicycleParams(l=0.5, u1_max=2.0, u2_max=1.0, dt="0.05")  # type: ignore[arg-type]


def test_state_centre_is_l_behind_the_point():
    s = initial_state([3.0, 4.0], heading=math.pi / 2)
    assert s.p == (3.0, 4.0) and s.theta == math.pi / 2
    assert s.centre(l=0.5) == pytest.approx((3.0, 3.5))
    with pytest.raises(ValueError, match="UnicycleState.p"):
        UnicycleState(p=(1.0, math.nan), theta=0.0)
    with pytest.raises(ValueError, match="UnicycleState.theta"):
        UnicycleState(p=(1.0, 2.0), theta=math.inf)


def test_dive_stats_dict_and_saturated():
    calm = DiveStats(steps=3, saturated_u1=0, saturated_u2=0, max_abs_u1=1.0, max_abs_u2=0.5)
    assert not calm.saturated
    assert calm.to_dict() == dict(
        steps=3, saturated_u1=0, saturated_u2=0, max_abs_u1=1.0, max_abs_u2=0.5
    )
    assert DiveStats(3, 0, 1, 1.0, 0.5).saturated
    assert DiveStats(3, 2, 0, 1.0, 0.5).saturated


# --- dives within the limits: the integrator model, eq. 1.19 vs eq. 2.5 ----------


def test_integrator_dive_closed_form():
    np.testing.assert_allclose(
        integrator_dive([1.0, 2.0], u=[0.5, -1.0], w=[0.25, 0.5], duration=4.0), [4.0, 0.0]
    )
    with pytest.raises(ValueError, match="duration"):
        integrator_dive([0.0, 0.0], u=[1.0, 0.0], w=[0.0, 0.0], duration=-1.0)


def test_duration_zero_leaves_state_unchanged():
    s = initial_state([3.0, -4.0], heading=2.0)
    params = UnicycleParams(l=0.5, u1_max=1e-3, u2_max=1e-3, dt=0.05)
    s1, stats = integrate_dive(s, u_c=[5.0, 5.0], w=[1.0, 1.0], duration=0.0, params=params)
    assert s1 == s
    assert stats == DiveStats(0, 0, 0, 0.0, 0.0)
    assert not stats.saturated


@pytest.mark.parametrize(
    "duration, dt, steps",
    [(8.0, 0.05, 160), (0.07, 0.01, 7), (0.14, 0.01, 14), (0.12, 0.05, 3), (1e-6, 0.05, 1)],
)
def test_step_count_is_ceil_with_tolerance(duration, dt, steps):
    params = UnicycleParams(l=0.5, u1_max=2.0, u2_max=4.0, dt=dt)
    _, stats = integrate_dive(
        initial_state([0.0, 0.0], heading=0.0), u_c=[1.0, 0.0], w=[0.0, 0.0],
        duration=duration, params=params,
    )
    assert stats.steps == steps


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(u_c=[1.0], w=[0.0, 0.0], duration=1.0), "u_c"),
        (dict(u_c=[1.0, 0.0], w=[math.nan, 0.0], duration=1.0), "w"),
        (dict(u_c=[1.0, 0.0], w=[0.0, 0.0], duration=-0.1), "duration"),
        (dict(u_c=[1.0, 0.0], w=[0.0, 0.0], duration=math.inf), "duration"),
    ],
)
def test_integrate_dive_rejects_bad_inputs(kwargs, name):
    params = UnicycleParams(l=0.5, u1_max=2.0, u2_max=4.0, dt=0.05)
    with pytest.raises(ValueError, match=name):
        integrate_dive(initial_state([0.0, 0.0], heading=0.0), params=params, **kwargs)


@PROPERTY
@given(
    p=vectors, heading=angles, u_c=vectors, w=currents, l=offsets,
    duration=st.floats(0.0, 30.0), dt=st.floats(0.02, 0.5),
)
def test_within_limits_stop_is_the_integrators(p, heading, u_c, w, l, duration, dt):
    params = generous(l, u_c, dt=dt)
    s1, stats = integrate_dive(
        initial_state(p, heading=heading), u_c=u_c, w=w, duration=duration, params=params
    )
    assert not stats.saturated
    np.testing.assert_allclose(
        s1.p, integrator_dive(p, u=u_c, w=w, duration=duration), rtol=0, atol=1e-9
    )


def test_within_limits_stop_is_the_integrators_seeded():
    rng = np.random.default_rng(20090601)
    for _ in range(200):
        p = rng.uniform(-500, 500, 2)
        u_c, w = rng.normal(0, 2, 2), rng.normal([-1, 1], 0.5)
        l, heading, duration = rng.uniform(0.1, 3), rng.uniform(-np.pi, np.pi), rng.uniform(0, 16)
        params = generous(l, u_c)
        s1, stats = integrate_dive(
            initial_state(p, heading=heading), u_c=u_c, w=w, duration=duration, params=params
        )
        assert stats.saturated_u1 == stats.saturated_u2 == 0
        np.testing.assert_allclose(
            s1.p, integrator_dive(p, u=u_c, w=w, duration=duration), rtol=0, atol=1e-9
        )


def test_admissible_speed_never_saturates_u1():
    """Eq. 1.18: |u^C| <= u1_max implies |u1| = |u^C cos e| <= u1_max."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        direction = rng.uniform(-np.pi, np.pi)
        u_c = 1.5 * np.array([math.cos(direction), math.sin(direction)])  # |u^C| = u1_max
        params = UnicycleParams(l=0.5, u1_max=1.5, u2_max=0.2, dt=0.05)
        _, stats = integrate_dive(
            initial_state([0.0, 0.0], heading=rng.uniform(-np.pi, np.pi)),
            u_c=u_c, w=[-1.0, 1.0], duration=8.0, params=params,
        )
        assert stats.saturated_u1 == 0
        assert stats.max_abs_u1 <= 1.5


# --- heading, eq. 1.19's x_3' = u2 -----------------------------------------------


@pytest.mark.parametrize("e0", [0.3, -1.0, 2.5, -3.0])
def test_heading_matches_closed_form_decay(e0):
    """Unsaturated, th' = (|u^C|/l) sin(phi - th): tan(e/2) decays as exp(-|u^C| t / l)."""
    l, speed, phi, duration = 0.8, 1.2, 0.7, 5.0
    u_c = speed * np.array([math.cos(phi), math.sin(phi)])
    s1, stats = integrate_dive(
        initial_state([0.0, 0.0], heading=phi + e0), u_c=u_c, w=[0.3, -0.4],
        duration=duration, params=generous(l, u_c),
    )
    expected = phi + 2.0 * math.atan(math.tan(e0 / 2) * math.exp(-speed * duration / l))
    assert not stats.saturated
    assert wrap(s1.theta - expected) == pytest.approx(0.0, abs=1e-10)


@PROPERTY
@given(heading=angles, direction=angles, l=offsets, u2_max=st.floats(0.05, 5.0), w=currents)
def test_heading_turns_towards_commanded_velocity(heading, direction, l, u2_max, w):
    """The defining behaviour of the offset point: |th - phi| never grows, and ends small."""
    e0 = wrap(heading - direction)
    if abs(e0) > math.pi - 1e-3:  # straight away from u^C: the unstable equilibrium
        return
    u_c = [math.cos(direction), math.sin(direction)]
    # dt only sets the quadrature of p here; the heading's flow is exact per step.
    params = UnicycleParams(l=l, u1_max=2.0, u2_max=u2_max, dt=0.25)
    state, error = initial_state([0.0, 0.0], heading=heading), abs(e0)
    for _ in range(8):
        state, _ = integrate_dive(state, u_c=u_c, w=w, duration=0.5, params=params)
        new_error = abs(wrap(state.theta - direction))
        assert new_error <= error + 1e-12
        error = new_error
    # Long enough to turn at u2_max and then converge: |e| ends below 1e-3 rad.
    long_dive = math.pi / u2_max + 12.0 * l * math.log(1e4)
    state, _ = integrate_dive(state, u_c=u_c, w=w, duration=long_dive, params=params)
    assert abs(wrap(state.theta - direction)) < 1e-3


def test_current_does_not_turn_the_vehicle():
    params = UnicycleParams(l=0.5, u1_max=2.0, u2_max=0.4, dt=0.05)
    s = initial_state([0.0, 0.0], heading=2.0)
    a, _ = integrate_dive(s, u_c=[1.0, 0.2], w=[0.0, 0.0], duration=8.0, params=params)
    b, _ = integrate_dive(s, u_c=[1.0, 0.2], w=[-1.0, 1.0], duration=8.0, params=params)
    assert a.theta == b.theta
    np.testing.assert_allclose(np.subtract(b.p, a.p), [-8.0, 8.0], atol=1e-9)


# --- saturation, eq. 1.15 ----------------------------------------------------------


@pytest.mark.parametrize(
    "bounds, which",
    [
        (dict(u1_max=2.0, u2_max=0.05), "saturated_u2"),
        (dict(u1_max=0.1, u2_max=10.0), "saturated_u1"),
        (dict(u1_max=0.1, u2_max=0.05), "saturated_u1"),
    ],
)
def test_tight_bounds_change_the_stop_and_are_counted(bounds, which):
    params = UnicycleParams(l=0.5, dt=0.05, **bounds)
    p0, u_c, w = [10.0, -5.0], [1.0, 0.5], [-0.2, 0.1]
    s1, stats = integrate_dive(
        initial_state(p0, heading=2.5), u_c=u_c, w=w, duration=8.0, params=params
    )
    assert getattr(stats, which) > 0 and stats.saturated
    assert stats.max_abs_u1 <= params.u1_max
    assert stats.max_abs_u2 <= params.u2_max
    gap = np.linalg.norm(np.subtract(s1.p, integrator_dive(p0, u=u_c, w=w, duration=8.0)))
    assert gap > 0.5


@pytest.mark.parametrize(
    "u1_max, u2_max, heading, u_c",
    [
        (2.0, 0.3, 2.5, [1.0, 0.5]),  # turning rate saturates
        (0.6, 10.0, 2.5, [1.0, 0.5]),  # linear speed saturates
        (0.4, 0.4, -0.3, [-1.0, 0.5]),  # both
        (5.0, 0.1, 3.0, [1.0, 0.0]),  # starts near the unstable equilibrium
    ],
)
def test_saturated_dive_matches_independent_ode_solve(u1_max, u2_max, heading, u_c):
    params = UnicycleParams(l=0.5, u1_max=u1_max, u2_max=u2_max, dt=0.05)
    s0, w = initial_state([3.0, 4.0], heading=heading), (0.1, -0.2)
    s1, stats = integrate_dive(s0, u_c=u_c, w=w, duration=8.0, params=params)
    p_ref, th_ref = reference_stop(s0, u_c=u_c, w=w, duration=8.0, params=params)
    assert stats.saturated
    np.testing.assert_allclose(s1.p, p_ref, rtol=0, atol=1e-3)
    assert wrap(s1.theta - th_ref) == pytest.approx(0.0, abs=1e-8)


@PROPERTY
@given(
    heading=angles, u_c=vectors, w=currents, l=offsets,
    u1_max=st.floats(1e-3, 3.0), u2_max=st.floats(1e-3, 5.0),
    duration=st.floats(0.0, 20.0),
)
def test_applied_controls_never_exceed_bounds(heading, u_c, w, l, u1_max, u2_max, duration):
    params = UnicycleParams(l=l, u1_max=u1_max, u2_max=u2_max, dt=0.05)
    s1, stats = integrate_dive(
        initial_state([0.0, 0.0], heading=heading), u_c=u_c, w=w,
        duration=duration, params=params,
    )
    assert stats.max_abs_u1 <= u1_max
    assert stats.max_abs_u2 <= u2_max
    assert 0 <= stats.saturated_u1 <= stats.steps and 0 <= stats.saturated_u2 <= stats.steps
    # The point can move no faster through the water than |A clip(u)| allows.
    reach = (u1_max + l * u2_max) * duration
    drift = np.multiply(w, duration)
    assert np.linalg.norm(np.subtract(s1.p, drift)) <= reach + 1e-9
    assert -math.pi <= s1.theta <= math.pi


# --- the thesis's own numbers: example 1 (section 5.1) -----------------------------


@pytest.mark.parametrize("heading", [0.0, math.pi / 4, -2.0])
def test_example_1_legs_land_on_target(heading):
    """x_target = [500, 500], t_target = 140, t_eps = 8: 17 dives and t_f = 4 s.

    With a known constant current the law u_k = (x_target - x_k)/(t_target - t_k) - w
    lands on the target; on the unicycle it does too as long as nothing saturates.
    """
    target, w = np.array([500.0, 500.0]), np.array([-1.0, 1.0])
    params = UnicycleParams(l=0.5, u1_max=8.0, u2_max=20.0, dt=0.05)
    state, t = initial_state([0.0, 0.0], heading=heading), 0.0
    first_stop = None
    for duration in [8.0] * 17 + [4.0]:
        u = (target - np.array(state.p)) / (140.0 - t) - w
        state, stats = integrate_dive(state, u_c=u, w=w, duration=duration, params=params)
        assert not stats.saturated
        t += duration
        first_stop = state.p if first_stop is None else first_stop
    # First stop: (500/140 - 1, 500/140 + 1) * 8 + (-8, 8) = 500/140 * 8 in both axes.
    np.testing.assert_allclose(first_stop, [500 / 140 * 8, 500 / 140 * 8], atol=1e-9)
    assert t == 140.0
    np.testing.assert_allclose(state.p, target, atol=1e-9)


# --- hygiene -----------------------------------------------------------------------


def test_module_imports_no_zenoh():
    code = "import sys, auvfleet.world.unicycle; assert 'zenoh' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(_repo_root()))


def _repo_root():
    from pathlib import Path

    return Path(__file__).resolve().parents[1]
