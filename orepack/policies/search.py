"""Search baselines over the bin *after* each placement: lookahead-contact and
expectimax-contact.

* **lookahead-contact** (OP-2s): score of a candidate = edges of the current ore in contact
  now + the best edges in contact of the known next ore over its placements on the after-state
  (0 when it fits nowhere there).
* **expectimax-contact** (OP-1s, plays OP-2s too by ignoring the next ore): the same with the
  next ore's term averaged over the pool's ores (each equally likely to come next, as the env
  draws them; an ore that fits nowhere on the after-state counts 0), over the top 12
  candidates by edges in contact now (the others are not considered).

Ties are broken bottom-left (deepest row, then leftmost column, then lowest rotation), as in
the other heuristics. All candidates are scored at once (:mod:`orepack.candidates`): the
after-states are one batch, the next ores' landing rows and contacts are 2-D correlations of
that batch. Both need the pool, so they are built with the library and instance they play.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..candidates import (
    DEAD_WEIGHT,
    Candidates,
    after_terms,
    dead_penalised,
    expand,
    observed,
    pool_bank,
)
from ..ores import Library
from .base import Decision, decision

__all__ = [
    "LookaheadContact",
    "ExpectimaxContact",
    "DeadContact",
    "ExpectimaxDead",
    "POLICIES",
    "pool_bank",
]


class _ContactSearch:
    name = "contact-search"
    modes: tuple[str, ...] = ("op1s", "op2s")
    top_k: int | None = None

    def __init__(
        self,
        library: str | Library | None = None,
        instance: str | None = None,
        bin: tuple[int, int] | None = None,
        reward: Any = None,
        top_k: int | None = None,
    ):
        self.bank = pool_bank(library, instance)
        if top_k is not None:
            self.top_k = top_k

    def reset(self, seed: int | None = None) -> None:
        pass

    def next_term(self, bins: torch.Tensor, c: Candidates, info: dict[str, Any]) -> torch.Tensor:
        """The next-ore term of each candidate ``c`` of ``bins``."""
        raise NotImplementedError

    def score(self, bins: torch.Tensor, c: Candidates, score: torch.Tensor) -> torch.Tensor:
        """The final score of each candidate from its score ``(C,)`` float64 (the terms and
        the bottom-left tie-break; ``-inf``: not scored)."""
        return score

    def decide(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Decision:
        mask = np.asarray(obs["action_mask"]).astype(bool)
        W = mask.shape[0] // 4
        scores = np.full(mask.shape, -np.inf)
        if not mask.any():
            return Decision(action=0, scores=scores)  # no current ore: nothing to place
        with torch.inference_mode():
            bins, landing, ore, m = observed(obs, info, self.bank)
            c = expand(bins, self.bank, ore, landing, m, self.top_k)
            total = c.edges + self.next_term(bins, c, info)
            tie = c.bl.double() / float(4 * W * bins.shape[1] + 1)
            s = self.score(bins, c, total.double() + 1e-6 * tie).numpy()
        scores[c.action.numpy()] = s
        return decision(obs, info, int(c.action[int(np.argmax(s))]), scores=scores)


class LookaheadContact(_ContactSearch):
    """OP-2s: edges in contact now + the best edges of the known next ore on the after-state."""

    name = "lookahead-contact"
    modes = ("op2s",)

    def next_term(self, bins, c, info):
        nxt = info.get("next_ore_matrix")
        if nxt is None:
            return torch.zeros(len(c))
        return after_terms(bins, c, self.bank, (self.bank.index(nxt),), maps=False).best[:, 0]


class ExpectimaxContact(_ContactSearch):
    """OP-1s: edges in contact now + the pool average of the next ore's best edges on the
    after-state, over the top 12 candidates by edges now."""

    name = "expectimax-contact"
    top_k = 12

    def next_term(self, bins, c, info):
        return after_terms(bins, c, self.bank, tuple(self.bank.pool), maps=False).best.mean(dim=1)


class DeadPenalty:
    """Mixin: the score minus ``weight`` per dead cell of the after-state (an empty cell that
    no position where a pool ore fits covers: never fillable; :func:`dead_penalised`, which
    scores only the candidates that can still be chosen)."""

    weight = DEAD_WEIGHT

    def __init__(self, library=None, instance=None, bin=None, reward=None, top_k=None, weight=None):
        super().__init__(library, instance, bin, reward, top_k)
        if weight is not None:
            self.weight = float(weight)
        self.pool = tuple(self.bank.pool)

    def score(self, bins, c, score):
        return dead_penalised(bins, c, self.bank, self.pool, score, self.weight)[0]


class DeadContact(DeadPenalty, _ContactSearch):
    """greedy-contact's edges in contact minus ``weight`` per dead cell of the after-state (an
    empty cell that no position where some rotation of some pool ore fits covers: no ore can
    ever fill it); ties bottom-left. Weight 0 is greedy-contact.

    It needs the pool (the instance's, or the library's), as the other search baselines do.
    Every feasible placement is a candidate; the dead cells are counted only for those that
    can still be chosen (their edges, less the bin's own dead cells, reach the best penalised
    score found: :func:`orepack.candidates.dead_penalised`); the others score ``-inf``.
    """

    name = "dead-contact"

    def next_term(self, bins, c, info):
        return torch.zeros(len(c))


class ExpectimaxDead(DeadPenalty, ExpectimaxContact):
    """expectimax-contact's score minus ``weight`` per dead cell of the after-state."""

    name = "expectimax-dead"


POLICIES = {
    "lookahead-contact": LookaheadContact,
    "expectimax-contact": ExpectimaxContact,
    "dead-contact": DeadContact,
    "expectimax-dead": ExpectimaxDead,
}
