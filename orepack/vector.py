"""The batched packing engine: B bins stepped together in torch.

This is the one place where the episode rules of docs/architecture.md live; :class:`orepack.env.OrePackEnv`
is a Gymnasium wrapper around an engine with B = 1, and the trainers use it with B > 1.

Episode rules: ores arrive at random from the pool (uniform over the pool's ore types, each
env with its own seeded generator, or from a fixed ``sequence``). The stream does not depend
on the board: the same seed gives the same stream of ores whatever the player does, so a
human and an agent with the same seed see the same stream. An ore that fits nowhere is set
aside and counted as a misfit (the next ore of the stream comes instead); the episode
terminates when no ore type of the pool fits anywhere (or a fixed sequence runs out) and is
truncated at ``max_steps`` decisions. A forbidden action places nothing, is counted as
dangerous and gets ``-dangerous_penalty``; the same ore stays current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .nfm import KernelBank, landing_from_counts, mask_from_landing, overlap_counts, place_batched
from .ores import Library, Ore, resolve_instance
from .reward import RewardConfig, combine, placement_terms

__all__ = ["PackEngine", "StepResult", "default_max_steps"]


def default_max_steps(L: int, W: int, pool: tuple[Ore, ...]) -> int:
    """Step cap: twice the number of the pool's smallest ore that could cover the bin, + 20."""
    return 2 * math.ceil(L * W / min(o.area for o in pool)) + 20


@dataclass
class StepResult:
    reward: torch.Tensor  # (B,) float32
    terminated: torch.Tensor  # (B,) bool
    truncated: torch.Tensor  # (B,) bool
    valid: torch.Tensor  # (B,) bool, the action was allowed and an ore was placed
    final_pd: torch.Tensor  # (B,) float32, density when the episode ended (else current)
    landing: torch.Tensor  # (B, 4, W) landing rows of the ores just played (before the step)


