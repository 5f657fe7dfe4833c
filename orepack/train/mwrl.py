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

from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from ..nn import ActorCritic, NetConfig, masked_entropy
from ..reward import RewardConfig
from ..rollout import engine_obs
from ..vector import PackEngine
from .buffers import ObsStore
from .common import (
    EpisodeStats,
    PeriodicEval,
    RunLog,
    init_from,
    seed_everything,
    training_stream_seeds,
)
from .report import eval_instances, finish_run

__all__ = ["MWRLConfig", "train_mwrl"]


@dataclass
class MWRLConfig:
    """Hyperparameters of MWRL (Algorithm 2)."""

    library: str = "library1"
    """library name or file"""
    instance: str | None = None
    """instance id (its pool and bin), or None for the library's whole pool incl. train_only ores"""
    bin: tuple[int, int] | None = None
    """bin size; default: the instance's or the library's"""
    mode: str = "op1s"
    """op1s (MWRL's setting) or op2s"""
    total_steps: int = 100_000
    """environment steps (decisions) in all"""
    seed: int = 0
    """seeds torch, numpy and the ore streams"""
    num_envs: int = 16
    """parallel bins in the engine"""
    collect_steps: int = 16
    """engine steps per iteration (num_envs * collect_steps transitions enter the pool)"""
    pool_size: int = 8192
    """experience pool capacity (FIFO)"""
    batch_size: int = 256
    """minibatch size drawn at random from the pool"""
    updates_per_iter: int = 4
    """gradient steps per iteration"""
    lr: float = 1e-3
    """Adam learning rate (annealed linearly to 10%)"""
    clip: float = 0.2
    """clip range of the ratio pi/pi_behaviour"""
    ent_coef: float = 0.01
    """entropy bonus"""
    vf_coef: float = 0.5
    """weight of the value loss (V fitted to r, Eq. 15)"""
    max_grad_norm: float = 0.5
    """gradient clipping"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""
    eval_episodes: int = 20
    """greedy evaluation episodes per instance at the end"""
    eval_every: int = 0
    """env steps between greedy evaluations during training (0: none; the eval_pd column)"""
    eval_instance: str | None = None
    """instance of those evaluations (default: the training instance, else the library's first)"""
    net: NetConfig = field(default_factory=NetConfig)
    """network config (next_ore is set from mode at runtime)"""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Eq. 7 weights"""
    init: str | None = None
    """checkpoint whose weights the network starts from (fine-tuning), or None"""
    device: str = "cpu"
    """torch device (computed at runtime from --device)"""

    def to_json(self) -> dict:
        d = asdict(self)
        d["net"] = self.net.to_json()
        d["reward"] = self.reward.to_json()
        return d


def train_mwrl(cfg: MWRLConfig, out=None, name: str = "mwrl", progress: bool = True) -> dict:
    """Train with MWRL; write ``out/name.{safetensors,json,csv,png}`` when ``out`` is given.

    Returns:
        ``{"net", "meta", "paths"}``: the trained network and its checkpoint metadata.
    """
    # ---------------------------------------------------------------- seeding and setup
    seed_everything(cfg.seed)
    dev = torch.device(cfg.device)
    gen = torch.Generator(device="cpu").manual_seed(cfg.seed)
    net_cfg = NetConfig(**{**cfg.net.to_json(), "next_ore": cfg.mode == "op2s"})
    engine = PackEngine(
        cfg.library, cfg.instance, cfg.bin, cfg.mode, cfg.reward, cfg.num_envs, device=dev
    )
    engine.reset(training_stream_seeds(cfg.seed, cfg.num_envs))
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

    eval_on = cfg.eval_instance or eval_instances(engine, cfg.instance)[0]
    periodic = PeriodicEval(
        cfg.eval_every,
        cfg.library,
        eval_on,
        cfg.mode,
        (engine.L, engine.W),
        device=dev,
    )
    stats = EpisodeStats()
    log = RunLog(out, name, cfg.total_steps, progress) if out is not None else None
    step, it = 0, 0
    losses = {"policy_loss": float("nan"), "value_loss": float("nan"), "entropy": float("nan")}
    while step < cfg.total_steps:
        it += 1
        # ------------------------------------------------------------ collect with pi_theta
        rewards = []
        for _ in range(cfg.collect_steps):
            if step >= cfg.total_steps:
                break
            with torch.no_grad():
                logits = net(obs, value=False).logits
                probs = torch.softmax(logits, -1)
                a = torch.multinomial(probs.cpu(), 1, generator=gen)[:, 0].to(dev)
                logp = torch.log_softmax(logits, -1).gather(1, a[:, None])[:, 0]
            active = ~engine.done
            res = engine.step(a)
            rows = active.nonzero()[:, 0][: cfg.total_steps - step]  # stop at total_steps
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
