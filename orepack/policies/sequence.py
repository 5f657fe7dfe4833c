"""The paper's protocol for its exact baselines (§4.4): full information on the *sequence*.

The paper runs Toledo and Albano "on the same random sequences as the learners" and calls them
methods "which require full information about all objects to be packed". The ``*-seq``
policies (:class:`~orepack.policies.albano.AlbanoSequencePolicy`,
:class:`~orepack.policies.exact.ToledoSequencePolicy`) play that protocol: they pack the
episode's own random sequence **in arrival order** (they cannot choose or reorder the ores),
with a **rolling horizon**: at each decision they plan the current ore and the next
``horizon - 1`` ores of the sequence, play the plan's first action and plan again at the next
decision. They are not online methods: they know the future ores, which the learners do not
(OP-1s: none, OP-2s: one). The offline full-information planners (``solve_toledo``,
``solve_albano``: they choose the ores themselves) stay as upper bounds beside them.

How a policy knows the sequence: :class:`StreamOracle` replays the environment's ore stream
from the episode seed that ``reset(seed)`` receives (``orepack evaluate`` and the experiments
reset every policy with the episode's seed). The stream does not depend on the board (the
environment's rule, docs/core.md), so the oracle is exact; at every decision it checks its
current and next ore against the observation's ``info`` and refuses to go on if they differ.
An episode replayed from a fixed sequence gives the oracle that sequence with
:meth:`StreamOracle.set_sequence`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import OrepackError
from .plans import InstancePolicy

__all__ = ["StreamOracle", "SequencePolicy", "BLOCK"]

#: The engine draws the stream in blocks of this many ores (one generator call per block).
BLOCK = 64


class StreamOracle:
    """The ore stream of an episode, by pool index, from its seed (or a fixed sequence)."""

    def __init__(self, ids: Sequence[str]):
        self.ids = tuple(ids)
        self.n = len(self.ids)
        self._stream: list[int] = []
        self._rng: np.random.Generator | None = None
        self._fixed = False

    def reset(self, seed: int | None) -> None:
        """Start the stream of an episode seeded ``seed`` (None: unknown, ``window`` fails)."""
        self._stream = []
        self._fixed = False
        self._rng = None if seed is None else np.random.default_rng(int(seed))

    def set_sequence(self, sequence: Sequence[str]) -> None:
        """The episode replays this fixed sequence of ore ids."""
        index = {o: j for j, o in enumerate(self.ids)}
        bad = [s for s in sequence if s not in index]
        if bad:
            raise OrepackError(f"ore {bad[0]!r} of the sequence is not in the pool")
        self._stream = [index[s] for s in sequence]
        self._fixed = True
        self._rng = None

    def _extend(self, upto: int) -> None:
        while len(self._stream) < upto and not self._fixed:
            if self._rng is None:
                raise OrepackError(
                    "the sequence policies need the episode seed (reset(seed)) or a fixed "
                    "sequence to know the coming ores"
                )
            self._stream.extend(self._rng.integers(self.n, size=BLOCK).tolist())

    def window(self, info: dict[str, Any], horizon: int) -> list[int]:
        """Pool indices of the current ore and the next ``horizon - 1`` of the stream.

        The current ore is stream position ``placed + misfits`` (every placement and every
        misfit draws one ore; a forbidden action draws none).

        Raises:
            OrepackError: the stream does not match the observation (another seed, another
                pool, or a stream rule this oracle does not know).
        """
        pos = int(info.get("placed", 0)) + int(info.get("misfits", 0))
        self._extend(pos + horizon + 1)
        win = self._stream[pos : pos + horizon]
        cur = self.ids[win[0]] if win else None
        nxt_i = pos + 1
        nxt = self.ids[self._stream[nxt_i]] if nxt_i < len(self._stream) else None
        if cur != info.get("ore") or (info.get("next_ore") is not None and nxt != info["next_ore"]):
            raise OrepackError(
                f"the sequence oracle lost the ore stream (expects {cur!r} then {nxt!r}, the "
                f"episode has {info.get('ore')!r} then {info.get('next_ore')!r}): was the "
                "policy reset with the episode's seed?"
            )
        return win


class SequencePolicy(InstancePolicy):
    """Base of the ``*-seq`` policies: an :class:`InstancePolicy` with the episode's
    :class:`StreamOracle` (``self.oracle``), reset with the episode seed or given a fixed
    sequence."""

    horizon: int  # ores each decision plans (set by the subclass)

    def __init__(self, *where: Any, **kw: Any):
        super().__init__(*where, **kw)
        self.oracle = StreamOracle([o.id for o in self.pool])

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.oracle.reset(seed)

    def set_sequence(self, sequence: list[str]) -> None:
        self.oracle.set_sequence(sequence)

    def board_of(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The observation's bin, refused unless it has the size this policy plans for."""
        board = np.asarray(obs["bin"])
        L, W = board.shape
        if (L, W) != tuple(self.bin):
            raise OrepackError(
                f"policy {self.name!r} was built for a {self.bin[0]}x{self.bin[1]} bin, not {L}x{W}"
            )
        return board

    def turn(
        self, obs: dict[str, np.ndarray], info: dict[str, Any]
    ) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """A decision's bin (:meth:`board_of`), feasible actions and the oracle's window of
        ``self.horizon`` ores (the window is empty, and not asked for, when no action is
        feasible)."""
        board = self.board_of(obs)
        acts = np.flatnonzero(np.asarray(obs["action_mask"]).astype(bool))
        if len(acts) == 0:
            return board, acts, []
        return board, acts, self.oracle.window(info, self.horizon)
