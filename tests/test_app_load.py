"""One client cannot lock out or exhaust the lab: rotating client ids do not fill it for
everyone (the least recently used idle session goes), a refusal builds nothing, memory stays
within the budget (RSS measured), and big bins step on their own workers."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from orepack_lab.lab import Lab
from orepack_lab.main import create_app
from orepack_lab.session_store import SessionStore, session_cost
from orepack_lab.sessions import Session, new_id
from orepack_lab.settings import LabSettings


def make_client(tmp_path: Path, **kw) -> TestClient:
    kw.setdefault("viser", False)
    return TestClient(create_app(LabSettings(data_dir=tmp_path, **kw)))


def rss() -> int:
    """Resident set size of this process in bytes (Linux)."""
    with open("/proc/self/statm") as f:
        import os

        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def who(i: int) -> dict[str, str]:
    return {"X-Orepack-Client": f"rotating-{i:08d}"}


@dataclass
class Item:
    """A stand-in for a session in the store (what the store reads of one)."""

    owner: str
    id: str = field(default_factory=new_id)
    lock: threading.Lock = field(default_factory=threading.Lock)
    last_used: float = field(default_factory=time.monotonic)


def test_5000_creates_from_rotating_ids_do_not_lock_out_a_newcomer():
    """256 creates from rotating ids used to fill the lab and every new visitor got 429 for
    30 minutes. The store's rules with 5,000 rotating ids: never refused, never over the
    cap, and a newcomer gets room at once (the end-to-end flood through the API is below)."""
    store = SessionStore(256, 16, 1800.0, budget_bytes=2 * 1024**3)
    for i in range(5000):
        with store.reserve(f"rotating-{i:08d}", session_cost(20, 20)) as r:
            r.hold(Item(f"rotating-{i:08d}"))
        assert len(store) <= 256
    with store.reserve("newcomer", 2 * session_cost(20, 20)) as r:
        r.hold(Item("newcomer"))
    assert len(store) == 256 and store.evicted == 5001 - 256


@pytest.mark.slow
def test_a_flood_through_the_api_then_a_fresh_browser_starts_a_game(tmp_path):
    """600 creates (over twice the cap) from rotating ids over the API, then a fresh browser
    user (cookie, no header) starts a game at once."""
    with make_client(tmp_path) as c:
        for i in range(600):
            r = c.post("/api/sessions", json={"policy": "human", "seed": 1}, headers=who(i))
            assert r.status_code == 201, r.text
        lab = c.app.state.lab
        # one address may fill the empty lab; its oldest sessions went for its newer ones
        assert len(lab.sessions) == lab.settings.max_sessions
        fresh = TestClient(c.app)  # a new browser: it gets its cookie from this first call
        r = fresh.post("/api/games", json={"policy": "bottom-left", "player": "newcomer"})
        assert r.status_code == 201, r.text
        assert fresh.get(f"/api/games/{r.json()['id']}").status_code == 200


def test_a_refusal_builds_nothing(tmp_path, monkeypatch):
    """Each refused create used to build the env and the policy first (~0.27 s of CPU for a
    512x512 bin); room is now reserved before anything is built."""
    built = []
    real = Lab._build
    monkeypatch.setattr(Lab, "_build", lambda self, *a, **k: built.append(1) or real(self, *a, **k))
    with make_client(tmp_path, max_sessions=2, max_sessions_per_client=2) as c:
        lab = c.app.state.lab
        ids = [
            c.post("/api/sessions", json={"policy": "bottom-left"}, headers=who(i)).json()["id"]
            for i in range(2)
        ]
        held = [lab.sessions.get(s, who(i)["X-Orepack-Client"]) for i, s in enumerate(ids)]
        for h in held:
            h.lock.acquire()  # both in use: nothing may be evicted
        try:
            n = len(built)
            for i in range(10):
                r = c.post(
                    "/api/sessions",
                    json={"bin": "512x512", "policy": "human"},
                    headers=who(100 + i),
                )
                assert r.status_code == 429 and "in use" in r.json()["detail"]
                r = c.post("/api/games", json={"policy": "bottom-left"}, headers=who(100 + i))
                assert r.status_code == 429
            assert len(built) == n
        finally:
            for h in held:
                h.lock.release()


def test_a_session_over_the_memory_budget_is_a_413(tmp_path):
    budget = 64 * 2**20
    with make_client(tmp_path, memory_budget_bytes=budget) as c:
        assert session_cost(512, 512) > budget
        r = c.post("/api/sessions", json={"bin": "512x512", "policy": "human"})
        assert r.status_code == 413
        assert "512x512" in r.json()["detail"] and "memory budget" in r.json()["detail"]
        assert c.post("/api/sessions", json={"policy": "human"}).status_code == 201


@pytest.mark.slow
def test_memory_stays_within_the_budget_rss_measured(tmp_path):
    """A 512x512 session holds ~120 MB and the cap allowed ~30 GB: now each session is
    accounted by its bin before it is built, and creating sessions (from many clients) never
    takes RSS past the budget plus a fixed margin; when everything held is in use the create
    is refused with 429."""
    budget, margin = 200 * 2**20, 120 * 2**20
    with make_client(tmp_path, memory_budget_bytes=budget, max_sessions_per_address=64) as c:
        lab = c.app.state.lab
        c.post("/api/sessions", json={"bin": "20x20", "policy": "human"}, headers=who(0))
        base = rss()
        peak = base
        for i in range(16):  # 16 x ~32 MB would be ~0.5 GB without the budget
            r = c.post(
                "/api/sessions", json={"bin": "256x256", "policy": "human"}, headers=who(i + 1)
            )
            assert r.status_code == 201, r.text
            assert lab.sessions.used_bytes <= budget
            peak = max(peak, rss())
        assert peak - base <= budget + margin, (peak - base) / 2**20
        held = [s for s in list(lab.sessions._items.values())]
        assert sum(session_cost(*s.bin) for s in held) <= budget
        for s in held:
            s.lock.acquire()
        try:
            r = c.post("/api/sessions", json={"bin": "256x256", "policy": "human"}, headers=who(99))
            assert r.status_code == 429 and "memory budget" in r.json()["detail"]
        finally:
            for s in held:
                s.lock.release()


def test_big_bins_do_not_block_small_sessions(tmp_path, monkeypatch):
    """Two clients stepping 512x512 bins multiplied everyone's latency by 5: big bins now
    wait for their own limiter. Here the big step holds its worker until released; with one
    shared worker the small step could not run until then."""
    release, started = threading.Event(), threading.Event()
    real_step = Session.step

    def step(self, action=None):
        if self.bin[0] * self.bin[1] >= 10_000:
            started.set()
            assert release.wait(60)
        return real_step(self, action)

    monkeypatch.setattr(Session, "step", step)
    with make_client(tmp_path, step_workers=1, large_step_workers=1) as c:
        h = {"X-Orepack-Client": "client-big-0001"}
        big = c.post("/api/sessions", json={"bin": "128x128", "policy": "bottom-left"}, headers=h)
        small = c.post("/api/sessions", json={"policy": "bottom-left"}, headers=h)
        big_id, small_id = big.json()["id"], small.json()["id"]
        out: dict[str, int] = {}
        tb = threading.Thread(
            target=lambda: out.setdefault(
                "big", c.post(f"/api/sessions/{big_id}/step", json={}, headers=h).status_code
            )
        )
        tb.start()
        try:
            assert started.wait(60)
            ts = threading.Thread(
                target=lambda: out.setdefault(
                    "small",
                    c.post(f"/api/sessions/{small_id}/step", json={}, headers=h).status_code,
                )
            )
            ts.start()
            ts.join(timeout=60)
            assert out.get("small") == 200 and "big" not in out  # done while big still waits
        finally:
            release.set()
            tb.join(timeout=60)
        assert out["big"] == 200


def test_big_bin_work_is_followed_by_a_cool_down(tmp_path):
    """Cost-based scheduling: after a big-bin step its limiter stays held for a while
    (CPU time x (1/duty - 1)), so big bins cannot take more than their share of a core; the
    step's own answer is not delayed."""
    with make_client(tmp_path, large_bin_duty=0.01) as c:
        lab = c.app.state.lab
        big = c.post("/api/sessions", json={"bin": "128x128", "policy": "bottom-left"}).json()
        r = c.post(f"/api/sessions/{big['id']}/step?nfm=false", json={})
        assert r.status_code == 200
        assert lab.large_limiter.borrowed_tokens == 1  # cooling down after the answer
        deadline = time.monotonic() + 120
        while lab.large_limiter.borrowed_tokens and time.monotonic() < deadline:
            time.sleep(0.05)
        assert lab.large_limiter.borrowed_tokens == 0  # and released again
        small = c.post("/api/sessions", json={"policy": "bottom-left"}).json()
        assert c.post(f"/api/sessions/{small['id']}/step", json={}).status_code == 200
        assert lab.limiter.borrowed_tokens == 0
