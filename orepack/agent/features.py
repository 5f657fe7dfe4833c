"""Candidate placements, their after-states and cheap per-candidate features, batched.

The unit of the search baselines (:mod:`orepack.policies.search`) and of the after-state agent
(:mod:`orepack.agent.net`) is the *candidate placement*: a feasible action ``a = k*W + y`` of
the current ore, landing on its row ``x`` (the largest feasible x, as the env places it).
Everything here works on C candidates of any number of bins at once, in torch, with no Python
loop over actions:

* :func:`expand`: the feasible candidates of B bins (optionally only the top-K by edges in
  contact), their after-states ``(C, L, W)`` and the ore's cells ``(C, L, W)``;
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

from ..nfm import KernelBank, landing_np, place_batched
from ..reward import placement_terms

__all__ = ["OreBank", "Candidates", "expand", "next_ore_terms", "bl_key", "observed"]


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
        n = len(self._mats)
        self.kernels = self.bank.kernels  # (N, 4, s, s)
        self.edges = self.bank.edges  # (N, 4, s+2, s+2)
        self.pool_kernels, self.pool_owner = self.rotations(self.pool)
        self.n = n

    def rotations(self, ores: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        """The distinct rotations of ``ores`` ``(K, s, s)`` and the position in ``ores`` of
        the ore each belongs to ``(K,)``."""
        pos, kern = [], []
        for i, j in enumerate(ores):
            for k in range(4):
                if bool(self.bank.unique[j, k]):
                    pos.append(i)
                    kern.append(self.kernels[j, k])
        return torch.stack(kern), torch.tensor(pos, dtype=torch.long)

    def index(self, m: np.ndarray) -> int:
        """Index of an ore matrix in the bank (added, and the bank rebuilt, if unknown)."""
        k = self._key(m)
        if k in self._keys:
            return self._keys[k]
        i = self._add(m)
        self._build()
        return i


def observed(
    obs: dict[str, np.ndarray], info: dict, bank: OreBank
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One env observation as a batch of one for :func:`expand`: the bin ``(1, L, W)``, its
    landing rows ``(1, 4, W)`` (from the observation's NFM), the current ore's bank index
    ``(1,)`` and the action mask ``(1, 4W)``."""
    bins = torch.as_tensor(np.asarray(obs["bin"], dtype=np.float32))[None]
    landing = torch.from_numpy(landing_np(np.asarray(obs["nfm"])))[None]
    ore = torch.tensor([bank.index(info["ore_matrix"])])
    mask = torch.from_numpy(np.asarray(obs["action_mask"]).astype(bool))[None]
    return bins, landing, ore, mask


def bl_key(k: torch.Tensor, x: torch.Tensor, y: torch.Tensor, W: int) -> torch.Tensor:
    """Bottom-left tie-break key (larger = deeper row, then smaller column, then smaller k),
    the same order as :meth:`orepack.policies.heuristics.OreScorer.bottom_left_key`."""
    return x.long() * (4 * W) + (W - 1 - y.long()) * 4 + (3 - k.long())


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


_FFT_CACHE: dict[tuple, torch.Tensor] = {}


def _fft_size(n: int) -> int:
    """The smallest m >= n whose prime factors are 2, 3 and 5 (fast FFT sizes)."""
    m = n
    while True:
        r = m
        for p in (2, 3, 5):
            while r % p == 0:
                r //= p
        if r == 1:
            return m
        m += 1


def correlate(planes: torch.Tensor, kernels: torch.Tensor, L: int, W: int) -> torch.Tensor:
    """``(P, 1, L+s-1, W+s-1)`` planes correlated with ``(K, s, s)`` kernels -> ``(P, K, L, W)``.

    A direct 2-D convolution for small kernels; for kernels of 8x8 and more (library 2's ores
    are up to 20x20) through real FFTs of the padded plane, the kernels' transforms cached
    (several times faster; float32 error far below the 0.5 that decides "fits").
    """
    s = kernels.shape[-1]
    if s < 8:
        return F.conv2d(planes, kernels[:, None])
    Hp, Wp = (_fft_size(n) for n in planes.shape[-2:])
    key = (kernels.data_ptr(), tuple(kernels.shape), Hp, Wp)
    kf = _FFT_CACHE.get(key)
    if kf is None:
        if len(_FFT_CACHE) > 64:
            _FFT_CACHE.clear()
        kf = _FFT_CACHE[key] = torch.fft.rfft2(kernels, s=(Hp, Wp)).conj()
    pf = torch.fft.rfft2(planes[:, 0], s=(Hp, Wp))  # zero-padded: no wrap-around below L, W
    out = torch.fft.irfft2(pf[:, None] * kf[None], s=(Hp, Wp))
    return out[:, :, :L, :W]


def next_ore_terms(
    after: torch.Tensor,
    kernels: torch.Tensor,
    owner: torch.Tensor,
    n: int,
    chunk: int = 256,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best contact of each of n possible next ores on each after-state.

    Args:
        after: ``(C, L, W)`` after-states.
        kernels: ``(K, s, s)`` the distinct rotations of the n next ores (shared by every
            after-state); owner: ``(K,)`` long, the ore (0..n-1) of each rotation.

    Returns:
        ``best (C, n)`` edges in contact of the best landing-row placement (0 when it fits
        nowhere), ``fits (C, n)`` bool, and ``fitmap (C, L, W)``: the share of the K rotations
        that fit with their corner at each cell.

    The edges in contact of a feasible placement are the sum, over the ore's cells, of each
    cell's occupied (or wall) 4-neighbours (a neighbour inside the ore is free in the bin), so
    one correlation with the ore's own kernel gives them: the same pass as the overlap counts,
    on a second input plane.
    """
    C, L, W = after.shape
    K, s = kernels.shape[0], kernels.shape[-1]
    if C == 0:
        z = torch.zeros(0, n)
        return z, z.bool(), torch.zeros(0, L, W)
    cross = torch.tensor([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=torch.float32).view(1, 1, 3, 3)
    rows = torch.arange(L).view(L, 1)
    w = kernels[:, None].float()
    outs = []
    for i in range(0, C, chunk):
        a = after[i : i + chunk].float()[:, None]
        c = a.shape[0]
        occn = F.conv2d(F.pad(a, (1, 1, 1, 1), value=1.0), cross)
        planes = torch.cat(
            [F.pad(a, (0, s - 1, 0, s - 1), value=1.0), F.pad(occn, (0, s - 1, 0, s - 1))], dim=0
        )
        out = correlate(planes, w[:, 0], L, W)  # (2c, K, L, W)
        fit = out[:c] < 0.5
        land = torch.where(fit, rows, -1).amax(dim=-2)  # (c, K, W)
        e = out[c:].gather(2, land.clamp(min=0)[:, :, None, :]).squeeze(2)
        e = torch.where(land >= 0, e, torch.full_like(e, -1.0)).amax(dim=2)  # (c, K)
        best = torch.full((c, n), -1.0).scatter_reduce(
            1, owner[None].expand(c, K), e, reduce="amax", include_self=True
        )
        fits = best >= 0
        outs.append((best.clamp(min=0).round(), fits, fit.float().sum(dim=1) / K))
    return (
        torch.cat([o[0] for o in outs]),
        torch.cat([o[1] for o in outs]),
        torch.cat([o[2] for o in outs]),
    )
