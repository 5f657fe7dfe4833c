"""Paired table of the agent's decision-time search against the agent alone and every
heuristic (the search baselines, greedy-contact, greedy-reward), both modes, from results
already played and cached.

Run agent_table.py first (it plays and caches the episodes). With ``--results DIR`` the
policies that are columns of ``orepack reproduce`` (the heuristics, the search baselines and
the agent) come from that run's cells, as in agent_table.py; for example

    .venv/bin/python benchmarks/agent_table.py --library library1 --results results \\
        --seed 10000 --episodes 100 --no-table --policies agent@op1s:search=4 agent@op2s:search=4
    .venv/bin/python benchmarks/search_table.py --library library1 --results results \\
        --seed 10000 --episodes 100 --search search=4

Each cell: mean of the per-episode differences (search minus the column's policy, the same
seeded ore streams) in PD points, with the 95 % CI of that difference; the mean row weighs
instances equally (CI of the mean of per-instance means).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from agent_table import ROOT, Shared, load_cache, prefix  # noqa: E402

from orepack.ores import load_instances  # noqa: E402

COLUMNS = [
    ("agent", None),
    ("expectimax-contact", "expectimax-contact@op1s"),
    ("lookahead-contact", "lookahead-contact@op2s"),
    ("greedy-contact", "greedy-contact@op1s"),
    ("greedy-reward", "greedy-reward@op1s"),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--library", default="library1")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--search", default="search=4", help="the agent's search options")
    ap.add_argument("--cache-dir", default=str(ROOT / "runs" / "agent_table"))
    ap.add_argument("--results", default=None, help="share the cells of this reproduce folder")
    a = ap.parse_args(argv)
    cache = load_cache(Path(a.cache_dir))
    shared = Shared(a.results, cached_only=True) if a.results else None

    def pd(spec: str, inst: str) -> np.ndarray | None:
        cell = shared.cell(spec, inst, None, a.episodes, a.seed) if shared else None
        if cell is not None:
            return np.array(cell["pd"])
        got = prefix(cache, spec, a.library, inst, None, a.seed, a.episodes)
        return np.array(got) if len(got) == a.episodes else None

    insts = [i.id for i in load_instances().values() if i.library == a.library]
    print(
        f"{a.library}, {a.episodes} paired episodes (seeds {a.seed}-{a.seed + a.episodes - 1}); "
        f"agent {a.search} minus each column, PD points"
    )
    print("| instance | mode | agent + search | " + " | ".join(f"− {c}" for c, _ in COLUMNS) + " |")
    print("|---|---|---|" + "---|" * len(COLUMNS))
    for mode in ("op1s", "op2s"):
        per: dict[str, list[np.ndarray]] = {c: [] for c, _ in COLUMNS}
        pds, missing = [], []
        for inst in insts:
            s = pd(f"agent@{mode}:{a.search}", inst)
            refs = [pd(ref or f"agent@{mode}", inst) for _, ref in COLUMNS]
            if s is None or any(r is None for r in refs):
                missing.append(inst)
                continue
            row = [inst, mode, f"{s.mean():.4f}"]
            for (c, _), r in zip(COLUMNS, refs, strict=True):
                d = (s - r) * 100
                per[c].append(d)
                row.append(f"{d.mean():+.2f} ± {1.96 * d.std(ddof=1) / np.sqrt(len(d)):.2f}")
            pds.append(s.mean())
            print("| " + " | ".join(row) + " |")
        if pds:
            row = [f"**mean** ({len(pds)})", mode, f"**{np.mean(pds):.4f}**"]
            for c, _ in COLUMNS:
                m = np.mean([d.mean() for d in per[c]])
                var = np.mean([d.var(ddof=1) / len(d) for d in per[c]]) / len(per[c])
                row.append(f"**{m:+.2f} ± {1.96 * np.sqrt(var):.2f}**")
            print("| " + " | ".join(row) + " |")
        if missing:
            print(f"(not cached yet, {mode}: {', '.join(missing)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
