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

from ..nn import ActorCritic, masked_entropy
from ..rollout import engine_obs
from .buffers import ObsStore
from .common import (
    ActorCriticConfig,
    EpisodeStats,
    PeriodicEval,
    RunLog,
    init_from,
    setup,
)
from .report import finish_run

__all__ = ["MWRLConfig", "train_mwrl"]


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


def train_mwrl(cfg: MWRLConfig, out=None, name: str = "mwrl", progress: bool = True) -> dict:
    """Train with MWRL; write ``out/name.{safetensors,json,csv,png}`` when ``out`` is given.

    Returns:
        ``{"net", "meta", "paths"}``: the trained network and its checkpoint metadata.
    """
    # ---------------------------------------------------------------- seeding and setup
    dev, gen, net_cfg, engine = setup(cfg)
    net = ActorCritic(net_cfg)
    init_from(net, cfg.init)
    net = net.to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)
    obs = engine_obs(engine, net_cfg.use_nfm)

    # ---------------------------------------------------------------- the experience pool
    pool = ObsStore(cfg.pool_size, obs, dev)
    p_action = torch.zeros(cfg.pool_size, dtype=torch.long, device=dev)
    p_logp = torch.zeros(cfg.pool_size, device=dev)
    p_reward = torch.zeros(cfg.pool_size, device=dev)
    write, filled = 0, 0

    periodic = PeriodicEval.of_run(cfg, engine)
    stats = EpisodeStats()
    log = RunLog(out, name, cfg.total_steps, progress) if out is not None else None
    step, it = 0, 0
    losses = {"policy_loss": float("nan"), "value_loss": float("nan"), "entropy": float("nan")}
    while step < cfg.total_steps:
        it += 1
        # ------------------------------------------------------------ collect with pi_theta
        rewards = []
        for _ in range(cfg.collect_steps):
            with torch.no_grad():
                logits = net(obs, value=False).logits
                probs = torch.softmax(logits, -1)
                a = torch.multinomial(probs.cpu(), 1, generator=gen)[:, 0].to(dev)
                logp = torch.log_softmax(logits, -1).gather(1, a[:, None])[:, 0]
            active = ~engine.done
            res = engine.step(a)
            rows = active.nonzero()[:, 0]
            idx = (write + torch.arange(len(rows), device=dev)) % cfg.pool_size
            pool.put(idx, obs, rows)
            p_action[idx], p_logp[idx], p_reward[idx] = a[rows], logp[rows], res.reward[rows]
            write = (write + len(rows)) % cfg.pool_size
            filled = min(filled + len(rows), cfg.pool_size)
            stats.add(active, res)
            rewards.append(res.reward[rows].mean().item())
            step += len(rows)
            engine.reset_done()
            obs = engine_obs(engine, net_cfg.use_nfm)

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
                r = p_reward[b]
                adv = r - out_.value.detach()  # Eq. 16: one-step advantage
                if cfg.norm_adv:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                ratio = (new_logp - p_logp[b]).exp()
                pg = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv).mean()
                v_loss = 0.5 * ((out_.value - r) ** 2).mean()  # Eq. 15: V fitted to r
                ent = masked_entropy(out_.logits, ob["action_mask"]).mean()
                loss = pg + cfg.vf_coef * v_loss - cfg.ent_coef * ent
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
                opt.step()
                losses = {
                    "policy_loss": pg.item(),
                    "value_loss": v_loss.item(),
                    "entropy": ent.item(),
                }

        # ------------------------------------------------------------ log
        if log is not None and (it % 2 == 0 or step >= cfg.total_steps):
            log.log(
                step,
                mean_reward=float(np.mean(rewards)),
                mean_pd=stats.mean_pd,
                dangerous_rate=stats.take_dangerous_rate(),
                episodes=stats.episodes,
                eval_pd=periodic(step, net),
                **losses,
            )

    return finish_run("mwrl", cfg, net, net_cfg, engine, step, log, out, name)
