"""``evaluate``: run a policy over seeded episodes and summarise (the ``orepack evaluate``
contract of docs/architecture.md)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .policies import Policy, make_policy
from .rollout import policy_actor, rollout
from .vector import PackEngine

__all__ = ["evaluate", "episode_runs", "summarize_runs", "format_report"]


def episode_runs(
    policy: str | Policy,
    library: str = "library1",
    instance: str | None = None,
    bin: str | tuple[int, int] | None = None,
    mode: str = "op1s",
    seeds: Sequence[int] = range(100),
    notice: Callable[[str], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
    search: int = 0,
    search_options: dict | None = None,
) -> tuple[list[dict], PackEngine, Policy, list[float]]:
    """Play one episode per seed (the ore stream and the policy both seeded with it), one
    after the other on one env (:func:`orepack.rollout.rollout` with a batch of one), so each
    decision is timed alone.

    Returns:
        ``(runs, engine, policy, decision_ms)``: per seed in order, the rollout's ``pd,
        placed, misfits, dangerous, steps, pd_exact``; the engine and policy they were
        played with; every decision's time in ms.

    Raises:
        OrepackError: unknown policy, library, instance, or a bad bin.
    """
    eng = PackEngine(library, instance, bin, mode, num_envs=1)
    pol = (
        policy
        if not isinstance(policy, str)
        else make_policy(
            policy,
            library=eng.library,
            mode=mode,
            bin=(eng.L, eng.W),
            notice=notice,
            instance=eng.instance,
            search=search,
            search_options=search_options,
        )
    )
    runs = []
    ms: list[float] = []
    act = policy_actor([pol], ms)
    for i, s in enumerate(seeds):
        pol.reset(s)
        r = rollout(act, eng, [s])
        runs.append({k: v[0] for k, v in r.items()})
        if progress:
            progress(i + 1, len(seeds))
    return runs, eng, pol, ms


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
    search: int = 0,
    search_options: dict | None = None,
) -> dict:
    """Mean packing density and friends of ``policy`` over ``episodes`` seeded episodes.

    Episode ``i`` uses seed ``seed + i`` for the ore stream and the policy, so every policy
    sees the same sequences for the same ``seed`` (played as :func:`episode_runs` says).

    Returns:
        The contract's JSON object: ``policy, library, instance, bin, mode, episodes, seed,
        pd_mean, pd_std, pd, placed_mean, misfits_mean, dangerous_rate, decision_ms_median,
        decision_ms_p95``.

    Raises:
        OrepackError: unknown policy, library, instance, or a bad bin.
    """
    seeds = range(seed, seed + episodes)
    runs, eng, pol, ms = episode_runs(
        policy, library, instance, bin, mode, seeds, notice, progress, search, search_options
    )
    return summarize_runs(runs, ms, policy, pol, eng, mode, seed)


def summarize_runs(
    runs: list[dict],
    ms: list[float],
    policy: str | Policy,
    pol: Policy,
    eng: PackEngine,
    mode: str,
    seed: int,
) -> dict:
    """:func:`evaluate`'s JSON object from the per-episode ``runs`` (in seed order) and the
    decision times ``ms``."""
    pds = np.array([r["pd_exact"] for r in runs])
    times = np.asarray(ms) if ms else np.zeros(1)
    steps = sum(r["steps"] for r in runs)
    return {
        "policy": policy if isinstance(policy, str) else getattr(pol, "name", "policy"),
        "library": eng.library.name,
        "instance": eng.instance,
        "bin": [eng.L, eng.W],
        "mode": mode,
        "episodes": len(runs),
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
