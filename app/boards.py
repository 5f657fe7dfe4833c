"""A board: one env and the policy that decides on it (none: a person decides every move).

It is the part of a session that computes: an env step and, right after it, the policy's
decision for the next ore, answered together as a :class:`Snapshot`. The session
(:class:`app.sessions.Session`) keeps the bookkeeping and the views (placements, history,
the JSON state) and does not know where its board runs: here (:class:`Board`), or in a
policy worker process (:class:`app.policy_workers.RemoteBoard`, the same interface), where
the env step and the decision take none of the lab process's interpreter lock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from orepack.env import OrePackEnv
from orepack.ores import Library
from orepack.policies import Decision, Policy
from orepack.reward import RewardConfig

__all__ = ["Board", "Snapshot"]


@dataclass
class Snapshot:
    """A board after a reset or a step: the env's observation and info, whether the episode
    is over, and the policy's decision for the current ore (None: no policy, or over)."""

    obs: dict[str, Any]
    info: dict[str, Any]
    done: bool
    pending: Decision | None = None
    decision_ms: float | None = None


class Board:
    """One env (``library``, ``instance``, ``bin``, ``mode``) and its ``policy`` (None: a
    person decides). The lab shows no rewards: the plain density reward spares Eq. 7's
    terms each step."""

    def __init__(
        self,
        library: Library,
        instance: str | None,
        bin: tuple[int, int] | None,
        mode: str,
        policy: Policy | None = None,
    ):
        self.env = OrePackEnv(library, instance, bin, mode, RewardConfig.area_only())
        self.policy = policy
        self.bin_size: tuple[int, int] = tuple(int(v) for v in self.env.bin_size)
        self.pool_ids: list[str] = [o.id for o in self.env.pool]

    @property
    def decides(self) -> bool:
        """Whether a policy decides here (else a person sends every move)."""
        return self.policy is not None

    worker: int | None = None  # the policy worker it lives in (None: this process)

    def meta(self) -> dict[str, Any]:
        """What the lab keeps of a board built elsewhere (:class:`RemoteBoard`)."""
        return {
            "bin_size": self.bin_size,
            "pool_ids": self.pool_ids,
            "name": getattr(self.policy, "name", None),
        }

    def reset(self, seed: int) -> Snapshot:
        return self._snapshot(*self._start(seed))

    def _start(self, seed: int) -> tuple[dict[str, Any], dict[str, Any], bool]:
        obs, info = self.env.reset(seed=seed)
        if self.policy is not None:
            self.policy.reset(seed)
        return obs, info, info["ore"] is None

    def step(self, action: int) -> Snapshot:
        """Play ``action`` (checked by the session against the mask before), then decide."""
        obs, _, term, trunc, info = self.env.step(action)
        return self._snapshot(obs, info, bool(term or trunc))

    def replay(self, seed: int, actions: list[int]) -> Snapshot:
        """The episode of ``seed`` with ``actions`` played again (a board rebuilt after its
        worker was lost: the same board; the policy's per-episode memory starts again
        there, and it decides once, on the current ore)."""
        obs, info, done = self._start(seed)
        for a in actions:
            obs, _, term, trunc, info = self.env.step(a)
            done = bool(term or trunc)
        return self._snapshot(obs, info, done)

    def _snapshot(self, obs: dict[str, Any], info: dict[str, Any], done: bool) -> Snapshot:
        if self.policy is None or done:
            return Snapshot(obs, info, done)
        t = time.perf_counter()
        d = self.policy.decide(obs, info)
        return Snapshot(obs, info, done, d, 1000 * (time.perf_counter() - t))
