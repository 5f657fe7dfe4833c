"""Cost of the coverage / dead-cell maps (orepack/candidates.py) per decision, and of the
dead-cell heuristics' decisions against the policies they extend (one torch thread).

States come from seeded greedy-contact episodes (as ``benchmarks/agent_latency.py``). Per
state, on every feasible candidate of the current ore (and on the top 12 by edges):
``coverage`` from scratch and ``after_coverage`` (incremental), the dead-cell penalty as
``dead-contact`` computes it (pruned: ``dead_penalised``, with how many candidates it scored),
then the decisions of greedy-contact, dead-contact, expectimax-contact and expectimax-dead,
interleaved state by state so a slow spell of a shared machine falls on all alike. Times are
the thread's CPU time (``time.thread_time``), median over the states.

    .venv/bin/python benchmarks/bench_coverage.py --states 40
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from agent_latency import states  # noqa: E402

from orepack.candidates import (  # noqa: E402
    after_coverage,
    coverage,
    dead_penalised,
    expand,
    observed,
    pool_bank,
)
from orepack.policies import make_policy  # noqa: E402

CASES = [("library1", "S-10-2"), ("library1", "S-20-1"), ("library2", "E2")]
POLICIES = ["greedy-contact", "dead-contact", "expectimax-contact", "expectimax-dead"]


def timed(f, *args):
    """``(CPU ms, result)`` of ``f(*args)`` on this thread."""
    c = time.thread_time()
    r = f(*args)
    return (time.thread_time() - c) * 1e3, r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=40)
    ap.add_argument("--cases", nargs="*", default=None, help="instances (default: all)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    print(
        "| bin | instance | pool rotations | candidates (median) | coverage, scratch, all / top 12 "
        "ms | incremental, all / top 12 ms | dead penalty (pruned) ms, scored |"
    )
    print("|---|---|---|---|---|---|---|")
    decisions = []
    for lib, inst in [c for c in CASES if a.cases is None or c[1] in a.cases]:
        sts = states(lib, inst, None, "op1s", a.states)
        bank = pool_bank(lib, inst)
        pool = tuple(bank.pool)
        K = int(bank.rotations(pool)[0].shape[0])
        pols = [make_policy(n, library=lib, mode="op1s", instance=inst) for n in POLICIES]
        for p in pols:
            p.decide(*sts[0])  # warm the caches
        rows = []
        dec = np.zeros((len(pols), len(sts)))
        with torch.inference_mode():
            for i, (obs, info) in enumerate(sts):
                bins, landing, ore, m = observed(obs, info, bank)
                c = expand(bins, bank, ore, landing, m, None)
                t = expand(bins, bank, ore, landing, m, 12)
                W = bins.shape[-1]
                s = c.edges.double() + 1e-6 * c.bl.double() / float(4 * W * bins.shape[1] + 1)
                w = pols[1].weight
                ms_pen, (_, dead) = timed(dead_penalised, bins, c, bank, pool, s, w)
                rows.append(
                    (
                        len(c),
                        timed(coverage, c.after, bank, pool)[0],
                        timed(coverage, t.after, bank, pool)[0],
                        timed(after_coverage, bins, c, bank, pool)[0],
                        timed(after_coverage, bins, t, bank, pool)[0],
                        ms_pen,
                        int(torch.isfinite(dead).sum()),
                    )
                )
                for j, p in enumerate(pols):
                    dec[j, i] = timed(p.decide, obs, info)[0]
        L, W = sts[0][0]["bin"].shape
        med = np.median(np.array(rows, dtype=float), axis=0)
        print(
            f"| {L}x{W} | {inst} | {K} | {med[0]:.0f} | {med[1]:.2f} / {med[2]:.2f} | "
            f"{med[3]:.2f} / {med[4]:.2f} | {med[5]:.2f}, {med[6]:.0f} |",
            flush=True,
        )
        decisions.append((f"{L}x{W}", inst, np.median(dec, axis=1)))
    print()
    print(
        "| bin | instance | "
        + " | ".join(f"{n} ms" for n in POLICIES)
        + " | dead-contact / greedy-contact | expectimax-dead / expectimax-contact |"
    )
    print("|---|---|" + "---|" * (len(POLICIES) + 2))
    for b, inst, d in decisions:
        print(
            f"| {b} | {inst} | "
            + " | ".join(f"{x:.2f}" for x in d)
            + f" | {d[1] / d[0]:.2f}x | {d[3] / d[2]:.2f}x |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
