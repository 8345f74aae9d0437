"""Disturbance sets as confidence ellipses, and the disturbance bound gamma (thesis sections 4.1-4.2).

With the disturbance estimate ``(mu, Sigma)`` the disturbance set is approximated
by the ellipse ``E(mu, k^2 Sigma)`` (eq. 4.8), which holds a fraction
``1 - exp(-k^2/2)`` of the disturbances (docs/thesis-reading.md, note 1). The bound ``gamma`` of
eq. 2.12 becomes the radius of the smallest origin-centred disc holding that
ellipse (eqs. 4.10, 4.12, 4.13); the disc itself is the over-approximating set
of eq. 4.11, and :func:`prob_in_disc` gives its probability by integrating the
density over it, as the text prescribes after eq. 4.13.

All functions work in the plane: ``mu`` has shape ``(2,)``, ``sigma`` ``(2, 2)``
symmetric positive semi-definite. Singular ``sigma`` is allowed throughout: a
rank-1 covariance gives a segment, a zero covariance the single point ``mu``.
Eigenvalues below ``1e-14`` times the largest are treated as exactly zero (that is
the rounding level of a 2x2 symmetric eigen-decomposition). No I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike
from scipy import integrate, optimize, special

from auvfleet.mission.arrays import finite_array

__all__ = [
    "InvalidCovariance",
    "confidence_level",
    "ellipse_boundary",
    "gamma_k",
    "gamma_k_argmax",
    "gamma_table",
    "gamma_zero_mean",
    "prob_in_disc",
]

_DIM = 2
# Relative size below which an eigenvalue of sigma counts as zero (rounding noise).
_RANK_RTOL = 1e-14
# Relative size of a negative eigenvalue still accepted (and clipped to zero).
_NEG_RTOL = 1e-10
# Relative asymmetry of sigma still accepted (sigma is then symmetrised).
_SYM_RTOL = 1e-10
# Eigenvalues this close (relatively) to the largest are treated as equal to it.
_TIE_RTOL = 1e-12
# gamma_k_argmax drops components of mu below this fraction of the problem's scale.
_NEGLIGIBLE = 1e-150
# prob_in_disc ignores the major-axis density beyond this many standard
# deviations from its mean: the mass left out is below 2 * Phi(-12) ~ 4e-33.
_TAIL_SDS = 12.0
# Offsets, in minor-axis standard deviations, of prob_in_disc's extra quad breakpoints.
_STEP_SDS = (-6.0, -3.0, -1.5, -0.5, 0.0, 0.5, 1.5, 3.0, 6.0)


class InvalidCovariance(ValueError):
    """``mu``, ``sigma``, ``k`` or ``radius`` is malformed.

    Raised when ``sigma`` is not a finite symmetric positive semi-definite 2x2
    matrix, ``mu`` is not a finite 2-vector, or a scalar is negative or not
    finite; the message names the argument and the value.
    """


def _mean(value: ArrayLike, *, name: str = "mu") -> np.ndarray:
    return finite_array(value, shape=(_DIM,), name=name, error=InvalidCovariance)


def _scalar(value: float, *, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidCovariance(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(x) or x < 0.0:
        raise InvalidCovariance(f"{name} must be finite and >= 0, got {value!r}")
    return x


def _eig(sigma: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``sigma`` and return its eigenvalues (ascending, >= 0) and eigenvectors.

    Eigenvalues within rounding of zero are set to exactly zero so that the
    singular cases take their exact branches.
    """
    s = finite_array(sigma, shape=(_DIM, _DIM), name="sigma", error=InvalidCovariance)
    scale = float(np.max(np.abs(s)))
    if abs(s[0, 1] - s[1, 0]) > _SYM_RTOL * scale:
        raise InvalidCovariance(f"sigma must be symmetric, got {s.tolist()!r}")
    s = 0.5 * (s + s.T)
    vals, vecs = np.linalg.eigh(s)
    top = float(vals[-1])
    if vals[0] < -_NEG_RTOL * scale:
        raise InvalidCovariance(
            f"sigma must be positive semi-definite, got eigenvalues {vals.tolist()!r} for {s.tolist()!r}"
        )
    vals = np.where(vals <= _RANK_RTOL * top, 0.0, vals)
    return vals, vecs


