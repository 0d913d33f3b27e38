"""Planner comparisons paired over evaluation seeds: headroom share and a 95 % CI vs greedy.

Every planner flies the same held-out seeds, so differences are taken seed by seed (the seeds'
own difficulty cancels) and summarised by their mean and a Student-t 95 % half-width.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: Two-sided 95 % Student-t quantiles by degrees of freedom (1.96 beyond the table).
_T975 = {
    1: 12.706,
    2: 4.303,
    3: 3.182,
    4: 2.776,
    5: 2.571,
    6: 2.447,
    7: 2.365,
    8: 2.306,
    9: 2.262,
    10: 2.228,
    15: 2.131,
    20: 2.086,
    30: 2.042,
    60: 2.000,
    120: 1.980,
}


def t975(dof: int) -> float:
    """The two-sided 95 % Student-t quantile for ``dof`` degrees of freedom (conservative:
    the next tabulated smaller ``dof``)."""
    if dof < 1:
        return float("nan")
    best = 12.706
    for d in sorted(_T975):
        if d <= dof:
            best = _T975[d]
    return best if dof <= 120 else 1.96


def per_seed_reward(ro: Any) -> np.ndarray:
    """``(S,)`` mean reward per live slot (summed over UAVs) of each episode of a rollout."""
    r = ro.arrays["reward"].astype(np.float64).sum(-1)  # (S, N)
    alive = ro.arrays["alive"].astype(bool)
    return (r * alive).sum(-1) / np.maximum(alive.sum(-1), 1)


def paired_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mean of ``a - b`` over seeds and its 95 % half-width (NaN with fewer than 2 seeds)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    if d.size < 2:
        return float(d.mean()) if d.size else float("nan"), float("nan")
    return float(d.mean()), t975(d.size - 1) * float(d.std(ddof=1)) / math.sqrt(d.size)


def headroom_share(value: float, hover: float, greedy: float) -> float:
    """``(value - hover) / (greedy - hover)``: 0 = the hover baseline, 1 = greedy."""
    gap = greedy - hover
    return (value - hover) / gap if abs(gap) > 1e-12 else float("nan")


def add_paired_comparison(
    planners: dict[str, dict[str, float]],
    per_seed: dict[str, np.ndarray],
    reference: str = "greedy",
    floor: str = "kmeans_hover",
) -> None:
    """Add ``headroom_share``, ``minus_greedy`` and ``minus_greedy_ci95`` to every planner's
    row (in place), when the reference and floor planners were evaluated."""
    if reference not in per_seed:
        return
    ref = per_seed[reference]
    for name, row in planners.items():
        if name not in per_seed:
            continue
        row["minus_greedy"], row["minus_greedy_ci95"] = paired_difference(per_seed[name], ref)
        if floor in per_seed:
            row["headroom_share"] = headroom_share(
                float(per_seed[name].mean()), float(per_seed[floor].mean()), float(ref.mean())
            )
