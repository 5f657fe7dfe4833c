"""Rollout search for the agent: each candidate after-state is played out on sampled ore
futures by a cheap batched base policy, the same futures for every candidate.

:class:`Rollouts` is a small batched copy of the episode rules of :mod:`orepack.vector`
(``PackEngine``) that starts from given after-states and draws its ores from given streams
instead of generators: after a placement, the episode ends when no ore of the pool fits; an
ore that fits nowhere is set aside and the next one of the stream comes. All R rollouts are
one batch, so each step is one batched decision of the base policy.

The base policy is greedy-contact (most ore edges in contact with walls or placed ores, ties
bottom-left), computed for all R bins at once. Common random numbers: candidate ``i`` and
candidate ``j`` are played on the same M streams, so the difference of their mean final PDs
carries no stream noise beyond what the base policy's reaction to it adds.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..nfm import landing_from_counts, mask_from_landing, overlap_counts, place_batched
from .features import OreBank, bl_key

__all__ = ["Rollouts", "greedy_contact_actions", "sample_streams"]


_CROSS = torch.tensor([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=torch.float32).view(1, 1, 3, 3)


def contact_keys(
    bins: torch.Tensor, kernels: torch.Tensor, landing: torch.Tensor, mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Edges in contact ``(B, 4W)`` of every landing-row placement of each bin's ore, and
    greedy-contact's sort key (edges, then bottom-left; -1 where masked).

    The edges in contact of a feasible placement are the sum, over the ore's cells, of each
    cell's occupied (or wall) 4-neighbours, so one correlation of the bin's neighbour-count
    map with the ore's rotations gives them at every position.

    Args:
        bins: ``(B, L, W)``; kernels: ``(B, 4, s, s)`` each bin's ore rotations;
            landing ``(B, 4, W)``; mask ``(B, 4W)``.
    """
    B, L, W = bins.shape
    s = kernels.shape[-1]
    occn = F.conv2d(F.pad(bins.float()[:, None], (1, 1, 1, 1), value=1.0), _CROSS)
    plane = F.pad(occn, (0, s - 1, 0, s - 1)).reshape(1, B, L + s - 1, W + s - 1)
    contact = F.conv2d(plane, kernels.reshape(B * 4, 1, s, s).float(), groups=B)
    contact = contact.reshape(B, 4, L, W)
    x = landing.clamp(min=0)
    edges = contact.gather(2, x[:, :, None, :]).squeeze(2).round().reshape(B, 4 * W).double()
    k = torch.arange(4).repeat_interleave(W)[None].expand(B, 4 * W)
    y = torch.arange(W).repeat(4)[None].expand(B, 4 * W)
    key = edges * (4 * W * L + 1) + bl_key(k, x.reshape(B, 4 * W), y, W).double()
    return edges, torch.where(mask, key, torch.full_like(key, -1.0))


