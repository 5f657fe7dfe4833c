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

from ..nn import ActorCritic, masked_entropy
from ..rollout import engine_obs
from .buffers import ObsStore
from .common import (
    ActorCriticConfig,
    EpisodeStats,
    PeriodicEval,
    RunLog,
    gae,
    init_from,
    setup,
)
from .report import finish_run

__all__ = ["PPOConfig", "train_ppo"]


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


def train_ppo(cfg: PPOConfig, out=None, name: str = "ppo", progress: bool = True) -> dict:
    """Train with PPO; write ``out/name.{safetensors,json,csv,png}`` when ``out`` is given.

    Returns:
        ``{"net", "meta", "paths"}``.
    """
    # ---------------------------------------------------------------- seeding and setup
    dev, gen, net_cfg, engine = setup(cfg)
    net = ActorCritic(net_cfg)
    init_from(net, cfg.init)
    net = net.to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)
    obs = engine_obs(engine, net_cfg.use_nfm)

    # ---------------------------------------------------------------- rollout storage
    T, B = cfg.num_steps, cfg.num_envs
    store = ObsStore(T * B, obs, dev)  # slot t*B + b; holds the masks too
    actions = torch.zeros(T, B, dtype=torch.long, device=dev)
    logps = torch.zeros(T, B, device=dev)
    rewards = torch.zeros(T, B, device=dev)
    values = torch.zeros(T, B, device=dev)
    terms = torch.zeros(T, B, dtype=torch.bool, device=dev)
    truncs = torch.zeros(T, B, dtype=torch.bool, device=dev)
    trunc_values = torch.zeros(T, B, device=dev)  # V(final state) of truncated episodes

    periodic = PeriodicEval.of_run(cfg, engine)
    stats = EpisodeStats()
    log = RunLog(out, name, cfg.total_steps, progress) if out is not None else None
    batch = T * B
    mb = batch // cfg.num_minibatches
    step, it = 0, 0
    losses = {"policy_loss": float("nan"), "value_loss": float("nan"), "entropy": float("nan")}
    while step < cfg.total_steps:
        it += 1
        frac = min(step / cfg.total_steps, 1.0)
        for g in opt.param_groups:
            g["lr"] = cfg.lr * (1.0 - 0.9 * frac)

        # ------------------------------------------------------------ rollout
        trunc_values.zero_()
        for t in range(T):
            store.put(torch.arange(t * B, (t + 1) * B, device=dev), obs)
            with torch.no_grad():
                o = net(obs)
                a = torch.multinomial(torch.softmax(o.logits, -1).cpu(), 1, generator=gen)[:, 0].to(
                    dev
                )
                logps[t] = torch.log_softmax(o.logits, -1).gather(1, a[:, None])[:, 0]
                values[t] = o.value
            actions[t] = a
            active = ~engine.done
            res = engine.step(a)
            rewards[t], terms[t], truncs[t] = res.reward, res.terminated, res.truncated
            if bool(res.truncated.any()):
                # bootstrap: the value of the state the truncated episode stopped in
                with torch.no_grad():
                    trunc_values[t] = net(engine_obs(engine, net_cfg.use_nfm)).value
            stats.add(active, res)
            step += int(active.sum())
            engine.reset_done()
            obs = engine_obs(engine, net_cfg.use_nfm)

        # ------------------------------------------------------------ bootstrap and GAE
        with torch.no_grad():
            last_value = net(obs).value
        next_values = torch.cat([values[1:], last_value[None]], dim=0)
        next_values = torch.where(truncs, trunc_values, next_values)
        adv, ret = gae(rewards, values, next_values, terms, truncs, cfg.gamma, cfg.gae_lambda)

        # ------------------------------------------------------------ flatten
        b_actions, b_logps = actions.reshape(-1), logps.reshape(-1)
        b_adv, b_ret = adv.reshape(-1), ret.reshape(-1)

        # ------------------------------------------------------------ K epochs of minibatch SGD
        for _ in range(cfg.update_epochs):
            perm = torch.randperm(batch, generator=gen).to(dev)
            for s in range(0, batch, mb):
                idx = perm[s : s + mb]
                ob = store.get(idx)
                o = net(ob, ob["action_mask"])  # the stored mask, re-applied
                new_logp = torch.log_softmax(o.logits, -1).gather(1, b_actions[idx][:, None])[:, 0]
                ratio = (new_logp - b_logps[idx]).exp()
                a_ = b_adv[idx]
                if cfg.norm_adv:
                    a_ = (a_ - a_.mean()) / (a_.std() + 1e-8)
                pg = -torch.min(ratio * a_, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a_).mean()
                v_loss = 0.5 * ((o.value - b_ret[idx]) ** 2).mean()
                ent = masked_entropy(o.logits, ob["action_mask"]).mean()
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
        if log is not None:
            log.log(
                step,
                mean_reward=float(rewards.mean()),
                mean_pd=stats.mean_pd,
                dangerous_rate=stats.take_dangerous_rate(),
                episodes=stats.episodes,
                eval_pd=periodic(step, net),
                **losses,
            )

    return finish_run("ppo", cfg, net, net_cfg, engine, step, log, out, name)
