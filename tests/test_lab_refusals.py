"""The token link and the refusals: ``/?token=`` leaves the address bar clean like every
other page (the cookie already set too); a setup over the cost limits is answered 413
before its create waits for a stepping thread; analyses run in a process of their own at
the lowest CPU priority, with the same results as in the lab's process."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
import torch
from fastapi.testclient import TestClient

from orepack_lab.main import create_app
from orepack_lab.settings import LabSettings

HTML = {"Accept": "text/html"}


def make_client(tmp_path: Path, **kw) -> TestClient:
    kw.setdefault("viser", False)
    return TestClient(create_app(LabSettings(data_dir=tmp_path, **kw)))


# ---------------------------------------------------------------------------- token link
@pytest.mark.parametrize("page", ["/", "/play", "/leaderboard", "/draw"])
def test_the_token_link_redirects_to_the_clean_address(tmp_path, page):
    """``/?token=T`` set the cookie but kept the token in the address bar once the cookie
    was there (opening the printed address a second time); every page now redirects."""
    with make_client(tmp_path, token="secret-token-1") as c:
        for _ in range(2):  # without the cookie, then with it
            r = c.get(f"{page}?token=secret-token-1", headers=HTML, follow_redirects=False)
            assert r.status_code == 303 and r.headers["location"] == page
            assert "token" not in r.headers["location"]
        assert "orepack_token_" in "; ".join(c.cookies.keys())
        # other parameters stay; a stale token beside a good cookie is dropped too
        r = c.get(f"{page}?seed=3&token=stale-token-9", headers=HTML, follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == f"{page}?seed=3"
        assert c.get(page, headers=HTML).status_code == 200
    with make_client(tmp_path, token="secret-token-1") as c:  # a wrong token, no cookie
        r = c.get(f"{page}?token=wrong-token-0", headers=HTML, follow_redirects=False)
        assert r.status_code == 401 and "set-cookie" not in r.headers


def test_a_script_keeps_its_token_on_the_api(tmp_path):
    with make_client(tmp_path, token="secret-token-1") as c:
        r = c.get("/api/lab?token=secret-token-1", follow_redirects=False)
        assert r.status_code == 200 and r.json()["token"] is True


# ---------------------------------------------------------------------------- 413 at once
def test_a_setup_over_the_limits_is_refused_before_any_queue_wait(tmp_path):
    """An agent + search 4 on 512x512 waited for the big bins' limiter (0.9-3.9 s: a big
    step's cool-down) before its 413. Here that limiter is held by someone else; the
    refusals still come at once, and nothing waited for it."""
    with make_client(tmp_path) as c:
        lab = c.app.state.lab
        holder = object()
        c.portal.call(lab.large_limiter.acquire_on_behalf_of, holder)
        try:
            for body in (
                {"bin": "512x512", "policy": "agent", "search": 4},
                {"bin": "512x512", "policy": "lookahead", "mode": "op2s"},
            ):
                t = time.perf_counter()
                r = c.post("/api/sessions", json=body)
                assert r.status_code == 413 and "bins up to" in r.json()["detail"], r.text
                assert time.perf_counter() - t < 0.5
            assert lab.large_limiter.statistics().tasks_waiting == 0
        finally:
            c.portal.call(lab.large_limiter.release_on_behalf_of, holder)
        assert len(lab.sessions) == 0 and lab.sessions.used_bytes == 0


def test_a_game_over_the_memory_budget_is_refused_before_it_queues(tmp_path, monkeypatch):
    from orepack_lab import deps

    queued = []
    real = deps.blocking

    async def watched(lab, fn, *a, **k):
        queued.append(fn)
        return await real(lab, fn, *a, **k)

    monkeypatch.setattr("orepack_lab.routers.games.blocking", watched)
    monkeypatch.setattr("orepack_lab.routers.sessions.blocking", watched)
    with make_client(tmp_path, memory_budget_bytes=4 * 2**20) as c:
        r = c.post("/api/games", json={"instance": "S-20-1", "policy": "agent"})
        assert r.status_code == 413 and "memory budget" in r.json()["detail"]
        r = c.post("/api/sessions", json={"bin": "256x256", "policy": "human"})
        assert r.status_code == 413 and "memory budget" in r.json()["detail"]
        assert queued == []
        r = c.post("/api/sessions", json={"bin": "10x10", "policy": "human"})
        assert r.status_code == 201 and len(queued) == 1


# ---------------------------------------------------------------------------- analyses
def test_analyses_run_in_a_low_priority_process_with_the_same_results(tmp_path, monkeypatch):
    from test_app import play_game

    monkeypatch.setenv("OREPACK_LAB_ANALYSIS_CANDIDATES", "2")
    monkeypatch.setenv("OREPACK_LAB_ANALYSIS_ROLLOUTS", "4")
    monkeypatch.setenv("OREPACK_LAB_ANALYSIS_HORIZON", "3")
    monkeypatch.setenv("OREPACK_LAB_ANALYSIS_BACKGROUND", "true")
    # a priority one step lower than the lab's (the default, 19, would leave this test the
    # CPU the other test processes leave)
    monkeypatch.setenv("OREPACK_LAB_ANALYSIS_NICE", "1")
    from orepack_lab.analysis_jobs import jobs_of

    with make_client(tmp_path) as c:
        g = play_game(c, headers={}, instance="S-5-3", seed=4, policy="bottom-left")
        deadline = time.monotonic() + 120
        while (r := c.get(f"/api/games/{g['id']}/analysis")).json()["status"] == "running":
            assert time.monotonic() < deadline, "the analysis did not finish"
            time.sleep(0.2)
        body = r.json()
        assert r.status_code == 200 and body["status"] == "done", body
        jobs = jobs_of(c.app.state.lab)
        bg = jobs.background_worker()
        assert bg is not None and bg.pid is not None
        # the process runs one step below the lab (field 19 of /proc/PID/stat: nice)
        nice = int(Path(f"/proc/{bg.pid}/stat").read_text().rsplit(")", 1)[1].split()[16])
        assert nice == min(19, os.getpriority(os.PRIO_PROCESS, 0) + 1)
        # the same analysis in this process: the same grades (its first chunk of moves)
        rec = c.app.state.lab.studies.game(g["id"])
        assert len(body["moves"]) == len(rec["human"]["placements"])
        _, build = jobs._builder(rec)
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            local = build().step(8)
        finally:
            torch.set_num_threads(threads)
        assert [m["loss"] for m in body["moves"][:8]] == [m["loss"] for m in local]
        assert [m["best"] for m in body["moves"][:8]] == [m["best"] for m in local]
    assert bg.pid is None  # stopped with the lab
