"""Paired table of the agent's decision-time search against the agent alone, the search
baselines and greedy-contact, both modes, from the results cached by agent_table.py.

Run agent_table.py first (it plays and caches the episodes), for example

    .venv/bin/python benchmarks/agent_table.py --episodes 30 --no-table \\
        --policies greedy-contact@op1s expectimax-contact@op1s lookahead-contact@op2s \\
                   agent@op1s agent@op2s agent@op1s:search=4,m=8 agent@op2s:search=4,m=8
    .venv/bin/python benchmarks/search_table.py --episodes 30 --search search=4,m=8

Each cell: mean of the per-episode differences (search minus the column's policy, the same
seeded ore streams) in PD points, with the 95 % CI of that difference; the mean row weighs
instances equally (CI of the mean of per-instance means).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
HEURISTIC = {"op1s": "expectimax-contact@op1s", "op2s": "lookahead-contact@op2s"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--library", default="library1")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--search", default="search=4,m=8", help="the agent's search options")
    ap.add_argument("--cache-dir", default=str(ROOT / "runs" / "agent_table"))
    a = ap.parse_args(argv)
    cache: dict = {}
    for f in sorted(Path(a.cache_dir).glob("*.json")):
        try:
            cache.update(json.loads(f.read_text()))
        except (json.JSONDecodeError, OSError):
            continue

    def pd(spec: str, inst: str) -> np.ndarray | None:
        for k, v in cache.items():
            sp, lib, ins, b, n, sd = k.rsplit("|", 5)
            if (sp, lib, ins, b, sd) == (spec, a.library, inst, "None", str(a.seed)):
                if int(n) >= a.episodes:
                    return np.array(v["pd"][: a.episodes])
        return None

    insts = sorted({k.rsplit("|", 5)[2] for k in cache if k.rsplit("|", 5)[1] == a.library})
    cols = ["agent", "search baseline", "greedy-contact"]
    print(
        f"{a.library}, {a.episodes} paired episodes (seeds {a.seed}-{a.seed + a.episodes - 1}); "
        f"agent {a.search} minus each column, PD points"
    )
    print(
        "| instance | mode | agent + search | − agent | − "
        + HEURISTIC["op1s"].split("@")[0]
        + " / "
        + HEURISTIC["op2s"].split("@")[0]
        + " | − greedy-contact |"
    )
    print("|---|---|---|---|---|---|")
    for mode in ("op1s", "op2s"):
        per: dict[str, list[np.ndarray]] = {c: [] for c in cols}
        pds = []
        for inst in insts:
            s = pd(f"agent@{mode}:{a.search}", inst)
            refs = [pd(f"agent@{mode}", inst), pd(HEURISTIC[mode], inst)]
            refs.append(pd("greedy-contact@op1s", inst))
            if s is None or any(r is None for r in refs):
                continue
            row = [inst, mode, f"{s.mean():.4f}"]
            for c, r in zip(cols, refs, strict=True):
                d = (s - r) * 100
                per[c].append(d)
                row.append(f"{d.mean():+.2f} ± {1.96 * d.std(ddof=1) / np.sqrt(len(d)):.2f}")
            pds.append(s.mean())
            print("| " + " | ".join(row) + " |")
        if not pds:
            continue
        row = [f"mean ({len(pds)})", mode, f"{np.mean(pds):.4f}"]
        for c in cols:
            m = np.mean([d.mean() for d in per[c]])
            var = np.mean([d.var(ddof=1) / len(d) for d in per[c]]) / len(per[c])
            row.append(f"**{m:+.2f} ± {1.96 * np.sqrt(var):.2f}**")
        print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
