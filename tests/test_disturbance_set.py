"""Tests for auvfleet.agents.disturbance_set: confidence ellipses and gamma (sections 4.1-4.2, 5.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

from auvfleet.agents.disturbance_set import (
    InvalidCovariance,
    confidence_level,
    ellipse_boundary,
    gamma_k,
    gamma_k_argmax,
    gamma_table,
    gamma_zero_mean,
    prob_in_disc,
)

THESIS_MU = np.array([-1.0, 1.0])
THESIS_SIGMA = 0.25 * np.eye(2)  # 0.5^2 I, examples 1-5


def rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def spd(angle: float, major: float, minor: float) -> np.ndarray:
    """Covariance with variances ``major`` along ``angle`` and ``minor`` across it."""
    r = rot(angle)
    return r @ np.diag([major, minor]) @ r.T


def quad_form(w: np.ndarray, mu: np.ndarray, sigma: np.ndarray, k: float) -> np.ndarray:
    """(w - mu)^T (k^2 Sigma)^-1 (w - mu), row-wise."""
    d = np.atleast_2d(w) - mu
    return np.einsum("ij,jk,ik->i", d, np.linalg.inv(k * k * sigma), d)


def dense_boundary(mu: np.ndarray, sigma: np.ndarray, k: float, n: int = 20_001) -> np.ndarray:
    """Boundary points built independently of the module (Cholesky factor)."""
    c = np.linalg.cholesky(sigma)
    t = np.linspace(0.0, 2.0 * np.pi, n)
    return mu + k * (c @ np.stack([np.cos(t), np.sin(t)])).T


def binomial_tolerance(p: float, n: int, sds: float = 5.0) -> float:
    return sds * math.sqrt(p * (1.0 - p) / n)


# --- confidence levels (appendix A.1, docs/thesis-reading.md, note 1) ------------------------------


@pytest.mark.parametrize(("k", "table"), [(1, 0.3935), (2, 0.8647), (3, 0.9889), (4, 0.9997)])
def test_confidence_matches_errata_table(k: int, table: float) -> None:
    assert round(confidence_level(k), 4) == table
    assert confidence_level(k) == pytest.approx(1.0 - math.exp(-k * k / 2.0), rel=1e-15)


def test_confidence_of_one_sigma_is_not_the_thesis_misprint() -> None:
    assert round(confidence_level(1), 4) != 0.3945


def test_confidence_edge_values() -> None:
    assert confidence_level(0) == 0.0
    assert confidence_level(40) == 1.0
    with pytest.raises(ValueError, match="k"):
        confidence_level(-1)
    with pytest.raises(ValueError, match="k"):
        confidence_level(math.nan)


def test_confidence_against_monte_carlo() -> None:
    rng = np.random.default_rng(20090101)
    n = 200_000
    mu, sigma = np.array([0.7, -1.2]), spd(0.6, 2.0, 0.3)
    x = rng.multivariate_normal(mu, sigma, size=n)
    d2 = quad_form(x, mu, sigma, 1.0)
    for k in (1.0, 1.5, 2.0, 3.0):
        p = confidence_level(k)
        frac = float(np.mean(d2 <= k * k))
        assert abs(frac - p) < binomial_tolerance(p, n), (k, frac, p)


# --- zero-mean gamma (section 4.2.4, docs/thesis-reading.md, note 6) ---------------------------------


def test_gamma_zero_mean_closed_form() -> None:
    assert gamma_zero_mean(sigma=np.diag([4.0, 1.0]), k=3) == pytest.approx(6.0)
    assert gamma_zero_mean(sigma=spd(0.9, 4.0, 1.0), k=3) == pytest.approx(6.0)
    # examples 2 and 4: gamma = 2 sigma = 1 and gamma = 3 sigma = 1.5
    assert gamma_zero_mean(sigma=THESIS_SIGMA, k=2) == pytest.approx(1.0)
    assert gamma_zero_mean(sigma=THESIS_SIGMA, k=3) == pytest.approx(1.5)


def test_gamma_k_with_zero_mean_is_gamma_zero_mean() -> None:
    rng = np.random.default_rng(4)
    for _ in range(25):
        sigma = spd(rng.uniform(0, np.pi), rng.uniform(0.01, 4), rng.uniform(0.01, 4))
        k = rng.uniform(0.5, 4)
        assert gamma_k(mu=[0, 0], sigma=sigma, k=k) == pytest.approx(
            gamma_zero_mean(sigma=sigma, k=k), rel=1e-12
        )


# --- gamma_k: closed forms ------------------------------------------------------


def test_thesis_example_1() -> None:
    # mu = [-1, 1], Sigma = 0.5^2 I, 2^2 Sigma ellipse: gamma = sqrt(2) + 1 ~ 2.414
    g = gamma_k(mu=THESIS_MU, sigma=THESIS_SIGMA, k=2)
    assert abs(g - (math.sqrt(2.0) + 1.0)) < 1e-9
    assert round(g, 3) == 2.414
    # the farthest disturbance is along the mean
    w = gamma_k_argmax(mu=THESIS_MU, sigma=THESIS_SIGMA, k=2)
    np.testing.assert_allclose(w, THESIS_MU * (1.0 + 1.0 / math.sqrt(2.0)), rtol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 0.3, 2.0])
@pytest.mark.parametrize("k", [1.0, 2.0, 3.0])
def test_gamma_isotropic_is_norm_mu_plus_k_s(angle: float, k: float) -> None:
    mu = rot(angle) @ np.array([2.5, 0.0])
    assert gamma_k(mu=mu, sigma=0.49 * np.eye(2), k=k) == pytest.approx(2.5 + 0.7 * k, rel=1e-12)


@pytest.mark.parametrize("angle", [0.0, 0.7, -2.1])
@pytest.mark.parametrize("m", [0.05, 1.0, -3.0])
def test_gamma_mean_along_major_axis(angle: float, m: float) -> None:
    # Sigma = diag(s1^2, s2^2) with s1 > s2, mu = (m, 0): gamma = |m| + k s1, rotated
    s1, s2, k = 1.2, 0.4, 2.0
    r = rot(angle)
    sigma = r @ np.diag([s1**2, s2**2]) @ r.T
    mu = r @ np.array([m, 0.0])
    assert gamma_k(mu=mu, sigma=sigma, k=k) == pytest.approx(abs(m) + k * s1, rel=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1.1])
@pytest.mark.parametrize("m", [0.0, 0.1, 0.5, 2.9, 3.0, 3.1, 4.0, -0.3, -5.0])
def test_gamma_mean_along_minor_axis(angle: float, m: float) -> None:
    # Boundary point (A cos t, m + B sin t), A^2 = a1 = k^2 s1^2, B^2 = a2 = k^2 s2^2:
    # ||w||^2 = a1 + m^2 - (a1 - a2) sin^2 t + 2 m B sin t, maximised at
    # sin t = m B / (a1 - a2) if that is in [-1, 1] (the hard case), else at sin t = sign(m).
    s1, s2, k = 1.0, 0.5, 2.0
    a1, a2 = (k * s1) ** 2, (k * s2) ** 2
    b = math.sqrt(a2)
    if abs(m) * b <= a1 - a2:  # |m| <= 3 here
        expected = math.sqrt(a1 + a1 * m * m / (a1 - a2))
    else:
        expected = abs(m) + b
    r = rot(angle)
    sigma = r @ np.diag([s1**2, s2**2]) @ r.T
    mu = r @ np.array([0.0, m])
    assert gamma_k(mu=mu, sigma=sigma, k=k) == pytest.approx(expected, rel=1e-12)
    w = gamma_k_argmax(mu=mu, sigma=sigma, k=k)
    assert quad_form(w, mu, sigma, k)[0] == pytest.approx(1.0, abs=1e-12)


def test_gamma_k_zero_is_norm_of_mean() -> None:
    assert gamma_k(mu=[3.0, 4.0], sigma=spd(0.2, 2.0, 1.0), k=0) == pytest.approx(5.0)


def test_gamma_rank_zero_sigma_is_norm_of_mean() -> None:
    assert gamma_k(mu=[3.0, -4.0], sigma=np.zeros((2, 2)), k=2) == 5.0
    np.testing.assert_array_equal(gamma_k_argmax(mu=[3.0, -4.0], sigma=np.zeros((2, 2)), k=2), [3.0, -4.0])


@pytest.mark.parametrize("angle", [0.0, 0.4, 1.9])
def test_gamma_rank_one_sigma_is_farther_segment_end(angle: float) -> None:
    # E(mu, k^2 v v^T s) is the segment mu +- k sqrt(s) v; the farther end wins.
    v = rot(angle) @ np.array([1.0, 0.0])
    mu, s, k = np.array([1.0, 1.0]), 0.36, 2.0
    sigma = s * np.outer(v, v)
    ends = [mu + k * math.sqrt(s) * v, mu - k * math.sqrt(s) * v]
    far = max(ends, key=np.linalg.norm)
    assert gamma_k(mu=mu, sigma=sigma, k=k) == pytest.approx(float(np.linalg.norm(far)), rel=1e-12)
    np.testing.assert_allclose(gamma_k_argmax(mu=mu, sigma=sigma, k=k), far, atol=1e-12)


def test_gamma_rank_one_with_mean_orthogonal_to_segment() -> None:
    # segment from (-1.2, 2) to (1.2, 2): both ends at distance sqrt(1.44 + 4)
    g = gamma_k(mu=[0.0, 2.0], sigma=np.diag([0.36, 0.0]), k=2)
    assert g == pytest.approx(math.sqrt(1.44 + 4.0), rel=1e-12)


@pytest.mark.parametrize("size", [1e-150, 1e-20, 1.0, 1e20, 1e150])
def test_gamma_is_scale_covariant(size: float) -> None:
    # gamma(c mu, c^2 Sigma) = c gamma(mu, Sigma): tiny and huge inputs stay exact.
    mu, sigma = np.array([0.3, -0.8]), spd(0.5, 1.0, 0.2)
    base = gamma_k(mu=mu, sigma=sigma, k=2)
    assert gamma_k(mu=size * mu, sigma=size * size * sigma, k=2) == pytest.approx(size * base, rel=1e-12)


@pytest.mark.parametrize("size", [5e-324, 1e-300, 1e-160])
def test_gamma_negligible_mean_acts_as_zero(size: float) -> None:
    sigma = spd(0.5, 1.0, 0.2)
    for mu in ([size, 0.0], [0.0, size], [size, -size]):
        assert gamma_k(mu=mu, sigma=sigma, k=2) == pytest.approx(gamma_zero_mean(sigma=sigma, k=2), rel=1e-12)


def test_gamma_nearly_equal_eigenvalues_is_continuous() -> None:
    mu = np.array([0.3, -0.8])
    base = gamma_k(mu=mu, sigma=np.eye(2), k=2)
    for eps in (1e-6, 1e-10, 1e-13, 1e-15):
        assert gamma_k(mu=mu, sigma=spd(0.5, 1.0 + eps, 1.0), k=2) == pytest.approx(base, abs=1e-5)


# --- gamma_k: the defining property ---------------------------------------------------

sigmas = st.builds(
    spd,
    st.floats(0.0, math.pi),
    st.floats(0.01, 4.0),
    st.floats(0.01, 4.0),
)
means = st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)).map(np.array)
scales = st.floats(0.5, 4.0)


def check_defining_property(mu: np.ndarray, sigma: np.ndarray, k: float) -> None:
    g = gamma_k(mu=mu, sigma=sigma, k=k)
    pts = dense_boundary(mu, sigma, k)
    norms = np.linalg.norm(pts, axis=1)
    # no point of the ellipse is farther than gamma ...
    assert norms.max() <= g + 1e-9
    # ... the dense sample gets within its spacing of it ...
    assert norms.max() >= g - 1e-5 * (1.0 + g)
    # ... and the argmax is on the boundary and attains it
    w = gamma_k_argmax(mu=mu, sigma=sigma, k=k)
    assert quad_form(w, mu, sigma, k)[0] == pytest.approx(1.0, abs=1e-9)
    assert float(np.linalg.norm(w)) == pytest.approx(g, rel=1e-12)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(mu=means, sigma=sigmas, k=scales)
def test_gamma_is_max_norm_over_ellipse(mu: np.ndarray, sigma: np.ndarray, k: float) -> None:
    check_defining_property(mu, sigma, k)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    angle=st.floats(0.0, math.pi),
    major=st.floats(0.05, 4.0),
    ratio=st.floats(0.01, 0.99),
    along_minor=st.floats(-4.0, 4.0),
    along_major=st.sampled_from([0.0, 1e-300, 1e-150, 1e-12, 1e-6, 1e-3]),
    k=scales,
)
def test_gamma_near_hard_case(
    angle: float, major: float, ratio: float, along_minor: float, along_major: float, k: float
) -> None:
    # mu (nearly) orthogonal to the top eigenvector: the trust-region "hard case".
    r = rot(angle)
    sigma = r @ np.diag([major, major * ratio]) @ r.T
    mu = r @ np.array([along_major, along_minor])
    check_defining_property(mu, sigma, k)


# --- ellipse boundary --------------------------------------------------------


def test_ellipse_boundary_points_are_on_the_ellipse() -> None:
    mu, sigma, k = np.array([1.0, -2.0]), spd(0.8, 3.0, 0.2), 2.0
    pts = ellipse_boundary(mu=mu, sigma=sigma, k=k, n_points=101)
    assert pts.shape == (101, 2)
    np.testing.assert_allclose(quad_form(pts, mu, sigma, k), 1.0, rtol=1e-12)
    np.testing.assert_allclose(pts[0], pts[-1], atol=1e-12)  # closed curve for plotting
    assert np.linalg.norm(pts, axis=1).max() <= gamma_k(mu=mu, sigma=sigma, k=k) + 1e-12


def test_ellipse_boundary_singular_sigma() -> None:
    pts = ellipse_boundary(mu=[1.0, 1.0], sigma=np.diag([0.25, 0.0]), k=2, n_points=51)
    np.testing.assert_allclose(pts[:, 1], 1.0)
    assert pts[:, 0].min() == pytest.approx(0.0) and pts[:, 0].max() == pytest.approx(2.0)
    pts0 = ellipse_boundary(mu=[1.0, 1.0], sigma=np.zeros((2, 2)), k=2, n_points=5)
    np.testing.assert_array_equal(pts0, np.ones((5, 2)))


# --- probability of the over-approximating disc ------------------------------------------


@pytest.mark.parametrize("s", [0.1, 0.5, 2.0])
@pytest.mark.parametrize("r", [0.05, 0.7, 1.5, 6.0])
def test_prob_in_disc_zero_mean_isotropic_closed_form(s: float, r: float) -> None:
    p = prob_in_disc(mu=[0.0, 0.0], sigma=s * s * np.eye(2), radius=r)
    assert p == pytest.approx(-math.expm1(-r * r / (2 * s * s)), abs=1e-10)


@pytest.mark.parametrize(("mu", "s", "r"), [([-1, 1], 0.5, 2.414), ([3, 0], 1.0, 1.0), ([0.2, 0.1], 2.0, 3.0)])
def test_prob_in_disc_isotropic_is_noncentral_chi2(mu: list, s: float, r: float) -> None:
    # ||w||^2 / s^2 ~ chi'^2(2 dof, ||mu||^2 / s^2)
    expected = stats.ncx2.cdf(r * r / s**2, 2, float(np.dot(mu, mu)) / s**2)
    assert prob_in_disc(mu=mu, sigma=s * s * np.eye(2), radius=r) == pytest.approx(expected, abs=1e-9)


def polar_reference(mu: np.ndarray, sigma: np.ndarray, r: float) -> float:
    """Independent 2-D integral of the density (eq. 4.2) over the disc in polar coordinates."""
    inv = np.linalg.inv(sigma)
    c = 1.0 / (2.0 * math.pi * math.sqrt(np.linalg.det(sigma)))

    def f(rho: float, th: float) -> float:
        d = np.array([rho * math.cos(th), rho * math.sin(th)]) - mu
        return c * rho * math.exp(-0.5 * d @ inv @ d)

    return integrate.dblquad(f, 0.0, 2.0 * math.pi, 0.0, r, epsabs=1e-11, epsrel=1e-11)[0]


@pytest.mark.parametrize(
    ("mu", "sigma", "r"),
    [
        ([1.0, -0.5], spd(0.4, 2.0, 0.3), 1.7),
        ([3.0, 0.2], spd(1.0, 0.5, 0.01), 2.9),
    ],
)
def test_prob_in_disc_against_polar_integral(mu: list, sigma: np.ndarray, r: float) -> None:
    mu_a = np.array(mu)
    assert prob_in_disc(mu=mu_a, sigma=sigma, radius=r) == pytest.approx(
        polar_reference(mu_a, sigma, r), abs=1e-8
    )


@pytest.mark.parametrize(
    ("mu", "sigma", "r"),
    [
        (THESIS_MU, THESIS_SIGMA, 1.0),  # example 2's gamma
        ([1.0, -0.5], spd(0.4, 2.0, 0.3), 1.7),
        ([2.0, 1.0], spd(2.5, 1.0, 1e-6), 2.0),  # nearly singular
    ],
)
def test_prob_in_disc_against_monte_carlo(mu: list, sigma: np.ndarray, r: float) -> None:
    rng = np.random.default_rng(77)
    n = 200_000
    x = rng.multivariate_normal(np.asarray(mu, dtype=float), sigma, size=n)
    frac = float(np.mean(np.linalg.norm(x, axis=1) <= r))
    p = prob_in_disc(mu=mu, sigma=sigma, radius=r)
    assert abs(frac - p) < binomial_tolerance(p, n)


def test_prob_in_disc_limits_and_monotone() -> None:
    mu, sigma = np.array([1.0, -0.5]), spd(0.4, 2.0, 0.3)
    assert prob_in_disc(mu=mu, sigma=sigma, radius=0.0) == 0.0
    assert prob_in_disc(mu=mu, sigma=sigma, radius=100.0) == pytest.approx(1.0, abs=1e-12)
    ps = [prob_in_disc(mu=mu, sigma=sigma, radius=r) for r in np.linspace(0.1, 8, 30)]
    assert all(b >= a - 1e-12 for a, b in zip(ps, ps[1:]))
    # far-away mean: no mass in a small disc, and no crash
    assert prob_in_disc(mu=[50.0, 0.0], sigma=0.01 * np.eye(2), radius=1.0) == pytest.approx(0.0, abs=1e-15)


def test_prob_in_disc_rank_zero_is_indicator() -> None:
    zero = np.zeros((2, 2))
    assert prob_in_disc(mu=[3.0, 4.0], sigma=zero, radius=5.0) == 1.0
    assert prob_in_disc(mu=[3.0, 4.0], sigma=zero, radius=4.999) == 0.0


def test_prob_in_disc_rank_one_closed_form_and_continuity() -> None:
    # w = (1 + g, 2), g ~ N(0, 1): ||w|| <= 2.5 iff |1 + g| <= 1.5
    sigma = np.diag([1.0, 0.0])
    expected = stats.norm.cdf(0.5) - stats.norm.cdf(-2.5)
    assert prob_in_disc(mu=[1.0, 2.0], sigma=sigma, radius=2.5) == pytest.approx(expected, abs=1e-14)
    assert prob_in_disc(mu=[1.0, 3.0], sigma=sigma, radius=2.5) == 0.0  # line misses the disc
    # Nearly singular: with y2 = 2 + sqrt(eps) g, P = E[F(y2)] = F(2) + eps F''(2) / 2 + O(eps^2),
    # where F(y2) = P[|1 + g1| <= sqrt(2.5^2 - y2^2)] is the rank-1 answer at height y2.
    def f(y2: float) -> float:
        h = math.sqrt(2.5**2 - y2 * y2)
        return stats.norm.cdf(h - 1.0) - stats.norm.cdf(-h - 1.0)

    step = 1e-4
    slope = (f(2.0 + step) - 2.0 * f(2.0) + f(2.0 - step)) / step**2 / 2.0
    for eps in (1e-6, 1e-8):
        p = prob_in_disc(mu=[1.0, 2.0], sigma=np.diag([1.0, eps]), radius=2.5)
        assert (p - expected) / eps == pytest.approx(slope, rel=1e-3)


def test_prob_in_disc_of_gamma_disc_covers_the_ellipse() -> None:
    # The disc of radius gamma_k holds E(mu, k^2 Sigma), so it is at least that likely.
    rng = np.random.default_rng(12)
    for _ in range(15):
        mu = rng.uniform(-2, 2, size=2)
        sigma = spd(rng.uniform(0, np.pi), rng.uniform(0.05, 2), rng.uniform(0.05, 2))
        for k in (1.0, 2.0, 3.0):
            g = gamma_k(mu=mu, sigma=sigma, k=k)
            assert prob_in_disc(mu=mu, sigma=sigma, radius=g) >= confidence_level(k) - 1e-10


# --- gamma table (section 5.1) ---------------------------------------------------


def test_gamma_table_thesis_disturbance() -> None:
    rows = gamma_table(mu=THESIS_MU, sigma=THESIS_SIGMA)
    assert [row["k"] for row in rows] == [1.0, 2.0, 3.0]
    for row in rows:
        assert set(row) == {"k", "confidence", "gamma", "p_disc"}
        assert all(type(v) is float for v in row.values())
        assert row["gamma"] == pytest.approx(math.sqrt(2.0) + 0.5 * row["k"], rel=1e-12)
        assert row["confidence"] == confidence_level(row["k"])
        assert row["confidence"] <= row["p_disc"] <= 1.0
    # example 1 picks the k = 2 row: gamma ~ 2.414, "greater than 86%"
    assert round(rows[1]["gamma"], 3) == 2.414
    assert rows[1]["p_disc"] > 0.86


def test_gamma_table_zero_mean_isotropic_disc_is_the_ellipse() -> None:
    for row in gamma_table(mu=[0.0, 0.0], sigma=0.5 * np.eye(2), ks=(1, 2.5)):
        assert row["p_disc"] == pytest.approx(row["confidence"], abs=1e-10)


# --- input validation ------------------------------------------------------------


@pytest.mark.parametrize(
    ("sigma", "match"),
    [
        ([[1.0, 0.5], [0.0, 1.0]], "symmetric"),
        ([[1.0, 0.0], [0.0, -0.5]], "positive semi-definite"),
        (-np.eye(2), "positive semi-definite"),
        ([[1.0, math.nan], [math.nan, 1.0]], "finite"),
        (np.eye(3), "shape"),
    ],
)
def test_bad_sigma_is_rejected(sigma: object, match: str) -> None:
    for call in (
        lambda: gamma_k(mu=[0, 0], sigma=sigma, k=1),
        lambda: gamma_zero_mean(sigma=sigma, k=1),
        lambda: prob_in_disc(mu=[0, 0], sigma=sigma, radius=1),
        lambda: ellipse_boundary(mu=[0, 0], sigma=sigma, k=1),
    ):
        with pytest.raises(InvalidCovariance, match=match):
            call()


def test_bad_scalars_and_mean_are_rejected() -> None:
    with pytest.raises(ValueError, match="k"):
        gamma_k(mu=[0, 0], sigma=np.eye(2), k=-1)
    with pytest.raises(ValueError, match="radius"):
        prob_in_disc(mu=[0, 0], sigma=np.eye(2), radius=-0.1)
    with pytest.raises(ValueError, match="mu"):
        gamma_k(mu=[0, math.inf], sigma=np.eye(2), k=1)
    with pytest.raises(ValueError, match="n_points"):
        ellipse_boundary(mu=[0, 0], sigma=np.eye(2), k=1, n_points=1)


def test_rounding_noise_in_sigma_is_accepted() -> None:
    v = rot(0.3) @ np.array([1.0, 0.0])
    sigma = 0.36 * np.outer(v, v)  # rank 1; eigh may return a tiny negative eigenvalue
    sigma[0, 1] += 1e-17
    assert gamma_k(mu=[0, 0], sigma=sigma, k=2) == pytest.approx(1.2, rel=1e-12)
