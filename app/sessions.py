"""Sessions (one board: an env and its policy) and games (a human board and an agent board
on the same ore stream); :mod:`app.session_store` holds them per client, capped and evicted.

A session's state shows the *pending* decision: after every change the policy decides for the
current ore, and a step without an action applies exactly that decision. So the
probabilities, value, scores and highlighted action the lab shows are the ones that will be
played, computed on the NFM and mask that are shown with them.

Why this file is long: a session and a game carry the board's pending decision and its JSON
(the state every page and the Viser view draw); a game is two boards on one ore stream, so they
share those helpers.
"""

from __future__ import annotations

import secrets
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from orepack.errors import OrepackError
from orepack.nfm import canonical_rotations, landing_np
from orepack.ores import Library
from orepack.policies import Decision, Policy
from orepack.types import decode_action

from .boards import Snapshot
from .errors import Conflict

__all__ = ["Session", "Game", "new_id"]


def new_id() -> str:
    """An unguessable id (128 random bits): ids are never sequential."""
    return secrets.token_urlsafe(16)


# The states hold numpy arrays where they are large (the NFM, the mask, the scores):
# ``app.deps.fast_json`` (orjson) writes them as JSON lists directly, several times faster
# than building Python lists first, and writes -inf/nan (masked scores) as null.


def _round(a: np.ndarray, nd: int = 4) -> np.ndarray:
    return np.round(np.asarray(a, dtype=np.float64), nd)


def _finite_or_none(a: np.ndarray | None) -> np.ndarray | None:
    """A float array, flat; its -inf/nan (masked scores) are written as null."""
    if a is None:
        return None
    return np.asarray(a, dtype=np.float64).reshape(-1)


def _rows(m: np.ndarray | None) -> list[str] | None:
    """A 0/1 matrix as rows of '0'/'1' characters (vectorised: it runs on every state)."""
    if m is None:
        return None
    m = np.asarray(m)
    text = (m.astype(bool).astype(np.uint8) + ord("0")).tobytes().decode("ascii")
    w = m.shape[1]
    return [text[i : i + w] for i in range(0, len(text), w)]


def _ore_json(ore_id: str | None, m: np.ndarray | None) -> dict[str, Any] | None:
    if ore_id is None or m is None:
        return None
    m = np.asarray(m)
    return _ore_json_cached(ore_id, m.shape, m.astype(bool).tobytes())


@lru_cache(maxsize=4096)
def _ore_json_cached(ore_id: str, shape: tuple[int, ...], cells: bytes) -> dict[str, Any]:
    """An ore's JSON (the same for every state that shows it: computed once; read only)."""
    m = np.frombuffer(cells, dtype=bool).reshape(shape).astype(np.uint8)
    return {
        "id": ore_id,
        "rows": _rows(m),
        "area": int(np.asarray(m).sum()),
        # numpy.rot90 is the convention (docs/lab.md); sent so pages need not re-implement it.
        "rotations": [_rows(np.rot90(m, k)) for k in range(4)],
        # rotation k is played as canonical[k] (the duplicate-rotation rule of the mask)
        "canonical": canonical_rotations(m).tolist(),
    }


