"""Learned policies: a checkpoint (``NAME.safetensors`` + ``NAME.json``) behind the Policy protocol,
and the choice of the embedded default model for a library.

What a checkpoint may play (decided here, documented in docs/learning.md):

* **Bin size**: any. No layer of the network is tied to L or W, so a checkpoint trained on
  20x20 runs on 30x30 or 60x60; a different size than the training one adds a note.
* **Library**: any. A library whose content hash differs from the training library's adds a
  note (generalization experiments play unseen ores on purpose), it is not refused.
* **Mode**: an OP-1s model plays OP-1s and OP-2s (it ignores the next ore); an OP-2s model
  needs the next ore and plays OP-2s only (asking for OP-1s is refused).
* Q-network checkpoints (the DQN family) play unmasked, like the paper's DQN baselines: the
  argmax over all 4W actions, so their dangerous actions show in the evaluation.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._resources import data_dir
from ..checkpoints import Checkpoint, load_checkpoint
from ..errors import OrepackError
from ..ores import Library, load_library, parse_bin
from ..rollout import Actor, greedy_actor, greedy_choice
from .base import Decision, decision

__all__ = ["LearnedPolicy", "default_checkpoint", "MODELS_DIR", "embedded_models"]

MODELS_DIR = data_dir("orepack", "models")


class LearnedPolicy:
    """A trained network playing by the Policy protocol.

    Args:
        checkpoint: a loaded :class:`~orepack.checkpoints.Checkpoint`.
        deterministic: True (default): the argmax of the masked probabilities; False: sample.
        with_value: also run the critic and report V(s) in the decision.
        name: the policy's name (default: the checkpoint's file name).
    """

    def __init__(
        self,
        checkpoint: Checkpoint,
        deterministic: bool = True,
        with_value: bool = True,
        name: str | None = None,
    ):
        self.ckpt = checkpoint
        self.net = checkpoint.net
        self.meta = checkpoint.meta
        self.cfg = checkpoint.net_config
        self.is_q = self.meta["head"] != "actor-critic"
        self.deterministic = deterministic
        self.with_value = with_value and not self.is_q
        self.name = name or checkpoint.path.stem
        self.modes: tuple[str, ...] = ("op2s",) if checkpoint.mode == "op2s" else ("op1s", "op2s")
        self.notes: list[str] = []
        self._rng = np.random.default_rng()

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(
        cls,
        path: str | Path,
        library: str | Path | Library | None = None,
        bin: tuple[int, int] | str | None = None,
        mode: str | None = None,
        deterministic: bool = True,
        with_value: bool = True,
    ) -> LearnedPolicy:
        """Load a checkpoint and check it against what it will play.

        Args:
            path: ``NAME``, ``NAME.json`` or ``NAME.safetensors``.
            library: the library it will play (a different content hash adds a note).
            bin: the bin size it will play (a different size adds a note).
            mode: the mode it will play (an OP-2s model cannot play OP-1s: refused).

        Raises:
            OrepackError: a missing or malformed checkpoint, weights that do not match their
                config, or a mode the model cannot play.
        """
        pol = cls(load_checkpoint(path), deterministic=deterministic, with_value=with_value)
        env = pol.meta["env"]
        if mode is not None and mode not in pol.modes:
            raise OrepackError(
                f"checkpoint {pol.ckpt.path}: trained for {env['mode']} (it needs the next ore), "
                f"cannot play {mode}"
            )
        if mode == "op2s" and env["mode"] == "op1s":
            pol.notes.append(f"{pol.name} was trained for op1s: it ignores the next ore")
        if bin is not None:
            size = parse_bin(bin)
            if list(size) != list(env["bin"]):
                pol.notes.append(
                    f"{pol.name} was trained on a {env['bin'][0]}x{env['bin'][1]} bin, "
                    f"playing {size[0]}x{size[1]}"
                )
        if library is not None:
            lib = load_library(library)
            if lib.content_hash() != env.get("library_hash"):
                pol.notes.append(
                    f"{pol.name} was trained on library {env.get('library')!r} "
                    f"(hash {env.get('library_hash')}); library {lib.name!r} has other ores "
                    f"(hash {lib.content_hash()})"
                )
        return pol

    # ------------------------------------------------------------------ protocol
    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def _inputs(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> dict[str, torch.Tensor]:
        t = {
            "bin": torch.as_tensor(np.asarray(obs["bin"], dtype=np.float32))[None],
            "nfm": torch.as_tensor(np.asarray(obs["nfm"], dtype=np.float32))[None],
            "action_mask": torch.as_tensor(np.asarray(obs["action_mask"]).astype(bool))[None],
        }
        if self.cfg.next_ore:
            if "next_nfm" not in obs:
                raise OrepackError(f"{self.name} plays op2s: the observation has no next_nfm")
            t["next_nfm"] = torch.as_tensor(np.asarray(obs["next_nfm"], dtype=np.float32))[None]
        if not self.cfg.use_nfm:
            m = np.asarray(info["ore_matrix"], dtype=np.float32)
            s = max(m.shape)
            rots = np.zeros((4, s, s), np.float32)
            for k in range(4):
                r = np.rot90(m, k)
                rots[k, : r.shape[0], : r.shape[1]] = r
            t["ore"] = torch.from_numpy(rots)[None]
        return t

    def decide(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Decision:
        """Greedy (or sampled) action with the masked probabilities and the critic's value.

        The greedy action is :func:`orepack.rollout.greedy_choice`'s, the rule of the batched
        :meth:`actor`."""
        x = self._inputs(obs, info)
        with torch.inference_mode():
            acts, scores_t, v = greedy_choice(self.net, x, self.is_q, value=self.with_value)
        scores = scores_t[0].numpy().astype(np.float64)
        if self.is_q:
            return decision(obs, info, int(acts[0]), scores=scores, extra={"unmasked": True})
        mask = x["action_mask"][0].numpy()
        probs = np.zeros_like(scores)
        if mask.any():
            e = np.exp(scores - scores[mask].max())  # masked scores are -inf: probability 0
            probs = e / e.sum()
        if not mask.any():
            action = 0
        elif self.deterministic:
            action = int(acts[0])
        else:
            action = int(self._rng.choice(len(probs), p=probs))
        value = float(v[0]) if v is not None else None
        return decision(obs, info, action, probabilities=probs, value=value, scores=scores)

    def actor(self) -> Actor:
        """The batched greedy actor of this network (what the experiments roll out)."""
        return greedy_actor(self.net, self.is_q)


# ---------------------------------------------------------------------------- defaults


def embedded_models(models_dir: Path | None = None) -> list[dict]:
    """The embedded checkpoints: ``{"path", "algo", "library", "bin", "mode"}`` each."""
    d = models_dir or MODELS_DIR
    out = []
    for j in sorted(d.glob("*.json")):
        try:
            meta = json.loads(j.read_text())
        except (json.JSONDecodeError, OSError):
            continue
        if meta.get("format") != "orepack-checkpoint" or not j.with_suffix(".safetensors").exists():
            continue
        env = meta.get("env", {})
        out.append(
            {
                "path": j,
                "algo": meta.get("algo"),
                "library": env.get("library"),
                "bin": tuple(env.get("bin", (0, 0))),
                "mode": env.get("mode"),
            }
        )
    return out


def default_checkpoint(
    algo: str,
    library_name: str,
    bin: tuple[int, int] | None,
    mode: str,
    models_dir: Path | None = None,
) -> tuple[Path, str]:
    """Pick the embedded ``algo`` model for a library, bin and mode, and say which.

    Preference: a model that can play ``mode`` (an OP-1s model plays both); then the same
    library; then the same mode; then the nearest training bin size (``|dL| + |dW|``; with no
    bin given, the library's default bin when it is a known library).

    Returns:
        ``(path of NAME.json, note)``; the note names the model and why it was chosen.

    Raises:
        OrepackError: no embedded model of this algorithm can play ``mode``.
    """
    models = [m for m in embedded_models(models_dir) if m["algo"] == algo]
    if not models:
        raise OrepackError(f"no embedded {algo!r} model in {models_dir or MODELS_DIR}")
    playable = [m for m in models if m["mode"] == mode or m["mode"] == "op1s"]
    if not playable:
        have = ", ".join(sorted({m["mode"] for m in models}))
        raise OrepackError(
            f"no embedded {algo} model plays {mode} (they play {have}); "
            f"train one with: orepack train --algo {algo} --mode {mode} ..."
        )
    target = bin
    if target is None:
        try:
            target = load_library(library_name).default_bin
        except OrepackError:
            target = None

    def rank(m: dict) -> tuple:
        dist = abs(m["bin"][0] - target[0]) + abs(m["bin"][1] - target[1]) if target else 0
        return (m["library"] != library_name, m["mode"] != mode, dist, m["path"].name)

    best = min(playable, key=rank)
    L, W = best["bin"]
    note = f"{algo}: using embedded model {best['path'].stem} (trained on {best['library']} {L}x{W}, {best['mode']})"
    why = []
    if best["library"] != library_name:
        why.append(
            f"no {algo} default for library {library_name!r} plays {mode}; nearest by bin size"
        )
    if best["mode"] != mode:
        why.append(f"no {mode} {algo} default; the {best['mode']} model ignores the next ore")
    if target and tuple(best["bin"]) != tuple(target):
        why.append(f"playing {target[0]}x{target[1]}")
    if why:
        note += ": " + "; ".join(why)
    return best["path"], note
