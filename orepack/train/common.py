"""What the trainers share: the base config and the setup of a run (seeding, the network and
its optimizer, what a run tracks), devices and seeds, the clipped actor-critic step of PPO and
MWRL, GAE, episode statistics, the run log (rich progress bar + CSV + learning-curve PNG) and
the periodic greedy evaluation (the network input and the rollout are in
:mod:`orepack.rollout`).

Why this file is long: it is the one home of everything the trainers (:mod:`.ppo`,
:mod:`.mwrl`, :mod:`.dqn`) have in common, so that each of them reads top to bottom as its own
algorithm; every part here is a short function or class, and splitting them into more
files would only scatter the trainers' imports."""

from __future__ import annotations

import csv
import math
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import OrepackError
from ..nn import NetConfig, masked_entropy
from ..ores import load_instances
from ..reward import RewardConfig
from ..rollout import greedy_actor, greedy_eval
from ..vector import PackEngine

__all__ = [
    "TrainConfig",
    "ActorCriticConfig",
    "setup",
    "seed_run",
    "training_engine",
    "learner",
    "run_log",
    "NO_LOSSES",
    "clipped_step",
    "init_from",
    "PeriodicEval",
    "eval_instances",
    "resolve_device",
    "seed_everything",
    "training_stream_seeds",
    "gae",
    "EpisodeStats",
    "RunLog",
    "plot_curve",
]


@dataclass
class TrainConfig:
    """The fields every trainer's config shares (each algorithm's dataclass adds its own
    hyperparameters and may change a default)."""

    library: str = "library1"
    """library name or file"""
    instance: str | None = None
    """instance id (its pool and bin), or None for the library's whole pool incl. train_only ores"""
    bin: tuple[int, int] | None = None
    """bin size; default: the instance's or the library's"""
    mode: str = "op1s"
    """op1s or op2s"""
    total_steps: int = 100_000
    """environment steps (decisions) in all"""
    seed: int = 0
    """seeds torch, numpy and the ore streams"""
    num_envs: int = 16
    """parallel bins in the engine"""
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