def confidence_level(k: float) -> float:
    """Probability that a bivariate normal lies in its ellipse ``E(mu, k^2 Sigma)``.

    Appendix A.1, derivation 1, with the correction of docs/thesis-reading.md, note 1:

    .. math:: P[X \\in \\mathcal{E}(\\mu, k^2\\Sigma)] = 1 - e^{-k^2/2}

    giving 0.3935, 0.8647, 0.9889, 0.9997 for ``k = 1 .. 4`` (table 4.1).

    Parameters
    ----------
    k : float
        Scale of the ellipse in standard deviations, finite and >= 0.

    Returns
    -------
    float
    """
    kk = _scalar(k, name="k")
    return float(-math.expm1(-0.5 * kk * kk))


def gamma_zero_mean(*, sigma: ArrayLike, k: float) -> float:
    """Disturbance bound for a zero-mean ellipse, section 4.2.4 with docs/thesis-reading.md, note 6.

    .. math:: \\gamma^k = k \\sqrt{\\lambda_{max}(\\Sigma)}

    the major semi-axis of ``E(0, k^2 Sigma)``.

    Parameters
    ----------
    sigma : array_like, shape (2, 2)
        Disturbance covariance, symmetric positive semi-definite.
    k : float
        Ellipse scale, finite and >= 0.

    Returns
    -------
    float
    """
    kk = _scalar(k, name="k")
    vals, _ = _eig(sigma)
    return kk * math.sqrt(float(vals[-1]))