def greedy_contact_actions(
    bins: torch.Tensor, kernels: torch.Tensor, landing: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """greedy-contact's action for each of B bins: the most edges in contact, ties
    bottom-left (the order of :class:`orepack.policies.heuristics.GreedyContact`); the
    arguments as :func:`contact_keys` (at least one feasible action per bin)."""
    return contact_keys(bins, kernels, landing, mask)[1].argmax(dim=1)


def next_best_edges(after: torch.Tensor, kernels: torch.Tensor, unique: torch.Tensor):
    """Best edges in contact ``(C,)`` of each after-state's own next ore (``kernels (C, 4,
    s, s)``, ``unique (C, 4)``) over its landing-row placements, 0 where it fits nowhere."""
    C, L, W = after.shape
    s = kernels.shape[-1]
    a = after.float()[:, None]
    occn = F.conv2d(F.pad(a, (1, 1, 1, 1), value=1.0), _CROSS)
    planes = torch.cat(
        [F.pad(a, (0, s - 1, 0, s - 1), value=1.0), F.pad(occn, (0, s - 1, 0, s - 1))], dim=1
    ).reshape(1, 2 * C, L + s - 1, W + s - 1)
    w = kernels.float()[:, None].expand(C, 2, 4, s, s).reshape(C * 8, 1, s, s)
    out = F.conv2d(planes, w, groups=2 * C).reshape(C, 2, 4, L, W)
    rows = torch.arange(L).view(L, 1)
    land = torch.where(out[:, 0] < 0.5, rows, -1).amax(dim=-2)  # (C, 4, W)
    ok = (land >= 0) & unique[:, :, None]
    e = out[:, 1].gather(2, land.clamp(min=0)[:, :, None, :]).squeeze(2)
    e = torch.where(ok, e, torch.full_like(e, -1.0)).amax(dim=2).amax(dim=1)
    return e.clamp(min=0).round()


def lookahead_contact_actions(
    bins: torch.Tensor,
    kernels: torch.Tensor,
    landing: torch.Tensor,
    mask: torch.Tensor,
    next_kernels: torch.Tensor,
    next_unique: torch.Tensor,
    top_k: int = 8,
) -> torch.Tensor:
    """lookahead-contact's action for each of B bins over its top-K placements by edges:
    edges now + the best edges of the bin's next ore on the after-state, ties bottom-left.
    ``next_unique`` all False: no next ore (the term is 0)."""
    B, L, W = bins.shape
    edges, key = contact_keys(bins, kernels, landing, mask)
    K = min(top_k, 4 * W)
    top = key.topk(K, dim=1).indices  # (B, K)
    bi, kk = (key.gather(1, top) >= 0).nonzero(as_tuple=True)
    a = top[bi, kk]
    k, y = a // W, a % W
    x = landing[bi, k, y]
    after = place_batched(bins[bi].float(), kernels[bi], k, x, y)
    total = edges[bi, a] + next_best_edges(after, next_kernels[bi], next_unique[bi]).double()
    bl = key[bi, a] - edges[bi, a] * (4 * W * L + 1)
    score = torch.full((B, K), -1.0, dtype=torch.float64)
    score[bi, kk] = total * (4 * W * L + 1) + bl
    return top.gather(1, score.argmax(dim=1, keepdim=True))[:, 0]


BASES = ("greedy-contact", "lookahead-contact")


def sample_streams(
    rng: np.random.Generator, n_pool: int, m: int, length: int, first: int = -1
) -> torch.Tensor:
    """``(m, length)`` ore streams drawn uniformly from the pool (as the env draws them);
    ``first >= 0`` fixes every stream's first ore (the known next ore in OP-2s)."""
    s = rng.integers(n_pool, size=(m, length))
    if first >= 0:
        s[:, 0] = first
    return torch.from_numpy(s).long()


class Rollouts:
    """Batched playouts from after-states on given ore streams.

    ``base``: the policy that plays them, greedy-contact or lookahead-contact (the next ore
    of the playout's own stream known, over the top ``top_k`` placements by edges).
    """

    def __init__(self, bank: OreBank, base: str = "greedy-contact", top_k: int = 8):
        if base not in BASES:
            raise ValueError(f"base must be one of {BASES}, not {base!r}")
        self.base, self.top_k = base, top_k
        kb = bank.bank
        self.pool = torch.tensor(bank.pool, dtype=torch.long)
        self.N = len(bank.pool)
        self.kb = kb
        s = kb.size
        self.kernels = kb.kernels[self.pool].reshape(self.N * 4, s, s)
        self.unique = kb.unique[self.pool]

    def _counts(self, bins: torch.Tensor) -> torch.Tensor:
        return overlap_counts(bins, self.kernels, shared=True, exact=False)

    def run(
        self, after: torch.Tensor, streams: torch.Tensor, horizon: int | None = None
    ) -> torch.Tensor:
        """Final PDs ``(R,)`` of R playouts from ``after (R, L, W)``, playout ``r`` drawing
        its ores in order from ``streams[r]`` (pool positions ``(R, T)``), for at most
        ``horizon`` placements (None: to the end; a stream that runs out ends its playout)."""
        R, L, W = after.shape
        T = streams.shape[1]
        bins = after.float().clone()
        pos = torch.zeros(R, dtype=torch.long)
        counts = self._counts(bins)
        alive = torch.ones(R, dtype=torch.bool)
        ar = torch.arange(R)
        steps = 0
        while True:
            fits = (counts < 0.5).reshape(R, self.N, -1).any(dim=2)  # (R, N)
            alive &= fits.any(dim=1)
            # ores that fit nowhere are set aside: advance to the next one that fits
            while True:
                cur = streams[ar, pos.clamp(max=T - 1)]
                skip = alive & (pos < T) & ~fits[ar, cur]
                if not skip.any():
                    break
                pos += skip.long()
            alive &= pos < T
            if not alive.any() or (horizon is not None and steps >= horizon):
                break
            idx = alive.nonzero()[:, 0]
            j = cur[idx]
            ch = (4 * j)[:, None] + torch.arange(4)[None]
            c = torch.round(counts[idx[:, None], ch])  # (n, 4, L, W)
            land = landing_from_counts(c)
            mask = mask_from_landing(land, self.unique[j])
            ore = self.pool[j]
            kern = self.kb.kernels[ore]
            if self.base == "greedy-contact":
                a = greedy_contact_actions(bins[idx], kern, land, mask)
            else:
                p2 = pos[idx] + 1
                j2 = streams[idx, p2.clamp(max=T - 1)]
                nu = self.unique[j2] & (p2 < T)[:, None]
                a = lookahead_contact_actions(
                    bins[idx], kern, land, mask, self.kb.kernels[self.pool[j2]], nu, self.top_k
                )
            k, y = a // W, a % W
            x = land[torch.arange(len(idx)), k, y]
            bins[idx] = place_batched(bins[idx], kern, k, x, y)
            counts[idx] = self._counts(bins[idx])
            pos[idx] += 1
            steps += 1
        return bins.sum(dim=(1, 2)) / (L * W)
