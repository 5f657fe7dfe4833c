"""Move-by-move analysis of a finished game by the agent's rollout search (no web imports).

A game is re-played from its record (library, instance, bin, mode, seed and the player's
actions in order). At each of the player's placements the agent's rollout search
(:mod:`orepack.playouts`) evaluates, on that state and with the state's own known ores
only (OP-1s: the current ore; OP-2s: the current and the known next ore), the network's top
``candidates`` placements **and the player's own placement**, all on the same ``rollouts``
sampled ore futures (common random numbers; in OP-2s every future starts with the known next
ore). ``q`` of a placement is its mean PD at the playouts' end (the expected final PD); the
best is the placement of highest ``q`` in that set, so ``loss = q_best - q_player >= 0``
(0 when the player's placement is the best), in PD points (percentage points). The futures
are drawn from a generator seeded by the game's seed and the move's index, so the analysis
of a game is the same every time.

Grades (by the loss in PD points, :data:`GRADES`): ``best`` under 0.25, ``good`` under 0.5,
``inaccuracy`` under 0.75, ``mistake`` under 1.5, ``blunder`` from 1.5 (on library 1's 20x20
bins the worst placement of a state costs about 1 PD point, the agent's own moves 0.2 on
average: docs/lab.md). Accuracy of a move (:func:`move_accuracy`): the Lichess formula
``103.1668 exp(-0.04354 d) - 3.1669`` clipped to 0..100 with ``d = 20 x loss`` (a loss of
1 PD point reads as 20 win-percentage points); the game's accuracy is the mean over its
moves.

Why this file is long: the analysis is one object, :class:`GameAnalysis` (the replay of the
record, the search at every move, the grades, the accuracy and the JSON the lab shows), with
its grading rules beside it; it imports nothing of the web, so the lab's workers and the tests
call it alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .agent.policy import make_agent
from .env import OrePackEnv
from .errors import OrepackError
from .ores import Library
from .playouts import Rollouts, sample_streams
from .types import placement_of

__all__ = [
    "AnalysisConfig",
    "GRADES",
    "GameAnalysis",
    "analyse_game",
    "game_accuracy",
    "grade_of",
    "move_accuracy",
    "rollout_values",
    "rollout_values_many",
]

#: (grade, the loss in PD points it stays under); the last one has no upper bound
GRADES: tuple[tuple[str, float], ...] = (
    ("best", 0.25),
    ("good", 0.5),
    ("inaccuracy", 0.75),
    ("mistake", 1.5),
    ("blunder", math.inf),
)


#: win-percentage points per PD point of loss in :func:`move_accuracy`
ACCURACY_SCALE = 20.0


def grade_of(loss: float) -> str:
    """The grade of a loss in PD points (:data:`GRADES`)."""
    for name, bound in GRADES:
        if loss < bound:
            return name
    return GRADES[-1][0]


def move_accuracy(loss: float) -> float:
    """Accuracy 0..100 of one move from its loss in PD points: Lichess's per-move formula
    on ``d = 20 x loss`` win-percentage points."""
    d = ACCURACY_SCALE * max(0.0, float(loss))
    return float(min(100.0, max(0.0, 103.1668 * math.exp(-0.04354 * d) - 3.1669)))


def game_accuracy(losses: Sequence[float]) -> float | None:
    """The mean of :func:`move_accuracy` over a game's moves (None for a game without
    moves)."""
    if not len(losses):
        return None
    return float(np.mean([move_accuracy(v) for v in losses]))


@dataclass(frozen=True)
class AnalysisConfig:
    """The search settings of an analysis (docs/lab.md, *Analysis*)."""

    candidates: int = 4
    """the network's top N placements evaluated beside the player's"""
    rollouts: int = 16
    """sampled ore futures per move, the same for every placement"""
    horizon: int | str | None = "auto"
    """as the agent's search: ``auto`` (to the end on bins up to 4 096 cells, 6 placements
    on larger ones), ``end``/None, or a number of placements"""
    base: str = "greedy-contact"
    """the playouts' base policy"""

    def check(self) -> AnalysisConfig:
        if not 1 <= int(self.candidates) <= 16:
            raise OrepackError(f"analysis candidates must be 1..16, not {self.candidates}")
        if not 1 <= int(self.rollouts) <= 256:
            raise OrepackError(f"analysis rollouts must be 1..256, not {self.rollouts}")
        return self


