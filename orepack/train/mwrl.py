"""MWRL: the paper's Algorithm 2 for OP-1s, read top to bottom.

In OP-1s the agent does not know the next ore, so the paper treats each decision as a
one-step problem: the advantage of an action is its reward against the critic's estimate of
the state's expected reward, ``A = r - V(s)`` (Eq. 16), and V is fitted to r (Eq. 15).
Transitions go into an experience pool; updates draw random minibatches from it and apply the
clipped objective against the log-probability of the policy that acted (the behaviour policy;
the pool holds transitions of several past policies, the clip bounds the importance ratio).

Readings where the paper is silent (see docs/learning.md): the pool is a FIFO ring buffer;
advantages are normalised per minibatch; an entropy bonus keeps the policy exploring; V(s)
is the bi-LSTM critic's value, trained with a squared error against r.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..nn import ActorCritic, NetConfig
from ..rollout import engine_obs
from .buffers import ObsStore
from .common import (
    NO_LOSSES,
    ActorCriticConfig,
    EpisodeStats,
    clipped_step,
    learner,
    run_log,
    seed_run,
    training_engine,
)
from .report import finish_run

__all__ = ["MWRLConfig", "MWRLBatch", "MWRLCollector", "train_mwrl"]


@dataclass
class MWRLConfig(ActorCriticConfig):
    """Hyperparameters of MWRL (Algorithm 2); the shared fields (library, mode, steps, seed,
    num_envs, evaluation, net, reward, lr, clip, ...) are in :mod:`.common`."""

    collect_steps: int = 16
    """engine steps per iteration (num_envs * collect_steps transitions enter the pool)"""
    pool_size: int = 8192
    """experience pool capacity (FIFO)"""
    batch_size: int = 256
    """minibatch size drawn at random from the pool"""
    updates_per_iter: int = 4
    """gradient steps per iteration"""


@dataclass
class MWRLBatch:
    """The transitions of ``collect_steps`` engine steps, bound for the experience pool."""

    obs: dict[str, torch.Tensor]  # (N, ...) the states that acted, step by step (pool dtypes)
    actions: torch.Tensor  # (N,) long
    logps: torch.Tensor  # (N,) log-probability under the behaviour policy
    rewards: torch.Tensor  # (N,)
    step_rewards: list[float]
    """mean reward of each engine step (the log's mean_reward)"""
    stats: EpisodeStats
    """the episodes that ended meanwhile"""

    @property
    def steps(self) -> int:
        return len(self.actions)


class MWRLCollector:
    """Acting with pi_theta: ``len(envs)`` bins of the batched engine, ``collect_steps`` steps.

    The learner's loop calls :meth:`collect` each iteration; ``orepack train --ray`` runs the
    same class inside rollout workers that fill the learner's pool (see
    orepack/train/distributed.py; env ``i`` keeps its seed ``training_stream_seeds(seed, num_envs)[i]``).
    """

    def __init__(self, cfg: MWRLConfig, net_cfg: NetConfig, dev: torch.device, envs=None):
        self.use_nfm, self.steps_per_iter, self.dev = net_cfg.use_nfm, cfg.collect_steps, dev
        self.engine = training_engine(cfg, dev, envs)
        self.obs = engine_obs(self.engine, self.use_nfm)

    @torch.no_grad()
    def collect(self, net: torch.nn.Module, gen: torch.Generator) -> MWRLBatch:
        """Play ``collect_steps`` steps with ``net``, sampling actions from ``gen``."""
        engine, dev = self.engine, self.dev
        obs_rows: dict[str, list[torch.Tensor]] = {k: [] for k in self.obs}
        acts, logps, rews, step_rewards = [], [], [], []
        stats = EpisodeStats(window=1 << 30)
        for _ in range(self.steps_per_iter):
            logits = net(self.obs, value=False).logits
            probs = torch.softmax(logits, -1)
            a = torch.multinomial(probs.cpu(), 1, generator=gen)[:, 0].to(dev)
            logp = torch.log_softmax(logits, -1).gather(1, a[:, None])[:, 0]
            active = ~engine.done
            res = engine.step(a)
            rows = active.nonzero()[:, 0]
            for k, v in self.obs.items():
                obs_rows[k].append(v[rows].to(ObsStore.DTYPES[k]))
            acts.append(a[rows])
            logps.append(logp[rows])
            rews.append(res.reward[rows])
            stats.add(active, res)
            step_rewards.append(res.reward[rows].mean().item())
            engine.reset_done()
            self.obs = engine_obs(engine, self.use_nfm)
        return MWRLBatch(
            {k: torch.cat(v) for k, v in obs_rows.items()},
            torch.cat(acts),
            torch.cat(logps),
            torch.cat(rews),
            step_rewards,
            stats,
        )


def train_mwrl(
    cfg: MWRLConfig, out=None, name: str = "mwrl", progress: bool = True, rollouts=None
) -> dict:
    """Train with MWRL; write ``out/name.{safetensors,json,csv,png}`` when ``out`` is given.

    Args:
        rollouts: ``(cfg, net_cfg, device) -> collector`` with the interface of
            :class:`MWRLCollector` (default: that class, in this process).

    Returns:
        ``{"net", "meta", "paths"}``: the trained network and its checkpoint metadata.
    """
    # ---------------------------------------------------------------- seeding and setup
    dev, gen, net_cfg = seed_run(cfg)
    collector = (rollouts or MWRLCollector)(cfg, net_cfg, dev)
    engine = collector.engine
    net, opt = learner(ActorCritic(net_cfg), cfg, dev)

    # ---------------------------------------------------------------- the experience pool
    pool = ObsStore(cfg.pool_size, collector.obs, dev)
    p_action = torch.zeros(cfg.pool_size, dtype=torch.long, device=dev)
    p_logp = torch.zeros(cfg.pool_size, device=dev)
    p_reward = torch.zeros(cfg.pool_size, device=dev)
    write, filled = 0, 0

    periodic, stats, log = run_log(cfg, engine, out, name, progress)
    step, it = 0, 0
    losses = NO_LOSSES
    while step < cfg.total_steps:
        it += 1
        # ------------------------------------------------------------ collect with pi_theta
        r = collector.collect(net, gen)
        take = min(r.steps, cfg.total_steps - step)  # the last batch is trimmed: stop there
        for s in range(0, take, cfg.pool_size):  # into the FIFO pool, oldest first
            n = min(cfg.pool_size, take - s)
            idx = (write + torch.arange(n, device=dev)) % cfg.pool_size
            pool.put(idx, {k: v[s : s + n].to(dev) for k, v in r.obs.items()})
            p_action[idx] = r.actions[s : s + n].to(dev)
            p_logp[idx], p_reward[idx] = r.logps[s : s + n].to(dev), r.rewards[s : s + n].to(dev)
            write, filled = (write + n) % cfg.pool_size, min(filled + n, cfg.pool_size)
        stats.merge(r.stats)
        rewards = r.step_rewards
        step += take

        # ------------------------------------------------------------ learn from the pool
        frac = min(step / cfg.total_steps, 1.0)
        for g in opt.param_groups:
            g["lr"] = cfg.lr * (1.0 - 0.9 * frac)
        if filled >= cfg.batch_size:
            for _ in range(cfg.updates_per_iter):
                b = torch.randint(filled, (cfg.batch_size,), generator=gen).to(dev)
                ob = pool.get(b)
                out_ = net(ob, ob["action_mask"])  # the stored mask, re-applied
                logp_all = torch.log_softmax(out_.logits, -1)
                new_logp = logp_all.gather(1, p_action[b][:, None])[:, 0]
                rew = p_reward[b]
                adv = rew - out_.value.detach()  # Eq. 16: one-step advantage
                # Eq. 14 with pi_behaviour's log-probabilities; Eq. 15: V fitted to r
                losses = clipped_step(
                    cfg, net, opt, out_, ob["action_mask"], new_logp, p_logp[b], adv, rew
                )

        # ------------------------------------------------------------ log
        if log is not None and (it % 2 == 0 or step >= cfg.total_steps):
            log.iteration(step, float(np.mean(rewards)), stats, periodic(step, net), losses)

    return finish_run("mwrl", cfg, net, net_cfg, engine, step, log, out, name)
