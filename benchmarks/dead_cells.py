"""The dead-cell heuristics (dead-contact, expectimax-dead): their weight screen and their
paired table against greedy-contact, expectimax-contact (and the agent).

``screen``: each weight of ``--weights`` on the screen set only (episode seeds from 0, in
``orepack.generate.SCREEN_SEEDS``): library 1's eight instances (``--episodes`` each) and
``--tasks`` tasks generated from screen seeds (bins of at most ``--max-cells`` cells,
``--task-episodes`` each), OP-1s. Per weight: the mean over the tasks (each weighs equally) of
the per-episode difference to the policy it extends (dead-contact - greedy-contact,
expectimax-dead - expectimax-contact), in PD points, with its 95 % CI.

``table``: the paired table on evaluation seeds (from 10 000: never screened on), OP-1s, the
default weights: every pair of ``dead-contact``, ``expectimax-dead`` and the baselines, mean
difference of the same seeded episodes in PD points with its 95 % CI (1.96 sd / sqrt(n)), and
each policy's median decision time.

    .venv/bin/python benchmarks/dead_cells.py screen --weights 0.25 0.5 1 2 4
    .venv/bin/python benchmarks/dead_cells.py table --episodes 40 --seed 10000 --agent

Results are cached in ``--cache`` (JSON) under the policy, weight, task, seeds and the code's
hash (``orepack.experiments.provenance``), so a second call plays only what is new.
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
sys.path.insert(0, str(ROOT / "benchmarks"))

from heldout_table import set_tasks, task_key  # noqa: E402

from orepack.evaluate import evaluate  # noqa: E402
from orepack.experiments.provenance import code_hash  # noqa: E402
from orepack.generate import SCREEN_SEEDS, seed_range_of  # noqa: E402
from orepack.ores import load_instances  # noqa: E402
from orepack.policies import make_policy  # noqa: E402
from orepack.policies.search import DeadContact, ExpectimaxDead  # noqa: E402

#: the dead-cell policy, the policy it extends
EXTENDS = {"dead-contact": "greedy-contact", "expectimax-dead": "expectimax-contact"}
CLASSES = {"dead-contact": DeadContact, "expectimax-dead": ExpectimaxDead}
TABLE = [
    ("library1", "S-5-3"),
    ("library1", "S-10-2"),
    ("esicup_jakobs2", "ESICUP-jakobs2"),
]


class Runner:
    """Plays (policy, weight) on a task's seeds, through the cache."""

    def __init__(self, path: Path):
        self.path = path
        self.cache = json.loads(path.read_text()) if path.exists() else {}
        self.code = code_hash(__file__)

    def pds(self, name, weight, library, instance, bin_, episodes, seed) -> dict:
        key = "|".join(
            map(str, (name, weight, task_key(library, instance, bin_), episodes, seed, self.code))
        )
        if key not in self.cache:
            if name in CLASSES:
                w = CLASSES[name].weight if weight is None else weight
                pol = CLASSES[name](library=library, instance=instance, bin=bin_, weight=w)
            else:
                pol = make_policy(name, library=library, mode="op1s", bin=bin_, instance=instance)
            t = time.process_time()
            r = evaluate(pol, library, instance, bin_, "op1s", episodes, seed)
            self.cache[key] = {"pd": r["pd"], "ms": r["decision_ms_median"]}
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps(self.cache))
            print(
                f"  {name} w={weight} {instance or bin_}: {np.mean(r['pd']):.4f} "
                f"({time.process_time() - t:.0f} s CPU)",
                file=sys.stderr,
                flush=True,
            )
        return self.cache[key]


def diff(a: dict, b: dict) -> np.ndarray:
    return (np.array(a["pd"]) - np.array(b["pd"])) * 100


