"""Statistics of the tables: the Student-t quantile, the 95% confidence interval and the cell
summary of a rollout."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["t_quantile", "ci95", "summarize", "plan_cell"]


def t_quantile(df: int, p: float = 0.975) -> float:
    """Student-t quantile (Cornish-Fisher expansion around the normal; exact enough for a CI,
    within 1e-3 for df >= 3; a short table below)."""
    table = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571}
    if p == 0.975 and df in table:
        return table[df]
    z = 1.959963984540054 if p == 0.975 else _norm_ppf(p)
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    return z + g1 / df + g2 / df**2 + g3 / df**3


def _norm_ppf(p: float) -> float:
    # bisection on erf: only used for p other than 0.975
    lo, hi = -10.0, 10.0
    for _ in range(100):
        mid = (lo + hi) / 2
        if 0.5 * (1 + math.erf(mid / math.sqrt(2))) < p:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def ci95(values: Sequence[float]) -> float:
    """Half-width of the 95% t confidence interval of the mean (0 for fewer than 2 values)."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) < 2:
        return 0.0
    return float(t_quantile(len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


def summarize(run: dict[str, Any]) -> dict[str, Any]:
    """A cell: mean, std, 95% CI and counts from a rollout."""
    pd = np.asarray(run["pd"])
    steps = int(np.sum(run["steps"]))
    return {
        "mean": float(pd.mean()),
        "std": float(pd.std(ddof=1)) if len(pd) > 1 else 0.0,
        "ci95": ci95(pd),
        "n": int(len(pd)),
        "pd": run["pd"],
        "placed_mean": float(np.mean(run["placed"])),
        "misfits_mean": float(np.mean(run["misfits"])),
        "dangerous": int(np.sum(run["dangerous"])),
        "steps": steps,
        "dangerous_rate": float(np.sum(run["dangerous"]) / max(1, steps)),
    }


def plan_cell(plan: Any) -> dict:
    """A cell of an offline planner: its one deterministic plan."""
    return {
        "mean": plan.pd,
        "std": 0.0,
        "ci95": 0.0,
        "n": 1,
        "pd": [round(plan.pd, 6)],
        "placed_mean": float(len(plan.placements)),
        "misfits_mean": 0.0,
        "dangerous": 0,
        "steps": len(plan.placements),
        "dangerous_rate": 0.0,
        "bound": plan.bound,
        "gap": plan.gap,
        "restricted_bound": plan.restricted_bound,
        "status": plan.status,
        "solve_s": plan.solve_s,
        "extra": plan.extra,
        "placements": [[q.ore, q.rotation, q.x, q.y] for q in plan.placements],
    }
