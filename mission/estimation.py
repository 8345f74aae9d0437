"""Disturbance estimation from position drifts (thesis chapter 4, sections 4.2.1 and 4.3).

At each stop an agent knows where it meant to be (the waypoint ``W_i``) and where
it is (``x_i``); the difference is the position drift ``delta_i`` and, divided by
the dive time, the mean disturbance speed ``w_bar_i`` (eq. 4.3). The leader folds
these measurements into a running estimate of the disturbance mean ``mu`` and
covariance ``Sigma`` (eqs. 4.6 and 4.7, equal to the batch formulas 4.4 and 4.5).

Everything here works in the plane: vectors have shape ``(2,)``, covariances
``(2, 2)``, batches of measurements ``(n, 2)``. No I/O.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .arrays import finite_array

__all__ = [
    "InvalidMeasurement",
    "RecursiveEstimate",
    "batch_covariance",
    "batch_mean",
    "estimate_errors",
    "mean_disturbance",
]

_DIM = 2


class InvalidMeasurement(ValueError):
    """A drift, dive time, disturbance sample or stored estimate is malformed.

    Raised for wrong shapes, non-finite numbers and non-positive dive times; the
    message names the offending argument and value.
    """


def _vector(value: ArrayLike, *, name: str) -> np.ndarray:
    """Return ``value`` as a finite float vector of shape ``(2,)``."""
    return finite_array(value, shape=(_DIM,), name=name, error=InvalidMeasurement)


def _matrix(value: ArrayLike, *, name: str) -> np.ndarray:
    """Return ``value`` as a finite float matrix of shape ``(2, 2)``."""
    return finite_array(value, shape=(_DIM, _DIM), name=name, error=InvalidMeasurement)


def _samples(value: ArrayLike, *, name: str, allow_empty: bool) -> np.ndarray:
    """Return ``value`` as a finite float array of shape ``(n, 2)``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidMeasurement(f"{name} must be an (n, 2) array of numbers, got {value!r}") from exc
    if allow_empty and arr.size == 0:
        return arr.reshape(0, _DIM)
    if arr.ndim != 2 or arr.shape[1] != _DIM:
        raise InvalidMeasurement(f"{name} must have shape (n, 2), got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise InvalidMeasurement(f"{name} must hold at least one sample, got none")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InvalidMeasurement(f"{name}[{row}] must be finite, got {arr[row].tolist()!r}")
    return arr


def mean_disturbance(*, drift: ArrayLike, dt: float) -> np.ndarray:
    """Mean disturbance speed over one dive, eq. 4.3.

    .. math:: \\bar\\omega_i = \\delta_i \\, (t_i - t_{i-1})^{-1}

    Parameters
    ----------
    drift : array_like, shape (2,)
        Position drift ``delta_i = x_i - W_i`` at the stop, in metres.
    dt : float
        Dive time ``t_i - t_{i-1}`` in seconds; must be finite and positive.

    Returns
    -------
    numpy.ndarray, shape (2,)
        ``w_bar_i`` in metres per second.

    Raises
    ------
    InvalidMeasurement
        If ``drift`` is not a finite 2-vector or ``dt`` is not finite and > 0.
    """
    delta = _vector(drift, name="drift")
    dt_f = float(dt)
    if not np.isfinite(dt_f) or dt_f <= 0.0:
        raise InvalidMeasurement(f"dt must be finite and > 0, got {dt!r}")
    return delta / dt_f


def batch_mean(samples: ArrayLike) -> np.ndarray:
    """Sample mean of the disturbance measurements, eq. 4.4.

    .. math:: \\mu_i = \\frac{1}{i} \\sum_{k=1}^{i} \\bar\\omega_k

    Parameters
    ----------
    samples : array_like, shape (n, 2)
        Measurements ``w_bar_1 .. w_bar_n``, ``n >= 1``.

    Returns
    -------
    numpy.ndarray, shape (2,)
    """
    arr = _samples(samples, name="samples", allow_empty=False)
    return arr.mean(axis=0)


def batch_covariance(samples: ArrayLike) -> np.ndarray:
    """Sample covariance about the batch mean with ``1/i`` normalisation, eq. 4.5.

    .. math:: \\Sigma_i = \\frac{1}{i} \\sum_{k=1}^{i}
              (\\bar\\omega_k - \\mu_i)(\\bar\\omega_k - \\mu_i)^T

    This is the maximum-likelihood (biased) estimate, not the ``1/(i-1)`` one;
    a single sample gives the zero matrix.

    Parameters
    ----------
    samples : array_like, shape (n, 2)
        Measurements ``w_bar_1 .. w_bar_n``, ``n >= 1``.

    Returns
    -------
    numpy.ndarray, shape (2, 2)
    """
    arr = _samples(samples, name="samples", allow_empty=False)
    centred = arr - arr.mean(axis=0)
    return centred.T @ centred / arr.shape[0]


class RecursiveEstimate:
    """Running disturbance estimate ``(mu_i, Sigma_i)``, eqs. 4.6 and 4.7.

    Starts empty (``n = 0``, ``mu = 0``, ``sigma = 0``). Each measurement is
    folded in with

    .. math::
        \\mu_i = (1 - i^{-1})\\mu_{i-1} + i^{-1}\\bar\\omega_i

        \\Sigma_i = (1 - i^{-1})\\left[\\Sigma_{i-1}
                  + i^{-1}(\\bar\\omega_i - \\mu_{i-1})(\\bar\\omega_i - \\mu_{i-1})^T\\right]

    with ``i = n + 1``, which reproduces the batch formulas 4.4 and 4.5 exactly
    (up to rounding). In the multi-agent case (section 4.3) the leader folds the
    ``M`` reports of a round one after the other with :meth:`update_many`.

    Attributes
    ----------
    n : int
        Number of measurements folded in so far.
    mu : numpy.ndarray, shape (2,)
        Mean estimate ``mu_n``.
    sigma : numpy.ndarray, shape (2, 2)
        Covariance estimate ``Sigma_n`` (``1/n`` normalisation).
    """

    __slots__ = ("n", "mu", "sigma")

    def __init__(self) -> None:
        self.n: int = 0
        self.mu: np.ndarray = np.zeros(_DIM)
        self.sigma: np.ndarray = np.zeros((_DIM, _DIM))

    def __repr__(self) -> str:
        return f"RecursiveEstimate(n={self.n}, mu={self.mu.tolist()}, sigma={self.sigma.tolist()})"

    def _fold(self, w: np.ndarray) -> None:
        i = self.n + 1
        d = w - self.mu
        # eq. 4.7 uses the previous mean mu_{i-1}, so compute it before eq. 4.6.
        self.sigma = (1.0 - 1.0 / i) * (self.sigma + np.outer(d, d) / i)
        self.mu = (1.0 - 1.0 / i) * self.mu + w / i
        self.n = i

    def update(self, w_bar: ArrayLike) -> None:
        """Fold one measurement ``w_bar_i`` (shape ``(2,)``) into the estimate.

        Raises
        ------
        InvalidMeasurement
            If ``w_bar`` is not a finite 2-vector; the estimate is left unchanged.
        """
        self._fold(_vector(w_bar, name="w_bar"))

    def update_many(self, samples: ArrayLike) -> None:
        """Fold measurements in row order, as the leader does with a round's reports.

        Parameters
        ----------
        samples : array_like, shape (m, 2)
            Measurements; ``m = 0`` (an empty array) is a no-op.

        Raises
        ------
        InvalidMeasurement
            If any row is malformed or non-finite. All rows are checked before
            any is folded, so on error the estimate is left unchanged.
        """
        arr = _samples(samples, name="samples", allow_empty=True)
        self.fold_valid(arr.tolist())

    def fold_valid(self, rows: list[list[float]]) -> None:
        """Fold rows ``[w_x, w_y]`` known to be finite (checked where they came from), in order.

        Eqs. 4.6 and 4.7 as :meth:`_fold` computes them, element by element in float
        arithmetic: each element goes through the very same IEEE operations (a
        subtraction, products, a division by i, a sum, a product by 1 - 1/i) as in the
        array form, so the bits are the same, without an array operation per row.
        """
        if not rows:
            return
        n = self.n
        m0, m1 = self.mu.tolist()
        (s00, s01), (s10, s11) = self.sigma.tolist()
        for w0, w1 in rows:
            i = n + 1
            d0 = w0 - m0
            d1 = w1 - m1
            c = 1.0 - 1.0 / i
            s00 = c * (s00 + d0 * d0 / i)
            s01 = c * (s01 + d0 * d1 / i)
            s10 = c * (s10 + d1 * d0 / i)
            s11 = c * (s11 + d1 * d1 / i)
            m0 = c * m0 + w0 / i
            m1 = c * m1 + w1 / i
            n = i
        self.n = n
        self.mu = np.array([m0, m1])
        self.sigma = np.array([[s00, s01], [s10, s11]])

    def copy(self) -> RecursiveEstimate:
        """Return an independent copy (arrays are not shared)."""
        out = RecursiveEstimate()
        out.n = self.n
        out.mu = self.mu.copy()
        out.sigma = self.sigma.copy()
        return out

    def to_dict(self) -> dict[str, Any]:
        """Return ``{"n": int, "mu": [float, float], "sigma": [[..], [..]]}`` of plain Python numbers."""
        return {
            "n": int(self.n),
            "mu": [float(x) for x in self.mu],
            "sigma": [[float(x) for x in row] for row in self.sigma],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RecursiveEstimate:
        """Rebuild an estimate from :meth:`to_dict` output.

        Raises
        ------
        InvalidMeasurement
            If a key is missing, ``n`` is not a non-negative integer, or ``mu`` /
            ``sigma`` have the wrong shape or are not finite.
        """
        if not isinstance(d, Mapping):
            raise InvalidMeasurement(f"estimate must be a mapping, got {type(d).__name__}")
        missing = [key for key in ("n", "mu", "sigma") if key not in d]
        if missing:
            raise InvalidMeasurement(f"estimate is missing key(s) {missing}: {dict(d)!r}")
        n = d["n"]
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise InvalidMeasurement(f"estimate field 'n' must be an integer >= 0, got {n!r}")
        out = cls()
        out.n = int(n)
        out.mu = _vector(d["mu"], name="estimate field 'mu'")
        out.sigma = _matrix(d["sigma"], name="estimate field 'sigma'")
        return out


def estimate_errors(
    *, mu: ArrayLike, sigma: ArrayLike, mu_k: ArrayLike, sigma_k: ArrayLike
) -> tuple[float, float]:
    """Estimation errors of section 5.1.2.

    .. math::
        e^\\mu_k = \\|\\mu - \\mu_k\\|, \\qquad
        e^\\Sigma_k = \\sigma_1(\\Sigma - \\Sigma_k)

    where ``sigma_1`` is the largest singular value (the spectral norm).

    Parameters
    ----------
    mu, sigma : array_like
        True mean (2,) and covariance (2, 2).
    mu_k, sigma_k : array_like
        Estimates at stop ``k``.

    Returns
    -------
    tuple of float
        ``(e_mu, e_sigma)``.
    """
    m = _vector(mu, name="mu")
    mk = _vector(mu_k, name="mu_k")
    s = _matrix(sigma, name="sigma")
    sk = _matrix(sigma_k, name="sigma_k")
    e_mu = float(np.linalg.norm(m - mk))
    e_sigma = float(np.linalg.svd(s - sk, compute_uv=False)[0])
    return e_mu, e_sigma
