"""The DQN family, the paper's comparison learners, on the same encoder, read top to bottom.

* ``qlearning``: deep Q-learning with no target network (the TD target uses the online net);
* ``double``: Double DQN (a target network, synced every ``target_update`` gradient steps;
  the online net picks the next action, the target net values it);
* ``dueling``: the dueling head ``Q = V + A - mean(A)`` with a target network and the plain
  max target (the paper does not say whether its dueling learner was also double).

Like the paper, these learners get **no action mask**: they choose among all 4W actions
(epsilon-greedy in training, argmax in evaluation), and a forbidden action places nothing,
costs ``dangerous_penalty`` and leaves the same ore to place, so their dangerous actions can
be counted. (Their column features still include whether the column has a landing row: the
encoder is the same; nothing prevents them from choosing such a column.)
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import torch

from ..nn import NetConfig, QNetwork
from ..reward import RewardConfig
from ..rollout import engine_obs
from .buffers import ObsStore
from .common import (
    NO_LOSSES,
    TrainConfig,
    learner,
    run_log,
    setup,
)
from .report import finish_run

__all__ = ["DQNConfig", "train_dqn", "VARIANTS"]

VARIANTS = ("qlearning", "double", "dueling")


@dataclass
class DQNConfig(TrainConfig):
    """Hyperparameters of the DQN family; the shared fields (library, mode, steps, seed,
    num_envs, evaluation, net, reward, ...) are in :class:`.common.TrainConfig`."""

    variant: str = "double"
    """qlearning (no target network), double, or dueling"""
    total_steps: int = 50_000
    """environment steps in all"""
    buffer_size: int = 10_000
    """replay buffer capacity (transitions)"""
    batch_size: int = 128
    """replay minibatch"""
    learning_starts: int = 1_000
    """transitions collected before the first update"""
    train_every: int = 2
    """engine steps (of num_envs transitions each) between gradient steps"""
    lr: float = 5e-4
    """Adam learning rate"""
    gamma: float = 0.99
    """discount"""
    target_update: int = 250
    """gradient steps between target-network syncs (double, dueling)"""
    eps_start: float = 1.0
    """initial exploration rate"""
    eps_end: float = 0.05
    """final exploration rate"""
    eps_fraction: float = 0.5
    """share of training over which epsilon decays linearly"""
    max_grad_norm: float = 10.0
    """gradient clipping"""
    eval_episodes: int = 20
    """greedy (unmasked) evaluation episodes per instance at the end"""
    net: NetConfig = field(default_factory=NetConfig)
    """encoder config (next_ore is set from mode at runtime)"""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Eq. 7 weights (dangerous_penalty is what an unmasked learner pays)"""


def train_dqn(cfg: DQNConfig, out=None, name: str = "dqn", progress: bool = True) -> dict:
    """Train a DQN-family learner; write ``out/name.*`` when ``out`` is given.

    Returns:
        ``{"net", "meta", "paths"}``.
    """
    if cfg.variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, not {cfg.variant!r}")
    # ---------------------------------------------------------------- seeding and setup
    dev, gen, net_cfg, engine = setup(cfg)
    q, opt = learner(QNetwork(net_cfg, dueling=cfg.variant == "dueling"), cfg, dev)
    target = copy.deepcopy(q) if cfg.variant != "qlearning" else q
    obs = engine_obs(engine, net_cfg.use_nfm)
    A = 4 * engine.W

    # ---------------------------------------------------------------- replay buffer
    s_store = ObsStore(cfg.buffer_size, obs, dev)
    s2_store = ObsStore(cfg.buffer_size, obs, dev)
    r_action = torch.zeros(cfg.buffer_size, dtype=torch.long, device=dev)
    r_reward = torch.zeros(cfg.buffer_size, device=dev)
    r_term = torch.zeros(cfg.buffer_size, device=dev)
    write, filled = 0, 0

    periodic, stats, log = run_log(cfg, engine, out, name, progress, q=True)
    step, it, grad_steps = 0, 0, 0
    rewards: list[float] = []
    losses = NO_LOSSES
    while step < cfg.total_steps:
        it += 1
        # ------------------------------------------------------------ act epsilon-greedily, unmasked
        eps = cfg.eps_start + (cfg.eps_end - cfg.eps_start) * min(
            1.0, step / (cfg.eps_fraction * cfg.total_steps)
        )
        with torch.no_grad():
            greedy = q(obs).argmax(-1)
        explore = torch.rand(engine.B, generator=gen).to(dev) < eps
        rand_a = torch.randint(A, (engine.B,), generator=gen).to(dev)
        a = torch.where(explore, rand_a, greedy)
        active = ~engine.done
        res = engine.step(a)
        next_obs = engine_obs(engine, net_cfg.use_nfm)  # the final state for episodes that ended
        rows = active.nonzero()[:, 0][: cfg.total_steps - step]  # stop at total_steps
        idx = (write + torch.arange(len(rows), device=dev)) % cfg.buffer_size
        s_store.put(idx, obs, rows)
        s2_store.put(idx, next_obs, rows)
        r_action[idx], r_reward[idx] = a[rows], res.reward[rows]
        r_term[idx] = res.terminated[rows].float()  # truncation bootstraps: not terminal
        write = (write + len(rows)) % cfg.buffer_size
        filled = min(filled + len(rows), cfg.buffer_size)
        stats.add(active, res)
        rewards.append(res.reward[rows].mean().item())
        step += len(rows)
        if engine.reset_done():
            next_obs = engine_obs(engine, net_cfg.use_nfm)
        obs = next_obs

        # ------------------------------------------------------------ TD update from the replay
        if filled >= cfg.learning_starts and it % cfg.train_every == 0:
            b = torch.randint(filled, (cfg.batch_size,), generator=gen).to(dev)
            s, s2 = s_store.get(b), s2_store.get(b)
            with torch.no_grad():
                q2 = target(s2)
                if cfg.variant == "double":
                    a2 = q(s2).argmax(-1, keepdim=True)  # online net chooses, target net values
                    nxt = q2.gather(1, a2)[:, 0]
                else:
                    nxt = q2.max(-1).values
                y = r_reward[b] + cfg.gamma * (1.0 - r_term[b]) * nxt
            q_sa = q(s).gather(1, r_action[b][:, None])[:, 0]
            loss = torch.nn.functional.smooth_l1_loss(q_sa, y)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(q.parameters(), cfg.max_grad_norm)
            opt.step()
            grad_steps += 1
            losses = {**NO_LOSSES, "value_loss": loss.item()}
            if target is not q and grad_steps % cfg.target_update == 0:
                target.load_state_dict(q.state_dict())

        # ------------------------------------------------------------ log
        if log is not None and (it % 20 == 0 or step >= cfg.total_steps):
            log.iteration(step, float(np.mean(rewards)), stats, periodic(step, q), losses)
            rewards = []

    return finish_run(f"dqn-{cfg.variant}", cfg, q, net_cfg, engine, step, log, out, name, q=True)
