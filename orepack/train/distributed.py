"""``orepack train --ray --workers K``: the trainers' own rollout classes in Ray actors.

Each rollout worker is a Ray actor holding a batched :class:`~orepack.vector.PackEngine`
with its share of the ``num_envs`` bins (env ``i`` keeps its seed,
``training_stream_seeds(seed, num_envs)[i]``) and
a copy of the network. Each iteration the learner puts the weights into Ray's object store
once (every worker reads the same copy), each worker runs the trainer's own
:class:`~orepack.train.ppo.PPORollouts` / :class:`~orepack.train.mwrl.MWRLCollector` on them
and returns its states (compact dtypes, masks included), actions, log-probabilities,
rewards and episode statistics, and the learner merges them in worker order and updates:
PPO synchronously per rollout, MWRL by writing the transitions into its experience pool.

Exactness: worker 0 samples its actions from the learner's generator (its 5 kB state travels
with the weights and back), the others from generators of their own. With one worker the
run therefore makes the same random draws on the same states as the single-process trainer
and, on one machine, its curve and weights are identical to it (tests/test_ray.py checks
this bit for bit); with K > 1 the envs and their ore streams are the same, the actions
sampled by workers 1..K-1 differ.

A worker that dies ends the run with one clear error before anything is written, so an
existing checkpoint at ``OUT/NAME`` stays as it was.
"""

from __future__ import annotations

from typing import Any

import torch

from ..distributed import gather_in_order, require_ray
from ..errors import OrepackError
from ..nn import ActorCritic, NetConfig
from ..rollout import engine_obs
from ..vector import PackEngine
from .buffers import ObsStore
from .common import EpisodeStats

__all__ = ["RolloutWorker", "RayRollouts", "merge_ppo", "merge_mwrl"]


class RolloutWorker:
    """What one Ray actor holds: a collector on its envs, a network and a generator.

    Args:
        algo: ``ppo`` or ``mwrl``.
        cfg, net_cfg: the trainer's config and network config.
        envs: the global indices of this worker's envs.
        seed: seed of this worker's own generator (unused while it draws from the learner's).
    """

    def __init__(self, algo: str, cfg: Any, net_cfg: NetConfig, envs: range, seed: int):
        torch.set_num_threads(1)  # one core per worker
        if algo == "ppo":
            from .ppo import PPORollouts as Collector
        else:
            from .mwrl import MWRLCollector as Collector
        self.collector = Collector(cfg, net_cfg, torch.device("cpu"), envs)
        self.net = ActorCritic(net_cfg)
        self.gen = torch.Generator(device="cpu").manual_seed(seed)

    def collect(self, weights: dict[str, torch.Tensor], gen_state: torch.Tensor | None = None):
        """Load ``weights``, collect one iteration; returns ``(batch, generator state)``.

        With ``gen_state`` the worker samples from that generator state and returns the
        advanced state (worker 0: the learner's generator); without, from its own.
        """
        self.net.load_state_dict(weights)
        if gen_state is not None:
            self.gen.set_state(gen_state)
        batch = self.collector.collect(self.net, self.gen)
        return batch, (self.gen.get_state() if gen_state is not None else None)


def merge_ppo(batches: list[Any], T: int) -> Any:
    """One :class:`~orepack.train.ppo.PPOBatch` of all envs from the workers' (worker order).

    The learner's slot ``t*B + b`` holds step t of env b, envs numbered worker by worker.
    """
    from .ppo import PPOBatch

    if len(batches) == 1:
        return batches[0]

    def envs_cat(key: str) -> torch.Tensor:
        return torch.cat([getattr(b, key) for b in batches], dim=1)

    data = {}
    for k in batches[0].obs.data:
        parts = [b.obs.data[k].reshape(T, -1, *b.obs.data[k].shape[1:]) for b in batches]
        cat = torch.cat(parts, dim=1)
        data[k] = cat.reshape(-1, *cat.shape[2:])
    stats = EpisodeStats(window=1 << 30)
    for b in batches:
        stats.merge(b.stats)
    return PPOBatch(
        ObsStore.from_data(data),
        envs_cat("actions"),
        envs_cat("logps"),
        envs_cat("rewards"),
        envs_cat("values"),
        envs_cat("terms"),
        envs_cat("truncs"),
        envs_cat("trunc_values"),
        torch.cat([b.last_value for b in batches]),
        sum(b.steps for b in batches),
        stats,
    )