def ci(d: np.ndarray) -> float:
    return float(1.96 * d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0


def screen(a, run: Runner) -> None:
    if a.seed not in SCREEN_SEEDS or a.seed + max(a.episodes, a.task_episodes) > SCREEN_SEEDS.stop:
        raise SystemExit("screen: the episode seeds must be screen seeds (0 .. 9 999)")
    tasks = [(i.id, i.library, i.id, None, a.episodes) for i in load_instances().values()]
    tasks = [t for t in tasks if t[1] == "library1"]
    tasks += [(*t, a.task_episodes) for t in set_tasks("screen", a.tasks, a.max_cells)]
    print(
        f"Screen: {len(tasks)} tasks (library 1's instances, {a.episodes} episodes each; "
        f"{a.tasks} generated screen tasks of <= {a.max_cells} cells, {a.task_episodes} "
        f"each), episode seeds from {a.seed} (screen range), OP-1s. Per task the mean "
        "difference to the policy extended (PD points); over tasks their mean (tasks weigh "
        "equally) with the 95 % CI from the tasks' standard errors."
    )
    print()
    print("| policy | weight | library 1 (8) | generated screen | all tasks |")
    print("|---|---|---|---|---|")
    for name in a.policies:
        for w in a.weights:
            per: list[tuple[float, float, bool]] = []
            for _label, lib, inst, bin_, n in tasks:
                base = run.pds(EXTENDS[name], None, lib, inst, bin_, n, a.seed)
                d = diff(run.pds(name, w, lib, inst, bin_, n, a.seed), base)
                per.append((d.mean(), d.var(ddof=1) / len(d), lib == "library1"))

            def agg(rows) -> str:
                m = np.array([r[0] for r in rows])
                se = np.sqrt(np.sum([r[1] for r in rows])) / len(rows)
                return f"{m.mean():+.2f} ± {1.96 * se:.2f}"

            lib1 = [p for p in per if p[2]]
            gen = [p for p in per if not p[2]]
            print(f"| {name} | {w:g} | {agg(lib1)} | {agg(gen) if gen else '–'} | {agg(per)} |")


def table(a, run: Runner) -> None:
    if seed_range_of(a.seed) == "screen":
        raise SystemExit("table: use evaluation seeds (from 10 000), not the screen's")
    names = ["dead-contact", "expectimax-dead", "greedy-contact", "expectimax-contact"]
    if a.agent:
        names.append("agent")
    pairs = [
        ("dead-contact", "greedy-contact"),
        ("dead-contact", "expectimax-contact"),
        ("expectimax-dead", "greedy-contact"),
        ("expectimax-dead", "expectimax-contact"),
        ("expectimax-dead", "dead-contact"),
    ]
    if a.agent:
        pairs += [("dead-contact", "agent"), ("expectimax-dead", "agent")]
    print(
        f"OP-1s, {a.episodes} paired episodes (seeds {a.seed}-{a.seed + a.episodes - 1}); "
        "mean per-episode difference in PD points ± 95 % CI; weights "
        f"dead-contact {DeadContact.weight:g}, expectimax-dead {ExpectimaxDead.weight:g}"
    )
    print()
    print("| instance | " + " | ".join(f"{p} − {q}" for p, q in pairs) + " |")
    print("|---|" + "---|" * len(pairs))
    pd_rows, ms_rows = [], []
    for lib, inst in TABLE:
        res = {n: run.pds(n, None, lib, inst, None, a.episodes, a.seed) for n in names}
        cells = []
        for p, q in pairs:
            d = diff(res[p], res[q])
            cells.append(f"{d.mean():+.2f} ± {ci(d):.2f}")
        print(f"| {inst} | " + " | ".join(cells) + " |")
        pd_rows.append(f"| {inst} | " + " | ".join(f"{np.mean(res[n]['pd']):.4f}" for n in names))
        ms_rows.append(f"| {inst} | " + " | ".join(f"{res[n]['ms']:.2f}" for n in names))
    print()
    print("| instance (mean PD) | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    print("\n".join(r + " |" for r in pd_rows))
    print()
    print("| instance (decision ms, median) | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    print("\n".join(r + " |" for r in ms_rows))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("screen", help="weights on the screen seeds")
    s.add_argument("--weights", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0, 4.0])
    s.add_argument("--policies", nargs="+", default=list(EXTENDS), choices=list(EXTENDS))
    s.add_argument("--episodes", type=int, default=20, help="per library-1 instance")
    s.add_argument("--tasks", type=int, default=8, help="generated screen tasks")
    s.add_argument("--task-episodes", type=int, default=8, help="per generated task")
    s.add_argument("--max-cells", type=int, default=900)
    s.add_argument("--seed", type=int, default=0)
    t = sub.add_parser("table", help="the paired table on evaluation seeds")
    t.add_argument("--episodes", type=int, default=40)
    t.add_argument("--seed", type=int, default=10_000)
    t.add_argument("--agent", action="store_true", help="add the agent (no search)")
    for p in (s, t):
        p.add_argument("--cache", default=str(ROOT / "runs" / "dead_cells" / "cache.json"))
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    run = Runner(Path(a.cache))
    screen(a, run) if a.cmd == "screen" else table(a, run)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
