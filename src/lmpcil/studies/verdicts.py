"""The verdicts of the reproduction's tables: each MPC-BCO policy against the other rows by
the two-sd rule (:func:`significant_differences`, :func:`verdicts`), and the aggregation of
per-seed numbers into mean and sd (:func:`_aggregate`). Used by
:mod:`lmpcil.studies.reproduction` and :mod:`lmpcil.studies.offline`."""

from __future__ import annotations

import math

import numpy as np

from ..learning.offline import OFFLINE_METHODS
from .settings import METRIC_KEYS


def _aggregate(values: list):
    """One number per seed -> the number (one seed) or ``{"mean", "sd"}`` (sample sd)."""
    first = values[0]
    if isinstance(first, dict):
        return {k: _aggregate([v[k] for v in values]) for k in first}
    if isinstance(first, list):
        if all(isinstance(v, list) and len(v) == len(first) for v in values):
            return [_aggregate([v[i] for v in values]) for i in range(len(first))]
        return first
    if isinstance(first, bool) or not isinstance(first, (int, float)):
        return first
    if len(values) == 1:
        return first
    arr = np.asarray(values, dtype=np.float64)
    return {"mean": float(arr.mean()), "sd": float(arr.std(ddof=1))}


def _mean_sd(v) -> tuple[float, float]:
    if isinstance(v, dict):
        return v["mean"], v["sd"]
    return float(v), 0.0


def _compare(a, b) -> tuple[float, float, float, float]:
    ma, sa = _mean_sd(a)
    mb, sb = _mean_sd(b)
    return ma, mb, ma - mb, math.sqrt(sa**2 + sb**2)


def significant_differences(results: dict) -> list[dict]:
    """Each MPC-BCO policy (D1's static and context ones, D2's) against each other policy, per
    plant and metric, where the difference of the means exceeds twice the standard deviation
    of that difference, ``|m_a - m_b| > 2 sqrt(sd_a^2 + sd_b^2)`` (needs several seeds)."""
    out = []
    pairs = (
        ("table2", "mpc_bco", ("bc", "bc_bco", "bco", *OFFLINE_METHODS, "human")),
        (
            "table2",
            "mpc_bco_context",
            ("bc", "bc_bco", "mpc_bco", "sl_context", *OFFLINE_METHODS, "human"),
        ),
        ("d2", "mpc_bco", ("sl", "bc", "bc_bco", *OFFLINE_METHODS, "human")),
    )
    for table, policy, others in pairs:
        for plant, rows in results[table].items():
            if policy not in rows:
                continue
            for other in others:
                if other not in rows:
                    continue
                for k in METRIC_KEYS:
                    if k not in rows[policy] or k not in rows[other]:
                        continue
                    ma, mb, diff, sd = _compare(rows[policy][k], rows[other][k])
                    if sd > 0 and abs(diff) > 2 * sd:
                        out.append(
                            {
                                "table": table,
                                "plant": plant,
                                "metric": k,
                                "policy": policy,
                                "mpc_bco": ma,
                                "other": other,
                                "other_value": mb,
                                "difference": diff,
                                "sd_of_difference": sd,
                            }
                        )
    return out


#: The metrics of the win/tie/lose verdicts (lower is better for each).
VERDICT_METRICS = ("imitation_sq", "safety_violations", "comfort")


def verdicts(results: dict) -> list[dict]:
    """Win, tie or lose of D1's MPC-BCO policies (static, context) and D2's against BC and
    BC + BCO (and d3rlpy's BC and TD3+BC where the results hold their rows,
    :mod:`lmpcil.studies.offline`),
    per plant and metric of :data:`VERDICT_METRICS` (lower is better), by the rule of
    :func:`significant_differences`: a win or a loss only where the difference of the means
    exceeds twice its standard deviation; ``"-"`` with one seed (no spread to judge by)."""
    out = []
    cases = [("table2", p) for p in ("mpc_bco", "mpc_bco_context")] + [("d2", "mpc_bco")]
    for table, policy in cases:
        for plant, rows in results.get(table, {}).items():
            for other in ("bc", "bc_bco", *OFFLINE_METHODS):  # the d3rlpy rows when run
                if policy not in rows or other not in rows:
                    continue
                for k in VERDICT_METRICS:
                    ma, mb, diff, sd = _compare(rows[policy][k], rows[other][k])
                    if not isinstance(rows[policy][k], dict):
                        verdict = "-"  # one seed: no spread to judge by
                    elif sd == 0:
                        verdict = "tie" if diff == 0 else ("win" if diff < 0 else "lose")
                    elif abs(diff) > 2 * sd:
                        verdict = "win" if diff < 0 else "lose"
                    else:
                        verdict = "tie"
                    out.append(
                        {
                            "table": table,
                            "plant": plant,
                            "policy": policy,
                            "other": other,
                            "metric": k,
                            "value": ma,
                            "other_value": mb,
                            "sd_of_difference": sd,
                            "verdict": verdict,
                        }
                    )
    return out


__all__ = ["VERDICT_METRICS", "significant_differences", "verdicts"]
