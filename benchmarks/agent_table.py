"""Paired table: policies against a baseline on the same seeded ore streams.

Every policy plays the same episodes (seed ``seed + i`` gives the same ore stream whatever the
mode or the player), so the difference of two policies is taken per episode and its 95 % CI
(normal approximation, 1.96 * sd / sqrt(n)) is much tighter than the CIs of the two means.

A policy is ``NAME@MODE`` with optional ``:search=N`` (the agent's decision-time search),
for example ``greedy-contact@op1s``, ``lookahead-contact@op2s``, ``agent@op1s:search=4``.
Results of each (policy, instance, bin, episodes, seed) are cached in ``--cache`` (JSON), so
adding a policy later does not replay the others.

    .venv/bin/python benchmarks/agent_table.py --episodes 100 \\
        --policies greedy-contact@op1s lookahead-contact@op2s expectimax-contact@op1s \\
                   agent@op1s agent@op2s
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orepack.evaluate import evaluate  # noqa: E402
from orepack.ores import load_instances  # noqa: E402
from orepack.policies import make_policy  # noqa: E402


def parse_spec(spec: str) -> tuple[str, str, dict[str, str]]:
    """``NAME@MODE[:key=value,...]`` -> (name, mode, options); options: ``search=N``,
    ``kind=rollout|value`` (the search kind), ``m=M`` (rollouts per candidate), ``h=H``
    (rollout horizon; default to the end), ``base=greedy-contact|lookahead-contact`` (the
    rollouts' base policy), ``margin=X`` (rollout search leaves the network's choice only
    for a mean-PD gain above X), ``ckpt=PATH`` (an agent checkpoint instead of
    the embedded one)."""
    name, _, rest = spec.partition("@")
    mode, _, opt = (rest or "op1s").partition(":")
    opts = dict(kv.split("=", 1) for kv in opt.split(",") if "=" in kv)
    return name, mode, opts


def run_one(spec: str, library: str, instance: str, bin_: str | None, episodes: int, seed: int):
    name, mode, opts = parse_spec(spec)
    env_bin = tuple(int(v) for v in bin_.split("x")) if bin_ else None
    if name == "agent":
        from orepack.agent.policy import make_agent

        pol = make_agent(
            library=library,
            instance=instance,
            bin=env_bin,
            mode=mode,
            search=int(opts.get("search", 0)),
            checkpoint=opts.get("ckpt"),
            search_kind=opts.get("kind", "rollout"),
            rollouts=int(opts.get("m", 8)),
            horizon=int(opts["h"]) if "h" in opts else None,
            base=opts.get("base", "greedy-contact"),
            margin=float(opts.get("margin", 0.0)),
        )
    else:
        pol = make_policy(name, library=library, mode=mode, bin=env_bin, instance=instance)
    return evaluate(pol, library, instance, bin_, mode, episodes, seed)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--library", default="library1")
    ap.add_argument("--instances", nargs="*", default=None, help="default: all of the library")
    ap.add_argument("--bin", default=None, help="LxW (default: each instance's)")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baseline", default="greedy-contact@op1s")
    ap.add_argument(
        "--policies",
        nargs="+",
        default=["lookahead-contact@op2s", "expectimax-contact@op1s", "agent@op1s", "agent@op2s"],
    )
    ap.add_argument(
        "--cache",
        default=str(ROOT / "runs" / "agent_table" / "cache.json"),
        help="results are written here and read from every *.json beside it",
    )
    ap.add_argument("--json", default=None, help="also write the table as JSON here")
    ap.add_argument("--no-table", action="store_true", help="only run (and cache) the episodes")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    insts = a.instances or [i.id for i in load_instances().values() if i.library == a.library]
    cache_p = Path(a.cache)
    cache = {}
    for f in sorted(cache_p.parent.glob("*.json")) if cache_p.parent.exists() else []:
        try:
            cache.update(json.loads(f.read_text()))
        except (json.JSONDecodeError, OSError):
            continue
    mine = json.loads(cache_p.read_text()) if cache_p.exists() else {}
    specs = [a.baseline] + [p for p in a.policies if p != a.baseline]
    if a.no_table:  # run only what was asked (the baseline may be run by another process)
        specs = list(a.policies)
    res: dict[tuple[str, str], dict] = {}

    def cached(spec: str, inst: str) -> dict | None:
        """The result for these episodes, or the first ``episodes`` of a longer cached run
        from the same seed (the same ore streams)."""
        key = f"{spec}|{a.library}|{inst}|{a.bin}|{a.episodes}|{a.seed}"
        if key in cache:
            return cache[key]
        for k, v in cache.items():
            sp, lib, ins, b, n, sd = k.rsplit("|", 5)
            if (sp, lib, ins, b, sd) == (spec, a.library, inst, str(a.bin), str(a.seed)):
                if int(n) >= a.episodes:
                    return {**v, "pd": v["pd"][: a.episodes]}
        return None

    for inst in insts:
        for spec in specs:
            key = f"{spec}|{a.library}|{inst}|{a.bin}|{a.episodes}|{a.seed}"
            hit = cached(spec, inst)
            if hit is not None:
                cache[key] = hit
            else:
                t = time.time()
                r = run_one(spec, a.library, inst, a.bin, a.episodes, a.seed)
                cache[key] = mine[key] = {
                    "pd": r["pd"],
                    "ms": r["decision_ms_median"],
                    "dangerous_rate": r["dangerous_rate"],
                }
                cache_p.parent.mkdir(parents=True, exist_ok=True)
                cache_p.write_text(json.dumps(mine))
                print(
                    f"  {spec} {inst}: {np.mean(r['pd']):.4f} ({time.time() - t:.0f} s)",
                    file=sys.stderr,
                )
            res[(spec, inst)] = cache[key]
    if a.no_table:
        return 0
    base = a.baseline
    head = ["instance", base] + [f"{p} (diff ± CI)" for p in specs[1:]]
    print(
        f"library {a.library}, bin {a.bin or 'instance default'}, {a.episodes} paired episodes "
        f"(seeds {a.seed}-{a.seed + a.episodes - 1}); diff = policy - {base}, in PD points"
    )
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    table = {}
    means = {s: [] for s in specs}
    diffs = {s: [] for s in specs}
    for inst in insts:
        b = np.array(res[(base, inst)]["pd"])
        row = [inst, f"{b.mean():.4f}"]
        means[base].append(b.mean())
        for s in specs[1:]:
            p = np.array(res[(s, inst)]["pd"])
            d = (p - b) * 100
            ci = 1.96 * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else 0.0
            row.append(f"{p.mean():.4f} ({d.mean():+.2f} ± {ci:.2f})")
            means[s].append(p.mean())
            diffs[s].append(d)
            table[f"{s}|{inst}"] = {"pd": p.mean(), "diff": d.mean(), "ci": ci}
        print("| " + " | ".join(row) + " |")
    row = ["mean", f"{np.mean(means[base]):.4f}"]
    for s in specs[1:]:
        d = np.concatenate(diffs[s])
        # instances weigh equally: the CI of the mean of per-instance means
        per = np.array([x.mean() for x in diffs[s]])
        var = np.mean([x.var(ddof=1) / len(x) for x in diffs[s]]) / len(per) if len(d) > 1 else 0
        row.append(f"{np.mean(means[s]):.4f} ({per.mean():+.2f} ± {1.96 * np.sqrt(var):.2f})")
    print("| " + " | ".join(row) + " |")
    ms = ["decision ms (median)", f"{np.median([res[(base, i)]['ms'] for i in insts]):.2f}"]
    ms += [f"{np.median([res[(s, i)]['ms'] for i in insts]):.2f}" for s in specs[1:]]
    print("| " + " | ".join(ms) + " |")
    if a.json:
        Path(a.json).write_text(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
