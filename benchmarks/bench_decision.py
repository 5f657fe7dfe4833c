"""Decision latency of a learned policy, batch 1, on the CPU.

One decision = the NFM of the current ore's 4 rotations on the bin + landing rows + mask
(:func:`orepack.nfm.analyse`) + the network's forward pass + argmax (actor; and with the critic's
value, as the lab shows it). States are taken from random episodes at every fill level.
The paper reports 0.53 s per decision; the target here is a median of at most 5 ms on a
60x60 bin.

    .venv/bin/python benchmarks/bench_decision.py [--repeats 200] [--json]

Uses the embedded default model for each library when there is one (else a fresh network of
the same architecture: the timing does not depend on the weights). Wall-clock and CPU-time
(``time.thread_time``: what the decision costs, whatever else the shared machine runs)
medians are reported. Timings go to docs/learning.md, never into a test.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from orepack.nfm import analyse
from orepack.nn import ActorCritic, NetConfig
from orepack.vector import PackEngine


def _net(library: str, mode: str) -> tuple[torch.nn.Module, str]:
    from orepack.checkpoints import load_checkpoint
    from orepack.errors import OrepackError
    from orepack.policies.learned import default_checkpoint

    algo = "ppo" if mode == "op2s" else "mwrl"
    try:
        path, _ = default_checkpoint(algo, library, None, mode)
        c = load_checkpoint(path)
        if c.meta["env"]["library"] == library and c.mode == mode:
            return c.net, path.stem
    except OrepackError:
        pass
    return ActorCritic(NetConfig(next_ore=mode == "op2s")).eval(), "fresh network"


def _states(
    library: str, instance: str, n: int, seed: int = 0
) -> list[tuple[np.ndarray, int, int]]:
    """(bin, current ore index, next ore index) from random episodes."""
    e = PackEngine(library, instance, num_envs=1)
    rng = np.random.default_rng(seed)
    e.reset([seed])
    out = []
    while len(out) < n:
        out.append((e.bins[0].numpy().astype(np.uint8).copy(), int(e.cur[0]), int(e.nxt[0])))
        m = e.action_masks()[0].numpy()
        e.step(torch.tensor([int(rng.choice(np.flatnonzero(m)))]))
        if bool(e.done[0]):
            e.reset_env(0)
    return out


def bench(library: str, instance: str, mode: str, repeats: int) -> dict:
    net, which = _net(library, mode)
    e = PackEngine(library, instance)
    ores = [o.matrix for o in e.pool]
    states = _states(library, instance, repeats)
    res = {
        "library": library,
        "instance": instance,
        "bin": [e.L, e.W],
        "mode": mode,
        "model": which,
    }
    for with_value in (False, True):
        times, cpu = [], []
        with torch.inference_mode():
            for b, cur, nxt in states:
                t0, c0 = time.perf_counter(), time.thread_time()
                a = analyse(b, ores[cur])
                obs = {
                    "bin": torch.from_numpy(b.astype(np.float32))[None],
                    "nfm": torch.from_numpy(np.asarray(a.nfm, np.float32))[None],
                    "action_mask": torch.from_numpy(a.mask)[None],
                }
                if mode == "op2s":
                    obs["next_nfm"] = torch.from_numpy(
                        np.asarray(analyse(b, ores[max(nxt, 0)]).nfm, np.float32)
                    )[None]
                out = net(obs, value=with_value)
                int(out.logits.argmax())
                times.append((time.perf_counter() - t0) * 1e3)
                cpu.append((time.thread_time() - c0) * 1e3)
        t, c = np.array(times[10:]), np.array(cpu[10:])
        key = "with_value" if with_value else "actor_only"
        res[key] = {
            "median_ms": round(float(np.median(t)), 3),
            "p95_ms": round(float(np.percentile(t, 95)), 3),
            "cpu_median_ms": round(float(np.median(c)), 3),
        }
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    rows = [
        bench(lib, inst, mode, a.repeats)
        for lib, inst, mode in [
            ("library1", "S-20-1", "op1s"),
            ("library1", "S-20-1", "op2s"),
            ("library2", "E2", "op1s"),
            ("library2", "E2", "op2s"),
        ]
    ]
    if a.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"load average {os.getloadavg()}; wall ms median / p95 (CPU-time median)")
    print(f"{'bin':>7} {'mode':5} {'model':20} {'actor only':>24} {'actor + value':>24}")
    for r in rows:
        cells = [
            f"{v['median_ms']:6.2f} / {v['p95_ms']:6.2f} ({v['cpu_median_ms']:5.2f})"
            for v in (r["actor_only"], r["with_value"])
        ]
        print(
            f"{r['bin'][0]:>3}x{r['bin'][1]:<3} {r['mode']:5} {r['model']:20} {cells[0]:>24} {cells[1]:>24}"
        )


if __name__ == "__main__":
    main()
