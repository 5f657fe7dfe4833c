"""Candidate placements, their after-states and cheap per-candidate features, batched.

Why this file is long: the incremental next-ore terms (:func:`after_terms`) sit beside the
from-scratch reference they are tested against (:func:`next_ore_terms`) and the ore bank
whose cached tables both read; split apart, each would import the others' internals.

The unit of the search baselines (:mod:`orepack.policies.search`) and of the after-state agent
(:mod:`orepack.agent.net`) is the *candidate placement*: a feasible action ``a = k*W + y`` of
the current ore, landing on its row ``x`` (the largest feasible x, as the env places it).
Everything here works on C candidates of any number of bins at once, in torch, with no Python
loop over actions:

* :func:`expand`: the feasible candidates of B bins (optionally only the top-K by edges in
  contact), their after-states ``(C, L, W)`` and the ore's cells ``(C, L, W)``;
* :func:`next_ore_terms`: per candidate, the best contact (edges) of each possible next ore on
  the after-state over its landing-row placements (0 when it fits nowhere), whether it fits,
  and a "fits here" map (the share of the next ores' rotations that fit at each cell);
* :func:`coverage` / :func:`after_coverage`: per after-state, the cells that some position
  where some rotation of some pool ore fits covers, and the *dead* cells (empty and covered by
  no such position: no ore of the pool can ever fill them), from scratch and incrementally.

This module sits below both users (the search baselines and the agent import it; it imports
neither), with :func:`pool_bank` and the batched playouts of :mod:`orepack.playouts`.

Edges are counted in unit edges (an ore edge touching a wall or an occupied cell counts 1), the
quantity greedy-contact maximises.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .nfm import KernelBank, landing_np, place_batched
from .reward import contact_edges, placement_terms

__all__ = [
    "OreBank",
    "Candidates",
    "expand",
    "after_terms",
    "next_ore_terms",
    "bl_key",
    "observed",
    "neighbours",
    "pool_bank",
    "Coverage",
    "coverage",
    "after_coverage",
    "fit_maps",
    "spread",
    "dead_penalised",
]


def neighbours(a: torch.Tensor, wall: float = 1.0) -> torch.Tensor:
    """Occupied-4-neighbour count of every cell of ``(..., H, W)`` float maps, cells outside
    counting ``wall``: the correlation with the 3x3 cross, as four shifted adds (several
    times faster on CPU than a convolution)."""
    p = F.pad(a, (1, 1, 1, 1), value=wall)
    return p[..., :-2, 1:-1] + p[..., 2:, 1:-1] + p[..., 1:-1, :-2] + p[..., 1:-1, 2:]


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
        # caches keyed by ore indices: valid until the bank is rebuilt (its size s may change)
        self._rot: dict[tuple[int, ...], tuple[torch.Tensor, torch.Tensor]] = {}
        self._spectra: dict[tuple, torch.Tensor] = {}
        self._pairs: dict[tuple, torch.Tensor] = {}
        self.pool_kernels, self.pool_owner = self.rotations(self.pool)
        self.n = n

    def rotations(self, ores: list[int] | tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """The distinct rotations of ``ores`` ``(K, s, s)`` and the position in ``ores`` of
        the ore each belongs to ``(K,)`` (cached)."""
        key = tuple(int(j) for j in ores)
        if key not in self._rot:
            pos, kern = [], []
            for i, j in enumerate(key):
                for k in range(4):
                    if bool(self.bank.unique[j, k]):
                        pos.append(i)
                        kern.append(self.kernels[j, k])
            self._rot[key] = torch.stack(kern), torch.tensor(pos, dtype=torch.long)
        return self._rot[key]

    def spectrum(self, ores: tuple[int, ...], Hp: int, Wp: int) -> torch.Tensor:
        """The conjugate real FFT ``(K, Hp, Wp//2+1)`` of the rotations of ``ores`` (cached),
        for :func:`correlate`."""
        key = (ores, Hp, Wp)
        if key not in self._spectra:
            if len(self._spectra) > 64:
                self._spectra.clear()
            kern, _ = self.rotations(ores)
            self._spectra[key] = torch.fft.rfft2(kern, s=(Hp, Wp)).conj()
        return self._spectra[key]

    def pair_maps(
        self, ores: tuple[int, ...], placed: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """What placing rotation k of an ore does to the next ores ``ores``: two tables
        ``(N, 4, P*P, K)`` over the bank's N ores (filled for the ``placed`` bank indices),
        with ``P = 2s+1``, for the K rotations of ``ores`` with their corner at offset
        ``(i // P - s, i % P - s)`` from the placed ore's corner: ``free[o, k, i]`` (bool)
        the placed ore does not overlap that rotation there, and ``cont[o, k, i]`` the
        contact counts it adds (computed once per placed ore, cached).

        Both counts are linear in the bin (the contact plane is the occupied-4-neighbour count
        of the bin padded with walls, and a placement only adds cells), so the counts on an
        after-state are the bin's counts plus these maps, shifted to the placement; counts are
        non-negative, so a rotation fits on the after-state where it fits on the bin and is
        ``free`` of the placed ore.
        """
        if ores not in self._pairs:
            s = self.kernels.shape[-1]
            K = self.rotations(ores)[0].shape[0]
            shape = (len(self._mats), 4, (2 * s + 1) ** 2, K)
            self._pairs[ores] = (
                torch.zeros(shape, dtype=torch.bool),
                torch.zeros(shape),
                torch.zeros(len(self._mats), dtype=torch.bool),
            )
        over_t, cont_t, done = self._pairs[ores]
        todo = placed[~done[placed]].unique()
        if len(todo):
            s = self.kernels.shape[-1]
            kern, _ = self.rotations(ores)
            ore = self.kernels[todo].flatten(0, 1)[:, None]  # (T*4, 1, s, s)
            over = F.conv2d(F.pad(ore, (s, s, s, s)), kern[:, None])  # (T*4, K, 2s+1, 2s+1)
            occ = neighbours(F.pad(ore, (1, 1, 1, 1)), wall=0.0)  # rows -1..s of the ore box
            cont = F.conv2d(F.pad(occ, (s - 1,) * 4), kern[:, None])
            for t, m in ((over_t, over < 0.5), (cont_t, cont)):
                t[todo] = m.flatten(2).transpose(1, 2).reshape(len(todo), 4, -1, m.shape[1])
            done[todo] = True
        return over_t, cont_t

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

    def take(self, idx: torch.Tensor) -> Candidates:
        """The candidates ``idx`` (indices into these), of the same bins."""
        f = {k: v[idx] for k, v in vars(self).items() if k != "count"}
        return Candidates(**f, count=torch.bincount(f["env"], minlength=len(self.count)))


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
    edges = torch.round(contact_edges(b, bank.bank, ore, k_all, x_all, y_all))
    bl = bl_key(k_all, x_all.clamp(min=0), y_all, W)
    if top_k is not None and top_k < A:
        score = torch.where(mask, edges * (4 * W * L + 1) + bl, torch.full_like(edges, -1.0))
        top = score.topk(top_k, dim=1).indices.sort(dim=1).values  # (B, K) in action order
    else:
        top = torch.arange(A)[None].expand(B, A)
    env, j = mask.gather(1, top).nonzero(as_tuple=True)  # the feasible ones, as mask.nonzero
    act = top[env, j]
    k, y = act // W, act % W
    x = x_all[env, act]
    ore_c = ore[env]
    # the other terms only for the candidates kept
    terms = placement_terms(
        b,
        bank.bank,
        ore,
        k_all.gather(1, top),
        x_all.gather(1, top),
        y_all.gather(1, top),
        paper=False,
    )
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
        holes=torch.round(terms["gap"][env, j] * area),
        height=terms["height"][env, j],
        after=after,
        cells=after - base,
        ore=ore_c,
        bl=bl[env, act],
        count=torch.bincount(env, minlength=B),
    )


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


def _fft_len(n: int) -> int:
    """An FFT length of at least ``n``: the next power of two when it is at most a quarter
    longer (several times faster than other lengths with torch's CPU FFT), else
    :func:`_fft_size`."""
    p = 1 << (n - 1).bit_length()
    return p if 4 * p <= 5 * n else _fft_size(n)


def correlate(
    planes: torch.Tensor, kernels: torch.Tensor, L: int, W: int, spectrum=None
) -> torch.Tensor:
    """``(P, 1, L+s-1, W+s-1)`` planes correlated with ``(K, s, s)`` kernels -> ``(P, K, L, W)``.

    A direct 2-D convolution for small kernels; for kernels of 8x8 and more (library 2's ores
    are up to 20x20) through real FFTs of the padded plane (several times faster; float32 error
    far below the 0.5 that decides "fits"). ``spectrum(Hp, Wp)``, when given, returns the
    kernels' cached transform (:meth:`OreBank.spectrum`).
    """
    s = kernels.shape[-1]
    if s < 8:
        return F.conv2d(planes, kernels[:, None])
    Hp, Wp = (_fft_size(n) for n in planes.shape[-2:])
    kf = spectrum(Hp, Wp) if spectrum else torch.fft.rfft2(kernels, s=(Hp, Wp)).conj()
    pf = torch.fft.rfft2(planes[:, 0], s=(Hp, Wp))  # zero-padded: no wrap-around below L, W
    # the inverse in two passes, the rows cut to L between them: a quarter less work than
    # irfft2 on the whole padded plane (the rows below L are never read)
    out = torch.fft.ifft(pf[:, None] * kf[None], dim=-2)[:, :, :L]
    return torch.fft.irfft(out, n=Wp, dim=-1)[:, :, :, :W]


def _planes(bins: torch.Tensor, s: int) -> torch.Tensor:
    """``(B, L, W)`` bins -> ``(2B, 1, L+s-1, W+s-1)``: the bins padded with walls (overlap
    plane), then their occupied-4-neighbour counts (walls count; contact plane)."""
    a = bins.float()[:, None]
    occn = neighbours(a)
    return torch.cat(
        [F.pad(a, (0, s - 1, 0, s - 1), value=1.0), F.pad(occn, (0, s - 1, 0, s - 1))], dim=0
    )


def _best_contacts(
    over: torch.Tensor, cont: torch.Tensor, owner: torch.Tensor, n: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Overlap and contact counts ``(c, K, L, W)`` of K rotations -> the best contact of each
    of the n ores over its landing-row placements ``(c, n)`` (0 when it fits nowhere), whether
    it fits ``(c, n)``, and the fit map ``(c, K, L, W)`` bool."""
    c, K, L, _ = over.shape
    rows = torch.arange(L).view(L, 1)
    fit = over < 0.5
    land = torch.where(fit, rows, -1).amax(dim=-2)  # (c, K, W)
    e = cont.gather(2, land.clamp(min=0)[:, :, None, :]).squeeze(2)
    e = torch.where(land >= 0, e, torch.full_like(e, -1.0)).amax(dim=2)  # (c, K)
    best = torch.full((c, n), -1.0).scatter_reduce(
        1, owner[None].expand(c, K), e, reduce="amax", include_self=True
    )
    return best.clamp(min=0).round(), best >= 0, fit


def next_ore_terms(
    after: torch.Tensor,
    kernels: torch.Tensor,
    owner: torch.Tensor,
    n: int,
    chunk: int = 256,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best contact of each of n possible next ores on each after-state, from scratch (one
    correlation per after-state; :func:`after_terms` gets the same from the bin before the
    placement, incrementally).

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
    outs = []
    for i in range(0, C, chunk):
        a = after[i : i + chunk]
        c = a.shape[0]
        out = correlate(_planes(a, s), kernels.float(), L, W)  # (2c, K, L, W)
        best, fits, fit = _best_contacts(out[:c], out[c:], owner, n)
        outs.append((best, fits, fit.float().sum(dim=1) / K))
    return tuple(torch.cat([o[j] for o in outs]) for j in range(3))


@dataclass
class AfterTerms:
    """The next ores' terms on C after-states (:func:`after_terms`)."""

    best: torch.Tensor  # (C, n) best edges in contact (0 when the ore fits nowhere)
    fits: torch.Tensor  # (C, n) bool
    # (C, 1 + len(map_ores), L, W) rotations that fit at each cell: of all the ores, then of
    # each ore position of map_ores
    fit_count: torch.Tensor
    rotations: torch.Tensor  # (n,) distinct rotations of each ore
    map_ores: tuple[int, ...] = ()
    # (B, K, L, W) bool: where each rotation fits on the bins before the placements (what
    # after_coverage starts from: handed over, it is not correlated twice)
    fit_bins: torch.Tensor | None = None

    def fitmap(self, j: int | None = None) -> torch.Tensor:
        """``(C, L, W)`` share of the rotations (of ore position ``j``, one of ``map_ores``, or
        of all) that fit."""
        if j is None:
            return self.fit_count[:, 0] / self.rotations.sum()
        return self.fit_count[:, 1 + self.map_ores.index(j)] / self.rotations[j]


def _rows(t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``t[i0, i1, ..., :]`` for flat indices ``idx`` over all but the last dimension of
    ``t``: ``idx.shape + (t.shape[-1],)``."""
    K = t.shape[-1]
    return t.reshape(-1, K).index_select(0, idx.reshape(-1)).view(*idx.shape, K)


def _rev_cummax(v: torch.Tensor, dim: int) -> torch.Tensor:
    return torch.flip(torch.cummax(torch.flip(v, [dim]), dim).values, [dim])


def after_terms(
    bins: torch.Tensor,
    c: Candidates,
    bank: OreBank,
    ores: tuple[int, ...],
    maps: bool = True,
    chunk: int = 256,
    map_ores: tuple[int, ...] = (),
) -> AfterTerms:
    """:func:`next_ore_terms` of the next ores ``ores`` (bank indices) on the after-states of
    candidates ``c`` of ``bins (B, L, W)``, computed incrementally. Equal to
    :func:`next_ore_terms` on ``c.after`` (tested), at a fraction of its cost.

    The overlap and contact counts of each bin are correlated once. A placement changes them
    only in a ``(2s+1)^2`` window around its corner, by its ore's pair maps
    (:meth:`OreBank.pair_maps`), so per candidate only that window's overlap counts are
    computed; outside it the bin's values hold: each window column's deepest fitting row below
    the window is the bin's, the one above it a per-bin prefix maximum, and the best column
    left / right of the window a per-bin prefix / suffix maximum of the bin's contacts.
    ``maps`` adds the per-cell fit counts of all the ores' rotations, and of each ore
    position in ``map_ores`` alone (``AfterTerms.fitmap``; the search baselines need only
    ``best`` and ``fits``, ``maps=False``: ``fit_count`` is then empty).
    """
    B, L, W = bins.shape
    n = len(ores)
    kern, owner = bank.rotations(ores)
    K, s = kern.shape[0], kern.shape[-1]
    rots = torch.zeros(n).index_add_(0, owner, torch.ones(K))
    C = len(c)
    if C == 0:
        z = torch.zeros(0, n)
        return AfterTerms(z, z.bool(), torch.zeros(0, 1 + len(map_ores), L, W), rots, map_ores)
    out = correlate(_planes(bins, s), kern, L, W, lambda h, w: bank.spectrum(ores, h, w))
    # channel-last (B, L, W, K): a window gathers whole K-vectors per cell
    over_b, cont_b = out[:B].permute(0, 2, 3, 1), out[B:].permute(0, 2, 3, 1)
    rows = torch.arange(L).view(1, L, 1, 1)
    fit_b = over_b < 0.5  # (B, L, W, K)
    f = torch.where(fit_b, rows, -1)  # the row where it fits, else -1
    land_b = f.amax(dim=1)  # (B, W, K) deepest fitting row (>= t iff any fits at or below t)
    # [b, y, k, t]: the deepest fitting row < t (rows last: cummax is fastest on that layout)
    ft = f.permute(0, 2, 3, 1).contiguous()
    above = torch.cat([torch.full((B, W, K, 1), -1), torch.cummax(ft, 3).values], dim=3)
    e_b = cont_b.gather(1, land_b.clamp(min=0)[:, None]).squeeze(1)
    e_b = torch.where(land_b >= 0, e_b, -1.0)
    negc = torch.full((B, 1, K), -1.0)
    left = torch.cat([negc, torch.cummax(e_b, 1).values], dim=1)  # [t]: best column < t
    right = torch.cat([_rev_cummax(e_b, 1), negc], dim=1)  # [t]: best column >= t
    P = 2 * s + 1
    ar = torch.arange(P)
    # where each rotation fits on the bin, + a sink cell (index L*W) where it never fits: the
    # window cells outside the bin read it
    ob = torch.cat([fit_b.reshape(B, L * W, K), torch.zeros(B, 1, K, dtype=torch.bool)], dim=1)
    pair_free, pair_cont = bank.pair_maps(ores, c.ore.unique())  # (N, 4, P*P, K) each
    kk = torch.arange(K).view(1, 1, K)
    rank8 = torch.arange(1, P + 1, dtype=torch.uint8).view(1, P, 1, 1)  # P <= 2*20+1 < 256
    if maps:
        # the rotations of each ore are consecutive (bank.rotations): each map sums a slice
        start = torch.searchsorted(owner, torch.arange(n + 1)).tolist()
        spans = [(0, K)] + [(start[j], start[j + 1]) for j in map_ores]
        q = len(spans)

        def counts(fit: torch.Tensor) -> torch.Tensor:  # (..., K) bool -> (..., q) counts
            return torch.stack([fit[..., a:b].sum(dim=-1) for a, b in spans], dim=-1).float()

        fc_b = counts(fit_b).permute(0, 3, 1, 2).reshape(B, q, L * W)
        fc_b = torch.cat([fc_b, torch.zeros(B, q, 1)], dim=2)  # + a sink for outside cells
    outs = []
    for i0 in range(0, C, chunk):
        sl = slice(i0, i0 + chunk)
        env, x, y, o, k = c.env[sl], c.x[sl], c.y[sl], c.ore[sl], c.k[sl]
        cc = len(env)
        e1 = env.view(cc, 1)
        x0 = (x - s).view(cc, 1, 1)  # the window's first row in the bin
        Xw = (x0.view(cc, 1) + ar[None]).view(cc, P, 1)  # window rows / columns in the bin
        Y = y[:, None] - s + ar[None]  # (cc, P)
        Yc = Y.clamp(0, W - 1)
        inb = (Xw >= 0) & (Xw < L) & ((Y >= 0) & (Y < W)).view(cc, 1, P)
        cell_b = torch.where(inb, Xw * W + Y.view(cc, 1, P), L * W).view(cc, P * P)
        # where the rotations fit on the after-state in the window: on the bin and free of
        # the placed ore (the contact counts are read only at the landing rows, below);
        # index_select on flattened rows, several times faster than advanced indexing
        ok_ = o * 4 + k
        fit_w = _rows(ob, e1 * (L * W + 1) + cell_b)
        fit_w &= pair_free.flatten(0, 1).index_select(0, ok_)
        fit_w = fit_w.view(cc, P, P, K)
        # deepest fitting window row of each column: 1 + its index (0: none)
        deep = (fit_w.to(torch.uint8) * rank8).amax(dim=1).long()  # (cc, P cols, K)
        land_w = torch.where(deep > 0, x0 + deep - 1, -1)
        lo = _rows(land_b, e1 * W + Yc)  # deepest fit below the window, if it is below it
        lo = torch.where(lo > (x + s).view(cc, 1, 1), lo, -1)
        t = (x - s).clamp(min=0).view(cc, 1, 1)
        hi = above.take(((e1[:, :, None] * W + Yc[:, :, None]) * K + kk) * (L + 1) + t)
        in_w = (lo < 0) & (land_w >= 0)
        land = torch.where(lo >= 0, lo, torch.where(land_w >= 0, land_w, hi))  # (cc, P, K)
        # the contact at the landing row: the bin's, + the placed ore's when it is in the window
        e = cont_b.take(((e1[:, :, None] * L + land.clamp(min=0)) * W + Yc[:, :, None]) * K + kk)
        cell = (land_w - x0).clamp(0, P - 1) * P + ar.view(1, P, 1)  # window cell at land_w
        pc = pair_cont.take((ok_.view(cc, 1, 1) * (P * P) + cell) * K + kk)
        e = e + torch.where(in_w, pc, 0.0)
        ok = (land >= 0) & ((Y >= 0) & (Y < W))[:, :, None]
        e = torch.where(ok, e, -1.0).amax(dim=1)  # (cc, K) best over the window's columns
        lft = left[env, (y - s).clamp(min=0)]  # (cc, K) best column left of the window
        rgt = right[env, (y + s + 1).clamp(max=W)]  # and right of it
        e = torch.maximum(e, torch.maximum(lft, rgt))
        best = torch.full((cc, n), -1.0).scatter_reduce(
            1, owner[None].expand(cc, K), e, reduce="amax", include_self=True
        )
        if maps:
            cnt_w = counts(fit_w.reshape(cc, -1, K))  # (cc, P*P, q)
            fc = fc_b[env].scatter(2, cell_b[:, None].expand(cc, q, P * P), cnt_w.transpose(1, 2))
            fc = fc[:, :, : L * W].view(cc, q, L, W)
        else:
            fc = torch.zeros(cc, 0, 0, 0)
        outs.append((best.clamp(min=0).round(), best >= 0, fc))
    fb = fit_b.permute(0, 3, 1, 2)
    if len(outs) == 1:
        return AfterTerms(*outs[0], rots, map_ores, fb)
    return AfterTerms(*(torch.cat([o[j] for o in outs]) for j in range(3)), rots, map_ores, fb)


# ---------------------------------------------------------------------------- coverage
#
# A cell of a bin is *covered* when some position where some rotation of some pool ore fits
# (does not overlap an occupied cell or a wall: any corner with NFM 0, not only the landing
# rows) puts an ore cell on it; an empty cell that is not covered is *dead*: no ore of the
# pool can ever be placed on it, since the bin only fills. The covered-count map is the fit
# maps' transposed correlation with the ore kernels (each fitting corner spreads its
# rotation's cells): ``N[z] = sum_k sum_d ker_k[d] * fit_k[z - d]``.

#: most complex values a transform chunk of :func:`spread` holds (2 MB: chunks that stay in
#: the cache are faster than larger ones)
_SPREAD_VALUES = 1 << 18


@dataclass
class Coverage:
    """Coverage of C after-states by the positions where a pool ore fits (:func:`coverage`).

    ``dead_count`` and ``dead_share`` (dead cells over the bin's cells, ``L*W``: the packing
    density the bin can no longer reach) are derived from ``dead``.
    """

    covered: torch.Tensor  # (C, L, W) bool: some fitting position of a pool ore covers it
    dead: torch.Tensor  # (C, L, W) bool: empty and not covered
    # (C, L, W) bool: covered by a landing-row position (the deepest fitting row of each
    # rotation and column: the placements the env would make now); None unless asked for
    landing: torch.Tensor | None = None
    # (B,) float: the dead cells of each bin before its placements (after_coverage only)
    before: torch.Tensor | None = None

    @property
    def dead_count(self) -> torch.Tensor:
        """``(C,)`` dead cells of each after-state (float)."""
        return self.dead.flatten(1).sum(dim=1).float()

    @property
    def dead_share(self) -> torch.Tensor:
        """``(C,)`` dead cells over the bin's cells."""
        L, W = self.dead.shape[-2:]
        return self.dead_count / float(L * W)


def fit_maps(after: torch.Tensor, bank: OreBank, ores: tuple[int, ...]) -> torch.Tensor:
    """``(C, K, L, W)`` bool: rotation ``j`` of the distinct rotations of ``ores``
    (:meth:`OreBank.rotations`) fits with its corner at each cell of ``after (C, L, W)`` (its
    no-fit matrix is 0 there), from scratch."""
    C, L, W = after.shape
    kern, _ = bank.rotations(ores)
    s = kern.shape[-1]
    planes = F.pad(after.float()[:, None], (0, s - 1, 0, s - 1), value=1.0)
    return correlate(planes, kern, L, W, lambda h, w: bank.spectrum(ores, h, w)) < 0.5


def spread(
    fit: torch.Tensor,
    bank: OreBank,
    ores: tuple[int, ...],
    size: tuple[int, int] | None = None,
) -> torch.Tensor:
    """The transposed correlation of ``fit (c, K, H, V)`` (K maps of corners, one per distinct
    rotation of ``ores``) with the rotations: ``(c, H', V')``, how many (rotation, corner)
    pairs of ``fit`` cover each cell ``[0, H') x [0, V')`` of the corners' frame (``size =
    (H', V')``, at most ``(H + s - 1, V + s - 1)``; default ``(H, V)``).

    A direct convolution for kernels under 8x8, through real FFTs summed over the rotations
    for larger ones (the kernels' transforms are :meth:`OreBank.spectrum`'s; float32 error
    far below the 0.5 that decides "covered")."""
    c, K, H, V = fit.shape
    Ho, Vo = size or (H, V)
    kern, _ = bank.rotations(ores)
    s = kern.shape[-1]
    if Ho > H + s - 1 or Vo > V + s - 1:
        raise ValueError(f"spread: size {(Ho, Vo)} beyond the full convolution of {(H, V)}")
    f = fit.float()
    if c == 0:
        return torch.zeros(0, Ho, Vo)
    if s < 8:
        f = F.pad(f, (s - 1, max(0, Vo - V), s - 1, max(0, Ho - H)))
        return F.conv2d(f, kern.flip(-2, -1)[None])[:, 0, :Ho, :Vo]
    Hp, Vp = _fft_len(H + s - 1), _fft_len(V + s - 1)  # no wrap-around into [0, H+s-1)
    kf = bank.spectrum(ores, Hp, Vp).conj().resolve_conj()  # a convolution here
    step = max(1, _SPREAD_VALUES // (K * Hp * (Vp // 2 + 1)))
    out = []
    for i in range(0, c, step):
        ff = torch.fft.rfft2(f[i : i + step], s=(Hp, Vp))
        out.append(torch.fft.irfft2((ff * kf[None]).sum(dim=1), s=(Hp, Vp))[:, :Ho, :Vo])
    return torch.cat(out)


def _landing_only(fit: torch.Tensor) -> torch.Tensor:
    """``fit (c, K, L, W)`` kept at the deepest fitting row of each rotation and column."""
    L = fit.shape[-2]
    rows = torch.arange(L).view(L, 1)
    land = torch.where(fit, rows, -1).amax(dim=-2, keepdim=True)  # (c, K, 1, W)
    return fit & (rows == land)


def coverage(
    after: torch.Tensor,
    bank: OreBank,
    ores: tuple[int, ...],
    landing: bool = False,
    chunk: int = 64,
) -> Coverage:
    """Coverage of ``after (C, L, W)`` by the positions where the pool ores ``ores`` (bank
    indices) fit, from scratch (:func:`after_coverage` gets the same from the bin before each
    placement, incrementally). ``landing`` adds the coverage by the landing-row positions
    only."""
    C, L, W = after.shape
    cov, lan = [], []
    for i in range(0, C, chunk):
        a = after[i : i + chunk]
        fit = fit_maps(a, bank, ores)
        cov.append(spread(fit, bank, ores) > 0.5)
        if landing:
            lan.append(spread(_landing_only(fit), bank, ores) > 0.5)
    covered = torch.cat(cov) if cov else torch.zeros(0, L, W, dtype=torch.bool)
    land = (torch.cat(lan) if lan else torch.zeros(0, L, W, dtype=torch.bool)) if landing else None
    return Coverage(covered, (after < 0.5) & ~covered, land)


def after_coverage(
    bins: torch.Tensor,
    c: Candidates,
    bank: OreBank,
    ores: tuple[int, ...],
    landing: bool = False,
    chunk: int = 64,
    fit_b: torch.Tensor | None = None,
) -> Coverage:
    """:func:`coverage` of the after-states of candidates ``c`` of ``bins (B, L, W)``,
    computed incrementally: equal to ``coverage(c.after, ...)`` (tested).

    Each bin's fit maps and covered counts are computed once. A placement removes, from the
    positions where a pool rotation fits, only those that overlap its ore: corners in the
    ``(2s+1)^2`` window around its own (its ore's pair maps, :meth:`OreBank.pair_maps`), so
    the after-state's covered counts are the bin's minus the removed positions' spread,
    which touches only the ``3s x 3s`` cells around the placement (one small transposed
    correlation per candidate instead of one over the whole bin). ``landing`` (the landing-row
    coverage, whose rows move anywhere in the window's columns) builds each after-state's fit
    maps (the bin's with the window's removed) and spreads them whole.
    """
    B, L, W = bins.shape
    C = len(c)
    kern, _ = bank.rotations(ores)
    K, s = kern.shape[0], kern.shape[-1]
    if C == 0:
        z = torch.zeros(0, L, W, dtype=torch.bool)
        return Coverage(z, z, z if landing else None, torch.zeros(B))
    # (B, K, L, W); given by after_terms of the same ores (AfterTerms.fit_bins) when it ran
    fit_b = fit_maps(bins, bank, ores) if fit_b is None else fit_b
    n_b = spread(fit_b, bank, ores)  # (B, L, W)
    P = 2 * s + 1
    ar = torch.arange(P)
    # channel-last, + a sink cell (index L*W) where nothing fits: window cells outside read it
    ob = torch.cat(
        [fit_b.permute(0, 2, 3, 1).reshape(B, L * W, K), torch.zeros(B, 1, K, dtype=torch.bool)],
        dim=1,
    )
    n_flat = torch.cat([n_b.reshape(B, L * W), torch.zeros(B, 1)], dim=1)
    pair_free, _ = bank.pair_maps(ores, c.ore.unique())  # (N, 4, P*P, K)
    Q = 3 * s  # the spread of the window's corners: cells -s .. 2s-1 from the placement
    aq = torch.arange(Q)
    cov, lan = [], []
    for i0 in range(0, C, chunk):
        sl = slice(i0, i0 + chunk)
        env, x, y, o, k = c.env[sl], c.x[sl], c.y[sl], c.ore[sl], c.k[sl]
        cc = len(env)
        X, Y = x[:, None] - s + ar[None], y[:, None] - s + ar[None]  # (cc, P)
        inb = ((X >= 0) & (X < L))[:, :, None] & ((Y >= 0) & (Y < W))[:, None, :]
        cell = torch.where(inb, X[:, :, None] * W + Y[:, None, :], L * W).view(cc, P * P)
        fit_w = _rows(ob, env[:, None] * (L * W + 1) + cell)  # (cc, P*P, K)
        free = pair_free.flatten(0, 1).index_select(0, o * 4 + k)
        removed = (fit_w & ~free).view(cc, P, P, K).permute(0, 3, 1, 2)
        # the removed positions' spread over cells -s .. 2s-1 from the placement: window
        # index e + s holds the corner at offset e, so spread's cell i is offset i - s
        lost = spread(removed, bank, ores, size=(Q, Q))  # (cc, Q, Q)
        XQ, YQ = x[:, None] - s + aq[None], y[:, None] - s + aq[None]  # (cc, Q)
        inq = ((XQ >= 0) & (XQ < L))[:, :, None] & ((YQ >= 0) & (YQ < W))[:, None, :]
        cq = torch.where(inq, XQ[:, :, None] * W + YQ[:, None, :], L * W).view(cc, Q * Q)
        n = n_flat[env].scatter_add(1, cq, -lost.reshape(cc, Q * Q))
        cov.append(n[:, : L * W].view(cc, L, W) > 0.5)
        if landing:
            fa = ob[env].scatter(1, cell[:, :, None].expand(cc, P * P, K), fit_w & free)
            fa = fa[:, : L * W].view(cc, L, W, K).permute(0, 3, 1, 2)
            lan.append(spread(_landing_only(fa), bank, ores) > 0.5)
    covered = torch.cat(cov)
    dead_b = ((bins < 0.5) & (n_b < 0.5)).flatten(1).sum(dim=1).float()
    return Coverage(
        covered, (c.after < 0.5) & ~covered, torch.cat(lan) if landing else None, dead_b
    )


#: the dead-cell penalty's weight, in contact edges per dead cell (screened on screen seeds:
#: docs/heuristics.md, "Dead cells"): dead-contact's, expectimax-dead's and the playouts'
DEAD_WEIGHT = 1.0


def dead_penalised(
    bins: torch.Tensor,
    c: Candidates,
    bank: OreBank,
    ores: tuple[int, ...],
    score: torch.Tensor,
    weight: float,
    batch: int = 12,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``score - weight * dead cells of the after-state`` of candidates ``c`` of ``bins``,
    computed only where it can decide each bin's argmax.

    ``score (C,)`` (float64) is the candidates' score without the penalty. A placement never
    makes a dead cell live (it only removes fitting positions), so a candidate's penalised
    score is at most ``score - weight * dead cells of its bin``; candidates are scored in
    rounds of at most ``batch`` a bin, best bound first, until no unscored one's bound
    reaches its bin's best penalised score. The argmax of the result (first index on ties)
    is the argmax of the penalty over every candidate (tested).

    Returns the penalised score ``(C,)`` (``-inf`` where it was not needed) and the dead
    cells ``(C,)`` (NaN there).
    """
    B = bins.shape[0]
    C = len(c)
    out = torch.full((C,), -torch.inf, dtype=torch.float64)
    dead = torch.full((C,), torch.nan)
    if C == 0:
        return out, dead
    if weight == 0:
        return score.double().clone(), dead
    fit_b = fit_maps(bins, bank, ores)  # once: every round's after_coverage starts from it
    d0 = spread(fit_b, bank, ores) < 0.5
    d0 = (d0 & (bins < 0.5)).flatten(1).sum(dim=1).double()  # (B,) the bins' dead cells
    bound = score.double() - float(weight) * d0[c.env]
    # candidates in order of bin, then bound (best first): rank r within its bin
    order = torch.argsort(-bound, stable=True)
    order = order[torch.argsort(c.env[order], stable=True)]
    rank = torch.empty(C, dtype=torch.long)
    first = torch.cumsum(c.count, 0) - c.count
    rank[order] = torch.arange(C) - first[c.env[order]]
    done = torch.zeros(C, dtype=torch.bool)
    best = torch.full((B,), -torch.inf, dtype=torch.float64)
    r0 = 0
    while True:
        # the unscored candidates that can still reach their bin's best, a batch a bin
        todo = ~done & (bound >= best[c.env]) & (rank < r0 + batch)
        if not bool(todo.any()):
            if not bool((~done & (bound >= best[c.env])).any()):
                break
            r0 += batch
            continue
        idx = todo.nonzero()[:, 0]
        n = after_coverage(bins, c.take(idx), bank, ores, fit_b=fit_b).dead_count
        dead[idx] = n
        out[idx] = score.double()[idx] - float(weight) * n.double()
        done[idx] = True
        best = torch.full((B,), -torch.inf, dtype=torch.float64).scatter_reduce(
            0, c.env, out, reduce="amax"
        )
        r0 += batch
    return out, dead


def pool_bank(library, instance: str | None) -> OreBank:
    """The kernel bank of the pool that ``instance`` (or the whole library; a name, a file or
    a :class:`~orepack.ores.Library`) draws from."""
    from .ores import resolve_instance

    _, pool, _, _ = resolve_instance(library or "library1", instance)
    return OreBank([o.matrix for o in pool])