def rollout_values(
    rollouts: Any, after: torch.Tensor, streams: torch.Tensor, horizon: int | None
) -> torch.Tensor:
    """Final PDs ``(N, M)`` of N after-states ``(N, L, W)`` each played out on the same M ore
    streams ``(M, T)`` (pool positions) by ``rollouts`` (an
    :class:`orepack.playouts.Rollouts`), all N x M playouts in one batch. Row ``i``'s
    mean is candidate ``i``'s rollout value, as :class:`orepack.agent.policy.AgentPolicy`'s
    search computes it."""
    return rollout_values_many(rollouts, [(after, streams)], horizon)[0]


def rollout_values_many(
    rollouts: Any, items: Sequence[tuple[torch.Tensor, torch.Tensor]], horizon: int | None
) -> list[torch.Tensor]:
    """:func:`rollout_values` of several states at once: ``items`` are ``(after (N_i, L, W),
    streams (M_i, T))`` pairs (each state's placements on that state's own futures); all
    their playouts are one batch of ``Rollouts.run`` (its playouts are independent of each
    other, so the values are those of one call per state)."""
    afters = [a.repeat_interleave(st.shape[0], dim=0) for a, st in items]
    streams = [st.repeat(a.shape[0], 1) for a, st in items]
    pd = rollouts.run(torch.cat(afters), torch.cat(streams), horizon)
    out, k = [], 0
    for a, st in items:
        n = a.shape[0] * st.shape[0]
        out.append(pd[k : k + n].reshape(a.shape[0], st.shape[0]))
        k += n
    return out


def _place_json(p: Any, q: float) -> dict[str, Any]:
    return {
        "rotation": int(p.rotation),
        "column": int(p.column),
        "row": int(p.row),
        "cells": [list(map(int, c)) for c in p.cells],
        "q": round(float(q), 6),
    }


