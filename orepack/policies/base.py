"""The ``Policy`` protocol and ``Decision``: every player (heuristic, learned, exact, human)
answers the same way, so the lab, ``evaluate`` and the simulator show any policy alike."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..types import Observation, Placement, StepInfo, placement_of

__all__ = ["Decision", "Policy", "masked_argmax", "decision"]


@dataclass
class Decision:
    """What a policy chose, and why.

    ``probabilities`` and ``scores`` are over the 4W actions ``a = k*W + y``; masked actions
    have probability 0 and score ``-inf``. ``placement`` is the chosen move decoded on the
    observed bin (rotation, column, landing row, canonical rotation, cells; see
    :class:`orepack.types.Placement`), so no consumer re-derives the packing rules.
    """

    action: int
    probabilities: np.ndarray | None = None  # (4W,) float, sums to 1 over the mask
    value: float | None = None  # critic's state value, for learned policies
    scores: np.ndarray | None = None  # (4W,) float per-action score of a heuristic
    extra: dict[str, Any] = field(default_factory=dict)
    placement: Placement | None = None  # the move on the observed bin (None: no current ore)


@runtime_checkable
class Policy(Protocol):
    """A packing policy. ``decide`` gets the env's observation and info (see ``OrePackEnv``)."""

    name: str
    modes: tuple[str, ...]  # modes it can play: ("op1s", "op2s")

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (seed any internal randomness)."""

    def decide(self, obs: Observation, info: StepInfo) -> Decision:
        """Choose an action for the current ore (build the answer with :func:`decision`)."""


def decision(obs: Observation, info: StepInfo, action: int, **fields: Any) -> Decision:
    """A :class:`Decision` for ``action`` with its placement decoded on the observed bin."""
    return Decision(action=int(action), placement=placement_of(obs, info, action), **fields)


def masked_argmax(scores: np.ndarray, mask: np.ndarray) -> int:
    """Index of the best score among allowed actions (first one on ties)."""
    s = np.where(mask, scores, -np.inf)
    return int(np.argmax(s))
