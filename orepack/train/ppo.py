"""PPO: the paper's Algorithm 1 (used for OP-2s; runs on OP-1s too), read top to bottom.

Rollouts of ``num_steps`` steps over ``num_envs`` bins of the batched engine; GAE with the
value bootstrapped on truncation; the clipped surrogate objective (epsilon = 0.2), the value
loss and an entropy bonus; ``update_epochs`` epochs of minibatch SGD. The action masks are
stored with the rollout and re-applied in the update (the masked logits are recomputed from
the stored mask, never from a fresh one).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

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
    gae,
    init_from,
    seed_everything,
    training_stream_seeds,
)
from .report import eval_instances, finish_run

__all__ = ["PPOConfig", "train_ppo"]


@dataclass
class PPOConfig:
    """Hyperparameters of PPO (Algorithm 1)."""

    library: str = "library1"
    """library name or file"""
    instance: str | None = None
    """instance id, or None for the library's whole pool incl. train_only ores"""
    bin: tuple[int, int] | None = None
    """bin size; default: the instance's or the library's"""
    mode: str = "op2s"
    """op2s (the paper's PPO setting) or op1s"""
    total_steps: int = 100_000
    """environment steps (decisions) in all"""
    seed: int = 0
    """seeds torch, numpy and the ore streams"""
    num_envs: int = 16
    """parallel bins"""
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
    lr: float = 1e-3
    """Adam learning rate (annealed linearly to 10%)"""
    clip: float = 0.2
    """clip range epsilon"""
    ent_coef: float = 0.01
    """entropy bonus"""
    vf_coef: float = 0.5
    """value loss weight"""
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


def train_ppo(cfg: PPOConfig, out=None, name: str = "ppo", progress: bool = True) -> dict:
    """Train with PPO; write ``out/name.{safetensors,json,csv,png}`` when ``out`` is given.

    Returns:
        ``{"net", "meta", "paths"}``.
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
        # the last rollout is shorter and keeps only the first n samples: stop at total_steps
        T_it = min(T, -(-(cfg.total_steps - step) // B))
        n = min(T_it * B, cfg.total_steps - step)
        trunc_values.zero_()
        for t in range(T_it):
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
            engine.reset_done()
            obs = engine_obs(engine, net_cfg.use_nfm)
        step += n

        # ------------------------------------------------------------ bootstrap and GAE
        with torch.no_grad():
            last_value = net(obs).value
        r_, v_, tm_, tr_ = rewards[:T_it], values[:T_it], terms[:T_it], truncs[:T_it]
        next_values = torch.cat([v_[1:], last_value[None]], dim=0)
        next_values = torch.where(tr_, trunc_values[:T_it], next_values)
        adv, ret = gae(r_, v_, next_values, tm_, tr_, cfg.gamma, cfg.gae_lambda)

        # ------------------------------------------------------------ flatten (slot t*B + b)
        b_actions, b_logps = actions[:T_it].reshape(-1)[:n], logps[:T_it].reshape(-1)[:n]
        b_adv, b_ret = adv.reshape(-1)[:n], ret.reshape(-1)[:n]

        # ------------------------------------------------------------ K epochs of minibatch SGD
        for _ in range(cfg.update_epochs):
            perm = torch.randperm(n, generator=gen).to(dev)
            for idx in torch.tensor_split(perm, max(1, round(n / mb))):
                ob = store.get(idx)
                o = net(ob, ob["action_mask"])  # the stored mask, re-applied
                new_logp = torch.log_softmax(o.logits, -1).gather(1, b_actions[idx][:, None])[:, 0]
                ratio = (new_logp - b_logps[idx]).exp()
                a_ = b_adv[idx]
                if cfg.norm_adv and len(a_) > 1:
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
                mean_reward=float(r_.mean()),
                mean_pd=stats.mean_pd,
                dangerous_rate=stats.take_dangerous_rate(),
                episodes=stats.episodes,
                eval_pd=periodic(step, net),
                **losses,
            )

    return finish_run("ppo", cfg, net, net_cfg, engine, step, log, out, name)
