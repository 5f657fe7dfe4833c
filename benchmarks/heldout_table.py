"""Held-out table: agents (any checkpoints) against the heuristics on ores no agent trained on.

Sets (``--sets``; docs/agent.md says which sets are held out and why):

* ``library2``: E1 40x60, E2 60x60, E3 80x60; ``esicup``: the five ESICUP libraries;
  ``generalization``: E-1, E-2 (20x20); ``generated``: ``--tasks`` tasks generated from
  evaluation seeds (``orepack.generate.heldout_tasks``: 500 000..);
* ``large``: ``--tasks`` tasks generated from other evaluation seeds (``heldout_tasks(n,
  start=1000)``) in bins of 40-80 cells a side with ores of a quarter to 2/5 of the shorter
  side (:data:`LARGE`: library 2's scale, never trained or screened on);
* ``screen``: tasks generated from screen seeds (5 000..), episodes from seed 0: the set to
  choose settings on, never reported as a result.

Every policy plays the same seeded ore streams (episode ``i`` of a task: seed ``--seed + i``;
evaluation sets from 10 000, the screen from 0), so differences are paired: per task the mean
of the per-episode differences; over a set the mean of the tasks' means (tasks weigh equally)
with its 95 % CI from the tasks' own standard errors.

A policy is ``NAME@MODE[:key=value,...]`` as in ``benchmarks/agent_table.py``
(``agent@op1s:ckpt=runs/exit-s0/round-6,search=4``; ``m=M`` futures, ``h=H`` the horizon
(placements, ``end`` or ``auto``), ``base=POLICY`` the
playouts' policy, ``margin=X``; ``pool=LIBRARY``: the agent's chance
terms and search futures drawn from that library's pool instead of the one played). Results are cached in ``--cache`` (JSON
per run) under a key of what can change them: the spec, the checkpoint's **tensors** (a hash
of the weights, not of the file), a hash of the code that decides and plays an episode
(``orepack.experiments.provenance``), the task
(library content hash, bin) and the seeds.

    .venv/bin/python benchmarks/heldout_table.py --sets screen --episodes 10 \\
        --policies greedy-contact@op1s expectimax-contact@op1s agent@op1s \\
                   agent@op1s:ckpt=runs/exit-s0/round-6
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orepack.evaluate import evaluate  # noqa: E402
from orepack.experiments.provenance import code_hash, tensor_hash  # noqa: E402
from orepack.generate import TaskSpace, generated_task, heldout_tasks  # noqa: E402
from orepack.ores import Library, load_instances, load_library  # noqa: E402
from orepack.policies import make_policy  # noqa: E402

SETS = ("library1", "library2", "esicup", "generalization", "generated", "large", "screen")
#: the ``large`` set's task space: library 2's bins and ore sizes
LARGE = TaskSpace(bin_min=40, bin_max=80, max_cells=6400, scale=(2.5, 4.0))
SCREEN_TASKS = 5_000


def set_tasks(
    name: str, n_tasks: int, max_cells: int | None = None
) -> list[tuple[str, Library | str, str | None, tuple | None]]:
    """``(label, library, instance, bin)`` of each task of a set."""
    insts = load_instances().values()
    if name == "library1":  # (trained on: for screens on screen seeds and the reported table)
        return [(i.id, "library1", i.id, None) for i in insts if i.library == "library1"]
    if name == "library2":
        return [(i.id, "library2", i.id, None) for i in insts if i.library == "library2"]
    if name == "generalization":
        return [
            (i.id, "generalization", i.id, None) for i in insts if i.library == "generalization"
        ]
    if name == "esicup":
        return [(i.id, i.library, i.id, None) for i in insts if i.library.startswith("esicup_")]
    if name == "generated":
        return [(t.describe(), t.library, None, t.bin) for t in heldout_tasks(n_tasks)]
    if name == "large":
        return [(t.describe(), t.library, None, t.bin) for t in heldout_tasks(n_tasks, 1000, LARGE)]
    if name == "screen":
        sp = TaskSpace(max_cells=max_cells) if max_cells else None
        ts = [generated_task(SCREEN_TASKS + i, sp, name=f"screen{i}") for i in range(n_tasks)]
        return [(t.describe(), t.library, None, t.bin) for t in ts]
    raise SystemExit(f"unknown set {name!r}; known: {', '.join(SETS)}")


def ckpt_hash(path: str | None) -> str:
    """The tensors' hash of a checkpoint, the embedded agent's if None."""
    from orepack.agent.policy import DEFAULT_AGENT

    return tensor_hash(path or DEFAULT_AGENT)


def parse_spec(spec: str) -> tuple[str, str, dict[str, str]]:
    name, _, rest = spec.partition("@")
    mode, _, opt = (rest or "op1s").partition(":")
    return name, mode, dict(kv.split("=", 1) for kv in opt.split(",") if "=" in kv)


def cache_key(spec: str, ck: dict, code: str, task: str, seeds: str) -> str:
    """What can change a policy's PDs on a task: the spec without its checkpoint path (every
    other option kept, sorted), the checkpoint's tensor hash (agents only: a heuristic's key
    does not move when the embedded model does), the code, the task and the seeds. ``ck``
    memoises the tensor hashes by path."""
    name, mode, opts = parse_spec(spec)
    ckpt = opts.pop("ckpt", None)
    weights = "-"
    if name == "agent":
        if ckpt not in ck:
            ck[ckpt] = ckpt_hash(ckpt)
        weights = ck[ckpt]
    canon = f"{name}@{mode}:" + ",".join(f"{k}={v}" for k, v in sorted(opts.items()))
    return "|".join([canon, weights, code, task, seeds])


def make(spec: str, library, instance, bin_):
    name, mode, opts = parse_spec(spec)
    if name == "agent":
        from orepack.agent.policy import make_agent

        bad = sorted(set(opts) - {"search", "ckpt", "m", "h", "base", "margin", "pool"})
        if bad:
            raise SystemExit(f"policy {spec!r}: unknown option {bad[0]!r}")
        kw = {"search": int(opts.get("search", 0)), "checkpoint": opts.get("ckpt")}
        if "m" in opts:
            kw["rollouts"] = int(opts["m"])
        if "base" in opts:
            kw["base"] = opts["base"]
        if "h" in opts:
            from orepack.agent.policy import parse_horizon

            kw["horizon"] = parse_horizon(opts["h"])
        if "margin" in opts:
            kw["margin"] = float(opts["margin"])
        if "pool" in opts:
            # the OP-1s chance terms and the search's futures from another library's pool
            # (pool=library1: what the lab gave a user library's agent before 2026-12-24)
            library, instance = opts["pool"], None
        return make_agent(library=library, instance=instance, bin=bin_, mode=mode, **kw), mode
    return make_policy(name, library=library, mode=mode, bin=bin_, instance=instance), mode


def task_key(library, instance, bin_) -> str:
    lib = load_library(library)
    return f"{lib.name}:{lib.content_hash()[:12]}:{instance}:{bin_}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--sets", nargs="+", default=["library2", "esicup", "generalization", "generated"]
    )
    ap.add_argument("--policies", nargs="+", required=True, help="the first is the baseline")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument(
        "--seed", type=int, default=None, help="first episode seed (default: 10000, screen 0)"
    )
    ap.add_argument("--tasks", type=int, default=8, help="generated tasks per generated set")
    ap.add_argument(
        "--max-cells", type=int, default=None, help="screen set: bins of at most this many cells"
    )
    ap.add_argument("--cache", default="runs/heldout_table")
    ap.add_argument("--md", default=None, help="append the tables to this Markdown file")
    ap.add_argument("--json", default=None, help="write the per-task PDs to this JSON file")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    cache_dir = Path(a.cache)
    cache_dir.mkdir(parents=True, exist_ok=True)
    code = code_hash(__file__)  # the spec parsing here can change a result too
    ck: dict[str | None, str] = {}
    out_md: list[str] = []
    dump: dict = {}
    for set_name in a.sets:
        seed = a.seed if a.seed is not None else (0 if set_name == "screen" else 10_000)
        tasks = set_tasks(set_name, a.tasks, a.max_cells)
        rows = []
        for label, lib, inst, bin_ in tasks:
            pds = {}
            for spec in a.policies:
                key = cache_key(spec, ck, code, task_key(lib, inst, bin_), f"{seed}+{a.episodes}")
                f = cache_dir / (hashlib.sha256(key.encode()).hexdigest()[:24] + ".json")
                if f.exists():
                    pds[spec] = json.loads(f.read_text())["pd"]
                    continue
                t0 = time.time()
                pol, mode = make(spec, lib, inst, bin_)
                r = evaluate(pol, lib, inst, bin_, mode, a.episodes, seed)
                pds[spec] = [float(v) for v in r["pd"]]
                f.write_text(json.dumps({"key": key, "pd": pds[spec], "wall_s": time.time() - t0}))
                print(
                    f"  {set_name} {label} {spec}: {np.mean(pds[spec]):.4f} ({time.time() - t0:.0f} s)",
                    file=sys.stderr,
                    flush=True,
                )
            rows.append((label, pds))
        dump[set_name] = {label: pds for label, pds in rows}
        base = a.policies[0]
        head = (
            "| task | "
            + " | ".join(a.policies)
            + " | "
            + " | ".join(f"{p} − {base}" for p in a.policies[1:])
            + " |"
        )
        lines = [
            f"### {set_name} ({a.episodes} episodes per task, seeds {seed}..)",
            "",
            head,
            "|" + "---|" * (1 + 2 * len(a.policies) - 1),
        ]
        stats = {p: [] for p in a.policies[1:]}
        for label, pds in rows:
            b = np.array(pds[base])
            cells = [f"{np.mean(pds[p]):.4f}" for p in a.policies]
            for p in a.policies[1:]:
                d = (np.array(pds[p]) - b) * 100
                se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else 0.0
                stats[p].append((d.mean(), se))
                cells.append(f"{d.mean():+.2f} ± {1.96 * se:.2f}")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        mean_cells = [f"{np.mean([np.mean(pds[p]) for _, pds in rows]):.4f}" for p in a.policies]
        for p in a.policies[1:]:
            m = np.mean([s[0] for s in stats[p]])
            se = np.sqrt(sum(s[1] ** 2 for s in stats[p])) / len(stats[p])
            mean_cells.append(f"**{m:+.2f} ± {1.96 * se:.2f}**")
        lines.append("| **mean** | " + " | ".join(mean_cells) + " |")
        print("\n".join(lines) + "\n", flush=True)
        out_md += lines + [""]
    if a.md:
        with open(a.md, "a") as fh:
            fh.write(
                f"\n```\n.venv/bin/python benchmarks/heldout_table.py {' '.join(argv or sys.argv[1:])}\n```\n\n"
                + "\n".join(out_md)
                + "\n"
            )
    if a.json:
        Path(a.json).write_text(json.dumps(dump, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
