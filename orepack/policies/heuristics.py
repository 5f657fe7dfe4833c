"""Heuristic policies: random (masked), bottom-left, greedy-contact, greedy-reward, lookahead.
(dead-contact, greedy-contact less a weight per dead cell, needs the pool: it is one of the
search baselines of :mod:`orepack.policies.search`.)

Every heuristic scores all 4W actions at once from the observation (the NFM gives the landing
rows; the reward terms of :mod:`orepack.reward` give contact, gaps, height) and takes the
masked argmax; there is no Python loop over actions. Ties are broken bottom-left (deepest
row, then leftmost column, then lowest rotation), so every heuristic is deterministic.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..nfm import (
    KernelBank,
    landing_from_counts,
    landing_np,
    mask_from_landing,
    overlap_counts,
    place_batched,
)
from ..reward import RewardConfig, all_candidates, combine, placement_terms
from .base import Decision, decision, masked_argmax

__all__ = [
    "RandomPolicy",
    "BottomLeft",
    "GreedyContact",
    "GreedyReward",
    "Lookahead",
    "OreScorer",
]


class OreScorer:
    """Scores every action of an ore on a bin; kernel banks are cached per ore matrix."""

    def __init__(self, reward: RewardConfig | None = None):
        self.reward = reward or RewardConfig()
        self._banks: dict[bytes, KernelBank] = {}

    def bank(self, ore: np.ndarray) -> KernelBank:
        m = np.ascontiguousarray(ore, dtype=np.uint8)
        key = bytes(m.shape) + m.tobytes()
        if key not in self._banks:
            if len(self._banks) > 256:
                self._banks.clear()
            self._banks[key] = KernelBank.build([m])
        return self._banks[key]

    @staticmethod
    def landing(nfm: np.ndarray) -> np.ndarray:
        """``(4, L, W)`` NFM -> ``(4, W)`` landing rows."""
        return landing_np(np.asarray(nfm))

    @staticmethod
    def bottom_left_key(landing: np.ndarray) -> np.ndarray:
        """``(4W,)`` integer key, larger = deeper row, then smaller column, then smaller k."""
        _, W = landing.shape
        k = np.repeat(np.arange(4), W)
        y = np.tile(np.arange(W), 4)
        return landing.reshape(-1).astype(np.int64) * (4 * W) + (W - 1 - y) * 4 + (3 - k)

    def terms(
        self, bins: np.ndarray, ore: np.ndarray, landing: np.ndarray
    ) -> dict[str, torch.Tensor]:
        """Reward terms of every action, ``(B, 4W)`` each, for B bins (``(B, L, W)``) and
        their ``(B, 4, W)`` landing rows of the same ore."""
        bank = self.bank(ore)
        b = torch.as_tensor(np.asarray(bins), dtype=torch.float32)
        land = torch.as_tensor(np.asarray(landing))
        k, x, y = all_candidates(land)
        return placement_terms(b, bank, torch.zeros(b.shape[0], dtype=torch.long), k, x, y)

    def rewards(self, bins: np.ndarray, ore: np.ndarray, landing: np.ndarray) -> torch.Tensor:
        """Eq. 7 reward of every action, ``(B, 4W)``."""
        L, W = bins.shape[-2:]
        t = self.terms(bins, ore, landing)
        return combine(t, self.reward, torch.tensor(float(np.sum(ore))), L * W)


class _Heuristic:
    modes: tuple[str, ...] = ("op1s", "op2s")
    name = "heuristic"

    def __init__(self, reward: RewardConfig | None = None):
        self.scorer = OreScorer(reward)

    def reset(self, seed: int | None = None) -> None:
        pass

    def scores(
        self, obs: dict[str, np.ndarray], info: dict[str, Any], landing: np.ndarray
    ) -> np.ndarray:
        raise NotImplementedError

    def decide(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Decision:
        mask = np.asarray(obs["action_mask"]).astype(bool)
        landing = self.scorer.landing(obs["nfm"])
        s = np.asarray(self.scores(obs, info, landing), dtype=np.float64)
        s = np.where(mask, s, -np.inf)
        return decision(obs, info, masked_argmax(s, mask), scores=s)


class RandomPolicy(_Heuristic):
    """Uniform over the allowed actions (seeded by ``reset``)."""

    name = "random"

    def __init__(self, reward: RewardConfig | None = None, seed: int | None = None):
        super().__init__(reward)
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def decide(self, obs, info) -> Decision:
        mask = np.asarray(obs["action_mask"]).astype(bool)
        p = mask / max(1, mask.sum())
        allowed = np.flatnonzero(mask)
        a = int(self.rng.choice(allowed)) if len(allowed) else 0
        return decision(obs, info, a, probabilities=p)


class BottomLeft(_Heuristic):
    """The deepest landing row (closest to the bottom wall), then the leftmost column."""

    name = "bottom-left"

    def scores(self, obs, info, landing):
        return self.scorer.bottom_left_key(landing).astype(np.float64)


class GreedyContact(_Heuristic):
    """Most ore edges touching walls or placed ores; ties bottom-left."""

    name = "greedy-contact"

    def scores(self, obs, info, landing):
        t = self.scorer.terms(obs["bin"][None], info["ore_matrix"], landing[None])
        bank = self.scorer.bank(info["ore_matrix"])
        edges = (t["contact"][0] * bank.perimeters[0].repeat_interleave(landing.shape[1])).round()
        bl = self.scorer.bottom_left_key(landing)
        return edges.numpy().astype(np.float64) * (bl.max() + 1) + bl


class GreedyReward(_Heuristic):
    """argmax of the Eq. 7 reward over the masked actions: the exact optimum of MWRL's
    one-step objective, an honest yardstick for it."""

    name = "greedy-reward"

    def scores(self, obs, info, landing):
        r = self.scorer.rewards(obs["bin"][None], info["ore_matrix"], landing[None])[0].numpy()
        bl = self.scorer.bottom_left_key(landing)
        return r.astype(np.float64) + 1e-9 * bl / max(1, bl.max())


class Lookahead(_Heuristic):
    """OP-2s: the current placement that maximises its reward plus the best reward of the
    next ore on the resulting bin (0 when the next ore would not fit)."""

    name = "lookahead"
    modes = ("op2s",)

    CHUNK_CELLS = 1 << 19
    """Most after-state cells (candidates x L x W) built at once."""

    def __init__(self, reward: RewardConfig | None = None, gamma: float = 1.0):
        super().__init__(reward)
        self.gamma = gamma

    def _best_next(
        self,
        bins: np.ndarray,
        ore: np.ndarray,
        nxt: np.ndarray,
        landing: np.ndarray,
        acts: torch.Tensor,
    ) -> torch.Tensor:
        """The best reward of the next ore on the bin after each of ``acts`` (0 where the
        next ore fits nowhere)."""
        L, W = bins.shape
        n = len(acts)
        k, y = acts // W, acts % W
        x = torch.from_numpy(landing)[k, y]
        bank = self.scorer.bank(ore)
        b = torch.from_numpy(np.asarray(bins, np.float32))[None].expand(n, L, W)
        after = place_batched(b, bank.kernels[0][None].expand(n, -1, -1, -1), k, x, y)
        nb = self.scorer.bank(nxt)
        counts = overlap_counts(after, nb.kernels[0], shared=True)
        nland = landing_from_counts(counts)
        nmask = mask_from_landing(nland, nb.unique[0][None].expand(n, -1))
        nr = self.scorer.rewards(after.numpy(), nxt, nland.numpy())
        best = torch.where(nmask, nr, torch.full_like(nr, -1e9)).max(dim=1).values
        return torch.where(nmask.any(dim=1), best, torch.zeros_like(best))

    def scores(self, obs, info, landing):
        ore, nxt = info["ore_matrix"], info.get("next_ore_matrix")
        bins = obs["bin"]
        L, W = bins.shape
        r = self.scorer.rewards(bins[None], ore, landing[None])[0]
        mask = np.asarray(obs["action_mask"]).astype(bool)
        total = r.clone()
        if nxt is not None and mask.any():
            acts = torch.from_numpy(np.flatnonzero(mask))
            # The after-states are built a chunk of candidates at a time, so the working
            # memory is bounded by CHUNK_CELLS whatever the bin (all 2048 after-states of a
            # 512x512 bin at once took over 20 GB).
            step = max(1, self.CHUNK_CELLS // (L * W))
            for i in range(0, len(acts), step):
                a = acts[i : i + step]
                total[a] = r[a] + self.gamma * self._best_next(bins, ore, nxt, landing, a)
        bl = self.scorer.bottom_left_key(landing)
        return total.numpy().astype(np.float64) + 1e-9 * bl / max(1, bl.max())