@dataclass
class Session:
    """One episode in one bin, stepped by a policy or by a person.

    Args:
        library, instance, mode: what is packed.
        board: the env and the policy that decides on ``step({})`` (:mod:`app.boards`: here
            or in a policy worker process; without a policy a person decides every move).
        policy_name: the policy's name (what :meth:`app.catalog.Catalog.make` builds).
        seed: seed of the ore stream (same seed, same stream).
        owner: client that may see it.
        search: the agent's decision-time search over its top N candidates (0: none).
    """

    library: Library
    instance: str | None
    mode: str
    board: Any  # app.boards.Board or app.policy_workers.RemoteBoard
    policy_name: str
    seed: int
    owner: str
    search: int = 0
    id: str = field(default_factory=new_id)

    def __post_init__(self):
        self.bin: tuple[int, int] = tuple(self.board.bin_size)
        self.lock = threading.Lock()
        self.created = self.last_used = time.monotonic()
        self.reset(self.seed)

    @property
    def policy(self) -> Policy | None:
        """The policy object where it decides in this process (else None)."""
        return getattr(self.board, "policy", None)

    @property
    def pool_ids(self) -> list[str]:
        """Ids of the ores the stream draws from (in the library's order)."""
        return self.board.pool_ids

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None) -> None:
        """Start the episode again (same seed unless another is given)."""
        if seed is not None:
            self.seed = int(seed)
        self._show(self.board.reset(self.seed))
        self.steps = 0
        self.last_action: int | None = None
        self.last_cells: list[list[int]] = []
        self.last_valid: bool | None = None
        self.placements: list[dict[str, Any]] = []  # {"ore", "action", "cells"} in order
        self.pd_history: list[float] = [float(self.info["pd"])]

    def _show(self, snap: Snapshot) -> None:
        """The board after a reset or a step, with the policy's decision for its current
        ore (shown, then played by ``step()``)."""
        self.obs, self.info, self.done = snap.obs, snap.info, snap.done
        self.pending: Decision | None = snap.pending
        self.decision_ms: float | None = snap.decision_ms

    def pending_cells(self) -> list[list[int]] | None:
        """Cells the pending decision would fill (for the highlight), or None."""
        p = self.pending.placement if self.pending is not None else None
        if p is None or not p.feasible:
            return None
        return [list(c) for c in p.cells]

    @property
    def label(self) -> str:
        """The player as shown (boards, leaderboard): the policy, and its search if any."""
        return f"{self.policy_name} + search {self.search}" if self.search else self.policy_name

    @property
    def worker(self) -> int | None:
        """The policy worker process its board lives in (None: the lab's own process)."""
        return self.board.worker

    @property
    def W(self) -> int:
        return int(self.bin[1])

    @property
    def consumed(self) -> int:
        """How many ores of the stream this board has taken (placed or set aside): the
        stream position of the current ore."""
        return int(self.info["placed"]) + int(self.info["misfits"])

    def check_action(self, action: Any) -> int:
        """Refuse a malformed or forbidden action *before* the env sees it, so the board is
        unchanged and nothing is counted (the env would count a dangerous action)."""
        if isinstance(action, bool) or not isinstance(action, int | np.integer):
            raise OrepackError(f"'action' must be an integer in 0..{4 * self.W - 1}")
        a = int(action)
        if a < 0:
            raise OrepackError(f"action {a} out of range 0..{4 * self.W - 1}")
        if a >= 4 * self.W:
            # valid for the API (0..2047), not for this session's bin: a state conflict
            raise Conflict(
                f"action {a} out of range 0..{4 * self.W - 1} for this {self.W}-column bin "
                "(a = rotation*W + column)"
            )
        if self.done:
            raise Conflict("the episode is over; reset the session or start a new one")
        if not bool(self.info["action_mask"][a]):
            k, y = decode_action(a, self.W)
            raise Conflict(
                f"forbidden move: ore {self.info['ore']!r} in rotation {k} does not fit in "
                f"column {y} (masked); the board is unchanged"
            )
        return a

    def step(self, action: int | None = None) -> None:
        """Apply ``action`` (a person decides) or the pending decision (the policy decides).

        Raises:
            Conflict: the episode is over, the action is masked (nothing changes), or no
                action was sent to a session without a policy.
            OrepackError: malformed action.
        """
        if action is None:
            if not self.board.decides:
                # the body is valid; this session's setup refuses it (as a finished one)
                raise Conflict("this session has no policy: send {'action': a}")
            if self.done:
                raise Conflict("the episode is over; reset the session or start a new one")
            assert self.pending is not None
            a = int(self.pending.action)
            if not 0 <= a < 4 * self.W:
                raise OrepackError(f"policy {self.policy_name!r} chose action {a}, out of range")
        else:
            a = self.check_action(action)
        ore_id = self.info["ore"]
        self._show(self.board.step(a))
        self.steps += 1
        self.last_action = a
        self.last_valid = bool(self.info.get("valid", True))
        # the env reports the move it played (orepack.types.Placement): no rule repeated here
        p = self.info.get("placement")
        self.last_cells = [list(c) for c in p.cells] if p is not None else []
        if p is not None:
            self.placements.append(
                {
                    "ore": ore_id,
                    "action": a,
                    "rotation": p.rotation,
                    "column": p.column,
                    "row": p.row,
                    "cells": self.last_cells,
                }
            )
        self.pd_history.append(float(self.info["pd"]))

    # ------------------------------------------------------------------ views
    def state(self, nfm: bool = True) -> dict[str, Any]:
        """The JSON state of the API (see docs/lab.md)."""
        info, obs = self.info, self.obs
        L, W = self.bin
        d = self.pending
        out: dict[str, Any] = {
            "library": self.library.name,
            "instance": self.instance,
            "bin_size": [L, W],
            "mode": self.mode,
            "policy": self.label,
            "search": self.search,
            "seed": self.seed,
            "bin": _rows(obs["bin"] > 0.5),
            "ore": _ore_json(info["ore"], info["ore_matrix"]),
            "next_ore": _ore_json(info["next_ore"], info["next_ore_matrix"]),
            "nfm": _round(obs["nfm"]) if nfm else None,
            "mask": np.asarray(info["action_mask"], dtype=bool),
            "probabilities": _finite_or_none(d.probabilities) if d is not None else None,
            "value": float(d.value) if d is not None and d.value is not None else None,
            "scores": _finite_or_none(d.scores) if d is not None else None,
            "action": int(d.action) if d is not None else None,
            "placement": d.placement.to_json() if d is not None and d.placement else None,
            "pending_cells": self.pending_cells(),
            # (4, W) landing row of every (rotation, column), -1 where the ore fits nowhere:
            # with the ore's canonical rotations, pages preview any move without packing rules
            "landing": landing_np(obs["nfm"]) if info["ore"] is not None else None,
            "decision_ms": round(self.decision_ms, 3)
            if d is not None and self.decision_ms
            else None,
            "last_action": self.last_action,
            "last_cells": self.last_cells,
            "last_valid": self.last_valid,
            "placements": self.placements,
            "pd": float(info["pd"]),
            "pd_history": [round(v, 5) for v in self.pd_history],
            "placed": int(info["placed"]),
            "misfits": int(info["misfits"]),
            "dangerous": int(info["dangerous"]),
            "steps": self.steps,
            "done": self.done,
        }
        return out


