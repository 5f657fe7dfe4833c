"""Mean ± std packing density of every heuristic on every library-1 instance.

    .venv/bin/python benchmarks/heuristics_table.py [--episodes 100] [--out docs/heuristics.md]

Same seeds (0 .. episodes-1) for every policy in a row; ``lookahead`` plays OP-2s (it needs the
next ore), the others OP-1s, on the same ore streams.
"""

from __future__ import annotations

import argparse
import time

import torch

from orepack.evaluate import evaluate
from orepack.ores import load_instances

POLICIES = [
    ("random", "op1s"),
    ("bottom-left", "op1s"),
    ("greedy-contact", "op1s"),
    ("greedy-reward", "op1s"),
    ("lookahead", "op2s"),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="docs/heuristics.md")
    ap.add_argument(
        "--lookahead-episodes",
        type=int,
        default=None,
        help="fewer episodes for lookahead (about 10x the others' decision time)",
    )
    a = ap.parse_args()
    torch.set_num_threads(1)
    insts = [i for i, v in load_instances().items() if v.library == "library1"]
    t0 = time.time()
    head = "| instance | " + " | ".join(f"{p} ({m})" for p, m in POLICIES) + " |"
    lines = [head, "|---" * (len(POLICIES) + 1) + "|"]
    ms = {}
    for iid in insts:
        cells = []
        for p, m in POLICIES:
            n = a.lookahead_episodes if p == "lookahead" and a.lookahead_episodes else a.episodes
            r = evaluate(p, "library1", iid, mode=m, episodes=n, seed=a.seed)
            cells.append(f"{r['pd_mean']:.3f} ± {r['pd_std']:.3f}")
            ms.setdefault(p, []).append(r["decision_ms_median"])
        lines.append(f"| {iid} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    lines.append(
        "| decision ms (median over instances) | "
        + " | ".join(f"{sorted(ms[p])[len(ms[p]) // 2]:.2f}" for p, _ in POLICIES)
        + " |"
    )
    text = (
        "# Heuristics on library 1\n\n"
        f"Mean ± std packing density over {a.episodes} episodes (seeds {a.seed}..{a.seed + a.episodes - 1}), "
        + (
            f"lookahead over the first {a.lookahead_episodes} of them, "
            if a.lookahead_episodes
            else ""
        )
        + "bin 20×20, zero dangerous actions for all (they only play masked actions).\n\n"
        "Produced by `.venv/bin/python benchmarks/heuristics_table.py"
        + (f" --lookahead-episodes {a.lookahead_episodes}" if a.lookahead_episodes else "")
        + "` "
        f"in {time.time() - t0:.0f} s on the 2-core development machine (shared with other jobs).\n\n"
        + "\n".join(lines)
        + "\n"
    )
    with open(a.out, "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    main()
