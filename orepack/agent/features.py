"""Candidate placements, their after-states and cheap per-candidate features, batched.

The unit of the search baselines (:mod:`orepack.policies.search`) and of the after-state agent
(:mod:`orepack.agent.net`) is the *candidate placement*: a feasible action ``a = k*W + y`` of
the current ore, landing on its row ``x`` (the largest feasible x, as the env places it).
Everything here works on C candidates of any number of bins at once, in torch, with no Python
loop over actions:

* :func:`expand`: the feasible candidates of B bins (optionally only the top-K by edges in
  contact), their after-states ``(C, L, W)`` and the ore's cells ``(C, L, W)``;
* :func:`contact_maps`: edges in contact with walls/occupied cells of every position of every
  rotation, one 2-D correlation of the occupancy (walls included) with the ore's edge kernels;
* :func:`next_ore_terms`: per candidate, the best contact (edges) of each possible next ore on
  the after-state over its landing-row placements (0 when it fits nowhere), whether it fits,
  and a "fits here" map (the share of the next ores' rotations that fit at each cell).

Edges are counted in unit edges (an ore edge touching a wall or an occupied cell counts 1), the
quantity greedy-contact maximises.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ..nfm import KernelBank, overlap_counts, place_batched
from ..reward import placement_terms

__all__ = ["OreBank", "Candidates", "expand", "contact_maps", "next_ore_terms", "bl_key"]


class OreBank:
    """A kernel bank of a pool of ore matrices, with lookup by matrix (unknown ones are added).

    ``pool`` are the indices of the ores that can come next (the pool of the instance); ores
    added later by :meth:`index` (an ore outside the pool, shown by a caller) are not in it.
    """

    def __init__(self, matrices: list[np.ndarray]):
        self._mats: list[np.ndarray] = []
        self._keys: dict[bytes, int] = {}
        for m in matrices:
            self._add(m)
        self.pool = list(range(len(self._mats)))
        self._build()

    @staticmethod
    def _key(m: np.ndarray) -> bytes:
        m = np.ascontiguousarray(m, dtype=np.uint8)
        return bytes(m.shape) + m.tobytes()

    def _add(self, m: np.ndarray) -> int:
        k = self._key(m)
        if k not in self._keys:
            self._keys[k] = len(self._mats)
            self._mats.append(np.ascontiguousarray(m, dtype=np.uint8))
        return self._keys[k]

    def _build(self) -> None:
        self.bank = KernelBank.build(self._mats)
        s = self.bank.size
        n = len(self._mats)
        self.kernels = self.bank.kernels  # (N, 4, s, s)
        self.edges = self.bank.edges  # (N, 4, s+2, s+2)
        p = torch.tensor(self.pool, dtype=torch.long)
        self.pool_kernels = self.kernels[p].reshape(-1, s, s)
        self.pool_edges = self.edges[p].reshape(-1, s + 2, s + 2)
        self.pool_unique = self.bank.unique[p]
        self.n = n

    def index(self, m: np.ndarray) -> int:
        """Index of an ore matrix in the bank (added, and the bank rebuilt, if unknown)."""
        k = self._key(m)
        if k in self._keys:
            return self._keys[k]
        i = self._add(m)
        self._build()
        return i


def bl_key(k: torch.Tensor, x: torch.Tensor, y: torch.Tensor, W: int) -> torch.Tensor:
    """Bottom-left tie-break key (larger = deeper row, then smaller column, then smaller k),
    the same order as :meth:`orepack.policies.heuristics.OreScorer.bottom_left_key`."""
    return x.long() * (4 * W) + (W - 1 - y.long()) * 4 + (3 - k.long())


def contact_maps(bins: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """``(C, L, W)`` bins, ``(K, s+2, s+2)`` edge kernels -> ``(C, K, L, W)`` edges in contact
    with walls or occupied cells when the kernel's box has its upper-left corner at (x, y)
    (meaningful where the placement is feasible)."""
    C, L, W = bins.shape
    s2 = edges.shape[-1]
    wall = F.pad(bins.float()[:, None], (1, s2 - 1, 1, s2 - 1), value=1.0)
    out = F.conv2d(wall, edges[:, None].float())
    return out[:, :, :L, :W]


@dataclass
class Candidates:
    """C candidate placements of B bins (flat over bins)."""

    env: torch.Tensor  # (C,) long: which bin
    action: torch.Tensor  # (C,) long: a = k*W + y
    k: torch.Tensor  # (C,) long
    x: torch.Tensor  # (C,) long landing row
    y: torch.Tensor  # (C,) long
    edges: torch.Tensor  # (C,) float: edges in contact now
    holes: torch.Tensor  # (C,) float: one-cell holes the placement encloses
    height: torch.Tensor  # (C,) float: (x + h_k) / L
    after: torch.Tensor  # (C, L, W) float bins after the placement
    cells: torch.Tensor  # (C, L, W) float: the placed ore's cells
    ore: torch.Tensor  # (C,) long ore index in the bank
    bl: torch.Tensor  # (C,) long bottom-left key
    count: torch.Tensor  # (B,) long candidates per bin

    def __len__(self) -> int:
        return int(self.env.shape[0])


def expand(
    bins: torch.Tensor,
    bank: OreBank,
    ore: torch.Tensor,
    landing: torch.Tensor,
    mask: torch.Tensor,
    top_k: int | None = None,
) -> Candidates:
    """The feasible candidates of B bins, optionally only each bin's top-K by edges in contact
    (ties bottom-left), with their after-states.

    Args:
        bins: ``(B, L, W)``; ore: ``(B,)`` bank index of each bin's current ore;
        landing: ``(B, 4, W)`` landing rows; mask: ``(B, 4W)`` bool feasible actions.
        top_k: keep at most this many candidates per bin (None: all feasible).
    """
    B, L, W = bins.shape
    b = bins.float()
    A = 4 * W
    k_all = torch.arange(4).repeat_interleave(W)[None].expand(B, A)
    y_all = torch.arange(W).repeat(4)[None].expand(B, A)
    x_all = landing.reshape(B, A)
    terms = placement_terms(b, bank.bank, ore, k_all, x_all, y_all)
    per = bank.bank.perimeters[ore[:, None], k_all]
    edges = torch.round(terms["contact"] * per)
    bl = bl_key(k_all, x_all.clamp(min=0), y_all, W)
    score = torch.where(mask, edges * (4 * W * L + 1) + bl, torch.full_like(edges, -1.0))
    if top_k is not None and top_k < A:
        top = score.topk(top_k, dim=1).indices  # (B, K)
        keep = torch.zeros_like(mask)
        keep.scatter_(1, top, True)
        sel = keep & mask
    else:
        sel = mask
    env, act = sel.nonzero(as_tuple=True)
    k, y = act // W, act % W
    x = landing.reshape(B, A)[env, act]
    ore_c = ore[env]
    kern = bank.kernels[ore_c]  # (C, 4, s, s)
    base = b[env]
    after = place_batched(base, kern, k, x, y)
    area = bank.bank.areas[ore_c]
    return Candidates(
        env=env,
        action=act,
        k=k,
        x=x,
        y=y,
        edges=edges[env, act],
        holes=torch.round(terms["gap"][env, act] * area),
        height=terms["height"][env, act],
        after=after,
        cells=after - base,
        ore=ore_c,
        bl=bl[env, act],
        count=sel.sum(dim=1),
    )


def next_ore_terms(
    after: torch.Tensor,
    kernels: torch.Tensor,
    edges: torch.Tensor,
    unique: torch.Tensor,
    chunk: int = 256,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best contact of each of N possible next ores on each after-state.

    Args:
        after: ``(C, L, W)`` after-states.
        kernels: ``(4N, s, s)`` rotations of the N next ores (shared by every after-state), or
            ``(C, 4, s, s)`` one next ore per after-state (N = 1).
        edges: the matching edge kernels, ``(4N, s+2, s+2)`` or ``(C, 4, s+2, s+2)``.
        unique: ``(N, 4)`` or ``(C, 4)`` bool: rotation differs from the earlier ones.

    Returns:
        ``best (C, N)`` edges of the best landing-row placement (0 when it fits nowhere),
        ``fits (C, N)`` bool, and ``fitmap (C, L, W)``: the share of the next ores' unique
        rotations that fit with their corner at each cell.
    """
    C, L, W = after.shape
    per_cand = kernels.dim() == 4
    if C == 0:
        n = 1 if per_cand else kernels.shape[0] // 4
        z = torch.zeros(0, n)
        return z, z.bool(), torch.zeros(0, L, W)
    outs = []
    for i in range(0, C, chunk):
        a = after[i : i + chunk]
        c = a.shape[0]
        if per_cand:
            counts = overlap_counts(a, kernels[i : i + chunk], exact=False)  # (c, 4, L, W)
            wall = F.pad(a.float(), (1, edges.shape[-1] - 1, 1, edges.shape[-1] - 1), value=1.0)
            s2 = edges.shape[-1]
            cm = F.conv2d(
                wall.reshape(1, c, L + s2, W + s2),
                edges[i : i + chunk].reshape(c * 4, 1, s2, s2),
                groups=c,
            ).reshape(c, 4, L + 1, W + 1)[:, :, :L, :W]
            uq = unique[i : i + chunk][:, None, :]  # (c, 1, 4)
        else:
            counts = overlap_counts(a, kernels, shared=True, exact=False)  # (c, 4N, L, W)
            cm = contact_maps(a, edges)
            uq = unique[None]  # (1, N, 4)
        fit = counts < 0.5
        rows = torch.arange(L).view(L, 1)
        land = torch.where(fit, rows, -1).amax(dim=-2)  # (c, 4N, W)
        e = cm.gather(2, land.clamp(min=0)[:, :, None, :]).squeeze(2)  # (c, 4N, W)
        n = land.shape[1] // 4
        land = land.reshape(c, n, 4, W)
        ok = (land >= 0) & uq[..., None]
        e = torch.where(ok, e.reshape(c, n, 4, W), torch.full_like(e.reshape(c, n, 4, W), -1.0))
        best = e.amax(dim=(2, 3))
        fits = ok.any(dim=3).any(dim=2)
        best = torch.where(fits, best, torch.zeros_like(best))
        u = uq[..., None, None]  # (c or 1, n, 4, 1, 1)
        okmap = (fit.reshape(c, n, 4, L, W) & u).float().sum(dim=(1, 2))
        fitmap = okmap / u.float().sum(dim=(1, 2)).clamp(min=1)
        outs.append((best, fits, fitmap))
    return (
        torch.cat([o[0] for o in outs]),
        torch.cat([o[1] for o in outs]),
        torch.cat([o[2] for o in outs]),
    )
