"""Per grid point: runs, the shares that lost an agent and that missed (with 95 % Wilson intervals), mean final errors."""

from __future__ import annotations

import math
from typing import Any

from .grid import SweepPoint

__all__ = ["percent", "point_stats", "wilson_interval"]


def wilson_interval(k: int, n: int, *, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval for a binomial proportion k/n (Wilson, 1927), from scipy.stats.

    The set of p with ``(k/n - p)^2 <= z^2 p (1 - p) / n`` for the normal quantile z of
    ``confidence`` (two-sided): ``binomtest(k, n).proportion_ci(method="wilson")``.
    Unlike the normal (Wald) interval it stays in [0, 1] and is not empty at k = 0
    or k = n, which is where a sweep of safe epsilons lives. Not from the thesis.

    Parameters
    ----------
    k : int
        Successes (here: runs that lost at least one agent), 0 <= k <= n.
    n : int
        Trials (runs), n >= 1.
    confidence : float
        The confidence level, in (0, 1); 0.95 by default.

    Returns
    -------
    tuple[float, float]
        (lo, hi), with lo = 0 exactly when k = 0 and hi = 1 exactly when k = n.
    """
    if isinstance(k, bool) or isinstance(n, bool) or int(k) != k or int(n) != n:
        raise ValueError(f"wilson_interval: k and n must be integers, got k={k!r}, n={n!r}")
    if n < 1:
        raise ValueError(f"wilson_interval: n must be >= 1, got {n}")
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k={k}, n={n}")
    if not 0 < confidence < 1:
        raise ValueError(f"wilson_interval: confidence must be in (0, 1), got {confidence}")
    from scipy.stats import binomtest  # (only the sweep's parent process needs it)

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    lo = 0.0 if k == 0 else max(0.0, float(ci.low))
    hi = 1.0 if k == n else min(1.0, float(ci.high))
    return lo, hi


def percent(x: float) -> str:
    """x as a percentage with enough digits to be true: two significant figures of x, and of 1 - x.

    0.0011 is "0.11", 0.000614 "0.061", 0.45 "45", 0.9989 "99.89"; 0 and 1 are "0" and "100".
    """
    v = 100.0 * x
    if v <= 0.0 or v >= 100.0:
        return f"{v:.0f}"
    digits = max(max(0, 1 - math.floor(math.log10(d))) for d in (v, 100.0 - v))
    return f"{v:.{min(digits, 6)}f}"


def _summarise(points: list[SweepPoint], by_point: dict[int, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per grid point: its parameters, then :func:`point_stats` of its runs."""
    out = []
    for p in points:
        runs = by_point.get(p.index, [])
        out.append({"index": p.index, "params": dict(p.values), "strategy": p.strategy,
                    "dissemination": p.dissemination, **point_stats(runs)})
        if runs and all("dropped_fading" in r for r in runs if not r["error"]):  # a fading radio: its counts
            ok = [r for r in runs if not r["error"]]
            out[-1].update({f"mean_{k}": _mean([r[k] for r in ok]) for k in ("frames_tx", "frames_rx", "dropped_fading")})
    return out


def point_stats(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """What sweep_summary.json says of one grid point's runs (sweep.csv rows; failed runs are counted apart).

    ``any_lost`` runs lost at least one agent, ``share`` is their share and ``ci95`` its
    95 % Wilson interval (:func:`wilson_interval`); ``runs_with_missed`` runs ended an agent
    outside eps of its target (status ``missed``), ``missed_share`` and ``missed_ci95``
    likewise; ``mean_final_error`` is the mean over runs of the agents' mean final
    error, ``mean_max_final_error`` of the worst agent's (m); ``mean_max_error_at_tN``
    of the worst ``||x_N - x_target||`` (m).
    """
    ok = [r for r in runs if not r["error"]]
    n, k = len(ok), sum(r["any_lost"] for r in ok)
    missed = sum(1 for r in ok if r["missed_agents"])
    lo_hi = wilson_interval(k, n) if n else None
    missed_ci = wilson_interval(missed, n) if n else None
    return {
        "runs": n,
        "errors": len(runs) - n,
        "any_lost": k,
        "share": k / n if n else None,
        "ci95": list(lo_hi) if lo_hi else None,
        "mean_lost_agents": sum(r["lost_agents"] for r in ok) / n if n else None,
        "runs_with_dead": sum(1 for r in ok if r["dead_agents"]),
        "runs_with_missed": missed,
        "missed_share": missed / n if n else None,
        "missed_ci95": list(missed_ci) if missed_ci else None,
        "mean_final_error": _mean([r["mean_final_error"] for r in ok]),
        "mean_max_final_error": _mean([r["max_final_error"] for r in ok]),
        "mean_max_error_at_tN": _mean([r["max_error_at_tN"] for r in ok]),
        "mean_lost_rounds": _mean([r.get("lost_rounds") for r in ok]),
    }


def _mean(xs: list[Any]) -> float | None:
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v
