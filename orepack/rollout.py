"""The one rollout loop and the one greedy actor.

Everything that plays seeded episodes goes through :func:`rollout`: ``orepack evaluate``
(one env at a time, to time each decision), the trainers' end-of-run and periodic greedy
evaluations (:func:`greedy_eval`), and the experiments (all episodes of a cell at once).

An *actor* is ``engine -> (B,) actions`` over a batched :class:`~orepack.vector.PackEngine`
(actions of envs already done are ignored). Two kinds exist:

* :func:`greedy_actor` -- a network: the masked argmax of an actor-critic's logits, or the
  unmasked argmax of a Q-network (the paper's DQN baselines choose among all 4W actions);
  :meth:`orepack.policies.learned.LearnedPolicy.decide` takes its action by the same rule
  (:func:`greedy_choice`);
* :func:`policy_actor` -- one :class:`~orepack.policies.Policy` object per env, asked through
  the observation contract (:mod:`orepack.types`).

Episode ``i`` of a run uses seed ``seed + i`` for its ore stream, so every method sees the
same sequences for the same seed, whatever the batch size.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from .types import engine_info, engine_observation
from .vector import PackEngine, StepResult

__all__ = [
    "Actor",
    "engine_obs",
    "greedy_choice",
    "greedy_actor",
    "policy_actor",
    "rollout",
    "play",
    "greedy_eval",
]

Actor = Callable[[PackEngine], torch.Tensor]


def engine_obs(
    engine: PackEngine, use_nfm: bool = True, next_ore: bool | None = None
) -> dict[str, torch.Tensor]:
    """The network's input from the engine: ``bin, nfm, action_mask`` (+ ``next_nfm`` in OP-2s
    unless ``next_ore`` is False, + ``ore (B, 4, s, s)``, the raw rotations, for the
    ``use_nfm=False`` ablation)."""
    o = dict(engine.observe())
    if next_ore is False:
        o.pop("next_nfm", None)
    if not use_nfm:
        o["ore"] = engine.bank.kernels[engine.cur.clamp(min=0)]
    return o


def greedy_choice(
    net: torch.nn.Module, x: dict[str, torch.Tensor], q: bool, value: bool = False
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """One forward pass and the greedy rule: ``(actions (B,), scores (B, 4W), value or None)``.

    Actor-critic: the argmax of the logits over the mask (``x["action_mask"]``), the scores
    are the masked logits (``-inf`` where masked). Q-network: the argmax of Q over all 4W
    actions (no mask), the scores are the Q values.
    """
    if q:
        scores = net(x)
        return scores.argmax(dim=1), scores, None
    mask = x["action_mask"].bool()
    out = net(x, mask, value=value)
    scores = torch.where(mask, out.logits, torch.full_like(out.logits, -torch.inf))
    return scores.argmax(dim=1), scores, out.value


def greedy_actor(net: torch.nn.Module, q: bool = False) -> Actor:
    """The greedy actor of a network (its ``cfg`` says whether it reads the NFM and the next
    ore); ``q``: a Q-network."""
    cfg = net.cfg

    def act(engine: PackEngine) -> torch.Tensor:
        x = engine_obs(engine, use_nfm=cfg.use_nfm, next_ore=cfg.next_ore)
        with torch.inference_mode():
            return greedy_choice(net, x, q)[0]

    return act


def policy_actor(policies: Sequence[Any], times: list[float] | None = None) -> Actor:
    """Batched actions from one Policy object per env (``policies[i]`` plays env ``i``).

    Args:
        times: when given, the milliseconds of each ``decide`` call are appended to it.
    """

    def act(engine: PackEngine) -> torch.Tensor:
        tensors = engine.observe()
        a = torch.zeros(engine.B, dtype=torch.long)
        for i in (~engine.done).nonzero()[:, 0].tolist():
            obs = engine_observation(engine, i, tensors)
            info = engine_info(engine, i, obs["action_mask"])
            t = time.perf_counter()
            a[i] = int(policies[i].decide(obs, info).action)
            if times is not None:
                times.append((time.perf_counter() - t) * 1e3)
        return a

    return act


def rollout(
    act: Actor,
    engine: PackEngine,
    seeds: Sequence[int],
    on_step: Callable[[PackEngine, StepResult], None] | None = None,
) -> dict[str, list]:
    """Play one episode per env of ``engine`` (env ``i`` seeded ``seeds[i]``) to its end.

    Args:
        on_step: called after every step with the engine and the step's result.

    Returns:
        Lists per episode: ``pd`` (final, rounded to 6 places), ``placed``, ``misfits``,
        ``dangerous``, ``steps``, and ``pd_exact`` (the final float32 densities unrounded).
    """
    if len(seeds) != engine.B:
        raise ValueError(f"{len(seeds)} seeds for {engine.B} envs")
    engine.reset(list(seeds))
    final = engine.pd().clone()
    with torch.no_grad():
        while not bool(engine.done.all()):
            res = engine.step(act(engine))
            if on_step is not None:
                on_step(engine, res)
            final = torch.where(res.terminated | res.truncated, res.final_pd, final)
    return {
        "pd": [round(float(p), 6) for p in final],
        "placed": engine.placed.tolist(),
        "misfits": engine.misfits.tolist(),
        "dangerous": engine.dangerous.tolist(),
        "steps": engine.steps.tolist(),
        "pd_exact": final.cpu().tolist(),
    }


def play(
    act: Actor,
    library: str,
    instance: str | None,
    mode: str,
    episodes: int,
    seed: int,
    bin: tuple[int, int] | None = None,
    device: torch.device | str = "cpu",
) -> dict[str, list]:
    """:func:`rollout` of ``episodes`` episodes at once (seeds ``seed .. seed+episodes-1``)."""
    eng = PackEngine(library, instance, bin, mode, num_envs=episodes, device=device)
    return rollout(act, eng, [seed + i for i in range(episodes)])


def greedy_eval(
    act: Actor,
    library: str,
    instances: Sequence[str | None],
    mode: str,
    bin: tuple[int, int] | None = None,
    episodes: int = 20,
    seed: int = 0,
    device: torch.device | str = "cpu",
) -> dict[str, dict[str, float]]:
    """The trainers' summary: ``episodes`` seeded episodes per instance, all at once.

    Returns:
        ``{instance: {"pd_mean", "pd_std", "dangerous_rate", "episodes"}}`` (4 places).
    """
    out: dict[str, dict[str, float]] = {}
    for inst in instances:
        run = play(act, library, inst, mode, episodes, seed, bin, device)
        final = torch.tensor(run["pd_exact"], dtype=torch.float32)
        steps = int(np.sum(run["steps"]))
        out[inst or "pool"] = {
            "pd_mean": round(float(final.mean()), 4),
            "pd_std": round(float(final.std()), 4) if episodes > 1 else 0.0,
            "dangerous_rate": round(int(np.sum(run["dangerous"])) / max(steps, 1), 4),
            "episodes": episodes,
        }
    return out
