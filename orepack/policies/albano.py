"""Albano and Sapuppo (1980): heuristic search over placement sequences, with full information.

Reading used here. Albano and Sapuppo pack irregular pieces by a search over the *order* in
which pieces are placed; each piece is put at the bottom-left position of the current layout,
and a partial layout is scored by the waste it leaves. On our grid:

* a node is a bin; its children are every (ore type of the pool, distinct rotation) placed
  bottom-left, i.e. by the environment's own landing rule (the deepest landing row over the
  columns, then the leftmost column) - so every plan replays exactly in the environment;
* the waste of a node is the number of free cells that no ore of the pool can cover any more
  in any rotation and position (computed exactly from the no-fit matrices: a cell is still
  coverable iff some feasible placement covers it). It is an A*-style bound: the final
  density of any completion is at most ``1 - waste / (L*W)``;
* a beam search keeps the ``beam`` children with the least waste (ties: more area packed,
  then a fixed order), depth by depth, until no ore fits; the best terminal bin is the plan.
  Identical bins reached by different orders are merged.

Full information: the planner chooses which ore comes next (with unlimited copies of each
type, like the episodes' draws with replacement). It is therefore **not** fed the random
sequence the online policies get: in ``orepack reproduce`` it is run once per instance and its
cell has one "episode" (the search is deterministic; ``seed`` is not used). A time limit
switches the rest of the search to beam width 1 (greedy) so that a plan always comes back.

``orepack evaluate --policy albano`` runs :class:`AlbanoPolicy`, the online use of the same
search: at each decision the current ore must go first (any allowed action), the search then
continues over the pool, and the policy plays the first action of the best plan. It knows the
pool but not the coming sequence.

Why this file is long: the search (:class:`AlbanoSearch`, the beam batched with its exact waste
bound), the offline planner and the online and sequence policies that re-run it share the
search's state and its waste computation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import OrepackError
from ..nfm import KernelBank, landing_from_counts, overlap_counts, place_batched
from ..ores import Library, Ore, resolve_instance
from .base import Decision, decision
from .plans import InstancePolicy, Plan, PlannedPlacement, current_ore_index
from .sequence import SequencePolicy

__all__ = ["AlbanoSearch", "solve_albano", "AlbanoPolicy", "POLICIES"]


@dataclass
class _Beam:
    bins: torch.Tensor  # (B, L, W) float32 0/1
    counts: torch.Tensor  # (B, N*4, L, W) overlap counts of every pool rotation
    waste: torch.Tensor  # (B,) long, free cells nothing can cover
    history: list[list[tuple[int, int, int, int]]]  # per node: (type, k, x, y) in order


class AlbanoSearch:
    """The beam search of one pool on one bin size (kernels built once)."""

    def __init__(self, pool: tuple[Ore, ...] | list[Ore], L: int, W: int):
        self.pool = tuple(pool)
        self.L, self.W = int(L), int(W)
        self.bank = KernelBank.build(self.pool)
        self.N = len(self.pool)
        s = self.bank.size
        self.s = s
        self.kernels = self.bank.kernels.reshape(self.N * 4, s, s)
        self.unique = self.bank.unique.reshape(self.N * 4)
        self.areas = self.bank.areas.repeat_interleave(4)  # (N*4,)

    # ------------------------------------------------------------------ node quantities
    def counts(self, bins: torch.Tensor, chunk: int = 64) -> torch.Tensor:
        """``(B, N*4, L, W)`` overlap counts (chunked to bound memory)."""
        return torch.cat(
            [
                overlap_counts(bins[i : i + chunk], self.kernels, shared=True)
                for i in range(0, bins.shape[0], chunk)
            ]
        )

    def waste(self, bins: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        """``(B,)`` free cells that no feasible placement of any pool rotation covers."""
        feas = ((counts == 0) & self.unique[None, :, None, None]).float()
        cov = F.conv_transpose2d(feas, self.kernels[:, None])[:, 0, : self.L, : self.W]
        return ((cov < 0.5) & (bins < 0.5)).sum(dim=(1, 2))

    def bottom_left(self, counts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """For every node and pool rotation: the bottom-left (x, y) and whether it exists.

        Returns ``x, y, ok``, each ``(B, N*4)``.
        """
        land = landing_from_counts(counts)  # (B, N*4, W), -1 where none
        W = self.W
        key = land * W + (W - 1 - torch.arange(W))  # deeper first, then leftmost
        y = key.argmax(dim=-1)
        x = land.gather(-1, y[..., None])[..., 0]
        ok = (x >= 0) & self.unique[None]
        return x, y, ok

    def expand(self, beam: _Beam, width: int) -> tuple[_Beam | None, list[int]]:
        """One depth: every child of every node, the ``width`` least wasteful kept.

        Returns the new beam (None when no node has a child) and the indices of the nodes of
        ``beam`` that have no child (terminal bins).
        """
        x, y, ok = self.bottom_left(beam.counts)
        terminal = [i for i in range(beam.bins.shape[0]) if not bool(ok[i].any())]
        par, rot = ok.nonzero(as_tuple=True)
        if len(par) == 0:
            return None, terminal
        t, k = rot // 4, rot % 4
        kern = self.bank.kernels[t]
        bins = place_batched(beam.bins[par], kern, k, x[par, rot], y[par, rot])
        # merge identical bins (different orders), keeping the first in a fixed order
        flat = bins.reshape(bins.shape[0], -1).to(torch.uint8).numpy()
        seen: dict[bytes, int] = {}
        keep = []
        for i, row in enumerate(flat):
            key = np.packbits(row).tobytes()
            if key not in seen:
                seen[key] = i
                keep.append(i)
        idx = torch.tensor(keep)
        bins, par, rot, t, k = bins[idx], par[idx], rot[idx], t[idx], k[idx]
        counts = self.counts(bins)
        waste = self.waste(bins, counts)
        filled = bins.sum(dim=(1, 2))
        order = sorted(
            range(len(idx)),
            key=lambda i: (int(waste[i]), -float(filled[i]), int(par[i]), int(rot[i])),
        )[:width]
        sel = torch.tensor(order)
        hist = [
            beam.history[int(par[i])]
            + [(int(t[i]), int(k[i]), int(x[par[i], rot[i]]), int(y[par[i], rot[i]]))]
            for i in order
        ]
        return _Beam(bins[sel], counts[sel], waste[sel], hist), terminal

    def root(self, occupied: np.ndarray | None = None) -> _Beam:
        b = torch.zeros(1, self.L, self.W)
        if occupied is not None:
            b[0] = torch.from_numpy(np.asarray(occupied, np.float32))
        c = self.counts(b)
        return _Beam(b, c, self.waste(b, c), [[]])

    def search(
        self,
        beam: _Beam,
        width: int,
        time_limit: float | None = None,
        max_nodes: int | None = None,
    ) -> tuple[torch.Tensor, list[tuple[int, int, int, int]], dict]:
        """Run the beam search from ``beam``; returns the best terminal bin, its history and
        statistics (depth, nodes, whether a limit cut the width to 1).

        ``max_nodes`` (kept nodes, deterministic) and ``time_limit`` (seconds) each switch the
        rest of the search to width 1 once exceeded."""
        t0 = time.perf_counter()
        best_bin, best_hist, best_fill = beam.bins[0], beam.history[0], -1.0
        nodes, depth, cut = 0, 0, False
        w = width
        cur: _Beam | None = beam
        while cur is not None:
            over_t = time_limit is not None and time.perf_counter() - t0 > time_limit
            over_n = max_nodes is not None and nodes >= max_nodes
            if not cut and (over_t or over_n):
                cut, w = True, 1
                cur = _Beam(cur.bins[:1], cur.counts[:1], cur.waste[:1], cur.history[:1])
            nxt, terminal = self.expand(cur, w)
            for i in terminal:
                f = float(cur.bins[i].sum())
                if f > best_fill:
                    best_bin, best_hist, best_fill = cur.bins[i], cur.history[i], f
            if nxt is not None:
                nodes += nxt.bins.shape[0]
                depth += 1
            cur = nxt
        return (
            best_bin,
            best_hist,
            {
                "depth": depth,
                "nodes": nodes,
                "time_cut": cut,
                "width": width,
                "search_s": time.perf_counter() - t0,
            },
        )


def solve_albano(
    library: str | Library,
    instance: str | None = None,
    bin: str | tuple[int, int] | None = None,
    beam: int = 8,
    time_limit: float | None = 120.0,
    seed: int = 0,
    max_nodes: int | None = None,
    widths: tuple[int, ...] | None = None,
) -> Plan:
    """Plan an instance with the Albano-Sapuppo beam search (full information, offline).

    Beam search is not monotonic in its width (a wider beam can end worse), so the search is
    run with width 1 and with ``beam`` and the better plan is kept; the greedy run is cheap.

    Args:
        library, instance, bin: what to pack.
        beam: beam width (1 = greedy: the least wasteful bottom-left placement each time).
        time_limit: seconds (per width) after which the search goes on with width 1.
        seed: unused (the search is deterministic); kept for a uniform planner signature.
        max_nodes: kept nodes (per width) after which the search goes on with width 1: a
            deterministic budget, unlike ``time_limit``.
        widths: the widths to run (default ``(1, beam)``).

    Returns:
        A :class:`~orepack.policies.plans.Plan` with the placements, the ore ``sequence`` and
        the env ``actions`` that replay it (``env.reset(options={"sequence": ...})``).
    """
    if beam < 1:
        raise OrepackError(f"beam width must be at least 1, got {beam}")
    lib, pool, (L, W), inst = resolve_instance(library, instance, bin)
    t0 = time.perf_counter()
    widths = tuple(widths or sorted({1, int(beam)}))
    runs = []
    with torch.inference_mode():
        s = AlbanoSearch(pool, L, W)
        for w in widths:
            best, hist, stats = s.search(s.root(), w, time_limit, max_nodes)
            runs.append((float(best.sum()), -w, best, hist, stats))
    fill, _, best, hist, stats = max(runs, key=lambda r: (r[0], r[1]))
    stats = {
        **stats,
        "runs": {r[4]["width"]: r[0] / (L * W) for r in runs},
        "time_cut_any": any(r[4]["time_cut"] for r in runs),
    }
    placements = [PlannedPlacement(pool[t].id, k, x, y) for (t, k, x, y) in hist]
    return Plan(
        method="albano",
        library=lib.name,
        instance=inst,
        bin=(L, W),
        placements=placements,
        pd=fill / (L * W),
        solve_s=time.perf_counter() - t0,
        status="cut" if stats["time_cut"] else "complete",
        sequence=[p.ore for p in placements],
        actions=[p.rotation * W + p.y for p in placements],
        extra=stats,
    )


class AlbanoPolicy(InstancePolicy):
    """Online use of the search, for ``orepack evaluate --policy albano``.

    The current ore must go first (every allowed action is a child of the root); the search
    then continues over the whole pool with bottom-left placements, and the policy plays the
    first action of the best plan. Full information on the pool, none on the sequence.
    """

    name = "albano"

    def __init__(self, *where: Any, beam: int = 4, time_limit: float | None = 5.0, **kw: Any):
        """``where``: library, instance, bin (:class:`InstancePolicy`)."""
        super().__init__(*where, **kw)
        self.search = AlbanoSearch(self.pool, *self.bin)
        self.beam, self.time_limit = int(beam), time_limit

    @torch.inference_mode()
    def decide(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Decision:
        mask = np.asarray(obs["action_mask"]).astype(bool)
        board = np.asarray(obs["bin"], np.float32)
        W = board.shape[1]
        t = current_ore_index("albano", self.bin, self.pool, board, info.get("ore"))
        acts = np.flatnonzero(mask)
        if len(acts) == 0:
            return decision(obs, info, 0)
        hist, waste = self.best_history(board, t, acts)
        first = hist[0]
        a = first[1] * W + first[3]
        scores = np.full(4 * W, -np.inf)
        scores[acts] = -waste.numpy().astype(np.float64)
        return decision(obs, info, int(a), scores=scores)

    @torch.inference_mode()
    def best_history(
        self, board: np.ndarray, t: int, acts: np.ndarray
    ) -> tuple[list[tuple[int, int, int, int]], torch.Tensor]:
        """The best plan from ``board`` whose first placement is pool ore ``t`` at one of the
        actions ``acts``: its (type, k, x, y) history and the waste after each first action."""
        board = np.asarray(board, np.float32)
        L, W = board.shape
        s = self.search
        k = torch.from_numpy(acts // W)
        y = torch.from_numpy(acts % W)
        land = landing_from_counts(s.counts(torch.from_numpy(board)[None])[0, 4 * t : 4 * t + 4])
        x = land[k, y]
        n = len(acts)
        bins = place_batched(
            torch.from_numpy(board)[None].expand(n, L, W),
            s.bank.kernels[t][None].expand(n, -1, -1, -1),
            k,
            x,
            y,
        )
        counts = s.counts(bins)
        waste = s.waste(bins, counts)
        order = sorted(range(n), key=lambda i: (int(waste[i]), i))[: self.beam]
        sel = torch.tensor(order)
        beam = _Beam(
            bins[sel],
            counts[sel],
            waste[sel],
            [[(t, int(k[i]), int(x[i]), int(y[i]))] for i in order],
        )
        _, hist, _ = s.search(beam, self.beam, self.time_limit)
        return hist, waste


class AlbanoSequencePolicy(SequencePolicy):
    """The paper's protocol for Albano (§4.4): the episode's own sequence, in arrival order,
    planned with a rolling horizon (``orepack evaluate --policy albano-seq``).

    At each decision the ores are the current one and the next ``horizon - 1`` of the
    episode's stream (known: full information on the sequence, see
    :mod:`orepack.policies.sequence`), in that order. A beam search places them one by one:
    the children of a node are the allowed actions of the next ore (the environment's landing
    rule; an ore that fits nowhere is a misfit and the node goes on unchanged), the
    ``branch`` best by contact (greedy-contact's score, ties bottom-left) per node; the
    ``beam`` children with the least waste (free cells no pool ore can still cover, as in
    :class:`AlbanoSearch`) are kept. The policy plays the first action of the best node at
    the horizon (least waste, then most area) and plans again at the next decision.
    """

    name = "albano-seq"

    def __init__(self, *where: Any, horizon: int = 4, beam: int = 4, branch: int = 8, **kw: Any):
        """``where``: library, instance, bin (:class:`InstancePolicy`)."""
        self.horizon, self.beam, self.branch = horizon, beam, branch
        super().__init__(*where, **kw)
        self.search = AlbanoSearch(self.pool, *self.bin)
        self.horizon, self.beam, self.branch = int(horizon), int(beam), int(branch)
        self.last_plan: list[tuple[int, int, int, int]] = []

    def check(self) -> None:
        if min(self.horizon, self.beam, self.branch) < 1:
            raise OrepackError("albano-seq: horizon, beam and branch must be at least 1")

    def _children(
        self, bins: torch.Tensor, counts: torch.Tensor, t: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The ``branch`` best allowed actions of ore ``t`` on each node: parent, k, x, y."""
        from ..nfm import mask_from_landing
        from ..reward import all_candidates, placement_terms

        s, W = self.search, self.bin[1]
        B = bins.shape[0]
        land = landing_from_counts(counts[:, 4 * t : 4 * t + 4])  # (B, 4, W)
        mask = mask_from_landing(land, s.bank.unique[t][None].expand(B, -1))
        k, x, y = all_candidates(land)
        ore = torch.full((B,), t, dtype=torch.long)
        terms = placement_terms(bins, s.bank, ore, k, x, y)
        edges = terms["contact"] * s.bank.perimeters[t][k]
        kk = torch.arange(4).repeat_interleave(W)
        yy = torch.arange(W).repeat(4)
        bl = x.long() * (4 * W) + (W - 1 - yy) * 4 + (3 - kk)
        score = edges.double().round() * (4 * W * (self.bin[0] + 1)) + bl.double()
        score = torch.where(mask, score, torch.full_like(score, -torch.inf))
        top = score.topk(min(self.branch, 4 * W), dim=1)
        par = torch.arange(B)[:, None].expand_as(top.indices)
        ok = torch.isfinite(top.values)
        a = top.indices[ok]
        par = par[ok]
        return par, a // W, x[par, a], a % W

    @torch.inference_mode()
    def plan(
        self, board: np.ndarray, window: list[int], first_actions: np.ndarray | None = None
    ) -> tuple[list[tuple[int, int, int, int]], float]:
        """Beam search over the ``window`` ores (pool indices, in order) from ``board``.

        Returns the best node's placements ``(type, k, x, y)`` in order (misfits left out)
        and its waste."""
        s = self.search
        L, W = self.bin
        bins = torch.from_numpy(np.asarray(board, np.float32))[None]
        counts = s.counts(bins)
        waste = s.waste(bins, counts)
        hist: list[list[tuple[int, int, int, int]]] = [[]]
        for t in window:
            par, k, x, y = self._children(bins, counts, t)
            has = torch.zeros(bins.shape[0], dtype=torch.bool)
            has[par] = True
            if len(par) == 0:
                continue  # a misfit in every node: the next ore comes
            kern = s.bank.kernels[t][None].expand(len(par), -1, -1, -1)
            cb = place_batched(bins[par], kern, k, x, y)
            cc = s.counts(cb)
            cw = s.waste(cb, cc)
            ch = [
                hist[int(p)] + [(t, int(kk), int(xx), int(yy))]
                for p, kk, xx, yy in zip(
                    par.tolist(), k.tolist(), x.tolist(), y.tolist(), strict=True
                )
            ]
            # nodes where ore t fits nowhere carry on unchanged (a misfit)
            stay = (~has).nonzero()[:, 0]
            if len(stay):
                cb = torch.cat([cb, bins[stay]])
                cc = torch.cat([cc, counts[stay]])
                cw = torch.cat([cw, waste[stay]])
                ch += [hist[int(i)] for i in stay.tolist()]
            filled = cb.sum(dim=(1, 2))
            seen: set[bytes] = set()
            order = []
            for i in sorted(range(len(ch)), key=lambda i: (int(cw[i]), -float(filled[i]), i)):
                key = np.packbits(cb[i].to(torch.uint8).numpy()).tobytes()
                if key in seen:
                    continue
                seen.add(key)
                order.append(i)
                if len(order) == self.beam:
                    break
            sel = torch.tensor(order)
            bins, counts, waste = cb[sel], cc[sel], cw[sel]
            hist = [ch[i] for i in order]
        return hist[0], float(waste[0])

    def decide(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Decision:
        board, acts, window = self.turn(obs, info)
        if len(acts) == 0:
            return decision(obs, info, 0)
        board = board.astype(np.float32)
        W = board.shape[1]
        hist, waste = self.plan(board, window)
        self.last_plan = hist
        if not hist or hist[0][0] != window[0]:
            return decision(obs, info, int(acts[0]))  # cannot happen: the mask has an action
        a = hist[0][1] * W + hist[0][3]
        return decision(
            obs, info, int(a), extra={"horizon": len(window), "plan": len(hist), "waste": waste}
        )


#: Policies for ``make_policy`` (``orepack evaluate --policy albano``).
POLICIES = {"albano": AlbanoPolicy, "albano-seq": AlbanoSequencePolicy}
