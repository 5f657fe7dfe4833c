"""Paired differences of ``orepack reproduce`` columns pooled over each table's episodes.

Reads the cells of a reproduce folder's cache (``DIR/cache/full/cells``) and prints, per
table, the mean per-episode difference ``PD(a) - PD(b)`` over all its instances' paired
episodes (in PD points) ± the 95 % CI (1.96 sd / √n), with n. Pairs with a short column
(Albano (sequence): 5 seeds) use the episodes both played. Only cells under the current code
and checkpoints are read (the reproduce keys), so a stale cache gives ``–``.

    .venv/bin/python benchmarks/pooled_pairs.py --results results \\
        --pairs agent-search-op1s:greedy-contact agent-search-op1s:albano-seq
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orepack.experiments import METHODS, PROFILES, Harness  # noqa: E402
from orepack.experiments.harness import Missing  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default="results", help="a folder written by orepack reproduce")
    ap.add_argument("--pairs", nargs="+", required=True, help="A:B method keys, A minus B")
    a = ap.parse_args(argv)
    prof = PROFILES["full"]
    h = Harness(prof, Path(a.results), log=lambda m: None, cached_only=True)
    by_key = {m.key: m for m in METHODS}
    pairs = [tuple(p.split(":", 1)) for p in a.pairs]
    for k in {k for p in pairs for k in p}:
        if k not in by_key or by_key[k].kind == "planner":
            ap.error(f"{k!r} is not an online reproduce column")

    def pd(key: str, table: str, iid: str) -> list[float] | None:
        try:
            cell = h.online_cell(by_key[key], table, iid)
        except Missing:
            return None
        return cell["pd"] if cell else None

    print("| table | " + " | ".join(f"{x} − {y}" for x, y in pairs) + " |")
    print("|---|" + "---|" * len(pairs))
    for table, iids in prof.tables.items():
        row = [table]
        for x, y in pairs:
            d: list[float] = []
            for iid in iids:
                px, py = pd(x, table, iid), pd(y, table, iid)
                if px is not None and py is not None and min(len(px), len(py)) > 1:
                    n = min(len(px), len(py))
                    d += [u - v for u, v in zip(px[:n], py[:n], strict=True)]
            if len(d) < 2:
                row.append("–")
                continue
            v = np.array(d) * 100
            ci = 1.96 * v.std(ddof=1) / np.sqrt(len(v))
            row.append(f"{v.mean():+.2f} ± {ci:.2f} (n={len(v)})")
        print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