def gamma_k_argmax(*, mu: ArrayLike, sigma: ArrayLike, k: float) -> np.ndarray:
    """The disturbance of largest norm in ``E(mu, k^2 Sigma)``, the maximiser of eq. 4.13.

    Solves the trust-region problem

    .. math:: \\max_{\\phi} \\|\\phi + \\mu\\|^2 \\quad\\text{s.t.}\\quad
              \\phi^T (k^2\\Sigma)^{-1} \\phi \\le 1

    exactly. In the eigenbasis of ``Sigma`` (eigenvalues ``a_i`` of ``k^2 Sigma``,
    coordinates ``m_i`` of ``mu``) the stationarity condition
    ``phi + mu = nu (k^2 Sigma)^{-1} phi`` gives ``phi_i = a_i m_i / (nu - a_i)``
    with ``nu >= a_max``, and the active constraint is the secular equation

    .. math:: \\sum_i \\frac{a_i m_i^2}{(\\nu - a_i)^2} = 1 .

    The problem is first rescaled to unit size (it is scale-covariant), then
    the equation is solved for ``t = nu - a_max`` with :func:`scipy.optimize.brentq`
    in ``log t`` (near the hard case the root lies many decades below the upper
    end) on the bracket ``[lo, sqrt(a_max) |m|]``. The right end bounds the sum by
    1; the left end ``lo`` is the larger of ``sqrt(a_max) |m_top|``, where the top
    term alone equals 1 (``m_top`` is the part of ``mu`` in the top eigenspace),
    and ``g_min (sqrt(R0) - 1)``, where the other terms, summing to ``R0`` at
    ``t = 0``, still sum to at least 1.

    In the *hard case*, ``m_top = 0`` and ``R0 <= 1`` (for example ``mu = 0``, or
    ``mu`` along the minor axis close to the centre), ``nu = a_max`` and the rest
    of the constraint is filled along the top eigenvector; of the two
    mirror-image maximisers the one on the positive side of
    ``numpy.linalg.eigh``'s top eigenvector is returned. Zero eigenvalues drop
    out of the sum, so a rank-1 ``Sigma`` (a segment) needs no special case and
    ``Sigma = 0`` (the point ``mu``) only the obvious one.

    Parameters
    ----------
    mu : array_like, shape (2,)
        Disturbance mean estimate.
    sigma : array_like, shape (2, 2)
        Disturbance covariance estimate, symmetric positive semi-definite.
    k : float
        Ellipse scale, finite and >= 0.

    Returns
    -------
    numpy.ndarray, shape (2,)
        A point ``w`` of ``E(mu, k^2 Sigma)`` with ``||w|| = gamma_k``; it lies on the
        boundary whenever the ellipse has non-empty interior.
    """
    m_world = _mean(mu)
    kk = _scalar(k, name="k")
    vals, vecs = _eig(sigma)
    a = kk * kk * vals
    a_max = float(a[-1])
    if a_max == 0.0:
        return m_world.copy()
    # The problem is scale-covariant (mu -> c mu, Sigma -> c^2 Sigma gives w -> c w),
    # so solve it at unit scale: nothing below can then under- or overflow.
    scale = max(math.hypot(*m_world), math.sqrt(a_max))
    m = vecs.T @ m_world / scale
    m = np.where(np.abs(m) < _NEGLIGIBLE, 0.0, m)
    a = a / scale**2
    a_max = float(a[-1])
    top = a >= a_max * (1.0 - _TIE_RTOL)
    rest = ~top
    gap = np.where(top, 0.0, a_max - a)
    a_r, m_r, gap_r = a[rest], m[rest], gap[rest]
    m_top_norm = math.hypot(*m[top])
    m_norm = math.hypot(*m)
    root_a = math.sqrt(a_max)

    def rest_sum(t: float) -> float:
        return float(np.sum(a_r * (m_r / (t + gap_r)) ** 2))

    def secular(t: float) -> float:
        top_term = a_max * (m_top_norm / t) ** 2 if m_top_norm > 0.0 else 0.0
        return top_term + rest_sum(t) - 1.0

    # Lower bracket: the top term alone reaches 1 at sqrt(a_max) |m_top|; the rest,
    # whose terms shrink no faster than (g_min / (t + g_min))^2, at g_min (sqrt(R0) - 1).
    r0 = rest_sum(0.0)
    lo = root_a * m_top_norm
    if r0 > 1.0:
        lo = max(lo, float(np.min(gap_r)) * (math.sqrt(r0) - 1.0))
    # Upper bracket: every term is at most a_max m_i^2 / t^2, so the sum is <= 1 here.
    hi = root_a * m_norm

    phi = np.zeros(_DIM)
    if lo <= 0.0:
        # Hard case (m_top = 0, R0 <= 1): nu = a_max, and the top eigenspace takes
        # whatever the constraint leaves after the other directions.
        phi[rest] = a_r * m_r / gap_r
        phi[np.flatnonzero(top)[-1]] = math.sqrt(a_max * max(0.0, 1.0 - r0))
    else:
        if hi <= lo:
            t = hi  # mu in the top eigenspace: lo = hi up to rounding
        else:
            # Search u = log t: near the hard case the root sits many decades below hi.
            u_lo, u_hi = math.log(lo), math.log(hi)
            lo, hi = math.exp(u_lo), math.exp(u_hi)  # the points brentq will see
            f_lo, f_hi = secular(lo), secular(hi)
            if f_lo <= 0.0:
                t = lo  # the ends are >= 0 and <= 0 in exact arithmetic
            elif f_hi >= 0.0:
                t = hi
            else:
                u = optimize.brentq(
                    lambda u: secular(math.exp(u)), u_lo, u_hi,
                    xtol=1e-15, rtol=4.0 * np.finfo(float).eps, maxiter=200,
                )
                t = math.exp(u)
        phi = a * m / (t + gap)
    return scale * (vecs @ (m + phi))


