"""``--ray`` against the local run, on this machine, in one run. Numbers go to docs/scaling.md.

    .venv/bin/python benchmarks/bench_ray.py                 # reproduce --quick + training
    .venv/bin/python benchmarks/bench_ray.py --profile tiny,quick
    .venv/bin/python benchmarks/bench_ray.py --skip-reproduce --steps 2048
    .venv/bin/python benchmarks/bench_ray.py --skip-train --profile quick

1. Wall time of ``reproduce`` (a fresh output folder each: nothing cached) locally and with
   ``--ray`` on a local Ray of all this machine's CPUs; says whether the cells are identical.
2. Training throughput (env steps per second of the training loop, i.e. without starting Ray,
   and per CPU second of this process) of
   PPO and MWRL at their default sizes, locally and on Ray with 1 and 2 rollout workers;
   the learner's share of an iteration (local: the time outside ``collect``), the bytes of
   one trajectory batch as it travels (pickled) and of the weights broadcast per iteration,
   and the cost of that broadcast (``ray.put`` of the weights and one worker's ``ray.get``).

Prints Markdown tables and writes ``--json`` (default ``bench_ray.json``) with every number.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from orepack.experiments import PROFILES, reproduce  # noqa: E402
from orepack.train import train  # noqa: E402

torch.set_num_threads(1)


def _untimed(o):
    if isinstance(o, dict):
        skip = ("solve_s", "search_s", "wall_time_s", "decision_ms", "decision_ms_large", "run")
        return {k: _untimed(v) for k, v in o.items() if k not in skip}
    if isinstance(o, list):
        return [_untimed(v) for v in o]
    return o


def bench_reproduce(profile: str) -> dict:
    prof = replace(PROFILES[profile])
    out: dict = {"profile": profile}
    res = {}
    for where in ("local", "ray"):
        with tempfile.TemporaryDirectory(prefix=f"bench-ray-{where}-") as d:
            t0, c0 = time.perf_counter(), time.process_time()
            r = reproduce(prof, d, log=lambda m: None, ray="local" if where == "ray" else None)
            out[where] = {
                "wall_s": round(time.perf_counter() - t0, 1),
                "driver_cpu_s": round(time.process_time() - c0, 1),
            }
            # as results.json holds them (a fresh run's tuples are the cache's lists)
            res[where] = json.loads(
                json.dumps(_untimed({k: v for k, v in r.items() if k.endswith("_cells")}))
            )
        print(f"reproduce {profile} {where}: {out[where]}", file=sys.stderr, flush=True)
    out["cells_identical"] = res["local"] == res["ray"]
    return out


class _Timed:
    """Wraps a collector and adds up the seconds spent in ``collect``."""

    def __init__(self, inner):
        self.inner, self.seconds, self.batches = inner, 0.0, []
        self.engine, self.obs = inner.engine, inner.obs

    def collect(self, net, gen):
        t = time.perf_counter()
        b = self.inner.collect(net, gen)
        self.seconds += time.perf_counter() - t
        if len(self.batches) < 1:
            self.batches.append(len(pickle.dumps(b)))
        return b


def bench_train(algo: str, mode: str, steps: int, library: str, instance: str) -> list[dict]:
    import ray

    from orepack.train.mwrl import MWRLCollector
    from orepack.train.ppo import PPORollouts

    rows = []
    made: list[_Timed] = []
    local_cls = PPORollouts if algo == "ppo" else MWRLCollector

    def timed(cfg, net_cfg, dev):
        made.append(_Timed(local_cls(cfg, net_cfg, dev)))
        return made[-1]

    with tempfile.TemporaryDirectory(prefix="bench-ray-train-") as d:
        # local, with the collector timed (the learner's share is the rest)
        t0, c0 = time.perf_counter(), time.process_time()
        if algo == "ppo":
            from orepack.train.ppo import PPOConfig as Config
            from orepack.train.ppo import train_ppo as run
        else:
            from orepack.train.mwrl import MWRLConfig as Config
            from orepack.train.mwrl import train_mwrl as run
        cfg = Config(
            library=library, instance=instance, mode=mode, total_steps=steps, eval_episodes=0
        )
        res = run(cfg, d, "local", False, rollouts=timed)
        wall = time.perf_counter() - t0
        n = res["meta"]["steps"]
        rows.append(
            {
                "algo": algo,
                "where": "local",
                "workers": 0,
                "steps": n,
                "wall_s": round(wall, 1),
                "steps_per_s": round(n / wall, 1),
                "steps_per_driver_cpu_s": round(n / (time.process_time() - c0), 1),
                "loop_s": res["meta"]["wall_time_s"],
                "collect_s": round(made[0].seconds, 2),
                # the share of the training loop (not of the setup) spent outside collect
                "learner_share": round(1 - made[0].seconds / res["meta"]["wall_time_s"], 3),
                "batch_bytes": made[0].batches[0],
                "weights_bytes": sum(
                    v.numel() * v.element_size() for v in res["net"].state_dict().values()
                ),
                "num_envs": cfg.num_envs,
            }
        )
        print(rows[-1], file=sys.stderr, flush=True)
        for k in (1, 2):
            t0, c0 = time.perf_counter(), time.process_time()
            res = train(
                algo,
                mode,
                library,
                instance,
                steps=steps,
                seed=0,
                device="cpu",
                out=d,
                name=f"ray{k}",
                ray="local",
                workers=k,
                eval_episodes=0,
            )
            wall = time.perf_counter() - t0
            n = res["meta"]["steps"]
            rows.append(
                {
                    "algo": algo,
                    "where": "ray",
                    "workers": k,
                    "steps": n,
                    "wall_s": round(wall, 1),
                    "steps_per_s": round(n / wall, 1),
                    "steps_per_driver_cpu_s": round(n / (time.process_time() - c0), 1),
                    "loop_s": res["meta"]["wall_time_s"],
                }
            )
            print(rows[-1], file=sys.stderr, flush=True)
    # the broadcast: put the weights once, one worker gets them
    weights = {k: v.detach().clone() for k, v in res["net"].state_dict().items()}
    with ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False):
        get = ray.remote(num_cpus=1)(lambda w: sum(v.numel() for v in w.values()))
        ray.get(get.remote(ray.put(weights)))  # warm the worker
        t = time.perf_counter()
        for _ in range(10):
            ray.get(get.remote(ray.put(weights)))
        rows[0]["broadcast_ms"] = round((time.perf_counter() - t) / 10 * 1e3, 1)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--profile", default="quick", help="reproduce profiles, comma-separated (quick, tiny)"
    )
    ap.add_argument("--skip-reproduce", action="store_true")
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--steps", type=int, default=4096, help="env steps per training run")
    ap.add_argument("--library", default="library1")
    ap.add_argument("--instance", default="S-10-1")
    ap.add_argument("--json", default="bench_ray.json")
    a = ap.parse_args()
    doc: dict = {
        "machine": f"{os.cpu_count()} CPUs",
        "load_avg_start": os.getloadavg(),
        "torch": torch.__version__,
    }
    doc["train"] = []
    for algo, mode in () if a.skip_train else (("ppo", "op2s"), ("mwrl", "op1s")):
        doc["train"] += bench_train(algo, mode, a.steps, a.library, a.instance)
    doc["reproduce"] = []
    for prof in [] if a.skip_reproduce else a.profile.split(","):
        doc["reproduce"].append(bench_reproduce(prof))
        Path(a.json).write_text(json.dumps(doc, indent=1) + "\n")  # what is done so far
    doc["load_avg_end"] = os.getloadavg()
    Path(a.json).write_text(json.dumps(doc, indent=1) + "\n")

    print(f"machine: {doc['machine']}, load average {doc['load_avg_start'][0]:.1f} at start\n")
    print(
        "| algo | where | workers | env steps | wall s (with Ray start) | loop s | "
        "steps per loop s | steps per driver CPU s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in doc["train"]:
        print(
            f"| {r['algo']} | {r['where']} | {r['workers'] or '-'} | {r['steps']} | "
            f"{r['wall_s']} | {r['loop_s']} | {r['steps'] / r['loop_s']:.0f} | "
            f"{r['steps_per_driver_cpu_s']} |"
        )
    for r in doc["train"]:
        if r["where"] == "local":
            print(
                f"\n{r['algo']}: learner share {r['learner_share']:.0%} of a local iteration, "
                f"{r['num_envs']} envs, batch {r['batch_bytes'] / 1e6:.2f} MB pickled, weights "
                f"{r['weights_bytes'] / 1e6:.3f} MB, broadcast {r['broadcast_ms']} ms"
            )
    for rp in doc["reproduce"]:
        print(
            f"\nreproduce {rp['profile']}: local {rp['local']['wall_s']} s, "
            f"Ray {rp['ray']['wall_s']} s; cells identical: {rp['cells_identical']}"
        )


if __name__ == "__main__":
    main()
