"""Rollout search for the agent: each candidate after-state is played out on sampled ore
futures by a cheap batched base policy, the same futures for every candidate.

:class:`Rollouts` is a small batched copy of the episode rules of :mod:`orepack.vector`
(``PackEngine``) that starts from given after-states and draws its ores from given streams
instead of generators: after a placement, the episode ends when no ore of the pool fits; an
ore that fits nowhere is set aside and the next one of the stream comes. All R rollouts are
one batch, so each step is one batched decision of the base policy.

The base policy is greedy-contact (most ore edges in contact with walls or placed ores, ties
bottom-left), lookahead-contact with the playout's own next ore (over the top 8
placements by edges), or dead-contact (greedy-contact minus one edge per dead cell of the
after-state, :class:`orepack.policies.search.DeadContact`; the torch engine only, several
times a greedy-contact step), computed for all R bins at once. Common random numbers: candidate ``i`` and
candidate ``j`` are played on the same M streams, so the difference of their mean final PDs
carries no stream noise beyond what the base policy's reaction to it adds.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .candidates import (
    DEAD_WEIGHT,
    OreBank,
    _planes,
    bl_key,
    correlate,
    dead_penalised,
    expand,
    neighbours,
)
from .fastplay import MAX_WIDTH  # (numba itself loads with the first compiled playout)
from .nfm import landing_from_counts, mask_from_landing, overlap_counts, place_batched

__all__ = ["Rollouts", "greedy_contact_actions", "sample_streams"]


def correlate_by_ore(
    planes: torch.Tensor, ore: torch.Tensor, kernels: torch.Tensor, spectra: dict | None = None
):
    """``(C, P, L+s-1, W+s-1)`` planes, each correlated with the 4 rotations of its own ore:
    ``ore (C,)`` indexes ``kernels (N, 4, s, s)`` -> ``(C, P, 4, L, W)``. One shared
    convolution per distinct ore (faster on CPU than a grouped one per candidate); through
    FFTs for kernels of 8x8 and more (:func:`orepack.candidates.correlate`), the
    kernels' transforms kept in ``spectra`` (a dict owned by the caller, keyed by ore and
    size) when given."""
    C, P, Hp, Wp = planes.shape
    s = kernels.shape[-1]
    L, W = Hp - s + 1, Wp - s + 1
    out = torch.empty(C, P, 4, L, W)

    def corr(x: torch.Tensor, u: int) -> torch.Tensor:
        spec = None if spectra is None else _cached(spectra, u, kernels[u])
        n = x.shape[0]
        return correlate(x.reshape(n * P, 1, Hp, Wp), kernels[u].float(), L, W, spec).view(
            n, P, 4, L, W
        )

    if C < 2 or bool((ore[1:] >= ore[:-1]).all()):  # grouped by ore: slices, no scatter
        u, n = torch.unique_consecutive(ore, return_counts=True)
        a = 0
        for uu, nn in zip(u.tolist(), n.tolist(), strict=True):
            out[a : a + nn] = corr(planes[a : a + nn], uu)
            a += nn
        return out
    for u in torch.unique(ore).tolist():
        sel = (ore == u).nonzero()[:, 0]
        out[sel] = corr(planes[sel], u)
    return out


def _cached(spectra: dict, key, kernels: torch.Tensor):
    """A ``spectrum(Hp, Wp)`` callable for :func:`correlate` that keeps the transform of
    ``kernels (K, s, s)`` in ``spectra`` under ``(key, Hp, Wp)``."""

    def spectrum(Hp: int, Wp: int) -> torch.Tensor:
        k = (key, Hp, Wp)
        if k not in spectra:
            spectra[k] = torch.fft.rfft2(kernels.float(), s=(Hp, Wp)).conj()
        return spectra[k]

    return spectrum


def contact_keys(
    bins: torch.Tensor,
    ore: torch.Tensor,
    kernels: torch.Tensor,
    landing: torch.Tensor,
    mask: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Edges in contact ``(B, 4W)`` of every landing-row placement of each bin's ore, and
    greedy-contact's sort key (edges, then bottom-left; -1 where masked).

    The edges in contact of a feasible placement are the sum, over the ore's cells, of each
    cell's occupied (or wall) 4-neighbours, so one correlation of the bin's neighbour-count
    map with the ore's rotations gives them at every position.

    Args:
        bins: ``(B, L, W)``; ore ``(B,)``: each bin's ore, an index of ``kernels (N, 4, s,
            s)``; landing ``(B, 4, W)``; mask ``(B, 4W)``.
    """
    s = kernels.shape[-1]
    occn = neighbours(bins.float()[:, None])
    contact = correlate_by_ore(F.pad(occn, (0, s - 1, 0, s - 1)), ore, kernels)[:, 0]
    return keys_from_contact(contact, landing, mask)