@dataclass
class ActorCriticConfig(TrainConfig):
    """The fields of the clipped actor-critic update that PPO and MWRL share."""

    lr: float = 1e-3
    """Adam learning rate (annealed linearly to 10%)"""
    clip: float = 0.2
    """clip range epsilon of the probability ratio (PPO: pi/pi_old; MWRL: pi/pi_behaviour)"""
    ent_coef: float = 0.01
    """entropy bonus"""
    vf_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 0.5
    """gradient clipping"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""


def setup(cfg: TrainConfig) -> tuple[torch.device, torch.Generator, NetConfig, PackEngine]:
    """Seed everything and build the run's engine (its envs reset on the training streams).

    Returns:
        ``(device, generator for sampling, network config with next_ore set from the mode,
        engine)``.
    """
    dev, gen, net_cfg = seed_run(cfg)
    return dev, gen, net_cfg, training_engine(cfg, dev)


def training_engine(cfg: TrainConfig, dev: torch.device, envs=None) -> PackEngine:
    """The batched engine of the run's envs ``envs`` (default: all ``cfg.num_envs``), env
    ``i`` reset on its training stream ``training_stream_seeds(cfg.seed, cfg.num_envs)[i]``."""
    envs = range(cfg.num_envs) if envs is None else envs
    engine = PackEngine(
        cfg.library, cfg.instance, cfg.bin, cfg.mode, cfg.reward, len(envs), device=dev
    )
    seeds = training_stream_seeds(cfg.seed, cfg.num_envs)
    engine.reset([seeds[i] for i in envs])
    return engine


def seed_run(cfg: TrainConfig) -> tuple[torch.device, torch.Generator, NetConfig]:
    """Seed everything (:func:`seed_everything`) and return the run's device, the generator
    it samples with and its network config (next_ore set from the mode)."""
    seed_everything(cfg.seed)
    dev = torch.device(cfg.device)
    gen = torch.Generator(device="cpu").manual_seed(cfg.seed)
    net_cfg = NetConfig(**{**cfg.net.to_json(), "next_ore": cfg.mode == "op2s"})
    return dev, gen, net_cfg


def learner(
    net: torch.nn.Module, cfg: TrainConfig, dev: torch.device
) -> tuple[torch.nn.Module, torch.optim.Adam]:
    """The network a run trains (from ``cfg.init``'s weights when given, :func:`init_from`),
    moved to ``dev``, and its Adam optimizer (learning rate ``cfg.lr``, eps 1e-5)."""
    init_from(net, cfg.init)
    net = net.to(dev)
    return net, torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)


#: The loss columns of the log before the first update (the DQN family has no policy loss).
NO_LOSSES = {"policy_loss": float("nan"), "value_loss": float("nan"), "entropy": float("nan")}


def run_log(
    cfg: TrainConfig, engine: PackEngine, out, name: str, progress: bool, q: bool = False
) -> tuple[PeriodicEval, EpisodeStats, RunLog | None]:
    """What a run keeps track of: its periodic greedy evaluation (:meth:`PeriodicEval.of_run`),
    its episode statistics and its log (None without ``out``)."""
    periodic = PeriodicEval.of_run(cfg, engine, q=q)
    log = RunLog(out, name, cfg.total_steps, progress) if out is not None else None
    return periodic, EpisodeStats(), log


def clipped_step(
    cfg: ActorCriticConfig,
    net: torch.nn.Module,
    opt: torch.optim.Optimizer,
    out,
    mask: torch.Tensor,
    new_logp: torch.Tensor,
    old_logp: torch.Tensor,
    adv: torch.Tensor,
    target: torch.Tensor,
) -> dict[str, float]:
    """One gradient step of the clipped actor-critic loss that PPO and MWRL share.

    Args:
        out: the network's output on the minibatch (``logits``, ``value``), under ``mask``.
        new_logp, old_logp: log-probabilities of the taken actions now and when they were
            sampled (PPO: pi_old; MWRL: pi_behaviour).
        adv: the advantages (normalised per minibatch when ``cfg.norm_adv`` and the
            minibatch has more than one: a single advantage has no spread).
        target: what the value is fitted to (PPO: the GAE returns; MWRL: the reward).

    Returns:
        The log's loss columns.
    """
    if cfg.norm_adv and len(adv) > 1:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ratio = (new_logp - old_logp).exp()
    pg = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv).mean()
    v_loss = 0.5 * ((out.value - target) ** 2).mean()
    ent = masked_entropy(out.logits, mask).mean()
    loss = pg + cfg.vf_coef * v_loss - cfg.ent_coef * ent
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
    opt.step()
    return {"policy_loss": pg.item(), "value_loss": v_loss.item(), "entropy": ent.item()}


def resolve_device(name: str | None) -> torch.device:
    """``cpu``, ``cuda`` or ``auto`` (cuda when available) -> a torch device."""
    name = name or "auto"
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise OrepackError("--device cuda: no CUDA device is available (use cpu or auto)")
    if name not in ("cpu", "cuda"):
        raise OrepackError(f"unknown device {name!r}: use cpu, cuda or auto")
    return torch.device(name)


def init_from(net: torch.nn.Module, path: str | Path | None) -> None:
    """Start from a checkpoint's weights (fine-tuning; ``path`` None: keep the random init).

    The checkpoint must have the same head and network config (e.g. a library-1 model to
    fine-tune on library 2: no layer depends on the bin size or the library).

    Raises:
        OrepackError: the checkpoint is unusable or its network differs.
    """
    if path is None:
        return
    from ..checkpoints import load_checkpoint

    c = load_checkpoint(path)
    if type(c.net) is not type(net) or getattr(c.net, "dueling", None) != getattr(
        net, "dueling", None
    ):
        raise OrepackError(
            f"--init {path}: a {c.meta['head']} checkpoint cannot start this learner"
        )
    if c.net.cfg != net.cfg:
        raise OrepackError(f"--init {path}: its network config {c.net.cfg} differs from {net.cfg}")
    net.load_state_dict(c.net.state_dict())


#: Spacing of the training ore streams of two run seeds: env ``i`` of a run with seed ``s``
#: draws its ores with seed ``s * TRAIN_STREAM_STRIDE + i``, so runs with different seeds
#: never share a stream (up to 100,003 envs per run).
TRAIN_STREAM_STRIDE = 100_003


def training_stream_seeds(seed: int, num_envs: int) -> list[int]:
    """The ore-stream seeds of a training run's ``num_envs`` envs."""
    return [seed * TRAIN_STREAM_STRIDE + i for i in range(num_envs)]


def seed_everything(seed: int) -> None:
    """Seed Python, numpy and torch (the engine's ore streams are seeded separately)."""
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimation over a rollout of T steps of B envs.

    Args:
        rewards, values: ``(T, B)``: r_t and V(s_t).
        next_values: ``(T, B)``: V(s_{t+1}) of the state the step led to. When the episode
            was truncated this is the value of its final state (bootstrap on truncation);
            when it terminated the value is ignored.
        terminated, truncated: ``(T, B)`` bool, kept apart: a terminated episode has no
            future, a truncated one does (only the rollout of it stops).
        gamma, lam: discount and GAE lambda.

    Returns:
        ``(advantages, returns)``, each ``(T, B)``; ``returns = advantages + values``.
    """
    T = rewards.shape[0]
    term = terminated.float()
    done = (terminated | truncated).float()
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        delta = rewards[t] + gamma * (1.0 - term[t]) * next_values[t] - values[t]
        # the recursion stops at any episode end: step t+1 belongs to another episode
        last = delta + gamma * lam * (1.0 - done[t]) * last
        adv[t] = last
    return adv, adv + values


@dataclass
class EpisodeStats:
    """Final PD, length and dangerous actions of the episodes finished recently."""

    window: int = 100
    pd: list[float] = field(default_factory=list)
    dangerous: int = 0
    steps: int = 0
    episodes: int = 0

    def add(self, active: torch.Tensor, res) -> None:
        """Record one engine step; ``active`` ``(B,)`` bool: the envs not done before it."""
        done = (res.terminated | res.truncated).nonzero()[:, 0].tolist()
        for i in done:
            self.pd.append(float(res.final_pd[i]))
            self.episodes += 1
        self.pd = self.pd[-self.window :]
        self.dangerous += int((active & ~res.valid).sum())
        self.steps += int(active.sum())

    def merge(self, other: EpisodeStats) -> None:
        """Add the episodes and steps ``other`` recorded (a rollout's, a worker's) after ours."""
        self.pd = (self.pd + other.pd)[-self.window :]
        self.episodes += other.episodes
        self.dangerous += other.dangerous
        self.steps += other.steps

    @property
    def mean_pd(self) -> float:
        return float(np.mean(self.pd)) if self.pd else float("nan")

    def take_dangerous_rate(self) -> float:
        """Share of dangerous actions since the last call (then reset)."""
        r = self.dangerous / self.steps if self.steps else 0.0
        self.dangerous = self.steps = 0
        return r


class RunLog:
    """One training run's log: a rich progress bar, a CSV row per update and the curve PNG.

    Args:
        out: the run's folder; the CSV is ``out/NAME.csv``.
        name: run name.
        total: total env steps (the progress bar's length).
        progress: show the rich progress bar (off in tests).
    """

    FIELDS = (
        "step",
        "time_s",
        "steps_per_s",
        "mean_reward",
        "mean_pd",
        "dangerous_rate",
        "episodes",
        "policy_loss",
        "value_loss",
        "entropy",
        "eval_pd",
    )

    def __init__(self, out: Path, name: str, total: int, progress: bool = True):
        self.path = Path(out) / f"{name}.csv"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # written beside the old log and renamed over it by close(): a run that fails leaves
        # the previous run's log (which belongs to the checkpoint still there) as it was
        self._part = self.path.with_name(self.path.name + ".part")
        self._f = self._part.open("w", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=self.FIELDS, extrasaction="ignore")
        self._w.writeheader()
        self.t0 = time.perf_counter()
        self._last_t, self._last_step = self.t0, 0
        self._bar = None
        if progress:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeRemainingColumn,
            )
            from rich.table import Column

            # fits 80 columns: a long name is cut, the counter and the ETA never are
            self._bar = Progress(
                TextColumn(
                    f"[bold]{name}",
                    table_column=Column(max_width=22, no_wrap=True, overflow="ellipsis"),
                ),
                BarColumn(bar_width=10),
                MofNCompleteColumn(table_column=Column(no_wrap=True)),
                TextColumn("{task.fields[stats]}", table_column=Column(no_wrap=True)),
                TimeRemainingColumn(table_column=Column(no_wrap=True)),
            )
            self._bar.start()
            self._task = self._bar.add_task(name, total=total, stats="")

    def iteration(
        self,
        step: int,
        mean_reward: float,
        stats: EpisodeStats,
        eval_pd: float,
        losses: dict[str, float],
    ) -> dict:
        """The row of one training iteration (the dangerous rate since the last row)."""
        return self.log(
            step,
            mean_reward=mean_reward,
            mean_pd=stats.mean_pd,
            dangerous_rate=stats.take_dangerous_rate(),
            episodes=stats.episodes,
            eval_pd=eval_pd,
            **losses,
        )

    def log(self, step: int, **row: float) -> dict:
        now = time.perf_counter()
        sps = (step - self._last_step) / max(now - self._last_t, 1e-9)
        self._last_t, self._last_step = now, step
        row = {"step": step, "time_s": round(now - self.t0, 3), "steps_per_s": round(sps, 1), **row}
        self._w.writerow({k: (round(v, 6) if isinstance(v, float) else v) for k, v in row.items()})
        self._f.flush()
        if self._bar is not None:
            stats = (
                f"{sps:5.0f}/s r{row.get('mean_reward', 0):+.2f} "
                f"PD {row.get('mean_pd', float('nan')):.2f}"
            )
            self._bar.update(self._task, completed=step, stats=stats)
        return row

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    @staticmethod
    def discard(out: Path, name: str) -> None:
        """Remove the log a failed or stopped run was writing (the previous run's stays)."""
        (Path(out) / f"{name}.csv.part").unlink(missing_ok=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        self._f.close()
        self._part.replace(self.path)


def plot_curve(csv_path: Path, png_path: Path, title: str) -> None:
    """The learning curve (mean PD of recent episodes and mean step reward vs env steps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(Path(csv_path).open()))
    if not rows:
        return
    step = [int(r["step"]) for r in rows]

    def col(k: str) -> list[float]:
        return [float(r[k]) if r[k] not in ("", "nan") else math.nan for r in rows]

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(step, col("mean_pd"), label="training episodes (sampled)")
    ev = [(x, v) for x, v in zip(step, col("eval_pd"), strict=True) if not math.isnan(v)]
    if ev:
        ax[0].plot(*zip(*ev, strict=True), "o-", label="greedy evaluation")
        ax[0].legend()
    ax[0].set_xlabel("env steps")
    ax[0].set_ylabel("packing density (last 100 episodes)")
    ax[1].plot(step, col("mean_reward"), color="tab:orange")
    ax[1].set_xlabel("env steps")
    ax[1].set_ylabel("mean step reward")
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def eval_instances(engine: PackEngine, trained_on: str | None) -> list[str | None]:
    """The instances to evaluate on: every instance of the library at the training bin size
    (library 1: all eight), else the training instance (or the whole pool)."""
    try:
        insts = load_instances()
    except Exception:  # a user library: no sample instances
        insts = {}
    same = [
        i.id
        for i in insts.values()
        if i.library == engine.library.name and tuple(i.bin) == (engine.L, engine.W)
    ]
    return same or [trained_on]


class PeriodicEval:
    """Greedy PD on one instance every ``every`` env steps (the ``eval_pd`` column of the log).

    Args:
        every: env steps between evaluations (0: never).
        library, instance, mode, bin: where to evaluate.
        episodes: seeded episodes (seeds 0..episodes-1, as in ``evaluate``).
    """

    def __init__(
        self,
        every: int,
        library: str,
        instance: str | None,
        mode: str,
        bin: tuple[int, int] | None,
        episodes: int = 10,
        q: bool = False,
        device: torch.device | str = "cpu",
    ):
        self.every, self.next = int(every), int(every)
        self.args = (library, [instance], mode, bin)
        self.kw = dict(episodes=episodes, seed=0, device=device)
        self.q = q

    @classmethod
    def of_run(cls, cfg: TrainConfig, engine: PackEngine, q: bool = False) -> PeriodicEval:
        """The periodic evaluation of a run: on ``cfg.eval_instance``, else the first of
        :func:`eval_instances`, at the training bin size, every ``cfg.eval_every`` steps."""
        on = cfg.eval_instance or eval_instances(engine, cfg.instance)[0]
        return cls(
            cfg.eval_every,
            cfg.library,
            on,
            cfg.mode,
            (engine.L, engine.W),
            q=q,
            device=engine.device,
        )

    def __call__(self, step: int, net: torch.nn.Module) -> float:
        """The greedy PD when an evaluation is due, else NaN."""
        if self.every <= 0 or step < self.next:
            return float("nan")
        while self.next <= step:
            self.next += self.every
        was = net.training
        net.eval()
        res = greedy_eval(greedy_actor(net, self.q), *self.args, **self.kw)
        net.train(was)
        return next(iter(res.values()))["pd_mean"]
