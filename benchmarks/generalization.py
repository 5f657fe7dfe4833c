"""The embedded defaults on ores and bin sizes they never saw, beside the heuristics.

    .venv/bin/python benchmarks/generalization.py [--episodes 30] [--json]

Cases: the generalization library's instances E-1 and E-2 (ores not in library 1) with the
library-1 models; library 1's S-10-1 on 30x30 and 15x25 bins (the models saw only 20x20);
library 2's E1 (40x60) and E3 (80x60) with the library-2 models (trained on 60x60). Every
policy plays the same seeded streams (seeds 0..episodes-1) through ``orepack.evaluate``.
"""

from __future__ import annotations

import argparse
import json

import torch

from orepack.evaluate import evaluate
from orepack.ores import parse_bin
from orepack.policies.learned import LearnedPolicy, default_checkpoint
from orepack.rollout import greedy_actor, greedy_eval

CASES = [
    ("generalization", "E-1", None),
    ("generalization", "E-2", None),
    ("library1", "S-10-1", "30x30"),
    ("library1", "S-10-1", "15x25"),
    ("library2", "E1", None),
    ("library2", "E3", None),
]
POLICIES = [
    ("mwrl", "op1s"),
    ("ppo", "op2s"),
    ("bottom-left", "op1s"),
    ("greedy-contact", "op1s"),
    ("greedy-reward", "op1s"),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for lib, inst, b in CASES:
        row = {"library": lib, "instance": inst, "bin": b or "instance's"}
        for pol, mode in POLICIES:
            if pol in ("mwrl", "ppo"):
                # the batched engine plays the same episodes as evaluate() with the greedy
                # LearnedPolicy (checked episode by episode), much faster
                path, note = default_checkpoint(pol, lib, None, mode)
                row[f"{pol} model"] = path.stem
                net = LearnedPolicy.load(path).net
                r = next(
                    iter(
                        greedy_eval(
                            greedy_actor(net),
                            lib,
                            [inst],
                            mode,
                            parse_bin(b) if b else None,
                            episodes=a.episodes,
                            seed=0,
                        ).values()
                    )
                )
                row[f"{pol} dangerous"] = r["dangerous_rate"]
            else:
                r = evaluate(pol, lib, inst, bin=b, mode="op1s", episodes=a.episodes, seed=0)
            row[pol] = round(r["pd_mean"], 4)
        rows.append(row)
        print(json.dumps(row), flush=True)
    if not a.json:
        print(
            "| library | instance | bin | mwrl (model) | ppo op2s (model) | bottom-left | greedy-contact | greedy-reward |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(
                f"| {r['library']} | {r['instance']} | {r['bin']} | {r['mwrl']:.4f} ({r['mwrl model']}) | "
                f"{r['ppo']:.4f} ({r['ppo model']}) | "
                f"{r['bottom-left']:.4f} | {r['greedy-contact']:.4f} | {r['greedy-reward']:.4f} |"
            )


if __name__ == "__main__":
    main()
