"""The expert-iteration rounds' curve on held-out libraries: every round's agent (round 0: the
run's init) against greedy-contact and expectimax-contact, paired on the same seeds.

    .venv/bin/python benchmarks/expert_curve.py --run runs/exit-s0 --episodes 20 \\
        --out docs/figures/expert_curve.png

Tasks: the five ESICUP libraries and the generalization set (E-1, E-2), the held-out sets
whose bins are small enough to play every round (library 2 and the generated held-out tasks
are in ``benchmarks/heldout_table.py``); OP-1s; episodes from seed 10 000 (evaluation seeds).
Results are cached through ``benchmarks/heldout_table.py``'s cache (keys on weights and code).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import heldout_table as ht  # noqa: E402


def rounds_of(run: Path) -> list[tuple[int, str]]:
    state = json.loads((run / "state.json").read_text())
    out = [(0, state["init"])]
    for p in sorted(run.glob("round-*.json"), key=lambda p: int(re.findall(r"\d+", p.stem)[0])):
        out.append((int(re.findall(r"\d+", p.stem)[0]), str(p.with_suffix(""))))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--rounds", type=int, nargs="*", default=None, help="only these rounds")
    ap.add_argument("--out", default=None, help="PNG of the curve")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    rounds = rounds_of(Path(a.run))
    if a.rounds is not None:
        rounds = [r for r in rounds if r[0] in a.rounds]
    specs = ["greedy-contact@op1s", "expectimax-contact@op1s"] + [
        f"agent@op1s:ckpt={p}" for _, p in rounds
    ]
    dump = Path(a.json or f"{a.run}/curve.json")
    ht.main(
        [
            "--sets",
            "esicup",
            "generalization",
            "--episodes",
            str(a.episodes),
            "--policies",
            *specs,
            "--json",
            str(dump),
        ]  # fmt: skip
    )
    data = json.loads(dump.read_text())
    tasks = [(s, t) for s in data for t in data[s]]
    base = "greedy-contact@op1s"

    def diff(spec: str) -> tuple[float, float]:
        ds = [(np.array(data[s][t][spec]) - np.array(data[s][t][base])) * 100 for s, t in tasks]
        m = np.mean([d.mean() for d in ds])
        se = np.sqrt(sum(d.var(ddof=1) / len(d) for d in ds)) / len(ds)
        return float(m), float(1.96 * se)

    rows = [(r, *diff(f"agent@op1s:ckpt={p}")) for r, p in rounds]
    ex = diff("expectimax-contact@op1s")
    print("| round | agent − greedy-contact (PD points, mean of 7 tasks) |\n|---|---|")
    for r, m, ci in rows:
        print(f"| {r} | {m:+.2f} ± {ci:.2f} |")
    print(f"| expectimax-contact | {ex[0]:+.2f} ± {ex[1]:.2f} |")
    if a.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        xs = [r for r, _, _ in rows]
        ax.errorbar(
            xs,
            [m for _, m, _ in rows],
            yerr=[c for _, _, c in rows],
            marker="o",
            label="agent (round r)",
        )
        ax.axhline(ex[0], color="C1", ls="--", label="expectimax-contact")
        ax.axhline(0, color="grey", lw=0.8, label="greedy-contact")
        ax.set_xlabel("expert-iteration round (0: the clone of the heuristics)")
        ax.set_ylabel("PD − greedy-contact (points)")
        ax.set_title(f"held out: ESICUP x5 + generalization x2, OP-1s, {a.episodes} episodes each")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(a.out, dpi=110)
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
