"""``OrePackEnv``: the Gymnasium environment (one bin), registered as ``orepack/OrePack-v0``.

A thin wrapper over :class:`orepack.vector.PackEngine` with one env, where the episode rules
live. All randomness comes from ``self.np_random`` (seeded by ``reset(seed=...)``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from . import ENV_ID
from .ores import Library
from .reward import RewardConfig
from .types import Observation, StepInfo, engine_info, engine_observation, make_placement
from .vector import PackEngine

__all__ = ["OrePackEnv", "ENV_ID"]


class OrePackEnv(gym.Env):
    """Pack one layer of a bin with irregular ores.

    Observation (``Dict``): ``bin`` ``(L, W)`` float32 0/1; ``nfm`` ``(4, L, W)`` float32, the
    no-fit matrices of the current ore's rotations; ``action_mask`` ``(4W,)`` int8; and in
    OP-2s ``next_nfm`` ``(4, L, W)`` of the next ore (all ones when none is known).
    Action: ``a = k * W + y`` (rotation k, column y); the ore lands on the largest feasible x.

    ``info``: ``action_mask`` (bool), ``ore``/``next_ore`` (ids or None), ``ore_matrix``/
    ``next_ore_matrix``, ``pd``, ``placed``, ``misfits``, ``dangerous``, ``steps``, ``mode``,
    and after a step ``valid``, ``landing`` (the (x, y) where the ore went, or None) and
    ``placement`` (the :class:`~orepack.types.Placement` played, or None). The typed form of
    both dicts is :class:`~orepack.types.Observation` / :class:`~orepack.types.StepInfo`.

    Args:
        library, instance, bin: what to pack (defaults: library 1, instance S-5-1, its bin).
        mode: ``"op1s"`` or ``"op2s"``.
        reward: Eq. 7 weights (``RewardConfig()``; ``RewardConfig.area_only()`` for plain PD).
        max_steps: truncation cap (default from the bin and the pool's smallest ore).
        render_mode: ``"ansi"`` renders the bin as text.
    """

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self,
        library: str | Library = "library1",
        instance: str | None = "S-5-1",
        bin: tuple[int, int] | str | None = None,
        mode: str = "op1s",
        reward: RewardConfig | None = None,
        max_steps: int | None = None,
        render_mode: str | None = None,
    ):
        self.engine = PackEngine(library, instance, bin, mode, reward, 1, max_steps)
        self.mode = mode
        self.render_mode = render_mode
        L, W = self.engine.L, self.engine.W
        self.bin_size = (L, W)
        box = lambda shape: spaces.Box(0.0, 1.0, shape, np.float32)  # noqa: E731
        obs = {
            "bin": box((L, W)),
            "nfm": box((4, L, W)),
            "action_mask": spaces.Box(0, 1, (4 * W,), np.int8),
        }
        if mode == "op2s":
            obs["next_nfm"] = box((4, L, W))
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Discrete(4 * W)
        self._last: dict[str, Any] = {}

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        seq = (options or {}).get("sequence")
        self.engine.reset_env(0, self.np_random, sequence=list(seq) if seq is not None else None)
        self._last = {}
        obs = self._obs()
        return obs, self._info(obs)

    def step(self, action):
        a = int(np.asarray(action).reshape(-1)[0])
        e = self.engine
        ore = e.ore(int(e.cur[0]))  # the ore played (valid: it exists and ``a`` is in range)
        res = e.step(torch.tensor([a]))
        valid = bool(res.valid[0])
        placement = make_placement(ore.matrix, a, res.landing[0].numpy()) if valid else None
        self._last = {
            "valid": valid,
            "landing": (placement.row, placement.column) if placement else None,
            "placement": placement,
        }
        obs = self._obs()
        return (
            obs,
            float(res.reward[0]),
            bool(res.terminated[0]),
            bool(res.truncated[0]),
            self._info(obs),
        )

    def action_masks(self) -> np.ndarray:
        """``(4W,)`` bool (the sb3-contrib ``MaskablePPO`` convention)."""
        return self.engine.action_masks()[0].numpy().astype(bool)

    def render(self):
        if self.render_mode == "ansi":
            return "\n".join("".join("#" if v else "." for v in row) for row in self.bin)
        return None

    # ------------------------------------------------------------------ helpers
    @property
    def bin(self) -> np.ndarray:
        return self.engine.bins[0].numpy().astype(np.uint8)

    @property
    def pool(self):
        return self.engine.pool

    def _obs(self) -> Observation:
        return engine_observation(self.engine, 0)

    def _info(self, obs: Observation) -> StepInfo:
        info = engine_info(self.engine, 0, mask=obs["action_mask"])
        info.update(self._last)  # type: ignore[typeddict-item]
        return info


def register() -> None:
    """Register ``orepack/OrePack-v0`` with Gymnasium (done on import of ``orepack.env``)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="orepack.env:OrePackEnv")


register()
