"""Input checks shared by the formation modules, and the error a formation with an agent cut off raises.

Agents are identified by integer ids; ``positions`` is an ``(M, 2)`` array of nominal
formation positions, row ``k`` belonging to ``ids[k]``.
"""

from __future__ import annotations

import math
import operator
from collections import Counter
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FormationDisconnected"]


class FormationDisconnected(ValueError):
    """The range graph of a formation leaves some agents without a link.

    Parameters
    ----------
    message : str
        What was wrong, naming the agents.
    agents : sequence of int
        Ids of the agents that are cut off (no neighbour in range, or not
        reachable from the root of a spanning tree).

    Attributes
    ----------
    agents : tuple of int
        The ids passed in, sorted.
    """

    def __init__(self, message: str, agents: Sequence[int] = ()) -> None:
        # Both values go to args so that the exception pickles and unpickles whole.
        super().__init__(message, tuple(sorted(int(a) for a in agents)))

    @property
    def agents(self) -> tuple[int, ...]:
        return self.args[1]

    def __str__(self) -> str:
        return str(self.args[0])


def _as_positions(positions: ArrayLike) -> NDArray[np.float64]:
    array = np.asarray(positions, dtype=float)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"positions must have shape (M, 2), got shape {array.shape}")
    if array.shape[0] == 0:
        raise ValueError("positions is empty: a formation needs at least one agent")
    if not np.isfinite(array).all():
        rows = sorted({int(k) for k in np.argwhere(~np.isfinite(array))[:, 0]})
        raise ValueError(f"positions has non-finite entries in rows {rows}")
    return array


def _as_int(value: object, what: str) -> int:
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{what} is a bool ({value!r}); agent ids are integers")
    try:
        return operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{what} = {value!r} is not an integer") from None


def _as_ids(ids: Sequence[int], count: int) -> tuple[int, ...]:
    out = tuple(_as_int(value, f"ids[{k}]") for k, value in enumerate(ids))
    if len(out) != count:
        raise ValueError(f"got {len(out)} ids for {count} agents; they must align")
    repeated = sorted(i for i, c in Counter(out).items() if c > 1)
    if repeated:
        raise ValueError(f"ids must be unique; repeated: {repeated}")
    return out


def _as_adjacency(adjacency: ArrayLike) -> NDArray[np.bool_]:
    array = np.asarray(adjacency)
    if array.ndim != 2 or array.shape[0] != array.shape[1]:
        raise ValueError(f"adjacency must be square, got shape {array.shape}")
    if not np.all((array == 0) | (array == 1)):
        raise ValueError("adjacency entries must be 0/1 (eq. 3.1)")
    boolean = array.astype(bool)
    if not np.array_equal(boolean, boolean.T):
        i, j = np.argwhere(boolean != boolean.T)[0]
        raise ValueError(
            f"adjacency must be symmetric (undirected graph); a[{i},{j}] != a[{j},{i}]"
        )
    if np.any(np.diag(boolean)):
        loops = [int(k) for k in np.flatnonzero(np.diag(boolean))]
        # A loop would make the row sums of L = D - A non-zero and break the
        # zero-eigenvalue count of components; range graphs never have loops.
        raise ValueError(f"adjacency has loops on rows {loops}; range graphs have none")
    return boolean


def _check_radio_range(radio_range: float) -> float:
    value = float(radio_range)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"radio_range must be positive and finite, got {radio_range!r}")
    return value
