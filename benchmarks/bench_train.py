"""Training throughput (env steps per second) of MWRL and PPO, and the wall time until a policy
trained on library 1's pool beats ``bottom-left`` on S-5-1.

    .venv/bin/python benchmarks/bench_train.py throughput [--steps 3000]
    .venv/bin/python benchmarks/bench_train.py until-bottom-left [--algo mwrl] [--max-steps 40000]

Throughput counts every env step of the run, collection and updates included (the default
configs of ``orepack train``, one torch thread). ``until-bottom-left`` evaluates the greedy
policy every ``--every`` steps on S-5-1 (10 seeded episodes, seeds 0-9) against bottom-left on
the same 10 seeds and reports the first time it is denser; the reported wall time includes
those evaluations. The machine is shared: run it when it is quiet, and report the load.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
import time
from pathlib import Path

import torch

from orepack.train import train


def throughput(steps: int) -> list[dict]:
    rows = []
    for algo, mode, lib, inst in [
        ("mwrl", "op1s", "library1", None),
        ("ppo", "op2s", "library1", None),
        ("ppo", "op1s", "library1", None),
        ("mwrl", "op1s", "library2", "E2"),
        ("ppo", "op2s", "library2", "E2"),
    ]:
        n = steps if lib == "library1" else max(steps // 4, 512)
        t0, c0 = time.perf_counter(), time.process_time()
        res = train(algo, mode, lib, inst, steps=n, seed=0, device="cpu", eval_episodes=0)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        rows.append(
            {
                "algo": algo,
                "mode": mode,
                "library": lib,
                "bin": list(res["meta"]["env"]["bin"]),
                "steps": res["meta"]["steps"],
                "wall_s": round(wall, 1),
                "cpu_s": round(cpu, 1),
                "steps_per_s_wall": round(res["meta"]["steps"] / wall, 1),
                "steps_per_s_cpu": round(res["meta"]["steps"] / cpu, 1),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return rows


def until_bottom_left(algo: str, max_steps: int, every: int) -> dict:
    from orepack.evaluate import evaluate

    bl = evaluate("bottom-left", "library1", "S-5-1", episodes=10, seed=0)["pd_mean"]
    mode = "op1s" if algo == "mwrl" else "op2s"
    with tempfile.TemporaryDirectory() as d:
        train(
            algo,
            mode,
            "library1",
            None,
            steps=max_steps,
            seed=0,
            device="cpu",
            out=d,
            name="run",
            eval_every=every,
            eval_instance="S-5-1",
            eval_episodes=0,
        )
        rows = list(csv.DictReader((Path(d) / "run.csv").open()))
    hit = next(
        (r for r in rows if r["eval_pd"] not in ("", "nan") and float(r["eval_pd"]) > bl), None
    )
    evals = [(int(r["step"]), float(r["eval_pd"])) for r in rows if r["eval_pd"] not in ("", "nan")]
    return {
        "algo": algo,
        "bottom_left_pd": round(bl, 4),
        "evals": evals,
        "beats_at_step": int(hit["step"]) if hit else None,
        "beats_at_wall_s": float(hit["time_s"]) if hit else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["throughput", "until-bottom-left"])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--algo", default="mwrl", choices=["mwrl", "ppo"])
    ap.add_argument("--max-steps", type=int, default=40_000)
    ap.add_argument("--every", type=int, default=1000)
    a = ap.parse_args()
    torch.set_num_threads(1)
    print(f"load average: {os.getloadavg()}")
    if a.what == "throughput":
        throughput(a.steps)
    else:
        print(json.dumps(until_bottom_left(a.algo, a.max_steps, a.every)))
    print(f"load average: {os.getloadavg()}")


if __name__ == "__main__":
    main()
