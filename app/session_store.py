"""The sessions and games a lab holds: by id, isolated per client, capped in number per
client and in all, and in memory (each charged by :mod:`app.costs`), shared fairly between
network addresses when the lab is full (a newcomer's slot comes from the address holding the
most), evicted when idle or least recently used, sparing the games people are playing. Room
is reserved before anything is built (:meth:`SessionStore.reserve`), so a refusal costs
nothing.

Why this file is long: the caps, the fair shares between addresses, the eviction and the
reservations all decide over the one table of sessions under one lock; apart, each would need
that table and that lock.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from . import costs
from .errors import Gone, LabFull, NotFound, TooLarge
from .sessions import Game, Session

__all__ = [
    "SessionStore",
    "Reservation",
    "session_cost",
    "SESSION_BASE_BYTES",
    "SESSION_CELL_BYTES",
]

SESSION_BASE_BYTES = costs.SESSION_BASE_BYTES
SESSION_CELL_BYTES = int(costs.POLICY_COSTS["human"].cell_bytes + costs.RESPONSE_CELL_BYTES)
"""Memory per bin cell of a session without a policy (the env, its NFM and masks, the JSON
of its state); a policy adds its own (:mod:`app.costs`)."""


GONE_KEPT = 4096
"""How many evicted ids the store remembers (to answer 410 with the reason, not 404)."""


def session_cost(L: int, W: int, policy: str = "human", search: int = 0) -> int:
    """Bytes one session of an ``L x W`` bin is charged in the memory budget (by
    :func:`app.costs.session_cost`; without a policy, the env alone)."""
    return costs.session_cost(policy, int(L), int(W), search).bytes


def _busy(item: Session | Game) -> bool:
    """A request is working on it right now (its lock is held)."""
    return item.lock.locked()


def _finished(item: Session | Game) -> bool:
    """A game that is over: its slot is free for anyone's next create."""
    return isinstance(item, Game) and item.done


class Reservation:
    """Room held for one session or game while it is built (see
    :meth:`SessionStore.reserve`), or for as long as a Viser tab's session lives
    (:meth:`SessionStore.hold`)."""

    def __init__(
        self,
        store: SessionStore,
        owner: str,
        cost: int,
        address: str | None = None,
        slot: bool = True,
    ):
        self.store, self.owner, self.cost, self.address = store, owner, cost, address
        self.slot = slot  # takes a place in the caps (False: memory only, a photo)
        self.item: Session | Game | None = None

    def hold(self, item: Session | Game) -> None:
        """The built object takes the reserved room."""
        self.item = item

    def __enter__(self) -> Reservation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.store._settle(self)


