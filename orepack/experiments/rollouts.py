"""How each kind of method plays a cell: heuristics (one Policy object per episode), networks
(the batched greedy actor) and the packed board of one episode (Fig. 11). All of them go
through :func:`orepack.rollout.rollout`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..rollout import play, policy_actor, rollout
from ..vector import PackEngine

__all__ = ["play_policies", "play_network", "play_board"]


def play_policies(
    make: Callable[[], Any], library: str, instance: str, mode: str, episodes: int, seed: int
) -> dict[str, list]:
    """``episodes`` seeded episodes at once, each played by its own ``make()`` policy (reset
    with its episode's seed)."""
    pols = [make() for _ in range(episodes)]
    for i, pol in enumerate(pols):
        pol.reset(seed + i)
    return play(policy_actor(pols), library, instance, mode, episodes, seed)


def play_network(
    policy: Any, library: str, instance: str, mode: str, episodes: int, seed: int
) -> dict[str, list]:
    """``episodes`` seeded episodes at once by a learned policy's batched greedy actor."""
    return play(policy.actor(), library, instance, mode, episodes, seed)


def play_board(policy: Any, library: str, instance: str, mode: str, seed: int) -> np.ndarray:
    """The packed bin of one episode (seed ``seed``): ``(L, W)`` int, cell = 1 + the index of
    the ore that covers it (0: empty)."""
    eng = PackEngine(library, instance, None, mode, num_envs=1)
    board = np.zeros((eng.L, eng.W), np.int32)
    prev = [np.zeros((eng.L, eng.W), bool)]
    count = [0]

    def record(engine: PackEngine, _res: Any) -> None:
        now = engine.bins[0].numpy() > 0
        new = now & ~prev[0]
        if new.any():
            count[0] += 1
            board[new] = count[0]
        prev[0] = now

    policy.reset(seed)
    rollout(policy_actor([policy]), eng, [seed], on_step=record)
    return board
