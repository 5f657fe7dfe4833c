"""Toledo's dotted-board model (Rodrigues and Toledo, 2017) solved with OR-Tools CP-SAT: the
offline, full-information baseline and our offline upper bound.

The model. The bin is a board of dots, one per cell. For every ore type ``t`` of the pool,
every distinct rotation ``k`` (duplicates of an earlier rotation are skipped, as in the action
mask) and every position ``(x, y)`` where ``rot_k`` lies inside the bin there is one binary
variable ``v[t, k, x, y]``. Each dot is covered at most once (``AddAtMostOne`` over the
variables whose ore covers it) and the objective maximises the covered area, so the optimum
divided by ``L*W`` is the best packing density any method could reach on the instance.

Full information, offline. Like the paper's exact methods, the model knows the pool and may
use any number of copies of each ore type (our episodes draw types with replacement until
nothing fits, so online policies also face an unbounded supply). It places each ore anywhere
inside the bin: it is *not* bound by the landing rule of the environment (an ore is lowered
to the deepest free row of its column). Every sequence-based method (online policies and the
Albano planner) is therefore bounded by the solver's upper bound, which is what makes that
bound an offline upper bound for the whole table.

How it is reported (``orepack reproduce``): one solve per instance, under a time limit
(deterministic CP-SAT time with one worker, so a run is reproducible); the table cell is the
density of the best solution found, and the solver's proven bound and the relative gap
``(bound - pd) / bound`` are reported beside it. It does not play the random sequences of the
online methods, so its cell has one "episode" and no confidence interval.

Large bins. On library 2 (up to 80 x 60 cells, ores of up to 20 x 20) the full model has
about 10^5 variables and 10^7 coverage terms, too big for a short solve on two cores. Above a
size budget the positions are restricted to a coarser dot grid (every ``g``-th row and
column); coverage is still checked on every cell, so the solution stays exactly feasible, but
the solver's bound then only bounds the restricted model: it is reported as
``restricted_bound`` and ``bound`` is left empty (``bound_valid = False``).

``orepack evaluate --policy toledo`` runs :class:`ToledoPolicy`, an online (rolling-horizon)
use of the same model: at every decision it re-solves from the current bin with the current
ore forced into one of the positions the landing rule allows, and plays that action.

Why this file is long: the CP-SAT model, its coverage grid and bounds, and the policy that
re-solves it with the current ore forced are one solver; apart they would share its internals.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import OrepackError
from ..nfm import landing_rows
from ..ores import Library, Ore, resolve_instance, unique_rotations
from .base import Decision, decision
from .plans import InstancePolicy, Plan, PlannedPlacement, current_ore_index
from .sequence import SequencePolicy

__all__ = [
    "solve_toledo",
    "ToledoPolicy",
    "ToledoSequencePolicy",
    "solve_window",
    "POLICIES",
    "plan_report",
]

#: Coverage terms (placements x ore area) above which the position grid is coarsened.
TERM_BUDGET = 1_500_000


def _candidates(
    pool: Sequence[Ore], L: int, W: int, free: np.ndarray, grid: int
) -> list[tuple[int, int, int, int, np.ndarray]]:
    """Every (type, rotation, x, y, covered flat cells) that fits the free cells."""
    out = []
    for t, o in enumerate(pool):
        uniq = unique_rotations(o.matrix)
        for k in range(4):
            if not uniq[k]:
                continue
            r = o.rotation(k)
            h, w = r.shape
            if h > L or w > W:
                continue
            dx, dy = np.nonzero(r)
            for x in range(0, L - h + 1, grid):
                for y in range(0, W - w + 1, grid):
                    cells = (x + dx) * W + (y + dy)
                    if free[cells].all():
                        out.append((t, k, x, y, cells))
    return out


def _solve(solver: Any, model: Any) -> Any:
    """``solver.Solve(model)`` that Ctrl-C stops at once.

    CP-SAT would catch SIGINT itself and only end the current solve as if its time were up,
    so a command that solves again and again (``toledo-seq``, the reproduce cells) would run
    on. Here the solve runs in a helper thread with CP-SAT's own handler off, while the main
    thread waits in steps of 50 ms, where Python raises ``KeyboardInterrupt``; the search is
    then stopped (``StopSearch``, repeated until the solve has really started and ended) and
    the interrupt goes on up, so no half result is returned or cached. Off the main thread
    (a Ray worker, a test's thread) there is no SIGINT to wait for: it solves in place."""
    solver.parameters.catch_sigint_signal = False
    if threading.current_thread() is not threading.main_thread():
        return solver.Solve(model)
    out: list[Any] = []
    done = threading.Event()  # not Thread.join: an interrupted join can mark it ended

    def work() -> None:
        try:
            out.append(solver.Solve(model))
        finally:
            done.set()

    threading.Thread(target=work, daemon=True).start()
    try:
        while not done.wait(0.05):
            pass
    except KeyboardInterrupt:
        while not done.is_set():  # a process must not exit while CP-SAT runs (it aborts)
            try:
                solver.StopSearch()
                done.wait(0.05)
            except KeyboardInterrupt:
                pass
        raise
    return out[0]


def _grid_for(pool: Sequence[Ore], L: int, W: int, budget: int) -> int:
    terms = sum(
        4 * o.area * max(0, L - min(o.shape) + 1) * max(0, W - min(o.shape) + 1) for o in pool
    )
    return max(1, math.ceil(math.sqrt(terms / budget)))


def solve_toledo(
    library: str | Library,
    instance: str | None = None,
    bin: str | tuple[int, int] | None = None,
    time_limit: float = 10.0,
    seed: int = 0,
    workers: int = 1,
    grid: int | None = None,
    occupied: np.ndarray | None = None,
    force: Sequence[tuple[int, int, int, int]] | None = None,
    term_budget: int = TERM_BUDGET,
    hint: Plan | None = None,
) -> Plan:
    """Solve the dotted-board model of an instance with CP-SAT.

    Args:
        library, instance, bin: what to pack (as for the environment).
        time_limit: seconds of CP-SAT time (deterministic time with ``workers=1``, so a run is
            reproducible; wall-clock time otherwise).
        seed: CP-SAT's random seed.
        workers: CP-SAT search workers.
        grid: position grid step (1 = every cell); default: 1 unless the model would exceed
            ``term_budget`` coverage terms.
        occupied: ``(L, W)`` 0/1 cells already taken (the online policy re-solves from a bin).
        force: candidate (type, rotation, x, y) tuples of which exactly one must be used (the
            current ore's allowed landing positions, for the online policy).
        term_budget: see ``grid``.
        hint: a feasible plan (for example a greedy Albano plan) given to CP-SAT as a
            warm start; its placements off the position grid are added as candidates. If the
            solver returns nothing better in time, the hint is the reported solution.

    Returns:
        A :class:`Plan` with the best solution, the bound and the gap. ``pd`` counts the
        ``occupied`` cells too.

    Raises:
        OrepackError: a bad library, instance or bin.
    """
    from ortools.sat.python import cp_model

    lib, pool, (L, W), inst = resolve_instance(library, instance, bin)
    if time_limit <= 0:
        raise OrepackError(f"time limit must be positive, got {time_limit}")
    occ = np.zeros((L, W), np.uint8) if occupied is None else np.asarray(occupied, np.uint8)
    if occ.shape != (L, W):
        raise OrepackError(f"occupied cells have shape {occ.shape}, the bin is {L}x{W}")
    free = occ.reshape(-1) == 0
    g = grid or _grid_for(pool, L, W, term_budget)
    t0 = time.perf_counter()
    cands = _candidates(pool, L, W, free, g)
    forced_idx: list[int] = []
    if force:
        # the forced positions may be off the coarse grid: add them explicitly
        index = {(t, k, x, y): i for i, (t, k, x, y, _) in enumerate(cands)}
        for t, k, x, y in force:
            if (t, k, x, y) in index:
                forced_idx.append(index[(t, k, x, y)])
            else:
                r = pool[t].rotation(k)
                dx, dy = np.nonzero(r)
                cells = (x + dx) * W + (y + dy)
                if free[cells].all():
                    forced_idx.append(len(cands))
                    cands.append((t, k, x, y, cells))
        if not forced_idx:
            raise OrepackError("none of the forced positions is free")

    hinted: set[int] = set()
    if hint is not None:
        index = {(t, k, x, y): i for i, (t, k, x, y, _) in enumerate(cands)}
        ids = {o.id: t for t, o in enumerate(pool)}
        for p in hint.placements:
            key = (ids[p.ore], p.rotation, p.x, p.y)
            if key not in index:
                dx, dy = np.nonzero(pool[key[0]].rotation(p.rotation))
                cells = (p.x + dx) * W + (p.y + dy)
                if not free[cells].all():
                    continue
                index[key] = len(cands)
                cands.append((*key, cells))
            hinted.add(index[key])

    model = cp_model.CpModel()
    v = [model.NewBoolVar(f"p{i}") for i in range(len(cands))]
    if hinted:
        for i in range(len(cands)):
            model.AddHint(v[i], i in hinted)
    cover: list[list[int]] = [[] for _ in range(L * W)]
    for i, (*_, cells) in enumerate(cands):
        for c in cells:
            cover[c].append(i)
    for lst in cover:
        if len(lst) > 1:
            model.AddAtMostOne(v[i] for i in lst)
    if forced_idx:
        model.AddExactlyOne(v[i] for i in forced_idx)
    areas = [pool[t].area for (t, *_rest) in cands]
    model.Maximize(sum(a * x for a, x in zip(areas, v, strict=True)))

    solver = cp_model.CpSolver()
    solver.parameters.num_workers = max(1, int(workers))
    solver.parameters.random_seed = int(seed)
    if workers <= 1:
        solver.parameters.max_deterministic_time = float(time_limit)
        solver.parameters.max_time_in_seconds = float(time_limit) * 4 + 5  # safety cap
    else:
        solver.parameters.max_time_in_seconds = float(time_limit)
    status = _solve(solver, model)
    elapsed = time.perf_counter() - t0
    base = int(occ.sum())
    placements: list[PlannedPlacement] = []
    if status in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        for i, (t, k, x, y, _) in enumerate(cands):
            if solver.BooleanValue(v[i]):
                placements.append(PlannedPlacement(pool[t].id, k, x, y))
        covered = int(round(solver.ObjectiveValue()))
        bound_cells = int(math.floor(solver.BestObjectiveBound() + 1e-6))
    else:
        covered = 0
        bound_cells = L * W - base
    hinted_cells = sum(pool[cands[i][0]].area for i in hinted)
    if hinted and hinted_cells > covered:
        # the solver stopped before it returned the warm start (presolve can eat a short
        # limit): the hint is feasible by construction, so it is the best solution known
        placements = [
            PlannedPlacement(pool[cands[i][0]].id, *cands[i][1:4]) for i in sorted(hinted)
        ]
        covered = hinted_cells
    # deepest first: a readable order (the model itself has no order)
    placements.sort(key=lambda p: (-p.x, p.y))
    pd = (base + covered) / (L * W)
    bound_pd = min(1.0, (base + bound_cells) / (L * W))
    gap = (bound_pd - pd) / bound_pd if bound_pd > 0 else 0.0
    exact = g == 1
    return Plan(
        method="toledo",
        library=lib.name,
        instance=inst,
        bin=(L, W),
        placements=placements,
        pd=pd,
        solve_s=elapsed,
        status=solver.StatusName(status),
        bound=bound_pd if exact else None,
        gap=gap if exact else None,
        bound_valid=exact,
        restricted_bound=None if exact else bound_pd,
        extra={
            "grid": g,
            "variables": len(cands),
            "workers": int(workers),
            "time_limit": float(time_limit),
            "deterministic": workers <= 1,
            "seed": int(seed),
        },
    )


class ToledoPolicy(InstancePolicy):
    """Online (rolling-horizon) use of the dotted-board model, for ``orepack evaluate``.

    At each decision it solves the model from the current bin, with the current ore forced
    into one of the positions the landing rule allows (the mask's actions), the rest of the
    pool free to fill the remaining space; it plays the forced ore's action of the best
    solution. The solve is warm-started with the Albano plan (width 2) from the same bin with
    the current ore first. It knows the pool (full information) but not the coming sequence.
    """

    name = "toledo"

    def __init__(self, *where: Any, time_limit: float = 2.0, **kw: Any):
        """``where``: library, instance, bin (:class:`InstancePolicy`)."""
        super().__init__(*where, **kw)
        self.time_limit = float(time_limit)
        self._albano: Any = None

    def decide(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Decision:
        mask = np.asarray(obs["action_mask"]).astype(bool)
        board = np.asarray(obs["bin"]).astype(np.uint8)
        L, W = board.shape
        t = current_ore_index("toledo", self.bin, self.pool, board, info.get("ore"))
        ids = [o.id for o in self.pool]
        land = landing_rows(board, self.pool[t].matrix)
        acts = np.flatnonzero(mask)
        if len(acts) == 0:
            return decision(obs, info, 0)
        force = [(t, int(a // W), int(land[a // W, a % W]), int(a % W)) for a in acts]
        # warm start: the Albano plan from this bin with the current ore first
        if self._albano is None:
            from .albano import AlbanoPolicy

            self._albano = AlbanoPolicy(self.library, self.instance, self.bin, beam=2)
        hist, _ = self._albano.best_history(board, t, acts)
        hint = Plan(
            "albano",
            self.library.name,
            self.instance,
            (L, W),
            [PlannedPlacement(ids[h[0]], h[1], h[2], h[3]) for h in hist],
            0.0,
            0.0,
        )
        plan = solve_toledo(
            self.library,
            self.instance,
            self.bin,
            self.time_limit,
            seed=self.seed,
            occupied=board,
            force=force,
            hint=hint,
        )
        by_pos = {(k, x, y): k * W + y for (_, k, x, y) in force}
        for p in plan.placements:
            if p.ore == ids[t] and (p.rotation, p.x, p.y) in by_pos:
                a = by_pos[(p.rotation, p.x, p.y)]
                scores = np.full(4 * W, -np.inf)
                scores[acts] = 0.0
                scores[a] = plan.pd
                return decision(
                    obs, info, a, scores=scores, extra={"plan_pd": plan.pd, "bound": plan.bound}
                )
        return decision(obs, info, int(acts[0]))  # solver found nothing in time: first allowed


def solve_window(
    pool: Sequence[Ore],
    board: np.ndarray,
    window: Sequence[int],
    force: Sequence[tuple[int, int, int]],
    time_limit: float = 0.5,
    seed: int = 0,
    term_budget: int = TERM_BUDGET,
    hint: Sequence[tuple[int, int, int, int]] | None = None,
) -> tuple[list[tuple[int, int, int, int]], str]:
    """The dotted-board model of a rolling-horizon window of the sequence.

    Ore ``window[0]`` (a pool index) must take exactly one of the positions ``force``
    (``(k, x, y)``: the landing-rule positions of its allowed actions); every later ore of the
    window takes at most one position anywhere in the free cells (on the coarse grid of
    :func:`solve_toledo` above ``term_budget``). Lexicographic objective: the most area placed
    first, then the lowest packing (the least sum, over the cells covered, of their height
    above the bottom wall), the dotted-board's strip-packing objective (least length) in our
    bin's frame. One CP-SAT worker, deterministic time ``time_limit``.

    Returns:
        The chosen ``(window index j, k, x, y)`` placements and the solver status name.
    """
    from ortools.sat.python import cp_model

    L, W = board.shape
    free = np.asarray(board).reshape(-1) < 0.5
    sub = [pool[t] for t in window]
    g = _grid_for(sub, L, W, term_budget)
    height = (L - 1 - np.arange(L * W) // W).astype(np.int64)
    cands: list[tuple[int, int, int, int, np.ndarray]] = []
    first = pool[window[0]]
    for k, x, y in force:
        dx, dy = np.nonzero(first.rotation(k))
        cands.append((0, k, x, y, (x + dx) * W + (y + dy)))
    n_forced = len(cands)
    for j, t in enumerate(window[1:], start=1):
        for _, k, x, y, cells in _candidates([pool[t]], L, W, free, g):
            cands.append((j, k, x, y, cells))
    hinted = set()
    if hint:
        index = {c[:4]: i for i, c in enumerate(cands)}
        for h in hint:
            if h in index:
                hinted.add(index[h])
            elif h[0] > 0:
                dx, dy = np.nonzero(pool[window[h[0]]].rotation(h[1]))
                cells = (h[2] + dx) * W + (h[3] + dy)
                if free[cells].all():
                    hinted.add(len(cands))
                    cands.append((*h, cells))
    model = cp_model.CpModel()
    v = [model.NewBoolVar(f"p{i}") for i in range(len(cands))]
    for i in hinted:
        model.AddHint(v[i], True)
    cover: list[list[int]] = [[] for _ in range(L * W)]
    per_ore: list[list[int]] = [[] for _ in window]
    for i, (j, *_rest, cells) in enumerate(cands):
        per_ore[j].append(i)
        for c in cells:
            cover[c].append(i)
    for lst in cover:
        if len(lst) > 1:
            model.AddAtMostOne(v[i] for i in lst)
    model.AddExactlyOne(v[i] for i in range(n_forced))
    for lst in per_ore[1:]:
        if len(lst) > 1:
            model.AddAtMostOne(v[i] for i in lst)
    big = int(height.max() + 1) * L * W
    weight = [big * len(c[4]) - int(height[c[4]].sum()) for c in cands]
    model.Maximize(sum(w * x for w, x in zip(weight, v, strict=True)))
    solver = cp_model.CpSolver()
    solver.parameters.num_workers = 1
    solver.parameters.random_seed = int(seed)
    solver.parameters.max_deterministic_time = float(time_limit)
    solver.parameters.max_time_in_seconds = float(time_limit) * 4 + 5
    status = _solve(solver, model)
    chosen = []
    if status in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        chosen = [c[:4] for i, c in enumerate(cands) if solver.BooleanValue(v[i])]
    return chosen, solver.StatusName(status)


class ToledoSequencePolicy(SequencePolicy):
    """The paper's protocol for Toledo (§4.4): the episode's own sequence, in arrival order,
    with a rolling horizon (``orepack evaluate --policy toledo-seq``).

    At each decision it solves :func:`solve_window` for the current ore and the next
    ``horizon - 1`` ores of the episode's stream (known: full information on the sequence,
    :mod:`orepack.policies.sequence`), the current ore forced into one of the positions its
    allowed actions land on, warm-started with the Albano rolling-horizon plan
    (:class:`~orepack.policies.albano.AlbanoSequencePolicy`, the same window), and plays the
    current ore's position. The later ores of the window may sit anywhere free (the model has
    no order or gravity): the horizon is a relaxation, re-planned at every step.
    """

    name = "toledo-seq"

    def __init__(self, *where: Any, horizon: int = 4, time_limit: float = 0.5, **kw: Any):
        """``where``: library, instance, bin (:class:`InstancePolicy`)."""
        from .albano import AlbanoSequencePolicy

        self.horizon, self.time_limit = horizon, time_limit
        super().__init__(*where, **kw)
        self.horizon, self.time_limit = int(horizon), float(time_limit)
        self.albano = AlbanoSequencePolicy(
            self.library, self.instance, self.bin, horizon=horizon, beam=2, branch=4
        )
        self.oracle = self.albano.oracle

    def check(self) -> None:
        if self.horizon < 1 or self.time_limit <= 0:
            raise OrepackError("toledo-seq: horizon must be at least 1 and the time limit > 0")

    def decide(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Decision:
        board, acts, window = self.turn(obs, info)
        if len(acts) == 0:
            return decision(obs, info, 0)
        board = board.astype(np.uint8)
        W = board.shape[1]
        land = landing_rows(board, self.pool[window[0]].matrix)
        force = [(int(a // W), int(land[a // W, a % W]), int(a % W)) for a in acts]
        plan, _ = self.albano.plan(board, window)
        # the Albano plan as (window index, k, x, y): its placements follow the window's order
        hint, j = [], 0
        for t, k, x, y in plan:
            while j < len(window) and window[j] != t:
                j += 1
            if j < len(window):
                hint.append((j, k, x, y))
                j += 1
        chosen, status = solve_window(
            self.pool, board, window, force, self.time_limit, self.seed, hint=hint
        )
        by_pos = {(k, x, y): k * W + y for (k, x, y) in force}
        for j, k, x, y in chosen:
            if j == 0 and (k, x, y) in by_pos:
                return decision(obs, info, by_pos[(k, x, y)], extra={"status": status})
        if hint and hint[0][0] == 0:  # no solution in time: the warm start's first action
            return decision(obs, info, hint[0][1] * W + hint[0][3], extra={"status": status})
        return decision(obs, info, int(acts[0]), extra={"status": status})


def plan_report(plan: Plan, policy: str | None = None, mode: str = "op1s", seed: int = 0) -> dict:
    """A plan as the ``evaluate`` JSON contract (one deterministic 'episode')."""
    n = len(plan.placements)
    return {
        "policy": policy or plan.method,
        "library": plan.library,
        "instance": plan.instance,
        "bin": list(plan.bin),
        "mode": mode,
        "episodes": 1,
        "seed": seed,
        "pd_mean": plan.pd,
        "pd_std": 0.0,
        "pd": [round(plan.pd, 6)],
        "placed_mean": float(n),
        "misfits_mean": 0.0,
        "dangerous_rate": 0.0,
        "decision_ms_median": plan.solve_s * 1e3,
        "decision_ms_p95": plan.solve_s * 1e3,
        "bound": plan.bound,
        "gap": plan.gap,
        "status": plan.status,
    }


#: Policies for ``make_policy`` (``orepack evaluate --policy toledo``).
POLICIES = {"toledo": ToledoPolicy, "toledo-seq": ToledoSequencePolicy}
