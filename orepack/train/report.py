"""End of a training run: greedy evaluation, checkpoint (safetensors + JSON), learning curve."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch

from ..checkpoints import save_checkpoint
from ..nn import NetConfig
from ..ores import load_instances
from ..rollout import greedy_actor, greedy_eval
from ..vector import PackEngine
from .common import RunLog, plot_curve

__all__ = ["finish_run", "eval_instances"]


def eval_instances(engine: PackEngine, trained_on: str | None) -> list[str | None]:
    """The instances to evaluate on: every instance of the library at the training bin size
    (library 1: all eight), else the training instance (or the whole pool)."""
    try:
        insts = load_instances()
    except Exception:  # a user library: no sample instances
        insts = {}
    same = [
        i.id
        for i in insts.values()
        if i.library == engine.library.name and tuple(i.bin) == (engine.L, engine.W)
    ]
    return same or [trained_on]


def finish_run(
    algo: str,
    cfg: Any,
    net: torch.nn.Module,
    net_cfg: NetConfig,
    engine: PackEngine,
    steps: int,
    log: RunLog | None,
    out: str | Path | None,
    name: str,
    q: bool = False,
) -> dict:
    """Evaluate greedily, write the checkpoint and the curve; returns ``{"net", "meta", "paths"}``."""
    wall = log.elapsed if log is not None else None
    if log is not None:
        log.close()
    net.eval()
    insts = eval_instances(engine, cfg.instance)
    evaluation = (
        greedy_eval(
            greedy_actor(net, q),
            cfg.library,
            insts,
            cfg.mode,
            (engine.L, engine.W),
            episodes=cfg.eval_episodes,
            seed=0,
            device=engine.device,
        )
        if cfg.eval_episodes > 0
        else {}
    )
    meta = {
        "algo": algo,
        "env": {
            "library": engine.library.name,
            "library_hash": engine.library.content_hash(),
            "instance": engine.instance,
            "pool": [o.id for o in engine.pool],
            "bin": [engine.L, engine.W],
            "mode": cfg.mode,
            "max_steps": engine.max_steps,
        },
        "reward": cfg.reward.to_json(),
        "train": cfg.to_json(),
        "steps": int(steps),
        "wall_time_s": round(wall, 1) if wall is not None else None,
        # the process's CPU time: on a shared machine the honest measure of the work
        "cpu_time_s": round(time.process_time(), 1),
        "torch_threads": torch.get_num_threads(),
        "evaluation": {"policy": "greedy (argmax)", "seed": 0, "instances": evaluation},
    }
    paths: list[Path] = []
    if out is not None:
        out = Path(out)
        net_cpu = net.to("cpu")
        paths = list(save_checkpoint(out / name, net_cpu, meta))
        if log is not None:
            png = out / f"{name}.png"
            plot_curve(
                log.path,
                png,
                f"{algo} {cfg.mode} on {engine.library.name} "
                f"{engine.instance or 'pool'} {engine.L}x{engine.W}",
            )
            paths += [log.path, png]
    return {"net": net, "meta": meta, "paths": paths}