class GameAnalysis:
    """The analysis of one game, one move at a time (:meth:`step`), so a caller can schedule
    each move's search as its own piece of work and report progress.

    Args:
        library, instance, bin, mode, seed: the game's setup (as :class:`OrePackEnv`).
        actions: the player's actions ``a = k*W + y`` in order (each must be allowed by the
            mask of its state, as the game checked it).
        config: the search settings.
        checkpoint: the agent's checkpoint (default: the embedded one).

    Raises:
        OrepackError: a bad setup, no agent, an action the state does not allow.
    """

    def __init__(
        self,
        library: str | Library,
        instance: str | None,
        bin: tuple[int, int] | str | None,
        mode: str,
        seed: int,
        actions: Sequence[int],
        config: AnalysisConfig | None = None,
        checkpoint: str | None = None,
    ):
        self.config = (config or AnalysisConfig()).check()
        self.env = OrePackEnv(library, instance, bin, mode)
        L, W = self.env.bin_size
        self.mode, self.seed = mode, int(seed)
        self.actions = [int(a) for a in actions]
        self.agent = make_agent(library, instance, (L, W), mode, checkpoint=checkpoint)
        self.roll = Rollouts(self.agent.bank, self.config.base)
        hz = self.config.horizon
        self.horizon = (
            self.agent.horizon_for(L, W) if hz == "auto" else (None if hz == "end" else hz)
        )
        self.T = self.agent.stream_length(L, W)
        self.obs, self.info = self.env.reset(seed=self.seed)
        self.moves: list[dict[str, Any]] = []
        self.at = 0  # the player's move the state is before

    @property
    def total(self) -> int:
        return len(self.actions)

    @property
    def finished(self) -> bool:
        return self.at >= self.total

    def seek(self, move: int) -> None:
        """Play the player's moves up to ``move`` without analysing them: the state is then
        the one before move ``move`` (what :meth:`retry` grades a placement on).

        Raises:
            OrepackError: ``move`` is not a move of the game, or already played."""
        if not 0 <= int(move) < self.total:
            raise OrepackError(f"move {move} is not a move of this game (0..{self.total - 1})")
        if move < self.at:
            raise OrepackError(
                f"move {move} is already played (the state is before move {self.at})"
            )
        while self.at < move:
            self._check(self.at, self.actions[self.at])
            self._play()

    def retry(self, action: int) -> dict[str, Any]:
        """Grade ``action``, another placement of the current move's ore, as the analysis
        grades the player's own: beside the network's top candidates and the placement the
        player made, on the move's own futures (the same as the analysis's, so the other
        placements keep their ``q``). The state does not change.

        Returns ``{"move", "ore", "pd_before", "retry", "best", "loss", "se", "grade",
        "played", "gain", "candidates"}``: ``retry`` and ``best`` as a move's ``human`` and
        ``best``; ``loss``/``se``/``grade`` of the retry; ``played`` the placement made in
        the game with its ``loss`` and ``grade`` in this same set; ``gain`` the retry's
        ``q`` minus the played one's, in PD points.

        Raises:
            OrepackError: the game is over, or ``action`` is not allowed in the state."""
        if self.finished:
            raise OrepackError("every move of the game is played: nothing to retry")
        t = self._prepare(self.at, (int(action),))
        with torch.inference_mode():
            pd = rollout_values_many(self.roll, [(t["after"], t["streams"])], self.horizon)[0]
        mine = self._entry(t, pd, t["extra"][0])
        played = self._entry(t, pd)
        q = pd.double().mean(dim=1).numpy()
        return {
            "move": mine["move"],
            "ore": mine["ore"],
            "pd_before": mine["pd_before"],
            "retry": mine["human"],
            "best": mine["best"],
            "loss": mine["loss"],
            "se": mine["se"],
            "grade": mine["grade"],
            "played": played["human"] | {"loss": played["loss"], "grade": played["grade"]},
            "gain": round(100.0 * float(q[t["extra"][0]] - q[t["h"]]), 4),
            "candidates": mine["candidates"],
        }

    def step(self, n: int = 1) -> list[dict[str, Any]]:
        """Analyse the next ``n`` moves (fewer at the end of the game), playing each; returns
        their entries (see :func:`analyse_game`). The playouts of all ``n`` moves are one
        batch (each move on its own futures), so a larger ``n`` pays the batched steps'
        overhead once for several moves; the entries do not depend on ``n``."""
        todo = []
        with torch.inference_mode():
            while len(todo) < n and not self.finished:
                todo.append(self._prepare(self.at))
                self._play()
            if not todo:
                raise OrepackError("every move of the game is analysed")
            pds = rollout_values_many(
                self.roll, [(t["after"], t["streams"]) for t in todo], self.horizon
            )
        out = [self._entry(t, pd) for t, pd in zip(todo, pds, strict=True)]
        self.moves += out
        return out

    def _check(self, i: int, a: int, why: str = "") -> None:
        """Raises OrepackError unless action ``a`` is allowed in the current state."""
        what = why or "the record does not match the game's seed and setup"
        W = self.env.bin_size[1]
        if (
            self.info.get("ore") is None
            or not 0 <= a < 4 * W
            or not bool(self.info["action_mask"][a])
        ):
            raise OrepackError(f"move {i}: action {a} is not allowed in the game's state ({what})")

    def _play(self) -> None:
        """Play the player's move of the current state."""
        self.obs, _, _, _, self.info = self.env.step(self.actions[self.at])
        self.at += 1

    def _prepare(self, i: int, extra: Sequence[int] = ()) -> dict[str, Any]:
        """Move ``i``'s placements (the network's top candidates, the player's and the
        ``extra`` ones), their after-states and the move's futures, on the current state
        (the one before move ``i``)."""
        a = self.actions[i]
        obs, info = self.obs, self.info
        self._check(i, a)
        for x in extra:
            self._check(i, x, "it does not fit there")
        d = self.agent.decide(obs, info)  # the network's ranking of its candidates
        probs = np.asarray(d.probabilities)
        ranked = [int(x) for x in np.argsort(-probs, kind="stable") if probs[x] > 0]
        acts = ranked[: self.config.candidates]
        for x in (a, *extra):
            if x not in acts:
                acts.append(x)
        places = [placement_of(obs, info, x) for x in acts]
        base = np.asarray(obs["bin"], dtype=np.float32)
        after = np.repeat(base[None], len(acts), axis=0)
        for k, p in enumerate(places):
            for x, y in p.cells:
                after[k, x, y] = 1.0
        nm = info.get("next_ore_matrix") if self.mode == "op2s" else None
        bank = self.agent.bank
        first = bank.index(nm) if nm is not None else -1
        first = first if 0 <= first < len(bank.pool) else -1
        rng = np.random.default_rng([self.seed, i, 0xA7A])
        streams = sample_streams(rng, len(bank.pool), self.config.rollouts, self.T, first)
        prep = {
            "move": i,
            "ore": info["ore"],
            "pd": float(info["pd"]),
            "acts": acts,
            "places": places,
            "h": acts.index(a),
            "extra": [acts.index(x) for x in extra],
            "after": torch.from_numpy(after),
            "streams": streams,
        }
        return prep

    @staticmethod
    def _entry(t: dict[str, Any], pd: torch.Tensor, h: int | None = None) -> dict[str, Any]:
        """The entry of placement ``h`` of the move (default: the player's)."""
        places = t["places"]
        h = t["h"] if h is None else h
        q = pd.double().mean(dim=1).numpy()
        b = int(np.argmax(q))  # the first of equal values: the network's order
        if q[h] >= q[b]:
            b = h
        diff = (pd[b] - pd[h]).double().numpy()
        loss = round(100.0 * float(q[b] - q[h]), 4)
        se = 100.0 * float(diff.std(ddof=1) / math.sqrt(len(diff))) if len(diff) > 1 else 0.0
        return {
            "move": t["move"],
            "ore": t["ore"],
            "pd_before": round(t["pd"], 6),
            "human": _place_json(places[h], q[h]),
            "best": _place_json(places[b], q[b]),
            "loss": loss,
            "se": round(se, 4),
            "grade": grade_of(loss),
            "candidates": [
                {"rotation": int(p.rotation), "column": int(p.column), "q": round(float(v), 6)}
                for p, v in zip(places, q, strict=True)
            ],
        }

    def result(self) -> dict[str, Any]:
        """``{"moves", "accuracy", "mean_loss", "largest", "grades", "settings"}`` of the moves
        analysed so far (``largest``: the 3 largest losses, largest first)."""
        losses = [m["loss"] for m in self.moves]
        order = sorted(range(len(losses)), key=lambda j: (-losses[j], j))[:3]
        acc = game_accuracy(losses)
        c = self.config
        return {
            "moves": self.moves,
            "accuracy": None if acc is None else round(acc, 2),
            "mean_loss": round(float(np.mean(losses)), 4) if losses else None,
            "largest": [
                {"move": j, "loss": losses[j], "grade": self.moves[j]["grade"]}
                for j in order
                if losses[j] > 0
            ],
            "grades": {g: sum(m["grade"] == g for m in self.moves) for g, _ in GRADES},
            "settings": {
                "candidates": c.candidates,
                "rollouts": c.rollouts,
                "horizon": "end" if self.horizon is None else self.horizon,
                "base": c.base,
            },
        }


def analyse_game(
    library: str | Library,
    instance: str | None,
    bin: tuple[int, int] | str | None,
    mode: str,
    seed: int,
    actions: Sequence[int],
    config: AnalysisConfig | None = None,
    checkpoint: str | None = None,
    chunk: int = 8,
) -> dict[str, Any]:
    """Analyse a whole game, ``chunk`` moves a batch (see the module's docstring and :meth:`GameAnalysis.result`).

    Each move's entry: ``move`` (0-based index of the player's placement), ``ore``,
    ``pd_before``, ``human`` and ``best`` (``rotation, column, row, cells, q``: q the
    expected final PD), ``loss`` (PD points, >= 0), ``se`` (the standard error of that loss
    over the paired futures, PD points), ``grade`` and ``candidates`` (every placement
    evaluated with its q).
    """
    ga = GameAnalysis(library, instance, bin, mode, seed, actions, config, checkpoint)
    while not ga.finished:
        ga.step(chunk)
    return ga.result()
