"""Evaluate embedded default models against the heuristics and write their model cards.

    .venv/bin/python benchmarks/model_cards.py orepack/models/mwrl-library1-op1s.json \
        [--episodes 100] [--command "orepack train ..."]

For every instance of the model's library (library 1: all eight) it plays seeds
0..episodes-1 (the same ore streams for every policy) with the model and with
``bottom-left``, ``greedy-contact`` and ``greedy-reward``, and writes ``NAME.md`` beside the
checkpoint: the training command, steps, wall time, and the table. The heuristics run through
:func:`orepack.evaluate.evaluate` (in OP-1s: they do not look at the next ore, and the stream
of a seed is the same in both modes), cached in ``runs/heuristics-cache.json``. The model runs
all episodes at once on the batched engine (:func:`orepack.rollout.greedy_eval`), which
gives the same episodes as ``evaluate`` with the greedy ``LearnedPolicy`` (checked episode
by episode) at a fraction of the time. Nothing here is tuned to the model.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from orepack.evaluate import evaluate
from orepack.experiments.provenance import code_hash
from orepack.ores import load_instances
from orepack.policies.learned import LearnedPolicy
from orepack.rollout import greedy_actor, greedy_eval

HEURISTICS = ("bottom-left", "greedy-contact", "greedy-reward")
CACHE = Path("runs/heuristics-cache.json")


def _cached(policy: str, library: str, instance: str, mode: str, episodes: int, bin=None) -> dict:
    cache = json.loads(CACHE.read_text()) if CACHE.exists() else {}
    key = f"{policy}#{code_hash(__file__)}|{library}|{instance}|{mode}|{episodes}|{bin}"
    if key not in cache:
        r = evaluate(policy, library, instance, bin=bin, mode=mode, episodes=episodes, seed=0)
        cache[key] = {
            k: r[k] for k in ("pd_mean", "pd_std", "dangerous_rate", "decision_ms_median")
        }
        CACHE.parent.mkdir(exist_ok=True)
        CACHE.write_text(json.dumps(cache, indent=1))
    return cache[key]


def card(path: Path, episodes: int, command: str | None) -> str:
    pol = LearnedPolicy.load(path)
    meta = pol.meta
    env = meta["env"]
    lib, mode = env["library"], env["mode"]
    insts = [i.id for i in load_instances().values() if i.library == lib]
    rows = []
    for inst in insts:
        r = greedy_eval(
            greedy_actor(pol.net, pol.is_q),
            lib,
            [inst],
            mode,
            episodes=episodes,
            seed=0,
        )[inst]
        h = {p: _cached(p, lib, inst, "op1s", episodes) for p in HEURISTICS}
        rows.append((inst, r, h))
        print(
            inst,
            round(r["pd_mean"], 4),
            {p: round(v["pd_mean"], 4) for p, v in h.items()},
            flush=True,
        )
    train = meta.get("train", {})
    cmd = command or (
        f"orepack train --algo {meta['algo']} --mode {mode} --library {lib} "
        f"--steps {train.get('total_steps')} --seed {train.get('seed')} --device cpu --out runs/defaults"
    )
    lines = [
        f"# {path.stem}",
        "",
        f"**{meta['algo'].upper()}** ({mode}) trained on library `{lib}` (content hash "
        f"`{env['library_hash']}`), pool: {env['instance'] or 'the whole library, train_only ores included'}, "
        f"bin {env['bin'][0]}x{env['bin'][1]}, reward: Eq. 7 with the default `RewardConfig`.",
        "",
        "Training command (CPU, one torch thread, on a 2-core machine shared with other jobs):",
        "",
        "```",
        cmd,
        "```",
        "",
        f"- env steps: {meta['steps']}",
        f"- wall time: {meta['wall_time_s']} s (shared machine: the CPU time was lower)",
        f"- network: `{json.dumps(meta['network'])}`",
        "",
        f"## Evaluation ({episodes} episodes per instance, seeds 0-{episodes - 1}, greedy)",
        "",
        f"Equivalent to `orepack evaluate --policy {path} --library {lib} --instance ID --mode {mode} "
        f"--episodes {episodes} --seed 0`, and the same for each heuristic; ± is the standard "
        "deviation over episodes (the 95 % CI of the mean is about a fifth of it).",
        "",
        "| instance | this model | dangerous | bottom-left | greedy-contact | greedy-reward | vs bottom-left | vs greedy-reward |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for inst, r, h in rows:
        d_bl = r["pd_mean"] - h["bottom-left"]["pd_mean"]
        d_gr = r["pd_mean"] - h["greedy-reward"]["pd_mean"]
        lines.append(
            f"| {inst} | {r['pd_mean']:.4f} ± {r['pd_std']:.4f} | {r['dangerous_rate']:.3f} | "
            + " | ".join(f"{h[p]['pd_mean']:.4f}" for p in HEURISTICS)
            + f" | {d_bl:+.4f} | {d_gr:+.4f} |"
        )
    lines += [""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--command", default=None)
    ap.add_argument("--notes", default=None, help="markdown file appended to the card")
    a = ap.parse_args()
    torch.set_num_threads(1)
    text = card(a.checkpoint, a.episodes, a.command)
    if a.notes:
        text += "\n" + Path(a.notes).read_text()
    out = a.checkpoint.with_suffix(".md")
    out.write_text(text)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