class SessionStore:
    """Sessions and games by id, isolated per client, capped in number and memory, shared
    fairly between network addresses.

    Room is reserved before anything is built (:meth:`reserve`), so a refusal costs
    nothing. When a client is at its cap its own least recently used object goes. When the
    lab is at its cap or its memory budget, room is reclaimed in this order
    (:meth:`_reclaim_locked`): a finished game of anyone; then, while the creator's address
    holds less than its fair share (``max_total`` over the addresses holding something, the
    creator's counted), the least recently used object of the address that holds the most
    over its share, whatever it is; else whatever a player cannot come back to (sessions,
    games not moved for a while), least recently used first. An address at its fair share
    only makes room among its own objects, where an abandoned game (not touched for
    ``game_abandon_s``) yields. Only when nothing may go is a create refused (429).

    Args:
        max_total: most objects held at once.
        max_per_client: most objects one client holds.
        idle_s: an object not used for this long is evicted.
        on_evict: called with each evicted object (outside the lock).
        budget_bytes: memory the objects may take together (:func:`session_cost` each);
            None for no budget.
        max_per_address: a hard cap on what one address holds even when the lab has room
            (None: only its fair share when the lab is full).
        game_keep_s: a game in progress touched within this long is not evicted for another
            address's objects while its own address holds no more than its fair share.
        game_abandon_s: a game in progress not touched for this long yields to new objects
            of its own address and client (a household's abandoned games).
    """

    def __init__(
        self,
        max_total: int,
        max_per_client: int,
        idle_s: float,
        on_evict: Callable[[Any], None] | None = None,
        budget_bytes: int | None = None,
        max_per_address: int | None = None,
        game_keep_s: float = 0.0,
        game_abandon_s: float = 0.0,
    ):
        self.max_total = max_total
        self.max_per_client = max_per_client
        self.max_per_address = max_per_address
        self.game_keep_s = game_keep_s
        self.game_abandon_s = game_abandon_s
        self.idle_s = idle_s
        self.budget_bytes = budget_bytes
        self.on_evict = on_evict
        # insertion order = least recently used first (moved to the end on every use)
        self._items: OrderedDict[str, Session | Game] = OrderedDict()
        self._cost: dict[str, int] = {}
        self._addr: dict[str, str | None] = {}
        self._pending: dict[int, Reservation] = {}
        self._lock = threading.Lock()
        self.evicted = 0
        # id -> (owner, why) of the objects let go lately, so their client gets 410 and the
        # reason instead of a bare 404 (bounded: the oldest records go first)
        self._gone: OrderedDict[str, tuple[str, str]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._items)

    @property
    def used_bytes(self) -> int:
        """Memory accounted to the objects held and being built."""
        with self._lock:
            return self._used_locked()

    def _used_locked(self) -> int:
        return sum(self._cost.values()) + sum(r.cost for r in self._pending.values())

    def _protected(self, item: Session | Game, now: float, own: bool) -> bool:
        """A game in progress whose player may come back: touched within ``game_abandon_s``
        (against new objects of its own address or client, ``own``) or ``game_keep_s``
        (against anyone else's)."""
        if not isinstance(item, Game) or item.done:
            return False
        return now - item.last_used < (self.game_abandon_s if own else self.game_keep_s)

    def _pick(self, keys: list[str], may_go: Callable[[Session | Game], bool]) -> str | None:
        """The first of ``keys`` (least recently used first) not in use with ``may_go``."""
        for k in keys:
            v = self._items[k]
            if not _busy(v) and may_go(v):
                return k
        return None

    def _own_victim(self, keys: list[str], now: float) -> str | None:
        """What a client or an address gives up for its own new object: a finished game,
        else a session or an abandoned game, least recently used first."""
        return self._pick(keys, _finished) or self._pick(
            keys, lambda v: not self._protected(v, now, own=True)
        )

    def holdings(self) -> dict[str | None, int]:
        """Sessions and games (being built too) each network address holds, finished games
        not counted (their slots are free)."""
        with self._lock:
            return self._holdings_locked()

    def _holdings_locked(self) -> dict[str | None, int]:
        out: dict[str | None, int] = {}
        for k, v in self._items.items():
            if not _finished(v):
                a = self._addr.get(k)
                out[a] = out.get(a, 0) + 1
        for r in self._pending.values():
            if r.slot:
                out[r.address] = out.get(r.address, 0) + 1
        return out

    def fair_share(self, address: str | None) -> int:
        """The slots one address may hold when the lab is full: ``max_total`` over the
        addresses holding something, ``address`` counted (at least 1)."""
        with self._lock:
            return self._share_locked(self._holdings_locked(), address)

    def _share_locked(self, held: dict[str | None, int], address: str | None) -> int:
        return max(1, self.max_total // len(set(held) | {address}))

    def check_fits(self, cost: int, what: str = "a session") -> None:
        """Refuse at once what could never fit the memory budget, however much is evicted.

        Raises:
            TooLarge: ``cost`` alone is over the memory budget (413).
        """
        budget = self.budget_bytes
        if budget is not None and cost > budget:
            raise TooLarge(
                f"{what} needs about {cost / 2**20:.0f} MiB, over the lab's memory "
                f"budget of {budget / 2**20:.0f} MiB (OREPACK_LAB_MEMORY_BUDGET_BYTES); "
                "use a smaller bin"
            )

    def reserve(
        self,
        owner: str,
        cost: int,
        what: str = "a session",
        address: str | None = None,
        slot: bool = True,
    ) -> Reservation:
        """Room for one new object of ``owner`` (from network ``address``) costing ``cost``
        bytes, made by evicting what must go. Use as ``with store.reserve(...) as r:
        r.hold(build())``; the room is released if the build fails.

        What goes: the client's own least recently used object when the client is at its
        cap (a finished game first, then its sessions and abandoned games, then its other
        games); with ``max_per_address``, the address's own when it is at that cap; when the
        lab is at its cap or budget, what :meth:`_reclaim_locked` picks. Never an object in
        use. With ``slot`` False (work that holds memory only while a request runs: a
        photo) only the memory budget applies.

        Raises:
            TooLarge: ``cost`` alone is over the memory budget (413).
            LabFull: no room can be made (429): the client's objects are all in use, the
                address holds its share and its objects are in use or games in progress,
                or everything held is in use or a game in progress of an address within
                its share.
        """
        gone: list[Session | Game] = []
        try:
            with self._lock:
                now = time.monotonic()
                gone += self._evict_idle_locked()
                self.check_fits(cost, what)
                budget = self.budget_bytes
                slots = [r for r in self._pending.values() if r.slot]
                pending_mine = sum(r.owner == owner for r in slots)
                mine = [k for k, v in self._items.items() if v.owner == owner] if slot else []
                while slot and len(mine) + pending_mine >= self.max_per_client:
                    k = self._own_victim(mine, now) or self._pick(mine, lambda v: True)
                    if k is None:
                        raise LabFull(
                            f"you hold {len(mine) + pending_mine} sessions and games, all in "
                            f"use (at most {self.max_per_client} a client); finish or delete one"
                        )
                    mine.remove(k)
                    gone.append(
                        self._pop_locked(
                            k,
                            f"evicted for the client's newer ones (at most {self.max_per_client} "
                            "sessions and games a client: the least recently used goes)",
                        )
                    )
                if slot and address is not None and self.max_per_address is not None:
                    pending_here = sum(r.address == address for r in slots)
                    here = [k for k in self._items if self._addr.get(k) == address]
                    while len(here) + pending_here >= self.max_per_address:
                        k = self._own_victim(here, now)
                        if k is None:
                            raise LabFull(
                                f"your network address holds {len(here) + pending_here} "
                                f"sessions and games (at most {self.max_per_address} an "
                                "address, whatever the client ids), all in use or games in "
                                "progress; finish or delete one"
                            )
                        here.remove(k)
                        gone.append(
                            self._pop_locked(
                                k,
                                "evicted for newer ones from the same network address (at most "
                                f"{self.max_per_address} an address: the least recently used goes)",
                            )
                        )

                def over() -> str | None:
                    n = len(self._items) + sum(r.slot for r in self._pending.values())
                    if budget is not None and self._used_locked() + cost > budget:
                        return "memory"
                    return "slots" if slot and n >= self.max_total else None

                while (full := over()) is not None:
                    k, why = self._reclaim_locked(address, now, full)
                    gone.append(self._pop_locked(k, why))
                r = Reservation(self, owner, cost, address, slot)
                self._pending[id(r)] = r
                return r
        finally:
            self._notify(gone)

    def _reclaim_locked(self, address: str | None, now: float, full: str) -> tuple[str, str]:
        """What goes so that a new object from ``address`` fits a full lab (``full``:
        "slots" or "memory"), and the reason its client is told: a finished game; while
        ``address`` holds less than its fair share, the least recently used object of the
        address holding the most over its share; else, for an address within its share,
        whatever no player may come back to (a game in progress of an address within its
        share is kept for ``game_keep_s``), least recently used first; for an address at
        its share, its own session or abandoned game.

        Raises:
            LabFull: nothing may go (429).
        """
        cap = (
            f"the lab was at its cap of {self.max_total} sessions and games or at its memory budget"
        )
        keys = list(self._items)
        k = self._pick(keys, _finished)
        if k is not None:
            return k, f"evicted to make room: {cap}, and a finished game's slot is free"
        held = self._holdings_locked()
        share = self._share_locked(held, address)
        mine = held.get(address, 0)
        if mine >= share:
            k = self._own_victim([k for k in keys if self._addr.get(k) == address], now)
            if k is not None:
                return k, (
                    f"evicted to make room: {cap}, and this network address held its fair "
                    f"share of {share} (the least recently used of its own goes)"
                )
        else:
            first: dict[str | None, int] = {}  # each address's least recently used object
            for i, key in enumerate(keys):
                first.setdefault(self._addr.get(key), i)
            for a in sorted(first, key=lambda a: (-held.get(a, 0), first[a])):
                if held.get(a, 0) <= share:
                    break
                k = self._pick([k for k in keys if self._addr.get(k) == a], lambda v: True)
                if k is not None:
                    return k, (
                        f"evicted to make room for a newcomer: {cap}, and this network "
                        f"address held {held[a]}, over its fair share of {share} (the least "
                        "recently used goes)"
                    )
            k = self._pick(
                keys, lambda v: not self._protected(v, now, own=self._addr.get(v.id) == address)
            )
            if k is not None:
                return k, f"evicted to make room: {cap} (the least recently used goes)"
        used = self._used_locked() / 2**20
        memory = (
            f", {used:.0f} MiB of its {(self.budget_bytes or 0) / 2**20:.0f} MiB memory budget"
            if full == "memory"
            else ""
        )
        if mine >= share:
            raise LabFull(
                f"the lab is full ({len(self._items)} sessions and games{memory}) and your "
                f"network address holds {mine}, its fair share while {len(set(held) | {address})} "
                f"addresses use the lab, all in use or games in progress (moved within "
                f"{self.game_abandon_s:g} s); finish or delete one, or try again shortly"
            )
        raise LabFull(
            f"the lab is full: {len(self._items)} sessions and games in use or games in "
            f"progress{memory}, no address over its fair share of {share}; try again shortly"
        )

    def hold(
        self, owner: str, cost: int, what: str = "a session", address: str | None = None
    ) -> Reservation:
        """Room held outside the store (a Viser tab's session) until :meth:`release`: charged
        to the budget and the caps like a session, never evicted."""
        return self.reserve(owner, cost, what, address)

    def release(self, r: Reservation) -> None:
        """Give back the room of :meth:`hold`."""
        with self._lock:
            self._pending.pop(id(r), None)

    def _settle(self, r: Reservation) -> None:
        with self._lock:
            self._pending.pop(id(r), None)
            if r.item is not None:
                self._items[r.item.id] = r.item
                self._cost[r.item.id] = r.cost
                self._addr[r.item.id] = r.address

    def _mine(self, id: str, owner: str, kind: type | None) -> Any:
        item = self._items.get(id)
        ok = item is not None and item.owner == owner
        return item if ok and (kind is None or isinstance(item, kind)) else None

    def holds(self, id: str, owner: str, kind: type | None = None) -> bool:
        """Whether this client has an object with this id, without touching it (no use)."""
        with self._lock:
            return self._mine(id, owner, kind) is not None

    def get(self, id: str, owner: str, kind: type | None = None) -> Any:
        """The object of this client with this id (404 for any other client's id: ids do not
        leak between clients)."""
        with self._lock:
            item = self._mine(id, owner, kind)
            if item is None:
                self._raise_missing(id, owner, "game" if kind is Game else "session")
            item.last_used = time.monotonic()
            self._items.move_to_end(id)
            return item

    def remove(self, id: str, owner: str) -> None:
        with self._lock:
            item = self._items.get(id)
            if item is None or item.owner != owner:
                self._raise_missing(id, owner, "session")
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
            self._addr.clear()
        self._notify(gone)

    def _raise_missing(self, id: str, owner: str, what: str) -> None:
        """410 with the reason for an object of this client the lab let go, else 404."""
        rec = self._gone.get(id)
        if rec is not None and rec[0] == owner:
            raise Gone(f"{what} {id!r} is gone: {rec[1]}; start a new one")
        raise NotFound(f"no {what} {id!r}")

    def _pop_locked(self, k: str, why: str | None = None) -> Session | Game:
        """Take ``k`` out; with ``why`` (the lab let it go) its client later learns the reason."""
        self._cost.pop(k, None)
        self._addr.pop(k, None)
        item = self._items.pop(k)
        if why is not None:
            self._gone[k] = (item.owner, why)
            while len(self._gone) > GONE_KEPT:
                self._gone.popitem(last=False)
        return item

    def _evict_idle_locked(self) -> list[Session | Game]:
        now = time.monotonic()
        old = [k for k, v in self._items.items() if now - v.last_used > self.idle_s]
        why = f"expired after {self.idle_s:g} s without use (session_idle_s)"
        return [self._pop_locked(k, why) for k in old]

    def _notify(self, gone: list[Session | Game]) -> None:
        self.evicted += len(gone)
        if self.on_evict:
            for g in gone:
                self.on_evict(g)
