"""Checkpoints: ``NAME.safetensors`` (weights) + ``NAME.json`` (everything needed to rebuild and
judge them). Never pickle.

The JSON (``format: "orepack-checkpoint"``, ``version: 1``) holds: ``algo``; ``head``
(``actor-critic``, ``q`` or ``dueling-q``); ``network`` (:class:`orepack.nn.NetConfig`);
``env`` (``library``, ``library_hash``, ``instance``, ``bin``, ``mode``, ``max_steps``);
``reward`` (:class:`orepack.reward.RewardConfig`); ``train`` (the trainer's config); ``steps``;
``wall_time_s``; ``evaluation`` (summary at the end of training); ``tensors`` (name -> shape).

Loading rebuilds the network from ``network`` and refuses, with a message naming the file and
what is wrong, a JSON that is not an orepack checkpoint, an unknown field value, a missing or
unreadable weights file, and weights whose names or shapes differ from what the config builds
(or from the JSON's own ``tensors`` list).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ._jsonio import atomic_path, write_atomic
from .errors import OrepackError
from .nn import ActorCritic, NetConfig, QNetwork

__all__ = [
    "Checkpoint",
    "save_checkpoint",
    "load_checkpoint",
    "checkpoint_paths",
    "write_pair",
    "build_network",
    "HEADS",
]

FORMAT = "orepack-checkpoint"
VERSION = 1
HEADS = ("actor-critic", "q", "dueling-q")


@dataclass
class Checkpoint:
    """A loaded checkpoint: the network (eval mode) and its metadata."""

    net: nn.Module
    meta: dict[str, Any]
    path: Path  # the .json file

    @property
    def net_config(self) -> NetConfig:
        return NetConfig.from_json(self.meta["network"])

    @property
    def mode(self) -> str:
        return self.meta["env"]["mode"]

    @property
    def bin(self) -> tuple[int, int]:
        b = self.meta["env"]["bin"]
        return int(b[0]), int(b[1])


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """``NAME``, ``NAME.json`` or ``NAME.safetensors`` -> (json path, safetensors path)."""
    p = Path(path)
    if p.suffix in (".json", ".safetensors"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".json"), p.with_name(p.name + ".safetensors")


def build_network(head: str, cfg: NetConfig) -> nn.Module:
    if head == "actor-critic":
        return ActorCritic(cfg)
    if head in ("q", "dueling-q"):
        return QNetwork(cfg, dueling=head == "dueling-q")
    raise ValueError(f"unknown head {head!r} (known: {', '.join(HEADS)})")


def save_checkpoint(path: str | Path, net: nn.Module, meta: dict[str, Any]) -> tuple[Path, Path]:
    """Write ``path.safetensors`` and ``path.json``.

    Args:
        path: ``OUT/NAME`` (a ``.json`` / ``.safetensors`` suffix is dropped).
        net: an :class:`ActorCritic` or :class:`QNetwork`.
        meta: ``algo, env, reward, train, steps, wall_time_s, evaluation`` (``network``,
            ``head`` and ``tensors`` are filled in here).

    Returns:
        The two paths written.
    """
    jpath, wpath = checkpoint_paths(path)
    jpath.parent.mkdir(parents=True, exist_ok=True)
    head = "actor-critic" if isinstance(net, ActorCritic) else ("dueling-q" if net.dueling else "q")
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    doc = {
        "format": FORMAT,
        "version": VERSION,
        **meta,
        "head": head,
        "network": net.cfg.to_json(),
        "tensors": {k: list(v.shape) for k, v in state.items()},
    }
    write_pair(jpath, wpath, state, doc, FORMAT)
    return jpath, wpath


def write_pair(jpath: Path, wpath: Path, state: dict, doc: dict, fmt: str) -> None:
    """Write a checkpoint's weights and then its JSON, each whole or not at all (beside and
    renamed): the JSON, whose presence says "trained", comes last."""
    from safetensors.torch import save_file

    with atomic_path(wpath) as tmp:
        save_file(state, str(tmp), metadata={"format": fmt, "config": jpath.name})
    write_atomic(jpath, json.dumps(doc, indent=1) + "\n")


def _refuse(where: Path, what: str) -> OrepackError:
    return OrepackError(f"checkpoint {where}: {what}")


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Load and validate a checkpoint (``NAME``, ``NAME.json`` or ``NAME.safetensors``).

    Raises:
        OrepackError: missing files, malformed JSON, or weights that do not match the config.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    jpath, wpath = checkpoint_paths(path)
    if not jpath.exists():
        raise _refuse(jpath, "config file not found (a checkpoint is NAME.json + NAME.safetensors)")
    if not wpath.exists():
        raise _refuse(
            wpath, "weights file not found (a checkpoint is NAME.json + NAME.safetensors)"
        )
    try:
        meta = json.loads(jpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise _refuse(jpath, f"not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise _refuse(jpath, f'not an orepack checkpoint (needs "format": "{FORMAT}")')
    if meta.get("version") != VERSION:
        raise _refuse(
            jpath, f"version {meta.get('version')!r} is not supported (expected {VERSION})"
        )
    for key in ("head", "network", "env", "tensors"):
        if key not in meta:
            raise _refuse(jpath, f"missing {key!r}")
    env = meta["env"]
    if not isinstance(env, dict) or env.get("mode") not in ("op1s", "op2s"):
        raise _refuse(jpath, "'env.mode' must be 'op1s' or 'op2s'")
    b = env.get("bin")
    if not (isinstance(b, list) and len(b) == 2 and all(isinstance(v, int) and v > 0 for v in b)):
        raise _refuse(jpath, "'env.bin' must be [L, W] (two positive integers)")
    if meta["head"] not in HEADS:
        raise _refuse(jpath, f"unknown head {meta['head']!r} (known: {', '.join(HEADS)})")
    try:
        cfg = NetConfig.from_json(meta["network"])
    except (TypeError, ValueError) as e:
        raise _refuse(jpath, f"bad 'network' config ({e})") from None
    if cfg.next_ore != (env["mode"] == "op2s"):
        raise _refuse(jpath, f"network next_ore={cfg.next_ore} does not match mode {env['mode']}")
    try:
        net = build_network(meta["head"], cfg)
    except (TypeError, ValueError, RuntimeError) as e:
        raise _refuse(jpath, f"bad 'network' config ({e})") from None
    try:
        state = load_file(str(wpath))
    except (SafetensorError, OSError, ValueError) as e:
        raise _refuse(wpath, f"unreadable weights ({e})") from None
    want = {k: list(v.shape) for k, v in net.state_dict().items()}
    got = {k: list(v.shape) for k, v in state.items()}
    listed = meta["tensors"]
    if listed != got:
        raise _refuse(wpath, "the weights do not match the tensor list of their JSON config")
    if want != got:
        missing = sorted(set(want) - set(got))
        extra = sorted(set(got) - set(want))
        shape = sorted(k for k in set(want) & set(got) if want[k] != got[k])
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing[:3])}{'...' if len(missing) > 3 else ''}")
        if extra:
            parts.append(f"unexpected {', '.join(extra[:3])}{'...' if len(extra) > 3 else ''}")
        if shape:
            k = shape[0]
            parts.append(f"shape of {k} is {got[k]}, the config builds {want[k]}")
        raise _refuse(wpath, "weights do not match the network config: " + "; ".join(parts))
    for k, v in state.items():
        if not torch.isfinite(v).all():
            raise _refuse(wpath, f"tensor {k} has non-finite values")
    net.load_state_dict(state)
    net.eval()
    return Checkpoint(net=net, meta=meta, path=jpath)
