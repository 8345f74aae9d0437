"""Tests for auvfleet.mission.estimation: eqs. 4.3-4.7 and the errors of section 5.1.2."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from auvfleet.mission.estimation import (
    InvalidMeasurement,
    RecursiveEstimate,
    batch_covariance,
    batch_mean,
    estimate_errors,
    mean_disturbance,
)

# Thesis examples: mu = [-1, 1], Sigma = 0.5^2 I (sections 5.1 and 5.2).
THESIS_MU = np.array([-1.0, 1.0])
THESIS_SIGMA = 0.25 * np.eye(2)


# --- eq. 4.3 -------------------------------------------------------------------


def test_mean_disturbance_is_drift_over_dive_time() -> None:
    # Example 1's dive: t_eps = 8 s; a drift of [-8, 8] m is exactly the mean current.
    np.testing.assert_array_equal(mean_disturbance(drift=[-8.0, 8.0], dt=8.0), THESIS_MU)
    np.testing.assert_allclose(mean_disturbance(drift=[3.0, -1.5], dt=1.5), [2.0, -1.0])


@pytest.mark.parametrize("dt", [0.0, -1.0, math.nan, math.inf])
def test_mean_disturbance_rejects_bad_dive_time(dt: float) -> None:
    with pytest.raises(ValueError, match="dt"):
        mean_disturbance(drift=[1.0, 1.0], dt=dt)


@pytest.mark.parametrize("drift", [[math.nan, 0.0], [0.0, math.inf], [1.0, 2.0, 3.0], "ab"])
def test_mean_disturbance_rejects_bad_drift(drift: object) -> None:
    with pytest.raises(InvalidMeasurement, match="drift"):
        mean_disturbance(drift=drift, dt=1.0)


# --- eqs. 4.4 and 4.5 -------------------------------------------------------------


def test_batch_formulas_closed_form_for_two_samples() -> None:
    a, b = np.array([1.0, 4.0]), np.array([3.0, -2.0])
    np.testing.assert_allclose(batch_mean([a, b]), (a + b) / 2)
    # 1/i normalisation about the batch mean: Sigma_2 = (a - b)(a - b)^T / 4.
    np.testing.assert_allclose(batch_covariance([a, b]), np.outer(a - b, a - b) / 4)


def test_batch_covariance_is_the_biased_sample_covariance() -> None:
    rng = np.random.default_rng(11)
    x = rng.normal(size=(50, 2))
    np.testing.assert_allclose(batch_covariance(x), np.cov(x.T, bias=True), rtol=1e-12, atol=1e-14)
    # and is not the 1/(i-1) one
    assert not np.allclose(batch_covariance(x), np.cov(x.T), rtol=1e-6)


def test_batch_of_one_has_zero_covariance() -> None:
    np.testing.assert_array_equal(batch_mean([[2.0, -3.0]]), [2.0, -3.0])
    np.testing.assert_array_equal(batch_covariance([[2.0, -3.0]]), np.zeros((2, 2)))


@pytest.mark.parametrize("bad", [np.zeros((0, 2)), np.zeros((3, 3)), [[1.0, math.nan]]])
def test_batch_rejects_bad_samples(bad: object) -> None:
    with pytest.raises(ValueError, match="samples"):
        batch_mean(bad)
    with pytest.raises(ValueError, match="samples"):
        batch_covariance(bad)


# --- eqs. 4.6 and 4.7 ----------------------------------------------------------


def test_empty_estimate() -> None:
    est = RecursiveEstimate()
    assert est.n == 0
    np.testing.assert_array_equal(est.mu, np.zeros(2))
    np.testing.assert_array_equal(est.sigma, np.zeros((2, 2)))


@pytest.mark.parametrize("n", [1, 2, 3, 7, 17, 125])
def test_recursion_equals_batch_at_every_step(n: int) -> None:
    rng = np.random.default_rng(1000 + n)
    samples = rng.multivariate_normal(THESIS_MU, [[0.3, 0.1], [0.1, 0.2]], size=n)
    est = RecursiveEstimate()
    for i, w in enumerate(samples, start=1):
        est.update(w)
        assert est.n == i
        np.testing.assert_allclose(est.mu, batch_mean(samples[:i]), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(est.sigma, batch_covariance(samples[:i]), rtol=1e-11, atol=1e-13)


def test_recursion_first_two_steps_by_hand() -> None:
    est = RecursiveEstimate()
    est.update([1.0, 4.0])  # i = 1: mu = w, Sigma = 0
    np.testing.assert_array_equal(est.mu, [1.0, 4.0])
    np.testing.assert_array_equal(est.sigma, np.zeros((2, 2)))
    est.update([3.0, -2.0])  # i = 2: Sigma = (1/2)[0 + (1/2) d d^T], d = [2, -6]
    np.testing.assert_allclose(est.mu, [2.0, 1.0])
    np.testing.assert_allclose(est.sigma, [[1.0, -3.0], [-3.0, 9.0]])


def test_update_many_is_update_in_order() -> None:
    # Section 4.3: the leader folds the M reports of each round one after the other.
    rng = np.random.default_rng(5)
    rounds = [rng.normal(size=(5, 2)) for _ in range(4)]
    folded, looped = RecursiveEstimate(), RecursiveEstimate()
    for reports in rounds:
        folded.update_many(reports)
        for w in reports:
            looped.update(w)
    assert folded.n == looped.n == 20
    np.testing.assert_array_equal(folded.mu, looped.mu)
    np.testing.assert_array_equal(folded.sigma, looped.sigma)
    allsamples = np.concatenate(rounds)
    np.testing.assert_allclose(folded.mu, batch_mean(allsamples), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(folded.sigma, batch_covariance(allsamples), rtol=1e-11, atol=1e-13)


def test_update_many_empty_is_noop() -> None:
    est = RecursiveEstimate()
    est.update([1.0, 2.0])
    est.update_many(np.zeros((0, 2)))
    est.update_many([])
    assert est.n == 1


def test_estimate_converges_to_true_parameters() -> None:
    rng = np.random.default_rng(2009)
    est = RecursiveEstimate()
    est.update_many(rng.multivariate_normal(THESIS_MU, THESIS_SIGMA, size=20_000))
    e_mu, e_sigma = estimate_errors(mu=THESIS_MU, sigma=THESIS_SIGMA, mu_k=est.mu, sigma_k=est.sigma)
    # standard errors: sqrt(0.25 / 2e4) = 0.0035 for the mean, about 0.0025 for Sigma entries
    assert e_mu < 0.02
    assert e_sigma < 0.02


@pytest.mark.parametrize("bad", [[math.nan, 0.0], [0.0, -math.inf], [1.0], [[1.0, 2.0]]])
def test_update_rejects_bad_measurement_and_keeps_state(bad: object) -> None:
    est = RecursiveEstimate()
    est.update([1.0, 2.0])
    before = est.to_dict()
    with pytest.raises(ValueError, match="w_bar"):
        est.update(bad)
    assert est.to_dict() == before


def test_update_many_is_all_or_nothing() -> None:
    est = RecursiveEstimate()
    est.update([1.0, 2.0])
    before = est.to_dict()
    with pytest.raises(ValueError, match=r"samples\[2\].*nan"):
        est.update_many([[0.0, 0.0], [1.0, 1.0], [math.nan, 1.0]])
    assert est.to_dict() == before


def test_copy_is_independent() -> None:
    est = RecursiveEstimate()
    est.update_many([[1.0, 2.0], [3.0, 5.0]])
    twin = est.copy()
    twin.update([10.0, 10.0])
    twin.mu[0] = 99.0
    assert est.n == 2
    np.testing.assert_allclose(est.mu, [2.0, 3.5])


def test_to_dict_is_plain_and_round_trips() -> None:
    est = RecursiveEstimate()
    est.update_many(np.random.default_rng(3).normal(size=(6, 2)))
    d = est.to_dict()
    assert type(d["n"]) is int
    assert all(type(x) is float for x in d["mu"])
    assert all(type(x) is float for row in d["sigma"] for x in row)
    back = RecursiveEstimate.from_dict(json.loads(json.dumps(d)))
    assert back.n == est.n
    np.testing.assert_array_equal(back.mu, est.mu)
    np.testing.assert_array_equal(back.sigma, est.sigma)
    # the rebuilt estimate keeps folding exactly like the original
    est.update([0.5, -0.5])
    back.update([0.5, -0.5])
    np.testing.assert_array_equal(back.sigma, est.sigma)


@pytest.mark.parametrize(
    ("d", "field"),
    [
        ({"mu": [0, 0], "sigma": [[0, 0], [0, 0]]}, "n"),
        ({"n": -1, "mu": [0, 0], "sigma": [[0, 0], [0, 0]]}, "'n'"),
        ({"n": True, "mu": [0, 0], "sigma": [[0, 0], [0, 0]]}, "'n'"),
        ({"n": 1.5, "mu": [0, 0], "sigma": [[0, 0], [0, 0]]}, "'n'"),
        ({"n": 1, "mu": [0, math.nan], "sigma": [[0, 0], [0, 0]]}, "'mu'"),
        ({"n": 1, "mu": [0, 0, 0], "sigma": [[0, 0], [0, 0]]}, "'mu'"),
        ({"n": 1, "mu": [0, 0], "sigma": [[0, 0], [0, math.inf]]}, "'sigma'"),
        ({"n": 1, "mu": [0, 0], "sigma": [0, 0]}, "'sigma'"),
    ],
)
def test_from_dict_rejects_bad_fields(d: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        RecursiveEstimate.from_dict(d)


# --- section 5.1.2 -----------------------------------------------------------


def test_estimate_errors_closed_form() -> None:
    e_mu, e_sigma = estimate_errors(
        mu=[1.0, 1.0], sigma=np.diag([3.0, 1.0]), mu_k=[4.0, -3.0], sigma_k=np.diag([1.0, 6.0])
    )
    assert e_mu == pytest.approx(5.0)
    # sigma - sigma_k = diag(2, -5): singular values 5 and 2
    assert e_sigma == pytest.approx(5.0)


def test_estimate_errors_sigma_is_largest_singular_value() -> None:
    rng = np.random.default_rng(8)
    for _ in range(20):
        a, b = rng.normal(size=(2, 2, 2))
        s, sk = a @ a.T, b @ b.T
        _, e_sigma = estimate_errors(mu=[0, 0], sigma=s, mu_k=[0, 0], sigma_k=sk)
        d = s - sk  # symmetric: largest singular value = largest |eigenvalue|
        assert e_sigma == pytest.approx(max(abs(np.linalg.eigvalsh(d))), rel=1e-12)
        # and it bounds |v^T D v| over unit vectors
        v = rng.normal(size=(50, 2))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        assert np.all(np.abs(np.einsum("ij,jk,ik->i", v, d, v)) <= e_sigma + 1e-12)


def test_estimate_errors_zero_for_exact_estimate() -> None:
    assert estimate_errors(mu=THESIS_MU, sigma=THESIS_SIGMA, mu_k=THESIS_MU, sigma_k=THESIS_SIGMA) == (0.0, 0.0)


def test_math_modules_do_not_import_zenoh() -> None:
    code = (
        "import sys, auvfleet.mission.estimation, auvfleet.agents.disturbance_set; "
        "sys.exit(1 if 'zenoh' in sys.modules else 0)"
    )
    root = Path(__file__).resolve().parents[1]
    assert subprocess.run([sys.executable, "-c", code], cwd=root, check=False).returncode == 0