# the fields of a board's state that show its current ore and the decision pending on it
_PENDING = (
    "ore",
    "nfm",
    "mask",
    "landing",
    "probabilities",
    "value",
    "scores",
    "action",
    "placement",
    "pending_cells",
    "decision_ms",
)


@dataclass
class Game:
    """Human versus agent: two boards on the same ore stream (same seed).

    The boards are kept on the same ore: after the human's move the agent moves until it has
    taken as many ores of the stream as the human (placed plus set aside), so when the boards
    set aside the same ores both decide on the same ore; when they differ (one board could not
    take an ore the other could), each plays the stream in its own order and the one that is
    ahead waits. When the human's episode ends the agent plays its episode out.
    """

    human: Session
    agent: Session
    player: str
    owner: str
    max_agent_steps: int = 2000
    id: str = field(default_factory=new_id)
    recorded: bool = False
    seed_chosen: bool = True  # the client gave the seed (else the server drew it)

    def __post_init__(self):
        self.lock = threading.Lock()
        self.created = self.last_used = time.monotonic()
        self._sync()

    @property
    def done(self) -> bool:
        return self.human.done and self.agent.done

    @property
    def worker(self) -> int | None:
        """The policy worker the agent's board decides in (:attr:`Session.worker`)."""
        return self.agent.worker

    def move(self, rotation: Any, column: Any) -> None:
        """The human's move (refused with the board unchanged when forbidden), then the
        agent's."""
        for name, v in (("rotation", rotation), ("column", column)):
            if isinstance(v, bool) or not isinstance(v, int):
                raise OrepackError(f"'{name}' must be an integer")
        if not 0 <= rotation < 4:
            raise OrepackError(f"rotation {rotation} out of range 0..3")
        if column < 0:
            raise OrepackError(f"column {column} out of range 0..{self.human.W - 1}")
        if column >= self.human.W:
            # valid for the API (0..511), not for this game's bin: a state conflict
            raise Conflict(
                f"column {column} out of range 0..{self.human.W - 1} for this "
                f"{self.human.W}-column bin"
            )
        if self.human.done:
            raise Conflict("your episode is over; start a new game")
        self.human.step(rotation * self.human.W + column)
        self._sync()

    def _sync(self) -> None:
        target = None if self.human.done else self.human.consumed
        n = 0
        while not self.agent.done and n < self.max_agent_steps:
            if target is not None and self.agent.consumed >= target:
                break
            self.agent.step()
            n += 1

    def state(self) -> dict[str, Any]:
        """Both boards as the player may see them: until the game ends, nothing of the ore
        stream the player's mode does not show (:meth:`withheld`)."""
        h, a = self.human.state(), self.agent.state()
        hide_h, hide_a = self.withheld()
        for st, names in ((h, hide_h), (a, hide_a)):
            for k in names:
                st[k] = None
            st["withheld"] = names
        return {"id": self.id, "player": self.player, "done": self.done, "human": h, "agent": a}

    def withheld(self) -> tuple[list[str], list[str]]:
        """The state fields of the human's and the agent's board left out until the game
        ends (fair play: what a player may know in its mode, and nothing else).

        * The seed the server drew: the whole stream follows from it.
        * OP-1s: the next ore, on both boards.
        * The agent's current (OP-2s: and next) ore, with its pending decision, while the
          agent's board is ahead of the human's in the stream (it set aside more ores):
          that ore is still to come for the human.
        """
        if self.done:
            return [], []
        h: list[str] = []
        a: list[str] = []
        if not self.seed_chosen:
            h.append("seed")
            a.append("seed")
        op1s = self.human.mode == "op1s"
        if op1s:
            h.append("next_ore")
            a.append("next_ore")
        ahead = self.agent.consumed - self.human.consumed
        if ahead > 0:
            if not op1s:
                a.append("next_ore")
            if op1s or ahead > 1:
                a += [k for k in _PENDING if k not in a]
        return h, a