class PackEngine:
    """B packing environments on one library, pool and bin size, stepped as tensors.

    Args:
        library: sample name, file or :class:`Library`.
        instance: instance id (its pool and bin) or None for every ore of the library.
        bin: ``(L, W)`` or ``"LxW"``; defaults to the instance's or library's bin.
        mode: ``"op1s"`` (current ore) or ``"op2s"`` (current and next ore).
        reward: reward weights (Eq. 7).
        num_envs: B.
        max_steps: truncation cap (decisions per episode).
        device: torch device.
    """

    def __init__(
        self,
        library: str | Library = "library1",
        instance: str | None = "S-5-1",
        bin: tuple[int, int] | str | None = None,
        mode: str = "op1s",
        reward: RewardConfig | None = None,
        num_envs: int = 1,
        max_steps: int | None = None,
        device: str | torch.device = "cpu",
    ):
        if mode not in ("op1s", "op2s"):
            raise ValueError(f"mode must be 'op1s' or 'op2s', not {mode!r}")
        self.library, self.pool, (self.L, self.W), self.instance = resolve_instance(
            library, instance, bin
        )
        self.mode = mode
        self.reward_cfg = reward or RewardConfig()
        self.B = int(num_envs)
        self.device = torch.device(device)
        self.max_steps = int(max_steps or default_max_steps(self.L, self.W, self.pool))
        bank = KernelBank.build(self.pool)
        self.bank = KernelBank(
            **{
                f: (
                    getattr(bank, f).to(self.device)
                    if isinstance(getattr(bank, f), torch.Tensor)
                    else getattr(bank, f)
                )
                for f in bank.__dataclass_fields__
            }
        )
        self.N = len(self.pool)
        s = self.bank.size
        self._pool_kernels = self.bank.kernels.reshape(self.N * 4, s, s)
        B, L, W = self.B, self.L, self.W
        self.bins = torch.zeros(B, L, W, device=self.device)
        self.cur = torch.zeros(B, dtype=torch.long, device=self.device)
        self.nxt = torch.full((B,), -1, dtype=torch.long, device=self.device)
        self.steps = torch.zeros(B, dtype=torch.long, device=self.device)
        self.placed = torch.zeros(B, dtype=torch.long, device=self.device)
        self.misfits = torch.zeros(B, dtype=torch.long, device=self.device)
        self.dangerous = torch.zeros(B, dtype=torch.long, device=self.device)
        self.done = torch.zeros(B, dtype=torch.bool, device=self.device)
        self._rngs: list[np.random.Generator] = [np.random.default_rng(i) for i in range(B)]
        self._buf: list[list[int]] = [[] for _ in range(B)]  # pre-drawn stream, reversed
        self._seqs: list[list[int] | None] = [None] * B
        self._seq_pos = [0] * B
        self._counts = torch.ones(B, self.N * 4, L, W, device=self.device)  # all-pool counts
        self.history: list[list[tuple[int, int]]] = [[] for _ in range(B)]  # (ore idx, action)

    # ------------------------------------------------------------------ the ore stream
    def _draw(self, i: int) -> int:
        seq = self._seqs[i]
        if seq is not None:
            if self._seq_pos[i] >= len(seq):
                return -1
            v = seq[self._seq_pos[i]]
            self._seq_pos[i] += 1
            return v
        buf = self._buf[i]
        if not buf:  # draws come in blocks: one generator call per 64 ores
            buf.extend(self._rngs[i].integers(self.N, size=64).tolist()[::-1])
        return buf.pop()

    def ore_index(self, ore_id: str) -> int:
        for j, o in enumerate(self.pool):
            if o.id == ore_id:
                return j
        raise ValueError(
            f"ore {ore_id!r} is not in the pool ({', '.join(o.id for o in self.pool)})"
        )

    def reset_env(
        self, i: int, rng: np.random.Generator | None = None, sequence: list[str] | None = None
    ) -> None:
        """Start a new episode in env ``i`` (with a new generator, or a fixed sequence)."""
        if rng is not None:
            self._rngs[i] = rng
            self._buf[i] = []
        self._seqs[i] = [self.ore_index(s) for s in sequence] if sequence is not None else None
        self._seq_pos[i] = 0
        self.bins[i] = 0
        self.steps[i] = 0
        self.placed[i] = 0
        self.misfits[i] = 0
        self.dangerous[i] = 0
        self.done[i] = False
        self.history[i] = []
        self.cur[i] = self._draw(i)
        self.nxt[i] = self._draw(i)
        self._refresh(torch.tensor([i], device=self.device))
        if self.cur[i] < 0:
            self.done[i] = True

    def reset(self, seeds: list[int] | None = None) -> None:
        for i in range(self.B):
            rng = np.random.default_rng(None if seeds is None else seeds[i])
            self.reset_env(i, rng)

    # ------------------------------------------------------------------ derived state
    def _refresh(self, idx: torch.Tensor) -> None:
        """Recompute the all-pool overlap counts of the bins ``idx`` (after a change).

        Kept unrounded (float32 sums of 0/1 products, off by < 1e-3 at most); "fits" is
        ``< 0.5`` and the counts of the ores actually observed are rounded in ``_ore_counts``.
        """
        self._counts[idx] = overlap_counts(
            self.bins[idx], self._pool_kernels, shared=True, exact=False
        )

    def _ore_counts(self, which: torch.Tensor) -> torch.Tensor:
        """``(B, 4, L, W)`` counts of ore ``which[b]`` (-1 gives 'nothing fits')."""
        B = self.B
        j = which.clamp(min=0)
        idx = (4 * j)[:, None] + torch.arange(4, device=self.device)[None]
        c = torch.round(self._counts[torch.arange(B, device=self.device)[:, None], idx])
        return torch.where((which >= 0)[:, None, None, None], c, torch.ones_like(c))

    def landing(self) -> torch.Tensor:
        """``(B, 4, W)`` landing rows of the current ores."""
        return landing_from_counts(self._ore_counts(self.cur))

    def action_masks(self) -> torch.Tensor:
        """``(B, 4W)`` bool mask of the current ores."""
        return self._mask(self.landing())

    def _mask(self, land: torch.Tensor) -> torch.Tensor:
        """The action mask from the current ores' landing rows (computed once per state)."""
        uniq = self.bank.unique[self.cur.clamp(min=0)] & (self.cur >= 0)[:, None]
        return mask_from_landing(land, uniq)

    def observe(self) -> dict[str, torch.Tensor]:
        """Observation tensors: ``bin (B,L,W)``, ``nfm (B,4,L,W)``, ``action_mask (B,4W)``, and
        ``next_nfm (B,4,L,W)`` in OP-2s (all ones when no next ore is known)."""
        areas = self.bank.areas
        c = self._ore_counts(self.cur)  # one gather for both the NFM and the mask
        obs = {
            "bin": self.bins,
            "nfm": c / areas[self.cur.clamp(min=0)][:, None, None, None],
            "action_mask": self._mask(landing_from_counts(c)),
        }
        if self.mode == "op2s":
            c = self._ore_counts(self.nxt)
            obs["next_nfm"] = torch.clamp(
                c / areas[self.nxt.clamp(min=0)][:, None, None, None], max=1.0
            )
        return obs

    def pd(self) -> torch.Tensor:
        """Packing density (Eq. 1) of each bin."""
        return self.bins.sum(dim=(1, 2)) / (self.L * self.W)

    # ------------------------------------------------------------------ step
    def step(self, actions: torch.Tensor) -> StepResult:
        """Apply one action per env. Envs already done are left alone (reward 0)."""
        B, W = self.B, self.W
        a = actions.to(self.device).long()
        active = ~self.done
        land = self.landing()
        mask = self._mask(land)
        valid = mask[torch.arange(B, device=self.device), a.clamp(0, 4 * W - 1)]
        valid = valid & (a >= 0) & (a < 4 * W) & active
        k, y = a.clamp(0, 4 * W - 1) // W, a.clamp(0, 4 * W - 1) % W
        x = land[torch.arange(B, device=self.device), k, y]
        reward = torch.zeros(B, device=self.device)
        if valid.any():
            vi = valid.nonzero()[:, 0]
            terms = (
                placement_terms(
                    self.bins[vi],
                    self.bank,
                    self.cur[vi],
                    k[vi, None],
                    x[vi, None],
                    y[vi, None],
                    paper=self.reward_cfg.scheme == "paper",  # "ours" reads none of Eq. 7's
                )
                if self.reward_cfg.reads_terms
                else {}  # "area": the density gained alone
            )
            area = self.bank.areas[self.cur[vi]][:, None]
            reward[vi] = combine(terms, self.reward_cfg, area, self.L * self.W)[:, 0]
            kern = self.bank.kernels[self.cur[vi]]
            self.bins[vi] = place_batched(self.bins[vi], kern, k[vi], x[vi], y[vi])
            self._refresh(vi)
        bad = active & ~valid
        reward[bad] = -self.reward_cfg.dangerous_penalty
        self.dangerous += bad.long()
        self.placed += valid.long()
        self.steps += active.long()
        terminated = torch.zeros(B, dtype=torch.bool, device=self.device)
        if valid.any():
            fits = (self._counts < 0.5).reshape(B, self.N, -1).any(dim=2).cpu().numpy()  # (B, N)
            cur_l, nxt_l, a_l = self.cur.tolist(), self.nxt.tolist(), a.tolist()
            for i in valid.nonzero()[:, 0].tolist():
                self.history[i].append((cur_l[i], a_l[i]))
                if not fits[i].any():
                    terminated[i] = True
                    continue
                cur, nxt = nxt_l[i], self._draw(i)
                while cur >= 0 and not fits[i, cur]:
                    self.misfits[i] += 1
                    cur, nxt = nxt, self._draw(i)
                self.cur[i], self.nxt[i] = cur, nxt
                if cur < 0:
                    terminated[i] = True
        for i in bad.nonzero()[:, 0].tolist():
            self.history[i].append((int(self.cur[i]), int(a[i])))
        truncated = active & ~terminated & (self.steps >= self.max_steps)
        self.done |= terminated | truncated
        return StepResult(reward, terminated, truncated, valid, self.pd(), land)

    # ------------------------------------------------------------------ helpers
    def ore(self, j: int) -> Ore | None:
        return self.pool[j] if j >= 0 else None

    def reset_done(self) -> list[int]:
        """Start a new episode (same generator, stream continues) in every env that is done."""
        idx = self.done.nonzero()[:, 0].tolist()
        for i in idx:
            self.reset_env(i)
        return idx
