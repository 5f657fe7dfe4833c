"""The results of a study, from its game records (:class:`app.studies.Studies`): one row per
finished game, the summary (the paired difference human - agent with its 95 % t-interval,
the human win share), PD over moves and the difference per seed, and the CSV export
(docs/lab.md, *Results*)."""

from __future__ import annotations

import csv
import io
import math
from typing import Any

import numpy as np

from orepack.experiments.statistics import t_quantile

__all__ = ["RESULT_COLUMNS", "result_rows", "summarize", "curves", "per_seed", "results_csv"]

RESULT_COLUMNS = (
    "game",
    "player",
    "seed_index",
    "seed",
    "position",
    "human_pd",
    "agent_pd",
    "difference",
    "moves",
    "seconds_per_move",
    "accuracy",
)


def result_rows(records: list[dict[str, Any]], acc: dict[str, float | None]) -> list[dict]:
    """One row per finished game (:data:`RESULT_COLUMNS`): ``seed_index`` the seed's index in
    the study (what pairs the games), ``position`` its place in the player's order (the
    same but in a counterbalanced study), PDs as fractions, ``difference`` = human_pd -
    agent_pd, ``moves`` the human's placements, ``seconds_per_move`` the game's
    wall time (start to end) over them, ``accuracy`` from its analysis (None until done)."""
    out = []
    for r in records:
        n = len(r["human"]["placements"])
        out.append(
            {
                "game": r["id"],
                "player": r["player"],
                "seed_index": r["seed_index"],
                "seed": r["seed"],
                "position": r.get("position", r["seed_index"]),
                "human_pd": round(r["human_pd"], 6),
                "agent_pd": round(r["agent_pd"], 6),
                "difference": round(r["human_pd"] - r["agent_pd"], 6),
                "moves": n,
                "seconds_per_move": round(r["seconds"] / n, 3) if n else None,
                "accuracy": acc.get(r["id"]),
            }
        )
    return out


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """``n``, the means, the paired difference human - agent (mean, SD and its 95 %
    t-interval ``mean +- t(0.975, n-1) SD / sqrt(n)``; None below 2 games), the human win
    share (a tie counts one half) and the mean accuracy of the analysed games."""
    n = len(rows)
    if not n:
        return {"n": 0}
    h = np.array([r["human_pd"] for r in rows], dtype=np.float64)
    a = np.array([r["agent_pd"] for r in rows], dtype=np.float64)
    d = np.array([r["difference"] for r in rows], dtype=np.float64)
    acc = [r["accuracy"] for r in rows if r.get("accuracy") is not None]
    out: dict[str, Any] = {
        "n": n,
        "human_mean": float(h.mean()),
        "agent_mean": float(a.mean()),
        "difference_mean": float(d.mean()),
        "difference_sd": float(d.std(ddof=1)) if n > 1 else None,
        "ci95": None,
        "human_win_share": float(((d > 0) + 0.5 * (d == 0)).mean()),
        "accuracy_mean": float(np.mean(acc)) if acc else None,
        "analysed": len(acc),
    }
    if n > 1:
        half = t_quantile(n - 1) * float(d.std(ddof=1)) / math.sqrt(n)
        out["ci95"] = [float(d.mean() - half), float(d.mean() + half)]
    return out


def curves(records: list[dict[str, Any]]) -> dict[str, Any]:
    """PD over moves: the humans' median and 25-75 % band and the agent's mean, a finished
    board holding its final PD; and the difference per seed."""
    if not records:
        return {"moves": [], "human_median": [], "human_lo": [], "human_hi": [], "agent": []}
    hs = [r["human"]["pd_history"] for r in records]
    ags = [r["agent"]["pd_history"] for r in records]
    n = max(len(x) for x in hs + ags)

    def pad(x: list[float]) -> list[float]:
        return list(x) + [x[-1]] * (n - len(x))

    H = np.array([pad(x) for x in hs])
    A = np.array([pad(x) for x in ags])
    r6 = lambda v: [round(float(t), 6) for t in v]  # noqa: E731
    return {
        "moves": list(range(n)),
        "human_median": r6(np.median(H, axis=0)),
        "human_lo": r6(np.quantile(H, 0.25, axis=0)),
        "human_hi": r6(np.quantile(H, 0.75, axis=0)),
        "agent": r6(A.mean(axis=0)),
    }


def per_seed(rows: list[dict[str, Any]], seeds: tuple[int, ...]) -> list[dict[str, Any]]:
    out = []
    for i, s in enumerate(seeds):
        d = [r["difference"] for r in rows if r["seed_index"] == i]
        out.append(
            {
                "seed_index": i,
                "seed": s,
                "differences": d,
                "mean": float(np.mean(d)) if d else None,
            }
        )
    return out


#: the columns of free text, typed by people: the only ones a spreadsheet guard touches (a
#: game id is the lab's own, ``-`` and ``_`` among its letters, and must stay as it is to open
#: ``/replay/ID``)
FREE_TEXT = frozenset({"player"})


def _cell(v: Any, free_text: bool = False) -> Any:
    """A CSV cell: empty for None; a free text starting like a spreadsheet formula gets a
    ``'``."""
    if v is None:
        return ""
    if free_text and isinstance(v, str) and v[:1] in ("=", "+", "-", "@", "\t", "\r"):
        return "'" + v
    return v


def results_csv(rows: list[dict[str, Any]]) -> str:
    """The rows as CSV (:data:`RESULT_COLUMNS`, a header line first)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(RESULT_COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(r[k], k in FREE_TEXT) for k in RESULT_COLUMNS})
    return buf.getvalue()
