"""Checked float arrays: the 2-vectors and 2x2 matrices of the disturbance estimate and set.

One check for every module that takes ``mu``, ``sigma`` or a drift from a caller
(mission/estimation.py, agents/disturbance_set.py): each raises its own error type, with
the same message naming the argument and the value.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["finite_array"]

_WHAT = {(2,): "a 2-vector", (2, 2): "a 2x2 matrix"}


def finite_array(value: ArrayLike, *, shape: tuple[int, ...], name: str, error: type[ValueError]) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` ((2,) or (2, 2)); else ``error`` naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be {_WHAT[shape]} of numbers, got {value!r}") from exc
    if arr.shape != shape:
        raise error(f"{name} must have shape {shape}, got shape {arr.shape}: {value!r}")
    if not np.isfinite(arr).all():
        raise error(f"{name} must be finite, got {arr.tolist()!r}")
    return arr
