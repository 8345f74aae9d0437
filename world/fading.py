"""A radio that fades with distance: the delivery probability p(d) of one frame to one receiver.

Inside the hard cut-off ``radio.range`` a frame sent over distance d (metres) is
delivered with probability p(d) (docs/radio.md):

* ``disc`` (the thesis's radio, section 3.1.2): p(d) = 1;
* ``logistic``: p(d) = 1 / (1 + exp((d - d50) / width)), so p(d50) = 1/2;
* ``log-distance``: the path loss PL(d) = PL0 + 10 n log10(d / d0) dB plus a
  log-normal shadowing X ~ N(0, sigma^2) dB; the frame is delivered when the margin
  tx_power - PL(d) - X - sensitivity is positive, so p(d) = Phi(m(d) / sigma) with
  the mean margin m(d) = tx_power - PL(d) - sensitivity (sigma = 0: p = 1 if m(d) > 0,
  else 0).

The world draws one uniform u in [0, 1) per (frame, receiver), :func:`fading_uniform`
keyed by (seed, sender, the sender's tx index, receiver), and delivers when u < p(d)
(for log-distance that is the shadowing X = sigma Phi^-1(u), by inversion). Pure; no I/O.
"""

from __future__ import annotations

import hashlib
import math
import struct

import numpy as np

from auvfleet.protocol.scenario import Radio

__all__ = ["delivery_probability", "fades", "fading_uniform", "margin_db"]

_SQRT2 = math.sqrt(2.0)
_KEY = struct.Struct("<4Q")
_MASK = 0xFFFFFFFFFFFFFFFF
_PERSON = b"auvfleet-fading"  # BLAKE2b's personalisation: this stream's own hash family


def fading_uniform(seed: int, src: int, tx_index: int, receiver: int) -> float:
    """u in [0, 1) for one (frame, receiver): a function of (seed, sender, tx index, receiver) only.

    The top 53 bits of BLAKE2b-64 (personalised "auvfleet-fading") of the four keys as
    little-endian 64-bit words, times 2^-53. A keyed hash rather than a generator per
    frame (world/rng.py's keyed_rng costs about 20-40 us to build here, the hash about
    1 us); changing the order of events or who else is in range cannot change it.
    """
    key = _KEY.pack(int(seed) & _MASK, int(src) & _MASK, int(tx_index) & _MASK, int(receiver) & _MASK)
    h = int.from_bytes(hashlib.blake2b(key, digest_size=8, person=_PERSON).digest(), "little")
    return (h >> 11) * (1.0 / 9007199254740992.0)


def fades(radio: Radio) -> bool:
    """Whether delivery depends on distance inside the range (any model but disc)."""
    return radio.model != "disc"


def delivery_probability(radio: Radio, d: np.ndarray | float) -> np.ndarray:
    """p(d): the probability that a frame over distance ``d`` (metres) is delivered, before the range cut.

    Parameters
    ----------
    radio : Radio
        The scenario's radio (``model`` and its fields).
    d : array_like
        Distances in metres, >= 0.

    Returns
    -------
    numpy.ndarray
        p(d) in [0, 1], the shape of ``d``: 1 for the disc; the logistic
        1 / (1 + exp((d - d50) / width)); for log-distance Phi(m(d) / sigma) with
        m(d) = tx_power_dbm - (pl0_db + 10 exponent log10(d / d0_m)) - sensitivity_dbm.
        The hard cut-off ``radio.range`` is not applied here.
    """
    d = np.asarray(d, dtype=float)
    if radio.model == "disc":
        return np.ones_like(d)
    if radio.model == "logistic":
        z = (d - float(radio.d50)) / float(radio.width)
        return np.exp(-np.logaddexp(0.0, z))  # 1 / (1 + e^z), without overflow
    m = margin_db(radio, d)
    sigma = radio.fading_param("shadowing_db")
    if sigma == 0.0:
        return (m > 0.0).astype(float)
    x = np.atleast_1d(m / sigma)
    p = np.array([0.5 * math.erfc(-v / _SQRT2) for v in x.ravel().tolist()]).reshape(x.shape)
    return p.reshape(d.shape)


def margin_db(radio: Radio, d: np.ndarray | float) -> np.ndarray:
    """m(d) = tx_power_dbm - PL(d) - sensitivity_dbm in dB, PL(d) = pl0_db + 10 n log10(d / d0_m) (log-distance)."""
    d = np.asarray(d, dtype=float)
    with np.errstate(divide="ignore"):  # d = 0: no path loss beyond PL0 - inf, so always delivered
        pl = float(radio.pl0_db) + 10.0 * float(radio.exponent) * np.log10(d / radio.fading_param("d0_m"))
    return float(radio.tx_power_dbm) - pl - float(radio.sensitivity_dbm)
