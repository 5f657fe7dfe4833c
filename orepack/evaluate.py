"""``evaluate``: run a policy over seeded episodes and summarise (the ``orepack evaluate``
contract of DESIGN.md)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .env import OrePackEnv
from .policies import Policy, make_policy

__all__ = ["evaluate", "run_episode", "format_report"]


def run_episode(
    env: OrePackEnv, policy: Policy, seed: int, sequence: list[str] | None = None
) -> dict:
    """Play one episode; returns pd, placed, misfits, dangerous, steps and decision times."""
    options = {"sequence": sequence} if sequence is not None else None
    obs, info = env.reset(seed=seed, options=options)
    policy.reset(seed)
    if sequence is not None and hasattr(policy, "set_sequence"):
        policy.set_sequence(sequence)  # the sequence baselines plan the known sequence
    times: list[float] = []
    done = False
    while not done:
        t = time.perf_counter()
        d = policy.decide(obs, info)
        times.append((time.perf_counter() - t) * 1e3)
        obs, _, term, trunc, info = env.step(d.action)
        done = term or trunc
    return {
        "pd": info["pd"],
        "placed": info["placed"],
        "misfits": info["misfits"],
        "dangerous": info["dangerous"],
        "steps": info["steps"],
        "decision_ms": times,
    }


def evaluate(
    policy: str | Policy,
    library: str = "library1",
    instance: str | None = None,
    bin: str | tuple[int, int] | None = None,
    mode: str = "op1s",
    episodes: int = 100,
    seed: int = 0,
    notice: Callable[[str], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Mean packing density and friends of ``policy`` over ``episodes`` seeded episodes.

    Episode ``i`` uses seed ``seed + i`` for the ore stream and the policy, so every policy
    sees the same sequences for the same ``seed``.

    Returns:
        The contract's JSON object: ``policy, library, instance, bin, mode, episodes, seed,
        pd_mean, pd_std, pd, placed_mean, misfits_mean, dangerous_rate, decision_ms_median,
        decision_ms_p95``.

    Raises:
        OrepackError: unknown policy, library, instance, or a bad bin.
    """
    env = OrePackEnv(library=library, instance=instance, bin=bin, mode=mode)
    pol = (
        policy
        if not isinstance(policy, str)
        else make_policy(
            policy,
            library=env.engine.library,
            mode=mode,
            bin=env.bin_size,
            notice=notice,
            instance=env.engine.instance,
        )
    )
    runs = []
    for i in range(episodes):
        runs.append(run_episode(env, pol, seed + i))
        if progress:
            progress(i + 1, episodes)
    pds = np.array([r["pd"] for r in runs])
    times = np.concatenate([r["decision_ms"] for r in runs]) if runs else np.zeros(1)
    steps = sum(r["steps"] for r in runs)
    return {
        "policy": policy if isinstance(policy, str) else getattr(pol, "name", "policy"),
        "library": env.engine.library.name,
        "instance": env.engine.instance,
        "bin": list(env.bin_size),
        "mode": mode,
        "episodes": episodes,
        "seed": seed,
        "pd_mean": float(pds.mean()),
        "pd_std": float(pds.std(ddof=1)) if len(pds) > 1 else 0.0,
        "pd": [round(float(p), 6) for p in pds],
        "placed_mean": float(np.mean([r["placed"] for r in runs])),
        "misfits_mean": float(np.mean([r["misfits"] for r in runs])),
        "dangerous_rate": float(sum(r["dangerous"] for r in runs) / max(1, steps)),
        "decision_ms_median": float(np.median(times)),
        "decision_ms_p95": float(np.percentile(times, 95)),
    }


def format_report(res: dict) -> str:
    """A short human-readable summary of an ``evaluate`` result."""
    n = res["episodes"]
    ci = 1.96 * res["pd_std"] / np.sqrt(n) if n > 1 else 0.0
    return (
        f"{res['policy']} on {res['library']}/{res['instance'] or '-'} "
        f"bin {res['bin'][0]}x{res['bin'][1]} {res['mode']}, {n} episodes (seed {res['seed']})\n"
        f"  PD {res['pd_mean']:.4f} ± {res['pd_std']:.4f} (95% CI ± {ci:.4f})\n"
        f"  placed {res['placed_mean']:.1f}, misfits {res['misfits_mean']:.1f}, "
        f"dangerous rate {res['dangerous_rate']:.4f}\n"
        f"  decision {res['decision_ms_median']:.2f} ms median, {res['decision_ms_p95']:.2f} ms p95"
    )
