"""The lab's REST API with TestClient: every route and every refusal (the Viser view is off
here; tests/test_app_server.py starts the real servers)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from orepack.ores import load_library
from orepack_lab.deps import get_client
from orepack_lab.main import create_app
from orepack_lab.settings import LabSettings

A = {"X-Orepack-Client": "client-aaaaaaaa"}
B = {"X-Orepack-Client": "client-bbbbbbbb"}


def make_client(tmp_path: Path, **kw) -> TestClient:
    kw.setdefault("viser", False)
    return TestClient(create_app(LabSettings(data_dir=tmp_path, **kw)))


@pytest.fixture
def client(tmp_path):
    with make_client(tmp_path) as c:
        yield c


def new_session(c: TestClient, headers=A, **body) -> dict:
    body = {"library": "library1", "instance": "S-5-1", "policy": "greedy-reward", "seed": 1} | body
    r = c.post("/api/sessions", json=body, headers=headers)
    assert r.status_code == 201, r.text
    return r.json()


def masked_action(state: dict) -> int:
    return state["mask"].index(False)


# ---------------------------------------------------------------------------- meta
def test_health_libraries_policies_lab(client):
    assert client.get("/api/health").json() == {"status": "ok"}
    libs = {lib["name"]: lib for lib in client.get("/api/libraries").json()}
    assert "library1" in libs and "user" not in libs
    assert any(i["id"] == "S-5-1" for i in libs["library1"]["instances"])
    assert libs["library1"]["ores"][0]["rows"]
    pols = {p["name"]: p for p in client.get("/api/policies").json()}
    assert pols["greedy-reward"]["available"] and pols["greedy-reward"]["modes"] == ["op1s", "op2s"]
    assert pols["lookahead"]["modes"] == ["op2s"]
    for name in ("mwrl", "ppo"):  # listed either way; a model that does not load says why
        assert name in pols
        assert pols[name]["available"] or pols[name]["reason"]
    info = client.get("/api/lab").json()
    assert info["viser_port"] is None
    assert info["limits"]["max_upload_bytes"] == 10 * 1024 * 1024
    assert info["default_policy"]["op1s"] in pols
    # the human plays against the strongest player: the embedded after-state agent
    assert pols["agent"]["available"] and pols["agent"]["kind"] == "learned"
    assert info["default_policy"] == {"op1s": "agent", "op2s": "agent"}


def test_pages_docs_and_cookie(client):
    for path in ("/", "/play", "/draw", "/leaderboard", "/viser"):
        r = client.get(path)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html"), path
    assert client.get("/static/css/lab.css").status_code == 200
    assert client.get("/static/vendor/uPlot.iife.min.js").status_code == 200
    assert client.get("/static/../app/main.py").status_code == 404
    assert client.get("/docs").status_code == 200
    paths = client.get("/openapi.json").json()["paths"]
    for p in (
        "/api/sessions",
        "/api/sessions/{session_id}/step",
        "/api/games",
        "/api/games/{game_id}/move",
        "/api/leaderboard",
        "/api/ores",
        "/api/ores/perceive",
    ):
        assert p in paths
    with TestClient(client.app) as fresh:  # no cookie yet: one is issued
        r = fresh.get("/api/health")
        assert "orepack_client=" in r.headers["set-cookie"]
        assert "HttpOnly" in r.headers["set-cookie"]


# ---------------------------------------------------------------------------- sessions
def test_session_state_fields(client):
    out = new_session(client)
    st = out["state"]
    for key in (
        "bin",
        "ore",
        "next_ore",
        "nfm",
        "mask",
        "probabilities",
        "value",
        "action",
        "pd",
        "placed",
        "misfits",
        "done",
    ):
        assert key in st, key
    L, W = st["bin_size"]
    assert len(st["bin"]) == L and all(len(r) == W for r in st["bin"])
    assert np.asarray(st["nfm"]).shape == (4, L, W)
    assert len(st["mask"]) == 4 * W and isinstance(st["mask"][0], bool)
    assert st["pd"] == 0.0 and st["placed"] == 0 and not st["done"]
    assert st["ore"]["rows"] and len(st["ore"]["rotations"]) == 4
    # a heuristic gives scores; the pending action is allowed and its cells are shown
    assert len(st["scores"]) == 4 * W and st["mask"][st["action"]]
    assert st["scores"][masked_action(st)] is None  # -inf (masked) travels as null
    assert st["pending_cells"]


def test_step_by_policy_plays_the_pending_decision(client):
    st0 = new_session(client)
    sid, pending = st0["id"], st0["state"]["action"]
    r = client.post(f"/api/sessions/{sid}/step", json={}, headers=A)
    assert r.status_code == 200
    st = r.json()["state"]
    assert st["last_action"] == pending and st["placed"] == 1 and st["pd"] > 0
    assert sorted(map(tuple, st["last_cells"])) == sorted(map(tuple, st0["state"]["pending_cells"]))
    assert st["placements"][0]["cells"] == st["last_cells"]
    got = client.get(f"/api/sessions/{sid}", headers=A).json()["state"]
    assert got["bin"] == st["bin"]
    small = client.get(f"/api/sessions/{sid}?nfm=false", headers=A).json()["state"]
    assert small["nfm"] is None


def test_random_policy_probabilities_over_4w(client):
    st = new_session(client, policy="random")["state"]
    p = np.asarray(st["probabilities"])
    assert p.shape == (4 * st["bin_size"][1],) and abs(p.sum() - 1) < 1e-6
    assert (p[~np.asarray(st["mask"])] == 0).all()


def test_person_moves_and_refusals_leave_the_board_unchanged(client):
    out = new_session(client, policy="human")
    sid, st = out["id"], out["state"]
    assert st["probabilities"] is None and st["action"] is None
    assert client.post(f"/api/sessions/{sid}/step", json={}, headers=A).status_code == 409
    bad = masked_action(st)
    W = st["bin_size"][1]
    for body, code in (
        ({"action": bad}, 409),
        ({"action": 4 * W}, 409),  # within the API's range, not this bin's
        ({"action": -1}, 422),
        ({"action": "3"}, 422),
        ({"action": True}, 422),
        ({"action": 1.5}, 422),
        ({"action": 0, "x": 1}, 422),
    ):
        r = client.post(f"/api/sessions/{sid}/step", json=body, headers=A)
        assert r.status_code == code, (body, r.text)
        assert isinstance(r.json()["detail"], str | list)
    r = client.post(f"/api/sessions/{sid}/step", content=b"{not json", headers=A)
    assert r.status_code == 422
    after = client.get(f"/api/sessions/{sid}", headers=A).json()["state"]
    assert after["bin"] == st["bin"] and after["dangerous"] == 0 and after["steps"] == 0
    ok = st["mask"].index(True)
    r = client.post(f"/api/sessions/{sid}/step", json={"action": ok}, headers=A)
    assert r.status_code == 200 and r.json()["state"]["placed"] == 1


def test_episode_end_then_step_refused(client):
    sid = new_session(client, instance="S-5-2", policy="bottom-left", seed=3)["id"]
    for _ in range(500):
        st = client.post(f"/api/sessions/{sid}/step", json={}, headers=A).json()["state"]
        if st["done"]:
            break
    assert st["done"] and st["action"] is None and st["pd"] > 0.5
    assert client.post(f"/api/sessions/{sid}/step", json={}, headers=A).status_code == 409
    r = client.post(f"/api/sessions/{sid}/reset", headers=A)
    assert r.status_code == 200 and r.json()["state"]["placed"] == 0


def test_session_refusals(client, tmp_path):
    (tmp_path / "checkpoints").mkdir()
    bad = [
        {"library": "nope"},
        {"instance": "nope"},
        {"library": "library2", "instance": "S-5-1"},
        {"mode": "op3s"},
        {"bin": "abc"},
        {"bin": "2x2"},
        {"policy": "nope"},
        {"policy": "/etc/passwd"},
        {"policy": "../../x.json"},
        {"policy": "a/b.json"},
        {"policy": "lookahead", "mode": "op1s"},
        {"policy": "greedy-reward", "search": 2},  # search is the agent's
        {"policy": "human", "search": 2},
        {"policy": "agent", "search": -1},
        {"policy": "agent", "search": 9},
        {"policy": "agent", "search": "2"},
        {"seed": -1},
        {"seed": "1"},
        {"extra": 1},
        {"library": "user"},  # empty until an ore is saved
    ]
    for body in bad:
        r = client.post("/api/sessions", json={"library": "library1"} | body, headers=A)
        assert r.status_code == 422, (body, r.text)
        assert r.json()["detail"]
    r = client.post("/api/sessions", json={"policy": "missing.json"}, headers=A)
    assert r.status_code == 404
    assert client.get("/api/sessions/doesnotexist", headers=A).status_code == 404
    assert client.post("/api/sessions/doesnotexist/step", json={}, headers=A).status_code == 404


def test_sessions_are_isolated_per_client(client):
    sid = new_session(client, headers=A)["id"]
    assert client.get(f"/api/sessions/{sid}", headers=A).status_code == 200
    assert client.get(f"/api/sessions/{sid}", headers=B).status_code == 404
    assert client.post(f"/api/sessions/{sid}/step", json={}, headers=B).status_code == 404
    assert client.delete(f"/api/sessions/{sid}", headers=B).status_code == 404
    # the cookie identifies a browser the same way
    c2 = TestClient(client.app)
    r = c2.post("/api/sessions", json={"policy": "bottom-left"})
    assert r.status_code == 201
    sid2 = r.json()["id"]
    assert c2.get(f"/api/sessions/{sid2}").status_code == 200
    assert client.get(f"/api/sessions/{sid2}", headers=A).status_code == 404
    assert client.delete(f"/api/sessions/{sid}", headers=A).status_code == 204
    assert client.get(f"/api/sessions/{sid}", headers=A).status_code == 404


def test_dependency_override_of_the_client(tmp_path):
    app = create_app(LabSettings(data_dir=tmp_path, viser=False))
    app.dependency_overrides[get_client] = lambda: "fixed-client"
    with TestClient(app) as c:
        sid = c.post("/api/sessions", json={"policy": "bottom-left"}).json()["id"]
        assert c.get(f"/api/sessions/{sid}", headers=B).status_code == 200  # override wins


def test_caps_and_idle_eviction(tmp_path):
    with make_client(tmp_path, max_sessions=3, max_sessions_per_client=2, session_idle_s=3600) as c:
        s1 = new_session(c)["id"]
        s2 = new_session(c)["id"]
        s3 = new_session(c)["id"]  # A is at its cap: its least recently used goes
        r = c.get(f"/api/sessions/{s1}", headers=A)  # 410 and why, to its own client
        assert (
            r.status_code == 410 and "at most 2 sessions and games a client" in r.json()["detail"]
        )
        assert c.get(f"/api/sessions/{s1}", headers=B).status_code == 404  # nobody else's
        assert c.delete(f"/api/sessions/{s1}", headers=A).status_code == 410
        assert c.get(f"/api/sessions/{s2}", headers=A).status_code == 200
        sb = new_session(c, headers=B)["id"]
        # the lab is full (3): a newcomer is not refused, the least recently used goes (s3)
        assert c.get(f"/api/sessions/{s2}", headers=A).status_code == 200
        C = {"X-Orepack-Client": "client-cccccccc"}
        sc = new_session(c, headers=C)["id"]
        r = c.get(f"/api/sessions/{s3}", headers=A)
        assert r.status_code == 410 and "the lab was at its cap of 3" in r.json()["detail"]
        lab = c.app.state.lab
        # only when every session held is in use is a create refused
        held = [lab.sessions.get(i, o["X-Orepack-Client"]) for i, o in ((s2, A), (sb, B), (sc, C))]
        for h in held:
            h.lock.acquire()
        try:
            r = c.post("/api/sessions", json={"policy": "bottom-left"}, headers=A)
            assert r.status_code == 429 and "in use" in r.json()["detail"]
        finally:
            for h in held:
                h.lock.release()
        lab.sessions.idle_s = 0.0  # everything is idle now
        assert lab.sessions.evict_idle() == 3
        r = c.get(f"/api/sessions/{s2}", headers=A)
        assert r.status_code == 410 and "expired after" in r.json()["detail"]
        # a session deleted by its client is simply not there
        d = new_session(c)["id"]
        assert c.delete(f"/api/sessions/{d}", headers=A).status_code == 204
        assert c.get(f"/api/sessions/{d}", headers=A).status_code == 404
        assert c.post("/api/sessions", json={}, headers=A).status_code == 201


def test_body_limit(tmp_path):
    with make_client(tmp_path, max_body_bytes=2000) as c:
        r = c.post("/api/sessions", content=b"{" + b" " * 5000 + b"}", headers=A)
        assert r.status_code == 413 and "bytes" in r.json()["detail"]
        assert c.get("/api/health").status_code == 200


# ---------------------------------------------------------------------------- games
def play_game(c: TestClient, headers=A, **body) -> dict:
    body = {
        "library": "library1",
        "instance": "S-5-1",
        "seed": 5,
        "policy": "greedy-reward",
        "player": "ann",
    } | body
    r = c.post("/api/games", json=body, headers=headers)
    assert r.status_code == 201, r.text
    g = r.json()
    for _ in range(500):
        if g["done"]:
            break
        h = g["human"]
        W = h["bin_size"][1]
        a = h["mask"].index(True)
        r = c.post(
            f"/api/games/{g['id']}/move",
            json={"rotation": a // W, "column": a % W},
            headers=headers,
        )
        assert r.status_code == 200, r.text
        g = r.json()
    assert g["done"]
    return g


def test_agent_with_search_in_sessions_and_games(client):
    """``search`` reaches the agent: its decisions carry the searched candidates' values, and
    the boards and the leaderboard name the player with its search."""
    out = new_session(client, policy="agent", search=2)
    st = out["state"]
    assert st["policy"] == "agent + search 2" and st["search"] == 2
    held = client.app.state.lab.sessions.get(out["id"], A["X-Orepack-Client"])
    assert held.policy.search == 2 and "search_q" in held.pending.extra
    body = {"policy": "agent", "seed": 1, "search": 0}
    sid = client.post("/api/sessions", json=body, headers=A).json()["id"]
    plain = client.get(f"/api/sessions/{sid}", headers=A).json()["state"]
    assert plain["policy"] == "agent" and plain["search"] == 0
    r = client.post(
        "/api/games", json={"seed": 3, "policy": "agent", "search": 2, "player": "bo"}, headers=A
    )
    assert r.status_code == 201, r.text
    assert r.json()["agent"]["policy"] == "agent + search 2"
    r = client.post("/api/games", json={"policy": "greedy-reward", "search": 2}, headers=A)
    assert r.status_code == 422


def test_the_default_opponent_searches_where_it_fits_the_budget(client):
    """Left out (or null), ``search`` is the lab's default: the default agent with its search
    of top 4 wherever that decision fits the budget by app/costs.py (library 1's 20x20 and
    library 2's 60x60), without it on a bin where it does not (120x120); the session JSON,
    the game's agent board and a study name the opponent with its search; an explicit 0
    stays 0, and other policies never search."""
    info = client.get("/api/lab").json()
    assert info["default_search"] == {"search": 4, "budget_ms": 100.0}
    assert info["default_policy"]["op1s"] == "agent"
    out = client.post("/api/sessions", json={"seed": 1}, headers=A).json()
    st = out["state"]
    assert st["policy"] == "agent + search 4" and st["search"] == 4
    held = client.app.state.lab.sessions.get(out["id"], A["X-Orepack-Client"])
    assert held.policy.search == 4 and "search_q" in held.pending.extra  # it does search
    body = {"library": "library2", "instance": "E2", "seed": 1, "search": None}
    st = client.post("/api/sessions", json=body, headers=A).json()["state"]
    assert st["search"] == 4 and len(st["bin"]) == 60 == len(st["bin"][0])
    st = client.post("/api/sessions", json={"bin": "120x120", "seed": 1}, headers=A).json()
    assert st["state"]["search"] == 0 and st["state"]["policy"] == "agent"
    st = client.post("/api/sessions", json={"policy": "greedy-reward"}, headers=A).json()
    assert st["state"]["search"] == 0
    g = client.post("/api/games", json={"seed": 3, "player": "bo"}, headers=A)
    assert g.status_code == 201, g.text
    assert g.json()["agent"]["policy"] == "agent + search 4" and g.json()["human"]["search"] == 0
    g = client.post("/api/games", json={"seed": 3, "player": "bo", "search": 0}, headers=A)
    assert g.json()["agent"]["policy"] == "agent"
    s = client.post("/api/studies", json={"name": "def", "seeds": [1, 2]}, headers=B).json()
    assert s["search"] == 4 and s["label"] == "agent + search 4"


def test_game_same_stream_and_refusals(client):
    r = client.post(
        "/api/games", json={"seed": 7, "policy": "greedy-reward", "player": "bo"}, headers=A
    )
    assert r.status_code == 201
    g = r.json()
    assert {"id", "human", "agent"} <= g.keys()
    h, a = g["human"], g["agent"]
    assert h["ore"]["id"] == a["ore"]["id"] and h["seed"] == a["seed"] == 7
    assert h["policy"] == "human" and a["policy"] == "greedy-reward"
    W = h["bin_size"][1]
    bad = h["mask"].index(False)
    gid = g["id"]
    for body, code in (
        ({"rotation": bad // W, "column": bad % W}, 409),
        ({"rotation": 4, "column": 0}, 422),
        ({"rotation": 0, "column": W}, 409),  # within the API's range, not this bin's
        ({"rotation": 0}, 422),
        ({"rotation": "0", "column": 0}, 422),
    ):
        r = client.post(f"/api/games/{gid}/move", json=body, headers=A)
        assert r.status_code == code, (body, r.text)
    same = client.get(f"/api/games/{gid}", headers=A).json()
    assert same["human"]["bin"] == h["bin"] and same["agent"]["bin"] == a["bin"]
    ok = h["mask"].index(True)
    g2 = client.post(
        f"/api/games/{gid}/move", json={"rotation": ok // W, "column": ok % W}, headers=A
    ).json()
    assert g2["human"]["placed"] == 1 and g2["agent"]["placed"] == 1
    # both boards decided on the same ore (same stream position)
    assert g2["human"]["placements"][0]["ore"] == g2["agent"]["placements"][0]["ore"]
    assert client.get(f"/api/games/{gid}", headers=B).status_code == 404
    assert (
        client.post(
            f"/api/games/{gid}/move", json={"rotation": 0, "column": 0}, headers=B
        ).status_code
        == 404
    )
    sid = new_session(client)["id"]  # a session id is not a game id
    assert client.get(f"/api/games/{sid}", headers=A).status_code == 404
    for body in (
        {"policy": "human"},
        {"player": ""},
        {"player": "x" * 41},
        {"player": "a\x00b"},
        {"library": "nope"},
        {"policy": "../etc"},
    ):
        assert client.post("/api/games", json=body, headers=A).status_code == 422, body


def test_game_to_the_end_and_leaderboard_survives_restart(tmp_path):
    with make_client(tmp_path) as c:
        g = play_game(c, player="ann", seed=5)
        r = c.post(f"/api/games/{g['id']}/move", json={"rotation": 0, "column": 0}, headers=A)
        assert r.status_code == 409
        board = c.get("/api/leaderboard").json()
        assert len(board) == 1
        row = board[0]
        assert row["player"] == "ann" and row["id"] == g["id"]
        assert row["human_pd"] == pytest.approx(g["human"]["pd"])
        assert row["agent_pd"] == pytest.approx(g["agent"]["pd"])
        play_game(c, player="bo", seed=6, instance="S-5-2")
        assert c.get("/api/leaderboard?instance=S-5-2").json()[0]["player"] == "bo"
        assert len(c.get("/api/leaderboard?limit=1").json()) == 1
        assert c.get("/api/leaderboard?limit=0").status_code == 422
    assert (tmp_path / "lab.sqlite3").exists()
    with make_client(tmp_path) as c:  # a new lab on the same folder keeps the games
        names = {r["player"] for r in c.get("/api/leaderboard").json()}
        assert names == {"ann", "bo"}


def test_op2s_game_shows_the_next_ore(client):
    r = client.post(
        "/api/games", json={"mode": "op2s", "policy": "lookahead", "seed": 2}, headers=A
    )
    assert r.status_code == 201
    h = r.json()["human"]
    assert h["mode"] == "op2s" and h["next_ore"] is not None


# ---------------------------------------------------------------------------- ores
def test_save_ores_into_the_user_library(client, tmp_path):
    r = client.post("/api/ores", json={"name": "my ore", "rows": ["0000", "0110", "1111"]})
    assert r.status_code == 201, r.text
    assert r.json()["ore"]["rows"] == ["0110", "1111"]  # trimmed
    lib = load_library(tmp_path / "user_library.json")  # an ordinary library file
    assert lib.ids == ["my ore"]
    assert client.post("/api/ores", json={"name": "my ore", "rows": ["1"]}).status_code == 409
    for body in (
        {"name": "x", "rows": ["012"]},
        {"name": "x", "rows": ["11", "1"]},
        {"name": "x", "rows": ["000"]},
        {"name": "x", "rows": []},
        {"name": "x", "rows": ["1"] * 21},
        {"name": "../x", "rows": ["1"]},
        {"name": "", "rows": ["1"]},
        {"name": "x", "rows": "11"},
    ):
        r = client.post("/api/ores", json=body)
        assert r.status_code == 422, (body, r.text)
    listed = client.get("/api/ores").json()
    assert [o["id"] for o in listed["ores"]] == ["my ore"]
    client.post("/api/ores", json={"name": "bar", "rows": ["111"]})
    libs = {lib["name"]: lib for lib in client.get("/api/libraries").json()}
    assert [o["id"] for o in libs["user"]["ores"]] == ["my ore", "bar"]
    # usable in sessions and games
    st = new_session(client, library="user", instance=None)["state"]
    assert st["ore"]["id"] in ("my ore", "bar") and st["bin_size"] == [20, 20]
    r = client.post(
        "/api/games",
        json={"library": "user", "instance": None, "seed": 1, "policy": "bottom-left"},
        headers=A,
    )
    assert r.status_code == 201
    assert client.delete("/api/ores/bar").status_code == 204
    assert client.delete("/api/ores/bar").status_code == 404
    assert load_library(tmp_path / "user_library.json").ids == ["my ore"]


def test_user_library_persists_and_evaluates(tmp_path):
    with make_client(tmp_path) as c:
        c.post("/api/ores", json={"name": "L", "rows": ["10", "11"]})
    with make_client(tmp_path) as c:
        assert [o["id"] for o in c.get("/api/ores").json()["ores"]] == ["L"]
    from orepack.cli import main

    assert (
        main(
            [
                "evaluate",
                "--policy",
                "bottom-left",
                "--library",
                str(tmp_path / "user_library.json"),
                "--episodes",
                "1",
                "--json",
            ]
        )
        == 0
    )


def test_corrupt_user_library_refused_at_start(tmp_path):
    (tmp_path / "user_library.json").write_text("{ not json")
    from orepack.errors import OrepackError

    with pytest.raises(OrepackError, match="user_library.json"):
        create_app(LabSettings(data_dir=tmp_path, viser=False))


# ---------------------------------------------------------------------------- uploads
def png_bytes(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def fake_png_header(w: int, h: int) -> bytes:
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", len(ihdr))
        + chunk
        + struct.pack(">I", zlib.crc32(chunk))
    )


def perceive(c: TestClient, data: bytes, name="ore.png", **form):
    form = {"kind": "ore", "unit_mm": "40", "marker_mm": "40"} | form
    return c.post("/api/ores/perceive", files={"file": (name, data, "image/png")}, data=form)


def test_perceive_a_synthetic_photo(client):
    from orepack.perception import synth_ore_photo

    truth = np.array([[1, 1, 0], [0, 1, 1], [0, 1, 0]], np.uint8)
    img, expect = synth_ore_photo(truth, 40.0, 40.0, rng=0, size=(640, 400))
    r = perceive(client, png_bytes(img))
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["rows"] == ["".join(map(str, row)) for row in expect]
    assert out["shape"] == list(expect.shape)
    ok, jpg = cv2.imencode(".jpg", img)
    assert perceive(client, jpg.tobytes(), name="ore.jpg").status_code == 200


def test_uploads_refused_before_decoding(tmp_path, monkeypatch):
    import orepack.perception as perception

    called = []
    monkeypatch.setattr(perception, "perceive_ore", lambda *a, **k: called.append(1))
    with make_client(tmp_path, max_upload_bytes=50_000) as c:
        r = perceive(c, b"GIF89a" + b"\0" * 100, name="x.gif")
        assert r.status_code == 415
        r = perceive(c, b"hello, not an image")
        assert r.status_code == 415
        r = perceive(c, fake_png_header(5000, 300))
        assert r.status_code == 413 and "4096" in r.json()["detail"]
        r = perceive(c, b"\x89PNG\r\n\x1a\n" + b"\0" * 4)
        assert r.status_code == 422 and "PNG" in r.json()["detail"]
        r = perceive(c, b"\xff\xd8\xff\xe0\x00\x10JFIF\x00" + b"\0" * 20)
        assert r.status_code == 422
        r = perceive(c, b"")
        assert r.status_code in (413, 415, 422)
        r = perceive(c, fake_png_header(10, 10) + b"\0" * 60_000)
        assert r.status_code == 413  # over the byte limit
        assert not called  # no decoder ever ran
        # missing options are refused too
        small = fake_png_header(10, 10)
        assert perceive(c, small, unit_mm="0").status_code == 422
        assert perceive(c, small, kind="bin").status_code == 422
        assert perceive(c, small, kind="cube").status_code == 422
        assert perceive(c, small, threshold="2").status_code == 422
        assert c.post("/api/ores/perceive", data={"kind": "ore"}).status_code == 422
        assert c.get("/api/health").status_code == 200


def test_corrupt_image_is_a_4xx(client):
    data = fake_png_header(64, 64) + b"\x00\x00\x00\x05IDATgarbage" + b"\0" * 50
    r = perceive(client, data)
    assert 400 <= r.status_code < 500, r.text
    assert client.get("/api/health").status_code == 200


def test_upload_over_10_mb_is_413(client):
    r = perceive(client, fake_png_header(10, 10) + b"\0" * (10 * 1024 * 1024 + 100_000))
    assert r.status_code == 413


def test_checkpoint_files_only_from_the_user_folder(client, tmp_path):
    d = tmp_path / "checkpoints"
    d.mkdir()
    (d / "bad.json").write_text(json.dumps({"not": "a checkpoint"}))
    names = {p["name"] for p in client.get("/api/policies").json()}
    assert "bad.json" in names
    r = client.post("/api/sessions", json={"policy": "bad.json"}, headers=A)
    assert r.status_code == 422 and r.json()["detail"]
    (tmp_path / "outside.json").write_text("{}")
    r = client.post("/api/sessions", json={"policy": "../outside.json"}, headers=A)
    assert r.status_code == 422


def test_fast_json_writes_numpy_views_and_non_finite_as_null():
    import json

    import numpy as np

    from app.deps import fast_json

    a = np.arange(12.0).reshape(3, 4)
    body = json.loads(
        fast_json(
            {"view": a[:, ::2], "f16": np.float16(1.5), "s": np.array([1.0, -np.inf, np.nan])}
        ).body
    )
    assert body == {
        "view": [[0.0, 2.0], [4.0, 6.0], [8.0, 10.0]],
        "f16": 1.5,
        "s": [1.0, None, None],
    }
