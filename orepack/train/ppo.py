"""PPO: the paper's Algorithm 1 (used for OP-2s; runs on OP-1s too), read top to bottom.

Rollouts of ``num_steps`` steps over ``num_envs`` bins of the batched engine; GAE with the
value bootstrapped on truncation; the clipped surrogate objective (epsilon = 0.2), the value
loss and an entropy bonus; ``update_epochs`` epochs of minibatch SGD. The action masks are
stored with the rollout and re-applied in the update (the masked logits are recomputed from
the stored mask, never from a fresh one).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..nn import ActorCritic, NetConfig
from ..rollout import engine_obs
from .buffers import ObsStore
from .common import (
    NO_LOSSES,
    ActorCriticConfig,
    EpisodeStats,
    clipped_step,
    gae,
    learner,
    run_log,
    seed_run,
    training_engine,
)
from .report import finish_run

__all__ = ["PPOConfig", "PPOBatch", "PPORollouts", "train_ppo"]


@dataclass
class PPOConfig(ActorCriticConfig):
    """Hyperparameters of PPO (Algorithm 1); the shared fields (library, mode, steps, seed,
    num_envs, evaluation, net, reward, lr, clip, ...) are in :mod:`.common`."""

    mode: str = "op2s"
    """op2s (the paper's PPO setting) or op1s"""
    num_steps: int = 32
    """rollout length T per env"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    update_epochs: int = 3
    """K epochs over each rollout"""
    num_minibatches: int = 4
    """minibatches per epoch"""


@dataclass
class PPOBatch:
    """One rollout of T steps of B envs, as the learner receives it (from a worker, too)."""

    obs: ObsStore
    """the T*B states (slot t*B + b) with their action masks"""
    actions: torch.Tensor  # (T, B) long
    logps: torch.Tensor  # (T, B) log pi_old(a|s)
    rewards: torch.Tensor  # (T, B)
    values: torch.Tensor  # (T, B) V(s_t)
    terms: torch.Tensor  # (T, B) bool
    truncs: torch.Tensor  # (T, B) bool
    trunc_values: torch.Tensor  # (T, B) V(final state) of truncated episodes, else 0
    last_value: torch.Tensor  # (B,) V of the state after the rollout
    steps: int
    """env steps taken (envs not done before the step)"""
    stats: EpisodeStats
    """the episodes that ended during the rollout"""


class PPORollouts:
    """The rollout phase: ``len(envs)`` bins of the batched engine, T steps with pi_theta.

    The learner's loop calls :meth:`collect` each iteration; ``orepack train --ray`` runs the
    same class inside rollout workers (orepack/train/distributed.py), each on its share of
    the envs (env ``i`` keeps its seed ``training_stream_seeds(seed, num_envs)[i]``).
    """

    def __init__(self, cfg: PPOConfig, net_cfg: NetConfig, dev: torch.device, envs=None):
        self.use_nfm = net_cfg.use_nfm
        self.engine = training_engine(cfg, dev, envs)
        self.obs = engine_obs(self.engine, self.use_nfm)
        self.T, self.B, self.dev = cfg.num_steps, self.engine.B, dev
        self.store = ObsStore(self.T * self.B, self.obs, dev)  # holds the masks too

    @torch.no_grad()
    def collect(self, net: torch.nn.Module, gen: torch.Generator) -> PPOBatch:
        """Play T steps of every env with ``net``, sampling actions from ``gen``."""
        T, B, dev, engine = self.T, self.B, self.dev, self.engine
        actions = torch.zeros(T, B, dtype=torch.long, device=dev)
        logps = torch.zeros(T, B, device=dev)
        rewards = torch.zeros(T, B, device=dev)
        values = torch.zeros(T, B, device=dev)
        terms = torch.zeros(T, B, dtype=torch.bool, device=dev)
        truncs = torch.zeros(T, B, dtype=torch.bool, device=dev)
        trunc_values = torch.zeros(T, B, device=dev)
        stats, steps = EpisodeStats(window=1 << 30), 0
        for t in range(T):
            self.store.put(torch.arange(t * B, (t + 1) * B, device=dev), self.obs)
            o = net(self.obs)
            a = torch.multinomial(torch.softmax(o.logits, -1).cpu(), 1, generator=gen)[:, 0].to(dev)
            logps[t] = torch.log_softmax(o.logits, -1).gather(1, a[:, None])[:, 0]
            values[t] = o.value
            actions[t] = a
            active = ~engine.done
            res = engine.step(a)
            rewards[t], terms[t], truncs[t] = res.reward, res.terminated, res.truncated
            if bool(res.truncated.any()):
                # bootstrap: the value of the state the truncated episode stopped in
                trunc_values[t] = net(engine_obs(engine, self.use_nfm)).value
            stats.add(active, res)
            steps += int(active.sum())
            engine.reset_done()
            self.obs = engine_obs(engine, self.use_nfm)
        last_value = net(self.obs).value
        return PPOBatch(
            self.store,
            actions,
            logps,
            rewards,
            values,
            terms,
            truncs,
            trunc_values,
            last_value,
            steps,
            stats,
        )


def train_ppo(
    cfg: PPOConfig, out=None, name: str = "ppo", progress: bool = True, rollouts=None
) -> dict:
    """Train with PPO; write ``out/name.{safetensors,json,csv,png}`` when ``out`` is given.

    Args:
        rollouts: ``(cfg, net_cfg, device) -> collector`` with the interface of
            :class:`PPORollouts` (default: that class, in this process).

    Returns:
        ``{"net", "meta", "paths"}``.
    """
    # ---------------------------------------------------------------- seeding and setup
    dev, gen, net_cfg = seed_run(cfg)
    collector = (rollouts or PPORollouts)(cfg, net_cfg, dev)
    engine = collector.engine
    net, opt = learner(ActorCritic(net_cfg), cfg, dev)

    periodic, stats, log = run_log(cfg, engine, out, name, progress)
    batch = cfg.num_steps * cfg.num_envs
    mb = batch // cfg.num_minibatches
    step, it = 0, 0
    losses = NO_LOSSES
    while step < cfg.total_steps:
        it += 1
        frac = min(step / cfg.total_steps, 1.0)
        for g in opt.param_groups:
            g["lr"] = cfg.lr * (1.0 - 0.9 * frac)

        # ------------------------------------------------------------ rollout (masks stored)
        r = collector.collect(net, gen)
        stats.merge(r.stats)
        # the last rollout keeps only its first n samples (slot t*B + b): stop at total_steps
        n = min(batch, cfg.total_steps - step)
        step += min(r.steps, n)

        # ------------------------------------------------------------ bootstrap and GAE
        next_values = torch.cat([r.values[1:], r.last_value[None]], dim=0)
        next_values = torch.where(r.truncs, r.trunc_values, next_values)
        adv, ret = gae(
            r.rewards, r.values, next_values, r.terms, r.truncs, cfg.gamma, cfg.gae_lambda
        )

        # ------------------------------------------------------------ flatten (slot t*B + b)
        b_actions, b_logps = r.actions.reshape(-1)[:n], r.logps.reshape(-1)[:n]
        b_adv, b_ret = adv.reshape(-1)[:n], ret.reshape(-1)[:n]

        # ------------------------------------------------------------ K epochs of minibatch SGD
        for _ in range(cfg.update_epochs):
            perm = torch.randperm(n, generator=gen).to(dev)
            for idx in torch.tensor_split(perm, max(1, round(n / mb))):
                ob = r.obs.get(idx)
                o = net(ob, ob["action_mask"])  # the stored mask, re-applied
                new_logp = torch.log_softmax(o.logits, -1).gather(1, b_actions[idx][:, None])[:, 0]
                losses = clipped_step(
                    cfg,
                    net,
                    opt,
                    o,
                    ob["action_mask"],
                    new_logp,
                    b_logps[idx],
                    b_adv[idx],
                    b_ret[idx],
                )

        # ------------------------------------------------------------ log
        if log is not None:
            log.iteration(step, float(r.rewards.mean()), stats, periodic(step, net), losses)

    return finish_run("ppo", cfg, net, net_cfg, engine, step, log, out, name)
