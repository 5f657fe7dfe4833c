"""Agent checkpoints: ``NAME.safetensors`` (weights) + ``NAME.json``, the conventions of
:mod:`orepack.checkpoints` (never pickle; the JSON says everything needed to rebuild and judge
the weights) with their own format tag, ``orepack-agent-checkpoint`` version 1, so the
paper's loaders never mistake one for theirs.

The JSON holds ``algo: "agent"``, ``network`` (:class:`~orepack.agent.net.AgentConfig`),
``modes`` (what it plays), ``env`` (library, library hash, instances, bin), ``train`` (the
recipe), ``steps``, ``wall_time_s``, ``command`` and ``tensors`` (name -> shape).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from ..checkpoints import checkpoint_paths, write_pair
from ..errors import OrepackError
from .net import AfterStateNet, AgentConfig

__all__ = ["save_agent", "load_agent", "FORMAT", "VERSION"]

FORMAT = "orepack-agent-checkpoint"
VERSION = 1


def save_agent(path: str | Path, net: AfterStateNet, meta: dict[str, Any]) -> tuple[Path, Path]:
    """Write ``path.safetensors`` and ``path.json`` (each whole or not at all); returns the two
    paths."""
    jpath, wpath = checkpoint_paths(path)
    jpath.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "algo": "agent",
        **meta,
        "network": net.cfg.to_json(),
        "tensors": {k: list(v.shape) for k, v in state.items()},
    }
    write_pair(jpath, wpath, state, doc, FORMAT)
    return jpath, wpath


def load_agent(path: str | Path) -> tuple[AfterStateNet, dict[str, Any]]:
    """Load and validate an agent checkpoint (``NAME``, ``NAME.json`` or ``NAME.safetensors``).

    Raises:
        OrepackError: a missing file, malformed JSON, another format, or weights that do not
            match the config (names, shapes, non-finite values).
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    jpath, wpath = checkpoint_paths(path)
    for p in (jpath, wpath):
        if not p.exists():
            raise OrepackError(
                f"checkpoint {p}: file not found (an agent is NAME.json + NAME.safetensors)"
            )
    try:
        meta = json.loads(jpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise OrepackError(f"checkpoint {jpath}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise OrepackError(
            f'checkpoint {jpath}: not an agent checkpoint (needs "format": "{FORMAT}")'
        )
    if meta.get("version") != VERSION:
        raise OrepackError(f"checkpoint {jpath}: version {meta.get('version')!r} is not supported")
    try:
        net = AfterStateNet(AgentConfig.from_json(meta["network"]))
    except (KeyError, TypeError, ValueError) as e:
        raise OrepackError(f"checkpoint {jpath}: bad 'network' config ({e})") from None
    try:
        state = load_file(str(wpath))
    except (SafetensorError, OSError, ValueError) as e:
        raise OrepackError(f"checkpoint {wpath}: unreadable weights ({e})") from None
    want = {k: list(v.shape) for k, v in net.state_dict().items()}
    got = {k: list(v.shape) for k, v in state.items()}
    if want != got or meta.get("tensors") != got:
        raise OrepackError(f"checkpoint {wpath}: weights do not match the network config")
    for k, v in state.items():
        if not torch.isfinite(v).all():
            raise OrepackError(f"checkpoint {wpath}: tensor {k} has non-finite values")
    net.load_state_dict(state)
    net.eval()
    return net, meta
