"""Weights of the ``paper`` reward (Eq. 7 as written): a sweep of greedy-reward's PD.

    nice -n 15 .venv/bin/python benchmarks/reward_sweep.py [--episodes 40] [--seed 20000]

greedy-reward plays the argmax of the step reward, so its packing density says how well a
weight setting ranks placements (what MWRL's one-step objective optimises, docs/learning.md).
Every setting plays the same ``--episodes`` seeded streams (seeds ``seed ..``, distinct from
the results tables' 10000..) on every library-1 instance, batched (all episodes of an instance
in one engine, all 4W candidates scored at once; the same argmax and bottom-left tie-break as
:class:`orepack.policies.heuristics.GreedyReward`, checked against it with ``--check``).
Prints one line per setting (mean PD over the instances, then per instance), sorted.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import numpy as np
import torch

from orepack.reward import RewardConfig, all_candidates, combine, placement_terms
from orepack.vector import PackEngine

INSTANCES = ["S-5-1", "S-5-2", "S-5-3", "S-5-4", "S-10-1", "S-10-2", "S-15-1", "S-20-1"]


def greedy_pd(cfg: RewardConfig, instance: str, episodes: int, seed: int) -> np.ndarray:
    """Final PD of greedy-reward under ``cfg`` on ``episodes`` seeded streams."""
    eng = PackEngine("library1", instance, None, "op1s", num_envs=episodes)
    eng.reset([seed + i for i in range(episodes)])
    W = eng.W
    final = eng.pd().clone()
    kk = torch.arange(4).repeat_interleave(W)
    yy = torch.arange(W).repeat(4)
    with torch.inference_mode():
        while not bool(eng.done.all()):
            land = eng.landing()
            mask = eng.action_masks()
            k, x, y = all_candidates(land)
            cur = eng.cur.clamp(min=0)
            t = placement_terms(eng.bins, eng.bank, cur, k, x, y)
            r = combine(t, cfg, eng.bank.areas[cur][:, None], eng.L * eng.W).double()
            bl = land.reshape(eng.B, -1).long() * (4 * W) + (W - 1 - yy) * 4 + (3 - kk)
            s = r + 1e-9 * bl.double() / bl.max(dim=1, keepdim=True).values.clamp(min=1).double()
            s = torch.where(mask, s, torch.full_like(s, -torch.inf))
            res = eng.step(s.argmax(dim=1))
            ended = res.terminated | res.truncated
            final = torch.where(ended, res.final_pd, final)
    return final.numpy()


def check(cfg: RewardConfig, instance: str = "S-10-1", episodes: int = 3, seed: int = 0) -> None:
    """The batched greedy equals the GreedyReward policy played through ``evaluate``."""
    from orepack.evaluate import evaluate
    from orepack.policies.heuristics import GreedyReward

    ref = evaluate(GreedyReward(cfg), "library1", instance, episodes=episodes, seed=seed)["pd"]
    got = greedy_pd(cfg, instance, episodes, seed)
    assert np.allclose(ref, got, atol=1e-6), (ref, got)


def paper(g=0.0, phi=0.0, kappa=0.0, eta=0.0, delta=0.0) -> tuple[str, RewardConfig]:
    cfg = RewardConfig(
        scheme="paper",
        w_fit=0.0,
        paper_prox=g,
        paper_height=phi,
        paper_fit=kappa,
        paper_gap=eta,
        paper_ori=delta,
    )
    return f"paper gamma={g} phi={phi} kappa={kappa} eta={eta} delta={delta}", cfg


def stage_ab() -> list[tuple[str, RewardConfig]]:
    """Each term alone; then phi = 1 (the scale; greedy only sees ratios) with gamma x kappa."""
    out = [("ours (today's default)", RewardConfig())]
    out += [paper(g=1), paper(phi=1), paper(kappa=1), paper(eta=1), paper(delta=1)]
    out += [paper(g=1, kappa=k) for k in (0.25, 1)]
    for g, k in itertools.product([0, 0.1, 0.25, 0.5, 1, 2], [0, 0.25, 1]):
        if (g, k) != (0, 0):
            out.append(paper(g=g, phi=1, kappa=k))
    return out


def stage_c(best: RewardConfig) -> list[tuple[str, RewardConfig]]:
    """The best paper setting so far with the two 0/1 terms switched on."""
    b = best
    return [
        paper(b.paper_prox, b.paper_height, b.paper_fit, eta, delta)
        for eta, delta in itertools.product([0, 1, 4], [0, 0.5, 2])
        if (eta, delta) != (0, 0)
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=20_000)
    ap.add_argument("--check", action="store_true", help="compare with GreedyReward first")
    ap.add_argument("--json", default=None, help="write every setting's numbers here")
    a = ap.parse_args()
    torch.set_num_threads(1)
    if a.check:
        check(RewardConfig.named("paper"))
        check(RewardConfig())
        print("batched greedy == GreedyReward: ok")
    rows = []
    t0 = time.perf_counter()

    def run(todo: list[tuple[str, RewardConfig]]) -> None:
        for name, cfg in todo:
            pds = {i: greedy_pd(cfg, i, a.episodes, a.seed) for i in INSTANCES}
            mean = float(np.mean([p.mean() for p in pds.values()]))
            per = {i: float(p.mean()) for i, p in pds.items()}
            rows.append({"setting": name, "mean": mean, "cfg": cfg, **per})
            print(f"{mean:.4f}  {name}  ({time.perf_counter() - t0:.0f} s)", flush=True)

    run(stage_ab())
    best = max((r for r in rows if r["cfg"].scheme == "paper"), key=lambda r: r["mean"])
    run(stage_c(best["cfg"]))
    rows.sort(key=lambda r: -r["mean"])
    print("\nsorted (mean PD over the 8 instances, then per instance):")
    for r in rows:
        per = " ".join(f"{r[i]:.3f}" for i in INSTANCES)
        print(f"{r['mean']:.4f}  {per}  {r['setting']}")
    if a.json:
        with open(a.json, "w") as f:
            out = [{**r, "cfg": r["cfg"].to_json()} for r in rows]
            json.dump({"episodes": a.episodes, "seed": a.seed, "rows": out}, f, indent=1)


if __name__ == "__main__":
    main()
