"""Decision latency of the agent and the search baselines (batch 1, one torch thread).

States come from seeded greedy-contact episodes; each policy decides on the same states.
Reported: the median and p95 of the wall time and the median of the thread's CPU time
(``time.thread_time``), since on a shared machine the wall time includes waiting for a core,
and each policy's median CPU time over greedy-contact's. The policies decide the states
interleaved (state by state), so a slow spell falls on all of them alike.

    .venv/bin/python benchmarks/agent_latency.py --states 60
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orepack.env import OrePackEnv  # noqa: E402
from orepack.policies import make_policy  # noqa: E402

CASES = [
    ("library1", "S-10-1", None),
    ("library1", "S-20-1", None),
    ("library2", "E2", None),
]


def states(library, instance, bin_, mode, n, seed=0):
    env = OrePackEnv(library, instance, bin=bin_, mode=mode)
    gc = make_policy("greedy-contact", library=library, mode=mode, instance=instance)
    out = []
    s = seed
    while len(out) < n:
        obs, info = env.reset(seed=s)
        done = False
        while not done and len(out) < n:
            out.append((obs, info))
            obs, _, term, trunc, info = env.step(gc.decide(obs, info).action)
            done = term or trunc
        s += 1
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=60)
    ap.add_argument("--search", type=int, nargs="*", default=[0, 4])
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--kind", default="rollout", help="search kind: rollout or value")
    ap.add_argument("--rollouts", type=int, default=8, help="sampled futures per candidate")
    ap.add_argument(
        "--horizon", default="auto", help="rollout horizon: placements, end or auto (default)"
    )
    ap.add_argument(
        "--cases", nargs="*", default=None, help="instances to time (default: S-10-1 S-20-1 E2)"
    )
    ap.add_argument("--modes", nargs="*", default=["op1s", "op2s"])
    ap.add_argument(
        "--no-teachers",
        action="store_true",
        help="time greedy-contact and the agent only (issue 19's 1.5x bound): lookahead-contact's "
        "large after-state tensors, interleaved between them, evict the caches",
    )
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    print(
        "| bin | instance | mode | policy | wall median / p95 ms | CPU median ms "
        "| CPU / greedy-contact |"
    )
    print("|---|---|---|---|---|---|---|")
    cases = [c for c in CASES if a.cases is None or c[1] in a.cases]
    for lib, inst, b in cases:
        for mode in a.modes:
            sts = states(lib, inst, b, mode, a.states)
            pols = [("greedy-contact", None)]  # issue 19's bound: the agent <= 1.5x this
            if not a.no_teachers:
                pols += [("expectimax-contact" if mode == "op1s" else "lookahead-contact", None)]
            pols += [("agent", s) for s in a.search]
            made = []
            for name, s in pols:
                if name == "agent":
                    from orepack.agent.policy import make_agent, parse_horizon

                    pol = make_agent(
                        lib,
                        inst,
                        mode=mode,
                        search=s,
                        checkpoint=a.checkpoint,
                        search_kind=a.kind,
                        rollouts=a.rollouts,
                        horizon=parse_horizon(a.horizon),
                    )
                    pol.reset(0)
                else:
                    pol = make_policy(name, library=lib, mode=mode, instance=inst)
                pol.decide(*sts[0])  # warm caches
                made.append(pol)
            # interleaved: every policy decides state i before any decides state i + 1, so a
            # slow spell of a shared machine falls on all of them alike
            wall = np.zeros((len(made), len(sts)))
            cpu = np.zeros_like(wall)
            for i, (obs, info) in enumerate(sts):
                for j, pol in enumerate(made):
                    t, c = time.perf_counter(), time.thread_time()
                    pol.decide(obs, info)
                    cpu[j, i] = (time.thread_time() - c) * 1e3
                    wall[j, i] = (time.perf_counter() - t) * 1e3
            L, W = sts[0][0]["bin"].shape
            base = np.median(cpu[0])
            for j, (name, s) in enumerate(pols):
                label = name if name != "agent" else f"agent search={s}"
                print(
                    f"| {L}x{W} | {inst} | {mode} | {label} | {np.median(wall[j]):.1f} / "
                    f"{np.percentile(wall[j], 95):.1f} | {np.median(cpu[j]):.1f} | "
                    f"{np.median(cpu[j]) / base:.2f} |",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