def keys_from_contact(
    contact: torch.Tensor, landing: torch.Tensor, mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`contact_keys` from the contact maps ``(B, 4, L, W)`` (the neighbour-count map
    correlated with the ore's rotations)."""
    B, _, L, W = contact.shape
    x = landing.clamp(min=0)
    edges = contact.gather(2, x[:, :, None, :]).squeeze(2).round().reshape(B, 4 * W).double()
    k = torch.arange(4).repeat_interleave(W)[None].expand(B, 4 * W)
    y = torch.arange(W).repeat(4)[None].expand(B, 4 * W)
    key = edges * (4 * W * L + 1) + bl_key(k, x.reshape(B, 4 * W), y, W).double()
    return edges, torch.where(mask, key, torch.full_like(key, -1.0))


def greedy_contact_actions(
    bins: torch.Tensor,
    ore: torch.Tensor,
    kernels: torch.Tensor,
    landing: torch.Tensor,
    mask: torch.Tensor,
) -> torch.Tensor:
    """greedy-contact's action for each of B bins: the most edges in contact, ties
    bottom-left (the order of :class:`orepack.policies.heuristics.GreedyContact`); the
    arguments as :func:`contact_keys` (at least one feasible action per bin)."""
    return contact_keys(bins, ore, kernels, landing, mask)[1].argmax(dim=1)


def next_best_edges(
    after: torch.Tensor, ore: torch.Tensor, kernels: torch.Tensor, unique: torch.Tensor
) -> torch.Tensor:
    """Best edges in contact ``(C,)`` of each after-state's own next ore (``ore (C,)``
    indexes ``kernels (N, 4, s, s)``; ``unique (C, 4)``: its distinct rotations, all False
    for none) over its landing-row placements, 0 where it fits nowhere."""
    C, L, W = after.shape
    p = _planes(after, kernels.shape[-1])  # (2C, 1, ...): overlap planes, then contact planes
    out = correlate_by_ore(torch.cat([p[:C], p[C:]], dim=1), ore, kernels)
    rows = torch.arange(L).view(L, 1)
    land = torch.where(out[:, 0] < 0.5, rows, -1).amax(dim=-2)  # (C, 4, W)
    ok = (land >= 0) & unique[:, :, None]
    e = out[:, 1].gather(2, land.clamp(min=0)[:, :, None, :]).squeeze(2)
    e = torch.where(ok, e, torch.full_like(e, -1.0)).amax(dim=2).amax(dim=1)
    return e.clamp(min=0).round()


def lookahead_contact_actions(
    bins: torch.Tensor,
    ore: torch.Tensor,
    kernels: torch.Tensor,
    landing: torch.Tensor,
    mask: torch.Tensor,
    nxt: torch.Tensor,
    next_unique: torch.Tensor,
    top_k: int = 8,
) -> torch.Tensor:
    """lookahead-contact's action for each of B bins over its top-K placements by edges:
    edges now + the best edges of the bin's next ore (``nxt (B,)``, an index of
    ``kernels``) on the after-state, ties bottom-left. ``next_unique (B, 4)`` all False for a
    bin: no next ore (the term is 0)."""
    B, L, W = bins.shape
    edges, key = contact_keys(bins, ore, kernels, landing, mask)
    K = min(top_k, 4 * W)
    top = key.topk(K, dim=1).indices  # (B, K)
    bi, kk = (key.gather(1, top) >= 0).nonzero(as_tuple=True)
    a = top[bi, kk]
    k, y = a // W, a % W
    x = landing[bi, k, y]
    after = place_batched(bins[bi].float(), kernels[ore[bi]], k, x, y)
    nb = next_best_edges(after, nxt[bi], kernels, next_unique[bi])
    total = edges[bi, a] + nb.double()
    bl = key[bi, a] - edges[bi, a] * (4 * W * L + 1)
    score = torch.full((B, K), -1.0, dtype=torch.float64)
    score[bi, kk] = total * (4 * W * L + 1) + bl
    return top.gather(1, score.argmax(dim=1, keepdim=True))[:, 0]


def dead_contact_actions(
    bins: torch.Tensor,
    ore: torch.Tensor,
    bank: OreBank,
    landing: torch.Tensor,
    mask: torch.Tensor,
    weight: float,
) -> torch.Tensor:
    """dead-contact's action for each of B bins (``ore (B,)`` bank indices): every feasible
    placement's edges in contact minus ``weight`` per dead cell of its after-state (the
    pool's, :func:`orepack.candidates.dead_penalised`), ties bottom-left, the first on equal
    scores, as :class:`orepack.policies.search.DeadContact` decides."""
    B, L, W = bins.shape
    c = expand(bins, bank, ore, landing, mask)
    tie = c.bl.double() / float(4 * W * L + 1)
    s = dead_penalised(bins, c, bank, tuple(bank.pool), c.edges.double() + 1e-6 * tie, weight)[0]
    best = torch.full((B,), -torch.inf, dtype=torch.float64).scatter_reduce(
        0, c.env, s, reduce="amax"
    )
    first = torch.where(s == best[c.env], torch.arange(len(c)), len(c))
    pick = torch.full((B,), len(c), dtype=torch.long).scatter_reduce(0, c.env, first, reduce="amin")
    return c.action[pick]


#: the playouts' base policies (dead-contact: the torch engine only)
BASES = ("greedy-contact", "lookahead-contact", "dead-contact")
#: the playout engines: compiled (:mod:`orepack.fastplay`, the default) and batched torch (the
#: reference it is tested against)
ENGINES = ("numba", "torch")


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

    ``base``: the policy that plays them, greedy-contact, lookahead-contact (the next ore
    of the playout's own stream known, over the top ``top_k`` placements by edges) or
    dead-contact (its weight ``dead_weight``; always the torch engine: the compiled kernel
    has no coverage).
    """

    def __init__(
        self,
        bank: OreBank,
        base: str = "greedy-contact",
        top_k: int = 8,
        engine: str = "numba",
        dead_weight: float = DEAD_WEIGHT,
    ):
        if base not in BASES:
            raise ValueError(f"base must be one of {BASES}, not {base!r}")
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, not {engine!r}")
        self.base, self.top_k, self.engine = base, top_k, engine
        self.bank, self.dead_weight = bank, float(dead_weight)
        kb = bank.bank
        self.pool = torch.tensor(bank.pool, dtype=torch.long)
        self.N = len(bank.pool)
        self.kb = kb
        s = kb.size
        self.kernels = kb.kernels[self.pool].reshape(self.N * 4, s, s)
        self.unique = kb.unique[self.pool]
        self._spectra: dict = {}  # the kernels' FFTs (library 2's ores), per ore and size
        self._tables = None  # the compiled engine's tables of the pool (built on first use)
        self.placements = 0  # placements the last run made, over all its playouts

    def tables(self):
        """The pool's tables for the compiled engine (:class:`orepack.fastplay.PoolTables`)."""
        if self._tables is None:
            from .fastplay import PoolTables

            kb = self.kb
            self._tables = PoolTables(
                kb.kernels[self.pool].numpy(), kb.edges[self.pool].numpy(), self.unique.numpy()
            )
        return self._tables

    def _pool_fits(self, bins: torch.Tensor) -> torch.Tensor:
        """``(n, N)`` bool: pool ore j fits somewhere in bin i (one shared convolution with
        every pool rotation; cheap for small ores only, see :meth:`run`)."""
        c = overlap_counts(bins, self.kernels, shared=True, exact=False)
        return (c < 0.5).reshape(bins.shape[0], self.N, -1).any(dim=2)

    def run(
        self, after: torch.Tensor, streams: torch.Tensor, horizon: int | None = None
    ) -> torch.Tensor:
        """Final PDs ``(R,)`` of R playouts from ``after (R, L, W)``, playout ``r`` drawing
        its ores in order from ``streams[r]`` (pool positions ``(R, T)``), for at most
        ``horizon`` placements (None: to the end; a stream that runs out ends its playout).

        Each step computes the overlap counts of the current ore only. An ore that fits
        nowhere is marked as such for that playout (the bin only fills, so it never fits
        again) and is skipped when the stream brings it again; the playout ends when every
        ore of the pool is marked (no ore of the pool fits: the episode's end). For small
        ores (under 8x8, direct convolution) a miss also tests the whole pool at once, which
        marks every ore that no longer fits (fewer steps for large pools); for library 2's
        big ores (FFTs) that test costs more than the steps it saves.
        """
        R, L, W = after.shape
        if self.engine == "numba" and self.kb.size <= MAX_WIDTH and self.base != "dead-contact":
            from .fastplay import run_playouts

            filled, steps = run_playouts(
                self.tables(),
                after.numpy(),
                streams.numpy(),
                horizon,
                self.base == "lookahead-contact",
                self.top_k,
            )
            self.placements = int(steps.sum())
            return torch.from_numpy(filled.astype(np.float32) / np.float32(L * W))
        T = streams.shape[1]
        bins = after.float().clone()
        pos = torch.zeros(R, dtype=torch.long)
        placed = torch.zeros(R, dtype=torch.long)
        alive = torch.ones(R, dtype=torch.bool)
        unfit = torch.zeros(R, self.N, dtype=torch.bool)  # pool ore j fits nowhere in bin r
        rows, cols = torch.arange(R), torch.arange(T)
        s = self.kb.size
        while True:
            # skip the ores already known not to fit (set aside, as the env does): each
            # playout moves on to the first position at or after its own with an unmarked ore
            skip = alive & (pos < T) & unfit[rows, streams[rows, pos.clamp(max=T - 1)]]
            if bool(skip.any()):
                r = skip.nonzero()[:, 0]
                ok_at = ~unfit[r].gather(1, streams[r]) & (cols[None] >= pos[r, None])
                pos[r] = torch.where(ok_at.any(dim=1), ok_at.int().argmax(dim=1), T)
            alive &= (pos < T) & ~unfit.all(dim=1)
            if horizon is not None:
                alive &= placed < horizon
            idx = alive.nonzero()[:, 0]
            if not len(idx):
                break
            ore = self.pool[streams[idx, pos[idx]]]
            order = torch.argsort(ore, stable=True)  # grouped by ore for correlate_by_ore
            idx, ore = idx[order], ore[order]
            j = streams[idx, pos[idx]]
            b = bins[idx][:, None]
            planes = [F.pad(b, (0, s - 1, 0, s - 1), value=1.0)]
            if self.base == "greedy-contact":  # the contact maps in the same pass
                occn = neighbours(b)
                planes.append(F.pad(occn, (0, s - 1, 0, s - 1)))
            out = correlate_by_ore(torch.cat(planes, dim=1), ore, self.kb.kernels, self._spectra)
            land = landing_from_counts(out[:, 0])
            mask = mask_from_landing(land, self.unique[j])
            ok = mask.any(dim=1)
            if not bool(ok.all()):  # set the ore aside: it is skipped from now on
                miss = idx[~ok]
                unfit[miss, j[~ok]] = True
                if s < 8:  # small ores (direct convolution): test the whole pool at once
                    unfit[miss] |= ~self._pool_fits(bins[miss])
                idx, ore, land, mask, out = idx[ok], ore[ok], land[ok], mask[ok], out[ok]
                if not len(idx):
                    continue
            if self.base == "greedy-contact":
                a = keys_from_contact(out[:, 1], land, mask)[1].argmax(dim=1)
            elif self.base == "dead-contact":
                a = dead_contact_actions(bins[idx], ore, self.bank, land, mask, self.dead_weight)
            else:
                p2 = pos[idx] + 1
                j2 = streams[idx, p2.clamp(max=T - 1)]
                nu = self.unique[j2] & (p2 < T)[:, None]
                a = lookahead_contact_actions(
                    bins[idx], ore, self.kb.kernels, land, mask, self.pool[j2], nu, self.top_k
                )
            k, y = a // W, a % W
            x = land[torch.arange(len(idx)), k, y]
            bins[idx] = place_batched(bins[idx], self.kb.kernels[ore], k, x, y)
            pos[idx] += 1
            placed[idx] += 1
        self.placements = int(placed.sum())
        return bins.sum(dim=(1, 2)) / (L * W)
