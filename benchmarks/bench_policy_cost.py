"""What one lab session costs per policy and bin: the peak memory of building it and of its
decisions, and the CPU time of one decision (the numbers behind app/costs.py, docs/lab.md).

Each policy runs in its own process (so its peak RSS is its own), at one torch thread, on
instance S-20-1 of library1 with the bin overridden, bins in increasing size::

    .venv/bin/python benchmarks/bench_policy_cost.py                      # every policy
    .venv/bin/python benchmarks/bench_policy_cost.py --policy lookahead --bins 20x20,64x64
    .venv/bin/python benchmarks/bench_policy_cost.py --json out.json

Printed per (policy, bin): the bytes the process's peak RSS grew while building the session
and taking ``--decisions`` decisions (minus the RSS before), per cell; and the median CPU ms
of one decision.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

DEFAULT_BINS = {
    "cheap": "20x20,64x64,128x128,256x256",
    "dear": "20x20,40x40,64x64,96x96",
}
DEAR = {"lookahead", "lookahead-contact", "expectimax-contact", "agent", "mwrl", "ppo"}


def rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def peak() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def one(policy: str, mode: str, bins: list[str], decisions: int, search: int) -> list[dict]:
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from orepack.env import OrePackEnv
    from orepack.policies import make_policy

    out = []
    for b in bins:
        L, W = (int(v) for v in b.split("x"))
        before = rss()
        env = OrePackEnv("library1", "S-20-1", (L, W), mode)
        pol = make_policy(policy, library="library1", mode=mode, bin=(L, W), search=search)
        obs, info = env.reset(seed=0)
        pol.reset(0)
        times = []
        for _ in range(decisions):
            if info["ore"] is None:
                break
            c = time.thread_time()
            d = pol.decide(obs, info)
            times.append(time.thread_time() - c)
            obs, _, term, trunc, info = env.step(int(d.action))
            if term or trunc:
                obs, info = env.reset(seed=1)
        grown = max(0, peak() - before)
        out.append(
            {
                "policy": policy,
                "mode": mode,
                "search": search,
                "bin": b,
                "cells": L * W,
                "candidates": 4 * W,
                "peak_bytes": grown,
                "bytes_per_cell": round(grown / (L * W), 1),
                "decision_ms": round(1000 * float(np.median(times)), 3),
            }
        )
        print(json.dumps(out[-1]), flush=True)
        del env, pol
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", action="append", help="a policy (repeatable); default: all")
    ap.add_argument("--bins", help="comma-separated LxW, increasing")
    ap.add_argument("--decisions", type=int, default=5)
    ap.add_argument("--search", type=int, default=0)
    ap.add_argument("--mode", help="default: op2s for lookahead, else op1s")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        rows = one(a.policy[0], a.mode, a.bins.split(","), a.decisions, a.search)
        return 0 if rows else 1
    from orepack.policies import POLICY_NAMES

    rows = []
    for p in a.policy or POLICY_NAMES:
        mode = a.mode or ("op2s" if p in ("lookahead", "lookahead-contact") else "op1s")
        bins = a.bins or DEFAULT_BINS["dear" if p in DEAR else "cheap"]
        cmd = [sys.executable, __file__, "--child", "--policy", p, "--mode", mode]
        cmd += ["--bins", bins, "--decisions", str(a.decisions), "--search", str(a.search)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        for line in r.stdout.splitlines():
            if line.startswith("{"):
                rows.append(json.loads(line))
                print(line, flush=True)
        if r.returncode:
            print(f"{p}: failed: {r.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
