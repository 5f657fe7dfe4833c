"""Sessions (one env + one policy) and games (a human board and an agent board on the same
ore stream), held per client, capped and evicted when idle.

A session's state shows the *pending* decision: after every change the policy decides for the
current ore, and a step without an action applies exactly that decision. So the
probabilities, value, scores and highlighted action the lab shows are the ones that will be
played, computed on the NFM and mask that are shown with them.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from orepack.env import OrePackEnv
from orepack.errors import OrepackError
from orepack.nfm import canonical_rotations, landing_np
from orepack.ores import Library
from orepack.policies import Decision, Policy
from orepack.types import decode_action

from .errors import Conflict, LabFull, NotFound, TooLarge

__all__ = ["Session", "Game", "SessionStore", "Reservation", "session_cost", "new_id"]


def new_id() -> str:
    """An unguessable id (128 random bits): ids are never sequential."""
    return secrets.token_urlsafe(16)


def _round(a: np.ndarray, nd: int = 4) -> list:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


def _finite_or_none(a: np.ndarray | None) -> list | None:
    """A float array as a JSON list, with -inf/nan (masked scores) as null."""
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    return [v if f else None for v, f in zip(a.tolist(), np.isfinite(a).tolist(), strict=True)]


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
        library, instance, bin, mode: what is packed.
        policy: who decides on ``step({})`` (None: a person decides every move).
        policy_name: the name shown.
        seed: seed of the ore stream (same seed, same stream).
        owner: client that may see it.
    """

    library: Library
    instance: str | None
    mode: str
    policy: Policy | None
    policy_name: str
    seed: int
    owner: str
    bin: tuple[int, int] | None = None
    id: str = field(default_factory=new_id)

    def __post_init__(self):
        self.env = OrePackEnv(self.library, self.instance, self.bin, self.mode)
        self.bin = self.env.bin_size
        self.lock = threading.Lock()
        self.created = self.last_used = time.monotonic()
        self.reset(self.seed)

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None) -> None:
        """Start the episode again (same seed unless another is given)."""
        if seed is not None:
            self.seed = int(seed)
        self.obs, self.info = self.env.reset(seed=self.seed)
        if self.policy is not None:
            self.policy.reset(self.seed)
        self.done = bool(self.info["ore"] is None)
        self.steps = 0
        self.last_action: int | None = None
        self.last_cells: list[list[int]] = []
        self.last_valid: bool | None = None
        self.placements: list[dict[str, Any]] = []  # {"ore", "action", "cells"} in order
        self.pd_history: list[float] = [float(self.info["pd"])]
        self.decision_ms: float | None = None
        self.pending: Decision | None = None
        self._decide()

    def _decide(self) -> None:
        """The policy's decision for the current ore (shown, then played by ``step()``)."""
        self.pending = None
        if self.policy is None or self.done:
            return
        t = time.perf_counter()
        self.pending = self.policy.decide(self.obs, self.info)
        self.decision_ms = 1000 * (time.perf_counter() - t)

    def pending_cells(self) -> list[list[int]] | None:
        """Cells the pending decision would fill (for the highlight), or None."""
        p = self.pending.placement if self.pending is not None else None
        if p is None or not p.feasible:
            return None
        return [list(c) for c in p.cells]

    @property
    def W(self) -> int:
        return int(self.env.bin_size[1])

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
        if not 0 <= a < 4 * self.W:
            raise OrepackError(
                f"action {a} out of range 0..{4 * self.W - 1} (a = rotation*W + column)"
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
            Conflict: the episode is over, or the action is masked (nothing changes).
            OrepackError: malformed action, or no action and no policy.
        """
        if action is None:
            if self.policy is None:
                raise OrepackError("this session has no policy: send {'action': a}")
            if self.done:
                raise Conflict("the episode is over; reset the session or start a new one")
            assert self.pending is not None
            a = int(self.pending.action)
            if not 0 <= a < 4 * self.W:
                raise OrepackError(f"policy {self.policy_name!r} chose action {a}, out of range")
        else:
            a = self.check_action(action)
        ore_id = self.info["ore"]
        self.obs, _, term, trunc, self.info = self.env.step(a)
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
        self.done = bool(term or trunc)
        self.pd_history.append(float(self.info["pd"]))
        self._decide()

    # ------------------------------------------------------------------ views
    def state(self, nfm: bool = True) -> dict[str, Any]:
        """The JSON state of the API (see docs/lab.md)."""
        info, obs = self.info, self.obs
        L, W = self.env.bin_size
        d = self.pending
        out: dict[str, Any] = {
            "library": self.library.name,
            "instance": self.instance,
            "bin_size": [L, W],
            "mode": self.mode,
            "policy": self.policy_name,
            "seed": self.seed,
            "bin": _rows(obs["bin"] > 0.5),
            "ore": _ore_json(info["ore"], info["ore_matrix"]),
            "next_ore": _ore_json(info["next_ore"], info["next_ore_matrix"]),
            "nfm": _round(obs["nfm"]) if nfm else None,
            "mask": [bool(v) for v in info["action_mask"]],
            "probabilities": _finite_or_none(d.probabilities) if d is not None else None,
            "value": float(d.value) if d is not None and d.value is not None else None,
            "scores": _finite_or_none(d.scores) if d is not None else None,
            "action": int(d.action) if d is not None else None,
            "placement": d.placement.to_json() if d is not None and d.placement else None,
            "pending_cells": self.pending_cells(),
            # (4, W) landing row of every (rotation, column), -1 where the ore fits nowhere:
            # with the ore's canonical rotations, pages preview any move without packing rules
            "landing": landing_np(obs["nfm"]).tolist() if info["ore"] is not None else None,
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

    def __post_init__(self):
        self.lock = threading.Lock()
        self.created = self.last_used = time.monotonic()
        self._sync()

    @property
    def done(self) -> bool:
        return self.human.done and self.agent.done

    def move(self, rotation: Any, column: Any) -> None:
        """The human's move (refused with the board unchanged when forbidden), then the
        agent's."""
        for name, v in (("rotation", rotation), ("column", column)):
            if isinstance(v, bool) or not isinstance(v, int):
                raise OrepackError(f"'{name}' must be an integer")
        if not 0 <= rotation < 4:
            raise OrepackError(f"rotation {rotation} out of range 0..3")
        if not 0 <= column < self.human.W:
            raise OrepackError(f"column {column} out of range 0..{self.human.W - 1}")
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
        return {
            "id": self.id,
            "player": self.player,
            "done": self.done,
            "human": self.human.state(),
            "agent": self.agent.state(),
        }


SESSION_BASE_BYTES = 2 * 1024**2
"""Memory of one session apart from its bin: the policy (a learned model's weights, about
1.9 MB measured) and the env's small arrays."""
SESSION_CELL_BYTES = 512
"""Memory per bin cell of one session: the NFM, masks and the policy's activations (a
512x512 session holds about 128 MB measured, 490 bytes a cell; docs/lab.md)."""


def session_cost(L: int, W: int) -> int:
    """Bytes one session of an ``L x W`` bin is accounted for in the memory budget."""
    return SESSION_BASE_BYTES + SESSION_CELL_BYTES * int(L) * int(W)


def _busy(item: Session | Game) -> bool:
    """A request is working on it right now (its lock is held)."""
    return item.lock.locked()


class Reservation:
    """Room held for one session or game while it is built (see
    :meth:`SessionStore.reserve`)."""

    def __init__(self, store: SessionStore, owner: str, cost: int):
        self.store, self.owner, self.cost = store, owner, cost
        self.item: Session | Game | None = None

    def hold(self, item: Session | Game) -> None:
        """The built object takes the reserved room."""
        self.item = item

    def __enter__(self) -> Reservation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.store._settle(self)


class SessionStore:
    """Sessions and games by id, isolated per client, capped in number and memory.

    Room is reserved before anything is built (:meth:`reserve`), so a refusal costs
    nothing. When a client is at its cap its own least recently used object goes; when the
    lab is at its cap or memory budget, the least recently used object of anyone that no
    request is using goes (a newcomer is never locked out by idle sessions). Only when every
    object held is in use is a create refused (429).

    Args:
        max_total: most objects held at once.
        max_per_client: most objects one client holds.
        idle_s: an object not used for this long is evicted.
        budget_bytes: memory the objects may take together (:func:`session_cost` each);
            None for no budget.
        on_evict: called with each evicted object (outside the lock).
    """

    def __init__(
        self,
        max_total: int,
        max_per_client: int,
        idle_s: float,
        on_evict: Callable[[Any], None] | None = None,
        budget_bytes: int | None = None,
    ):
        self.max_total = max_total
        self.max_per_client = max_per_client
        self.idle_s = idle_s
        self.budget_bytes = budget_bytes
        self.on_evict = on_evict
        # insertion order = least recently used first (moved to the end on every use)
        self._items: OrderedDict[str, Session | Game] = OrderedDict()
        self._cost: dict[str, int] = {}
        self._pending: dict[int, Reservation] = {}
        self._lock = threading.Lock()
        self.evicted = 0

    def __len__(self) -> int:
        return len(self._items)

    @property
    def used_bytes(self) -> int:
        """Memory accounted to the objects held and being built."""
        with self._lock:
            return self._used_locked()

    def _used_locked(self) -> int:
        return sum(self._cost.values()) + sum(r.cost for r in self._pending.values())

    def reserve(self, owner: str, cost: int, what: str = "a session") -> Reservation:
        """Room for one new object of ``owner`` costing ``cost`` bytes, made by evicting what
        must go. Use as ``with store.reserve(...) as r: r.hold(build())``; the room is
        released if the build fails.

        Raises:
            TooLarge: ``cost`` alone is over the memory budget (413).
            LabFull: no room can be made: the client's or the lab's objects are all in use
                (429).
        """
        gone: list[Session | Game] = []
        try:
            with self._lock:
                gone += self._evict_idle_locked()
                budget = self.budget_bytes
                if budget is not None and cost > budget:
                    raise TooLarge(
                        f"{what} needs about {cost / 2**20:.0f} MiB, over the lab's memory "
                        f"budget of {budget / 2**20:.0f} MiB (OREPACK_LAB_MEMORY_BUDGET_BYTES); "
                        "use a smaller bin"
                    )
                pending_mine = sum(r.owner == owner for r in self._pending.values())
                mine = [k for k, v in self._items.items() if v.owner == owner]
                while len(mine) + pending_mine >= self.max_per_client:
                    k = next((k for k in mine if not _busy(self._items[k])), None)
                    if k is None:
                        raise LabFull(
                            f"you hold {len(mine) + pending_mine} sessions and games, all in "
                            f"use (at most {self.max_per_client} a client); finish or delete one"
                        )
                    mine.remove(k)
                    gone.append(self._pop_locked(k))

                def over() -> bool:
                    n = len(self._items) + len(self._pending)
                    mem = budget is not None and self._used_locked() + cost > budget
                    return n >= self.max_total or mem

                while over():
                    k = next((k for k, v in self._items.items() if not _busy(v)), None)
                    if k is None:
                        raise LabFull(
                            f"the lab is full: {len(self._items)} sessions and games in use, "
                            f"{self._used_locked() / 2**20:.0f} MiB of its "
                            f"{(budget or 0) / 2**20:.0f} MiB memory budget; try again shortly"
                            if budget is not None and self._used_locked() + cost > budget
                            else f"the lab is full: {len(self._items)} sessions and games in "
                            "use; try again shortly"
                        )
                    gone.append(self._pop_locked(k))
                r = Reservation(self, owner, cost)
                self._pending[id(r)] = r
                return r
        finally:
            self._notify(gone)

    def _settle(self, r: Reservation) -> None:
        with self._lock:
            self._pending.pop(id(r), None)
            if r.item is not None:
                self._items[r.item.id] = r.item
                self._cost[r.item.id] = r.cost

    def get(self, id: str, owner: str, kind: type | None = None) -> Any:
        """The object of this client with this id (404 for any other client's id: ids do not
        leak between clients)."""
        with self._lock:
            item = self._items.get(id)
            if (
                item is None
                or item.owner != owner
                or (kind is not None and not isinstance(item, kind))
            ):
                what = "game" if kind is Game else "session"
                raise NotFound(f"no {what} {id!r} (it may have expired after being idle)")
            item.last_used = time.monotonic()
            self._items.move_to_end(id)
            return item

    def remove(self, id: str, owner: str) -> None:
        with self._lock:
            item = self._items.get(id)
            if item is None or item.owner != owner:
                raise NotFound(f"no session {id!r}")
            self._pop_locked(id)
        if self.on_evict:
            self.on_evict(item)

    def evict_idle(self) -> int:
        """Drop everything idle for longer than ``idle_s``; returns how many."""
        with self._lock:
            gone = self._evict_idle_locked()
        self._notify(gone)
        return len(gone)

    def clear(self) -> None:
        with self._lock:
            gone = list(self._items.values())
            self._items.clear()
            self._cost.clear()
        self._notify(gone)

    def _pop_locked(self, k: str) -> Session | Game:
        self._cost.pop(k, None)
        return self._items.pop(k)

    def _evict_idle_locked(self) -> list[Session | Game]:
        now = time.monotonic()
        old = [k for k, v in self._items.items() if now - v.last_used > self.idle_s]
        return [self._pop_locked(k) for k in old]

    def _notify(self, gone: list[Session | Game]) -> None:
        self.evicted += len(gone)
        if self.on_evict:
            for g in gone:
                self.on_evict(g)