def gamma_k(*, mu: ArrayLike, sigma: ArrayLike, k: float) -> float:
    """Disturbance bound ``gamma_i^k``: the largest ``||w||`` over ``E(mu, k^2 Sigma)``, eqs. 4.10-4.13.

    .. math:: \\gamma^k = \\max_{k^{-2}(\\omega - \\mu)^T\\Sigma^{-1}(\\omega - \\mu) \\le 1} \\|\\omega\\|

    the radius of the smallest origin-centred disc (eq. 4.11) holding the
    ellipse. Computed exactly by :func:`gamma_k_argmax`. For ``mu = 0`` this is
    :func:`gamma_zero_mean`; for ``Sigma = s^2 I`` it is ``||mu|| + k s`` (thesis
    example 1: ``sqrt(2) + 1`` for ``mu = [-1, 1]``, ``s = 0.5``, ``k = 2``).

    Parameters
    ----------
    mu : array_like, shape (2,)
        Disturbance mean estimate.
    sigma : array_like, shape (2, 2)
        Disturbance covariance estimate, symmetric positive semi-definite.
    k : float
        Ellipse scale, finite and >= 0.

    Returns
    -------
    float
    """
    return math.hypot(*gamma_k_argmax(mu=mu, sigma=sigma, k=k))


def _normal_mass(lo: float, hi: float) -> float:
    """``Phi(hi) - Phi(lo)`` for a standard normal, computed on the side without cancellation."""
    if hi <= lo:
        return 0.0
    if lo > 0.0:
        return float(special.ndtr(-lo) - special.ndtr(-hi))
    return float(special.ndtr(hi) - special.ndtr(lo))


def prob_in_disc(*, mu: ArrayLike, sigma: ArrayLike, radius: float) -> float:
    """Probability that ``w ~ N(mu, Sigma)`` lies in the disc ``||w|| <= radius``.

    This is the integral of the density (eq. 4.2) over the over-approximating set
    of eq. 4.11, which section 4.2.4 says must be computed numerically when the
    mean is not zero. In the eigenbasis of ``Sigma`` write ``w = (y1, y2)`` with
    ``y1`` along the major axis (variance ``s1``) and ``y2`` along the minor
    (variance ``s2``); they are independent, so

    .. math:: P = \\int_{-r}^{r} \\mathcal{N}(y_1; m_1, s_1)
              \\left[\\Phi\\!\\left(\\frac{h - m_2}{\\sqrt{s_2}}\\right)
              - \\Phi\\!\\left(\\frac{-h - m_2}{\\sqrt{s_2}}\\right)\\right] dy_1,
              \\qquad h = \\sqrt{r^2 - y_1^2},

    a one-dimensional integral evaluated with :func:`scipy.integrate.quad`
    (absolute accuracy about 1e-10). Integrating along the major axis keeps the
    integrand smooth at the scale of the wide direction, which is what makes
    ill-conditioned ``Sigma`` safe.

    Degenerate ``Sigma`` is handled exactly instead: for rank 1 (``s2 = 0``, ``w``
    on a line) the event is an interval of ``y1`` and the answer a difference of
    normal CDFs; for ``Sigma = 0`` (``w = mu`` surely) the answer is 1 if
    ``||mu|| <= radius`` else 0.

    Parameters
    ----------
    mu : array_like, shape (2,)
        Disturbance mean.
    sigma : array_like, shape (2, 2)
        Disturbance covariance, symmetric positive semi-definite.
    radius : float
        Disc radius, finite and >= 0.

    Returns
    -------
    float
        A probability in ``[0, 1]``.
    """
    m_world = _mean(mu)
    r = _scalar(radius, name="radius")
    vals, vecs = _eig(sigma)
    s2, s1 = float(vals[0]), float(vals[1])
    m2, m1 = (vecs.T @ m_world).tolist()
    if s1 == 0.0:
        return 1.0 if float(np.linalg.norm(m_world)) <= r else 0.0
    sd1 = math.sqrt(s1)
    if abs(m2) > r:
        half = -1.0
    else:
        half = math.sqrt(r * r - m2 * m2)  # where the disc meets the line y2 = m2
    if s2 == 0.0:
        if half < 0.0:
            return 0.0
        return _normal_mass((-half - m1) / sd1, (half - m1) / sd1)
    sd2 = math.sqrt(s2)
    lo = max(-r, m1 - _TAIL_SDS * sd1)
    hi = min(r, m1 + _TAIL_SDS * sd1)
    if hi <= lo:
        return 0.0
    norm1 = 1.0 / (sd1 * math.sqrt(2.0 * math.pi))

    def integrand(y1: float) -> float:
        h = math.sqrt(max(r * r - y1 * y1, 0.0))
        z = (y1 - m1) / sd1
        return norm1 * math.exp(-0.5 * z * z) * _normal_mass((-h - m2) / sd2, (h - m2) / sd2)

    # Break at the density peak and across the band where the minor-axis mass
    # switches on/off (h = |m2| +- a few sd2); when sd2 is small that band is
    # too narrow for quad to find on its own.
    breaks = [m1]
    for d in _STEP_SDS:
        h = abs(m2) + d * sd2
        if 0.0 <= h <= r:
            y = math.sqrt(r * r - h * h)
            breaks += [-y, y]
    points = sorted({p for p in breaks if lo < p < hi})
    value, _ = integrate.quad(
        integrand, lo, hi, points=points or None, epsabs=1e-12, epsrel=1e-10, limit=500
    )
    return float(min(1.0, max(0.0, value)))