def merge_mwrl(batches: list[Any]) -> Any:
    """One :class:`~orepack.train.mwrl.MWRLBatch` from the workers' (worker order)."""
    from .mwrl import MWRLBatch

    if len(batches) == 1:
        return batches[0]
    stats = EpisodeStats(window=1 << 30)
    for b in batches:
        stats.merge(b.stats)
    return MWRLBatch(
        {k: torch.cat([b.obs[k] for b in batches]) for k in batches[0].obs},
        torch.cat([b.actions for b in batches]),
        torch.cat([b.logps for b in batches]),
        torch.cat([b.rewards for b in batches]),
        [r for b in batches for r in b.step_rewards],
        stats,
    )


class RayRollouts:
    """The collector the trainer's loop sees under ``--ray``: K Ray actors behind it.

    Same interface as the local collectors (``engine``, ``obs``, ``collect(net, gen)``);
    ``engine`` is a one-bin engine here, for the learner's metadata and evaluations.

    Args:
        algo: ``ppo`` or ``mwrl``.
        workers: number of rollout actors (must divide ``cfg.num_envs``).
        cfg, net_cfg, dev: as the trainer passes them.

    Raises:
        OrepackError: ``workers`` does not divide the envs.
    """

    def __init__(self, algo: str, workers: int, cfg: Any, net_cfg: NetConfig, dev: torch.device):
        ray = require_ray()
        B = int(cfg.num_envs)
        if workers < 1 or B % workers:
            raise OrepackError(
                f"--workers {workers}: must divide the {B} parallel bins (num_envs) evenly"
            )
        self.algo, self.T = algo, getattr(cfg, "num_steps", 0)
        per = B // workers
        actor = ray.remote(num_cpus=1, max_restarts=0)(RolloutWorker)
        self.actors = [
            actor.options(name=f"orepack-rollout-{k}-{id(self):x}").remote(
                algo, cfg, net_cfg, range(k * per, (k + 1) * per), cfg.seed * 1_000 + k
            )
            for k in range(workers)
        ]
        self.engine = PackEngine(
            cfg.library, cfg.instance, cfg.bin, cfg.mode, cfg.reward, 1, device=dev
        )
        self.obs = engine_obs(self.engine, net_cfg.use_nfm)  # the pool's shapes (MWRL)
        self.dev = dev

    def collect(self, net: torch.nn.Module, gen: torch.Generator) -> Any:
        ray = require_ray()
        weights = ray.put({k: v.detach().cpu() for k, v in net.state_dict().items()})
        refs = [
            a.collect.remote(weights, gen.get_state() if k == 0 else None)
            for k, a in enumerate(self.actors)
        ]
        out = gather_in_order(refs, "train --ray: a rollout worker stopped mid-run")
        gen.set_state(out[0][1])
        batches = [b for b, _ in out]
        batch = merge_ppo(batches, self.T) if self.algo == "ppo" else merge_mwrl(batches)
        return _to_device(batch, self.dev)

    def close(self) -> None:
        ray = require_ray()
        for a in self.actors:
            ray.kill(a)


def _to_device(batch: Any, dev: torch.device) -> Any:
    """The batch's tensors on the learner's device (a no-op on CPU)."""
    if dev.type == "cpu":
        return batch
    for f in batch.__dataclass_fields__:
        v = getattr(batch, f)
        if isinstance(v, torch.Tensor):
            setattr(batch, f, v.to(dev))
        elif isinstance(v, ObsStore):
            v.data = {k: t.to(dev) for k, t in v.data.items()}
        elif isinstance(v, dict):
            setattr(batch, f, {k: t.to(dev) for k, t in v.items()})
    return batch
