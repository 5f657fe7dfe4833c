"""What the after-state agent's training recipes share (:mod:`.train`, :mod:`.finetune`,
:mod:`.expert`): one engine per instance with its ore bank, the observation of every bin
with the next ore shown with probability ``p_known`` (OP-2s) or hidden (OP-1s), the value
head's loss on the states that have a target, the optimiser step, and the command-line
options of a recipe's config dataclass."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch

from ..candidates import OreBank
from ..errors import OrepackError
from ..generate import train_seed
from ..ores import load_instances, load_library
from ..vector import PackEngine
from .net import Inputs, build_inputs

__all__ = [
    "instance_engines",
    "observe",
    "masked_mse",
    "fit_step",
    "mean_losses",
    "add_config_args",
    "config_kwargs",
]


def instance_engines(
    library: str,
    instances: tuple[str, ...] | None,
    bin: tuple[int, int] | None,
    envs: int,
    seed: int,
    stream: int = 0,
):
    """``(library, instance ids, [(engine, bank), ...])``: one OP-2s
    :class:`~orepack.vector.PackEngine` of ``envs`` bins per instance (default: every
    instance of the library), reset on the training seeds ``train_seed(seed, stream + j, b)``
    (apart from the evaluation seeds), each with the kernel bank of its pool. All instances
    must share one bin size (``bin`` forces one)."""
    lib = load_library(library)
    insts = list(instances or [i.id for i in load_instances().values() if i.library == lib.name])
    engines = []
    for j, iid in enumerate(insts):
        e = PackEngine(lib, iid, bin, "op2s", num_envs=envs)
        e.reset(seeds=[train_seed(seed, stream + j, b) for b in range(e.B)])
        engines.append((e, OreBank([o.matrix for o in e.pool])))
    sizes = sorted({(e.L, e.W) for e, _ in engines})
    if len(sizes) > 1:
        got = ", ".join(f"{L}x{W}" for L, W in sizes)
        raise OrepackError(f"all instances must share one bin size, not {got}")
    return lib, insts, engines


def observe(
    eng: PackEngine,
    bank: OreBank,
    p_known: float,
    rng: np.random.Generator,
    top_k: int,
    inputs: str = "v1",
) -> tuple[Inputs, torch.Tensor]:
    """The network's inputs for every bin of ``eng`` and the next ore each of them shows
    (``-1`` where hidden: each bin shows it with probability ``p_known``, one draw of ``rng``
    per bin)."""
    known = torch.from_numpy(rng.random(eng.B) < p_known)
    nxt = torch.where(known, eng.nxt, torch.full_like(eng.nxt, -1))
    inp = build_inputs(
        eng.bins, bank, eng.cur.clamp(min=0), nxt, eng.landing(), eng.action_masks(), top_k, inputs
    )
    return inp, nxt


def masked_mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the finite targets (0 when none is)."""
    ok = torch.isfinite(target)
    return ((pred[ok] - target[ok]) ** 2).mean() if ok.any() else torch.zeros(())


def fit_step(net: torch.nn.Module, opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """One optimiser step on ``loss``, the gradient norm clipped to 1."""
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
    opt.step()


def mean_losses(losses: list[tuple[float, float]]) -> tuple[float, float]:
    """The mean ``(policy loss, value loss)`` of a run of minibatches (NaN when none ran)."""
    if not losses:
        return float("nan"), float("nan")
    lp = np.mean(losses, axis=0)
    return float(lp[0]), float(lp[1])


def _numeric_fields(cls, skip):
    for f in dataclasses.fields(cls):
        v = f.default
        if f.name not in skip and isinstance(v, (int, float)) and not isinstance(v, bool):
            yield f.name, v


def add_config_args(ap: argparse.ArgumentParser, cls, skip: tuple[str, ...] = ()) -> None:
    """An ``--name`` option for every int and float field of the config dataclass ``cls``."""
    for name, v in _numeric_fields(cls, skip):
        ap.add_argument("--" + name.replace("_", "-"), type=type(v), default=v)


def config_kwargs(a: argparse.Namespace, cls, skip: tuple[str, ...] = ()) -> dict:
    """The parsed options that are fields of ``cls`` (except ``skip``), as its keywords."""
    names = {f.name for f in dataclasses.fields(cls)} - set(skip)
    return {k: v for k, v in vars(a).items() if k in names}
