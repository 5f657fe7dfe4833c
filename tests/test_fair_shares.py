"""Fair shares of a full lab: a newcomer from an address holding nothing gets a slot,
reclaimed from the address that holds the most (its least recently used first); no address
keeps more than its fair share while others wait; a finished game frees its slot at once; an
abandoned game yields to its own address's new games; a player who pauses with a normal
share keeps the game. The store's rules at the lab's real size (256 slots) with stand-in
objects, then the same through the API with small caps."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from fastapi.testclient import TestClient

from orepack_lab.errors import Gone, LabFull
from orepack_lab.main import create_app
from orepack_lab.session_store import SessionStore, session_cost
from orepack_lab.sessions import Game, Session, new_id
from orepack_lab.settings import LabSettings

COST = session_cost(20, 20)


class FakeGame(Game):
    """What the store reads of a game (owner, id, lock, last use, whether it is over),
    without its boards."""

    def __init__(self, owner: str, done: bool = False):
        self.owner, self.id = owner, new_id()
        self.lock = threading.Lock()
        self.last_used = time.monotonic()
        self.human = self.agent = SimpleNamespace(done=done)


class FakeSession(Session):
    def __init__(self, owner: str):
        self.owner, self.id = owner, new_id()
        self.lock = threading.Lock()
        self.last_used = time.monotonic()


def store(**kw) -> SessionStore:
    kw = {"budget_bytes": 2 * 1024**3, "game_keep_s": 600.0, "game_abandon_s": 180.0} | kw
    return SessionStore(kw.pop("max_total", 256), kw.pop("per_client", 16), 1800.0, **kw)


def add(st: SessionStore, owner: str, address: str, item=None):
    item = item if item is not None else FakeGame(owner)
    with st.reserve(owner, COST, "a game", address) as r:
        r.hold(item)
    return item


def age(item, seconds: float) -> None:
    item.last_used = time.monotonic() - seconds


def test_a_flood_from_16_addresses_leaves_room_for_a_17th_and_a_paused_player():
    """The issue's flood: 2,000 game creates from rotating ids on 16 addresses once filled
    all 256 slots with games in progress and the 17th address got 429. A player (address
    17) who paused for 5 minutes mid-game keeps the game; a newcomer from an 18th address
    gets a slot at once, taken from the address holding the most; the flood then holds at
    most its fair share."""
    st = store()
    paused = add(st, "player", "10.0.0.17")
    age(paused, 300)  # thinking over a move for 5 minutes
    refused = 0
    for i in range(2000):
        try:
            add(st, f"flood-{i:05d}", f"10.0.0.{i % 16}")
        except LabFull:
            refused += 1
        assert len(st) <= 256
    assert len(st) == 256 and refused > 0  # the flood is refused, not the others
    assert st.holds(paused.id, "player", Game)
    held = st.holdings()
    share = st.fair_share("10.0.0.17")  # 256 // 17
    assert share == 15 and max(n for a, n in held.items() if a != "10.0.0.17") <= share + 1
    newcomer = add(st, "newcomer", "10.0.0.99")
    assert st.holds(newcomer.id, "newcomer", Game) and st.holds(paused.id, "player", Game)
    held = st.holdings()
    assert held["10.0.0.99"] == 1 and held["10.0.0.17"] == 1
    # each newcomer's slot comes from the address holding the most: the flood evens out
    for j in range(20):
        add(st, f"late-{j}", f"10.0.1.{j}")
    held = st.holdings()
    flood = [held[f"10.0.0.{a}"] for a in range(16)]
    assert sum(flood) == 255 - 21 and max(flood) - min(flood) <= 1
    assert st.holds(paused.id, "player", Game)
    assert all(held[f"10.0.1.{j}"] == 1 for j in range(20))


def test_the_newcomers_slot_comes_from_the_address_holding_the_most_oldest_idle_first():
    st = store(max_total=8)
    big = [add(st, f"b{i}", "big") for i in range(5)]
    small = [add(st, f"s{i}", "small") for i in range(3)]
    st.get(big[0].id, "b0")  # used again: big[1] is now the big address's oldest idle one
    add(st, "new", "newcomer")  # share 8 // 3 = 2: big (5) gives, small (3) is next
    assert not st.holds(big[1].id, "b1") and st.holds(big[0].id, "b0")
    assert all(st.holds(s.id, s.owner) for s in small)
    with pytest.raises(Gone, match="over its fair share of 2"):
        st.get(big[1].id, "b1")


def test_an_address_at_its_share_makes_room_only_among_its_own():
    """While others wait an address keeps no more than its fair share: at its share it gets
    room only from its own sessions and abandoned games, else 429 naming the share."""
    st = store(max_total=4)
    a = [add(st, f"a{i}", "A") for i in range(2)]
    b = [add(st, f"b{i}", "B") for i in range(2)]
    with pytest.raises(LabFull, match="fair share"):
        add(st, "a-more", "A")  # A holds 2 = 4 // 2, all games in progress
    age(a[1], 200)  # abandoned (no move for over game_abandon_s)
    add(st, "a-more", "A")
    assert not st.holds(a[1].id, "a1") and st.holds(a[0].id, "a0")
    assert all(st.holds(g.id, g.owner) for g in b)  # B's games never went for A's
    # a session of its own goes before its games in progress (nobody comes back to it)
    st.remove(a[0].id, "a0")
    sess = add(st, "a-sess", "A", FakeSession("a-sess"))
    game = add(st, "a-game", "A")
    assert not st.holds(sess.id, "a-sess") and st.holds(game.id, "a-game")
    assert len(st) == 4 and st.holdings() == {"A": 2, "B": 2}


def test_a_finished_game_frees_its_slot_at_once():
    st = store(max_total=3)
    done = add(st, "x", "A", FakeGame("x", done=True))
    g = add(st, "y", "A")
    other = add(st, "z", "B")
    assert st.holdings() == {"A": 1, "B": 1}  # the finished game holds no slot
    newcomer = add(st, "w", "C")  # the lab is full: the finished game's slot goes first
    assert not st.holds(done.id, "x") and all(st.holds(i.id, i.owner) for i in (g, other))
    assert st.holds(newcomer.id, "w")


def test_a_paused_normal_player_keeps_the_game_but_not_forever():
    st = store(max_total=4)
    p = add(st, "p", "P")
    others = [add(st, x, x) for x in "ABC"]
    age(p, 300)  # 5 minutes without a move: within game_keep_s (10 min)
    with pytest.raises(LabFull):
        add(st, "n", "N")  # every address within its share, every game kept
    age(p, 700)  # gone for over game_keep_s: its slot may go to a newcomer
    add(st, "n", "N")
    assert not st.holds(p.id, "p") and all(st.holds(o.id, o.owner) for o in others)


def test_when_everyone_holds_a_normal_share_a_newcomer_waits():
    st = store(max_total=3)
    for a in "ABC":
        add(st, a, a)
    with pytest.raises(LabFull, match="no address over its fair share"):
        add(st, "D", "D")


# ---------------------------------------------------------------------------- the API
def make_client(tmp_path: Path, **kw) -> TestClient:
    kw.setdefault("viser", False)
    return TestClient(create_app(LabSettings(data_dir=tmp_path, **kw)))


def test_a_flood_of_games_through_the_api_leaves_room_and_keeps_a_paused_game(tmp_path):
    """Small caps (16 slots, 4 flooding addresses): a player two moves into a game pauses,
    the flood fills the lab with games, a newcomer from another address starts a game at
    once and the player's game is still there and playable; the flood gets 429 naming its
    fair share."""
    with make_client(tmp_path, max_sessions=16) as c:
        player = TestClient(c.app, client=("10.1.0.1", 40000))
        g = player.post("/api/games", json={"policy": "bottom-left", "seed": 2}).json()
        for _ in range(2):
            h = g["human"]
            a, W = h["mask"].index(True), h["bin_size"][1]
            g = player.post(
                f"/api/games/{g['id']}/move", json={"rotation": a // W, "column": a % W}
            ).json()
        floods = [TestClient(c.app, client=(f"10.2.0.{i}", 40000)) for i in range(4)]
        codes: dict[int, int] = {}
        for i in range(80):
            r = floods[i % 4].post(
                "/api/games",
                json={"policy": "bottom-left", "seed": i},
                headers={"X-Orepack-Client": f"flood-{i:06d}"},
            )
            codes[r.status_code] = codes.get(r.status_code, 0) + 1
            if r.status_code == 429:
                assert "fair share" in r.json()["detail"]
        assert codes.get(429) and set(codes) == {201, 429}
        lab = c.app.state.lab
        assert len(lab.sessions) == 16
        newcomer = TestClient(c.app, client=("10.3.0.1", 40000))
        r = newcomer.post("/api/games", json={"policy": "bottom-left"})
        assert r.status_code == 201, r.text
        r = player.get(f"/api/games/{g['id']}")
        assert r.status_code == 200 and r.json()["human"]["steps"] == 2
        h = r.json()["human"]
        a, W = h["mask"].index(True), h["bin_size"][1]
        r = player.post(f"/api/games/{g['id']}/move", json={"rotation": a // W, "column": a % W})
        assert r.status_code == 200 and r.json()["human"]["steps"] == 3


def test_one_address_with_many_ordinary_games_is_not_locked_out(tmp_path):
    """A household (or everyone on loopback) with 20 games in progress on one address: the
    lab has room, so its 21st starts (there is no per-address cap of one client's share)."""
    with make_client(tmp_path, max_sessions=64) as c:
        for i in range(21):
            r = c.post(
                "/api/games",
                json={"policy": "bottom-left"},
                headers={"X-Orepack-Client": f"house-{i:06d}"},
            )
            assert r.status_code == 201, r.text
