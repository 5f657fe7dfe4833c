"""MWRL trained with a named reward configuration, then evaluated on library 1.

    nice -n 15 .venv/bin/python benchmarks/reward_train.py --reward paper [--steps 15000]
        [--episodes 100] [--out /tmp/reward_train]

Trains MWRL (OP-1s, seed 0, the trainer's defaults, the results' 15 000-step budget) on the
whole library-1 pool with ``RewardConfig.named(--reward)``, then plays the greedy network on
every library-1 instance, ``--episodes`` seeded episodes each (seeds 10000.., the results
tables' streams), batched, and prints the mean PD per instance and overall.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from orepack.policies.learned import LearnedPolicy
from orepack.reward import RewardConfig
from orepack.rollout import greedy_actor, play
from orepack.train import train

INSTANCES = ["S-5-1", "S-5-2", "S-5-3", "S-5-4", "S-10-1", "S-10-2", "S-15-1", "S-20-1"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reward", default="paper", help="ours, paper or area")
    ap.add_argument("--steps", type=int, default=15_000)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--out", default="/tmp/reward_train")
    a = ap.parse_args()
    torch.set_num_threads(1)
    cfg = RewardConfig.named(a.reward)
    name = f"mwrl-library1-op1s-{a.reward}-s{a.seed}"
    out = Path(a.out)
    t0 = time.perf_counter()
    if not (out / f"{name}.json").exists():
        train(
            "mwrl",
            "op1s",
            "library1",
            steps=a.steps,
            seed=a.seed,
            device="cpu",
            out=out,
            name=name,
            reward=cfg,
            eval_episodes=1,
        )
    t_train = time.perf_counter() - t0
    pol = LearnedPolicy.load(out / f"{name}.json")
    per = {}
    for iid in INSTANCES:
        run = play(greedy_actor(pol.net, pol.is_q), "library1", iid, "op1s", a.episodes, 10_000)
        per[iid] = float(np.mean(run["pd"]))
    mean = float(np.mean(list(per.values())))
    print(f"{name}: trained {a.steps} steps in {t_train:.0f} s; mean PD {mean:.4f}")
    print("  " + " ".join(f"{i} {v:.3f}" for i, v in per.items()))
    (out / f"{name}-eval.json").write_text(json.dumps({"mean": mean, "per": per}, indent=1))


if __name__ == "__main__":
    main()