def ellipse_boundary(*, mu: ArrayLike, sigma: ArrayLike, k: float, n_points: int = 200) -> np.ndarray:
    """Points on the boundary of ``E(mu, k^2 Sigma)`` (eqs. 4.1 and 4.8), for plots.

    The points are ``mu + k sqrt(l1) v1 cos t + k sqrt(l2) v2 sin t`` (``v1`` the
    major axis, ``v2`` the minor) for ``t`` evenly spaced on ``[0, 2 pi]`` with
    both ends included, so the first and last
    points coincide and a line through them closes. A singular ``Sigma`` gives a
    segment (rank 1) or the point ``mu`` repeated (rank 0).

    Parameters
    ----------
    mu : array_like, shape (2,)
    sigma : array_like, shape (2, 2)
    k : float
        Ellipse scale, finite and >= 0.
    n_points : int, optional
        Number of points, at least 2.

    Returns
    -------
    numpy.ndarray, shape (n_points, 2)
    """
    m = _mean(mu)
    kk = _scalar(k, name="k")
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 2:
        raise InvalidCovariance(f"n_points must be an integer >= 2, got {n_points!r}")
    vals, vecs = _eig(sigma)
    # columns: major then minor axis, scaled by the semi-axes (t = 0 is a major vertex)
    shape = (vecs * (kk * np.sqrt(vals)))[:, ::-1]
    t = np.linspace(0.0, 2.0 * np.pi, int(n_points))
    circle = np.stack([np.cos(t), np.sin(t)])
    return m + (shape @ circle).T


def gamma_table(
    *, mu: ArrayLike, sigma: ArrayLike, ks: Iterable[float] = (1, 2, 3)
) -> list[dict[str, float]]:
    """Candidate disturbance bounds, one row per ellipse scale ``k`` (section 5.1).

    For each ``k`` the row holds the ellipse's confidence (table 4.1 with docs/thesis-reading.md,
    note 1), the bound ``gamma_k`` (eq. 4.13) and the probability that the
    disturbance lands in the disc of that radius (the over-approximating set of
    eq. 4.11, at least the confidence). Section 5.1 chooses gamma from such a
    table: example 1 takes the ``k = 2`` row, ``gamma = sqrt(2) + 1``.

    Parameters
    ----------
    mu : array_like, shape (2,)
    sigma : array_like, shape (2, 2)
    ks : iterable of float, optional
        Ellipse scales, each finite and >= 0.

    Returns
    -------
    list of dict
        ``{"k", "confidence", "gamma", "p_disc"}`` per ``k``, all plain floats.
    """
    rows = []
    for k in ks:
        kk = _scalar(k, name="k")
        g = gamma_k(mu=mu, sigma=sigma, k=kk)
        rows.append(
            {
                "k": kk,
                "confidence": confidence_level(kk),
                "gamma": g,
                "p_disc": prob_in_disc(mu=mu, sigma=sigma, radius=g),
            }
        )
    return rows
