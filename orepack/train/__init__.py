"""Trainers: PPO (Algorithm 1, OP-2s), MWRL (Algorithm 2, OP-1s) and the DQN family.

Each algorithm is one file that reads top to bottom (CleanRL style) with its config
dataclass; they share the engine, the network, GAE, storage and the run log. ``orepack
train`` calls :func:`cli_train`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import OrepackError
from ..ores import parse_bin

__all__ = ["cli_train", "train", "ALGOS"]

ALGOS = ("mwrl", "ppo", "dqn", "ddqn", "dueling", "qlearning")


def train(
    algo: str,
    mode: str,
    library: str,
    instance: str | None = None,
    bin: tuple[int, int] | str | None = None,
    steps: int = 50_000,
    seed: int = 0,
    device: str = "auto",
    out: str | Path | None = None,
    name: str | None = None,
    progress: bool = False,
    ray: str | None = None,
    workers: int = 1,
    **overrides,
) -> dict:
    """Train ``algo`` and (with ``out``) write ``out/name.{safetensors,json,csv,png}``.

    Args:
        algo: one of ``ALGOS`` (``dqn`` is Q-learning with a target network off, see dqn.py).
        mode: ``op1s`` or ``op2s``.
        library, instance, bin: what to train on (no instance: the library's whole pool).
        steps: environment steps.
        seed: seeds everything (the run is deterministic for a seed on one machine).
        device: ``cpu``, ``cuda`` or ``auto``.
        out: output folder; name: checkpoint name (default ``{algo}-{library}-{mode}``).
        ray: run the rollouts in Ray actors: ``local`` (a Ray instance for this call),
            ``auto`` or ``ray://host:port`` (see orepack/train/distributed.py; ppo, mwrl).
        workers: rollout actors under ``ray`` (they share the ``num_envs`` bins).
        overrides: config fields of the algorithm's dataclass (e.g. ``num_envs=8``).

    Returns:
        ``{"net", "meta", "paths"}``.
    """
    from .common import resolve_device

    if algo not in ALGOS:
        raise OrepackError(f"unknown algorithm {algo!r}: use one of {', '.join(ALGOS)}")
    if mode not in ("op1s", "op2s"):
        raise OrepackError(f"mode must be op1s or op2s, not {mode!r}")
    size = parse_bin(bin) if bin is not None else None
    dev = str(resolve_device(device))
    common = dict(
        library=library,
        instance=instance,
        bin=size,
        mode=mode,
        total_steps=int(steps),
        seed=int(seed),
        device=dev,
        **overrides,
    )
    lib_name = Path(library).stem if str(library).endswith(".json") else str(library)
    name = name or f"{algo}-{lib_name}-{mode}"
    if algo == "mwrl":
        from .mwrl import MWRLConfig as Config
        from .mwrl import train_mwrl as run
    elif algo == "ppo":
        from .ppo import PPOConfig as Config
        from .ppo import train_ppo as run
    else:
        from .dqn import DQNConfig as Config
        from .dqn import train_dqn as run

        variant = {
            "dqn": "qlearning",
            "qlearning": "qlearning",
            "ddqn": "double",
            "dueling": "dueling",
        }[algo]
        common["variant"] = variant
    try:
        cfg = Config(**common)
    except TypeError as e:  # an override that is not a config field
        raise OrepackError(f"bad training option: {e}") from None
    try:
        if ray is None:
            return run(cfg, out, name, progress)
        return _train_on_ray(algo, run, cfg, out, name, progress, ray, workers)
    except BaseException:  # an error or Ctrl-C: no half-written log is left beside the old one
        if out is not None:
            from .common import RunLog

            RunLog.discard(out, name)
        raise


def _train_on_ray(algo, run, cfg, out, name, progress, address: str, workers: int) -> dict:
    """``run`` with its collector replaced by Ray rollout actors (closed when it ends)."""
    from ..distributed import ray_session
    from .distributed import RayRollouts

    if algo not in ("ppo", "mwrl"):
        raise OrepackError(f"--ray trains ppo and mwrl (their rollouts are batched), not {algo}")
    made: list[RayRollouts] = []

    def rollouts(cfg, net_cfg, dev):
        made.append(RayRollouts(algo, workers, cfg, net_cfg, dev))
        return made[-1]

    with ray_session(None if address in ("", "local") else address):
        try:
            return run(cfg, out, name, progress, rollouts=rollouts)
        finally:
            for r in made:
                r.close()


def cli_train(args: argparse.Namespace) -> int:
    """``orepack train``: train, write the checkpoint, the CSV log and the curve, print a summary."""
    extra: dict = {"init": args.init} if getattr(args, "init", None) else {}  # --init CHECKPOINT
    if not getattr(args, "eval", True):  # --no-eval
        extra["eval_episodes"] = 0
    if getattr(args, "num_envs", None):
        extra["num_envs"] = args.num_envs
    if getattr(args, "ray", None) is not None:  # --ray [ADDRESS] --workers K
        extra.update(ray=args.ray or "local", workers=args.workers)
    elif getattr(args, "workers", 1) != 1:
        raise OrepackError("--workers is the number of Ray rollout workers: add --ray")
    res = train(
        args.algo,
        args.mode,
        args.library,
        args.instance,
        args.bin,
        args.steps,
        args.seed,
        args.device,
        args.out,
        progress=sys.stderr.isatty(),
        **extra,
    )
    meta = res["meta"]
    print(f"trained {args.algo} ({args.mode}) for {meta['steps']} steps in {meta['wall_time_s']} s")
    for p in res["paths"]:
        print(f"  wrote {p}")
    if meta["evaluation"]["instances"]:
        print(json.dumps(meta["evaluation"]["instances"], indent=1))
    return 0
