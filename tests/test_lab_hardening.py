"""The work a valid request may cause (issue 20): the cost model charged before any work,
torch's threads, chunked lookahead, decompression bombs, quotas per address, games kept
through floods, fair-play JSON and slow clients."""

from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient

from orepack_lab import costs
from orepack_lab.errors import TooLarge
from orepack_lab.lab import Lab
from orepack_lab.main import create_app
from orepack_lab.settings import LabSettings

sys.path.insert(0, str(Path(__file__).parent))
from labproc import free_port, lab_cmd  # noqa: E402

A = {"X-Orepack-Client": "client-aaaaaaaa"}


def make_client(tmp_path: Path, client=("testclient", 50000), **kw) -> TestClient:
    kw.setdefault("viser", False)
    return TestClient(create_app(LabSettings(data_dir=tmp_path, **kw)), client=client)


def who(i: int) -> dict[str, str]:
    return {"X-Orepack-Client": f"rotating-{i:08d}"}


# ------------------------------------------------------------------ the cost model
def test_512_lookahead_and_friends_are_refused_before_any_work(tmp_path, monkeypatch):
    """``lookahead`` on 512x512 grew the lab to 23.6 GB; now it is refused at once with what
    would fit, for REST sessions and Viser tabs alike, and nothing is built."""
    built = []
    real = Lab._build
    monkeypatch.setattr(Lab, "_build", lambda self, *a, **k: built.append(1) or real(self, *a, **k))
    with make_client(tmp_path) as c:
        t = time.perf_counter()
        for body, limit in (
            ({"policy": "lookahead", "mode": "op2s"}, "OREPACK_LAB_MAX_DECISION_S"),
            ({"policy": "lookahead-contact", "mode": "op2s"}, "OREPACK_LAB_MAX_REQUEST_BYTES"),
            ({"policy": "agent", "search": 8}, "OREPACK_LAB_MAX_REQUEST_BYTES"),
        ):
            body |= {"bin": "512x512", "instance": "S-20-1", "seed": 0}
            r = c.post("/api/sessions", json=body, headers=A)
            assert r.status_code == 413, r.text
            d = r.json()["detail"]
            assert limit in d and "512x512" in d and "bins up to" in d, d
            side = int(d.rsplit("bins up to ", 1)[1].split("x")[0])
            assert 20 <= side < 512
            # what the refusal says fits does fit the model
            costs.check(
                [(body["policy"], body.get("search", 0))],
                side,
                side,
                c.app.state.lab.settings.max_request_bytes,
                c.app.state.lab.settings.max_decision_s,
                "x",
            )
        assert time.perf_counter() - t < 2.0
        assert not built
        lab = c.app.state.lab
        with pytest.raises(TooLarge, match="bins up to"):
            lab.plan("library1", "S-20-1", "512x512", "op2s", "lookahead")
        assert not built and lab.sessions.used_bytes == 0
        # a bin that fits is served, and charged by its policy
        r = c.post("/api/sessions", json={"policy": "greedy-reward"}, headers=A)
        assert r.status_code == 201
        assert lab.sessions.used_bytes == costs.session_cost("greedy-reward", 20, 20).bytes


def test_viser_tab_sessions_are_held_against_the_budget(tmp_path):
    with make_client(tmp_path) as c:
        lab = c.app.state.lab
        setup = lab.plan("library1", "S-5-1", None, "op1s", "bottom-left")
        s, room = lab.view_session("viser:1", setup, 0)
        assert s.policy is not None
        assert lab.sessions.used_bytes == costs.session_cost("bottom-left", *s.bin).bytes
        lab.sessions.release(room)
        assert lab.sessions.used_bytes == 0


def test_the_model_covers_what_was_measured():
    """Every coefficient predicts at least the peak memory and decision time measured by
    benchmarks/bench_policy_cost.py at 64x64 and 96x96 (one torch thread; MiB, ms)."""
    measured = {
        ("lookahead", 64): (99.9, 309.9),
        ("lookahead", 96): (98.2, 730.0),
        ("lookahead-contact", 96): (49.1, 34.5),
        ("expectimax-contact", 96): (35.5, 32.8),
        ("agent", 96): (28.4, 46.0),
        ("mwrl", 96): (9.7, 4.4),
        ("greedy-reward", 64): (3.9, 6.8),
    }
    for (p, s), (mib, ms) in measured.items():
        c = costs.session_cost(p, s, s)
        assert c.bytes >= mib * 2**20 and c.decision_ms >= ms, (p, s, c)


def test_lookahead_in_chunks_scores_as_all_at_once(monkeypatch):
    from orepack.env import OrePackEnv
    from orepack.policies.heuristics import Lookahead

    env = OrePackEnv("library1", "S-20-1", None, "op2s")
    obs, info = env.reset(seed=3)
    for _ in range(4):
        pol = Lookahead()
        whole = pol.decide(obs, info)
        monkeypatch.setattr(Lookahead, "CHUNK_CELLS", 7 * 400)  # 7 candidates a chunk
        parts = Lookahead().decide(obs, info)
        monkeypatch.undo()
        assert whole.action == parts.action
        np.testing.assert_allclose(whole.scores, parts.scores)
        obs, _, _, _, info = env.step(int(whole.action))


# ------------------------------------------------------------------ torch threads, speed
def test_the_lab_sets_torch_threads_once_and_a_step_costs_the_decision(tmp_path):
    """The lab never set torch's threads: a default-agent step took 388 ms against 4.8 ms
    in-process. The lab sets them when it starts; a lab step costs at most 4x the
    in-process decision + 25 ms (measured here, same process, same policy)."""
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with make_client(tmp_path) as c:
            # torch keeps the count per OpenMP thread, read by each thread on its first op:
            # what a stepping thread (any thread started after the lab) gets
            seen: list[int] = []
            t = threading.Thread(target=lambda: seen.append(torch.get_num_threads()))
            t.start()
            t.join()
            assert seen == [c.app.state.lab.settings.torch_threads] == [1]
            body = {"instance": "S-20-1", "seed": 0, "search": 0}  # the agent alone
            r = c.post("/api/sessions", json=body, headers=A)
            assert r.status_code == 201 and r.json()["state"]["policy"] == "agent"
            sid = r.json()["id"]
            s = c.app.state.lab.sessions.get(sid, A["X-Orepack-Client"])
            lab_ms, own_ms = [], []
            for _ in range(12):
                t = time.perf_counter()
                r = c.post(f"/api/sessions/{sid}/step", json={}, headers=A)
                lab_ms.append(1000 * (time.perf_counter() - t))
                assert r.status_code == 200
                if r.json()["state"]["done"]:
                    c.post(f"/api/sessions/{sid}/reset", headers=A)
                t = time.perf_counter()
                s.policy.decide(s.obs, s.info)
                own_ms.append(1000 * (time.perf_counter() - t))
            lab, own = statistics.median(lab_ms), statistics.median(own_ms)
            assert lab <= 4 * own + 25, (lab, own)
    finally:
        torch.set_num_threads(before)


# ------------------------------------------------------------------ photos
def bomb_png(w: int, h: int, inflated: int) -> bytes:
    """A PNG whose header says ``w x h`` (grey) but whose data inflates to ``inflated``."""
    import struct

    def chunk(t: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + t + body + struct.pack(">I", zlib.crc32(t + body))

    co = zlib.compressobj(9)
    block = b"\0" * (1 << 20)
    data = b"".join(co.compress(block) for _ in range(inflated >> 20)) + co.flush()
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", data) + chunk(b"IEND", b"")


def test_an_inflating_png_is_refused_before_decoding(tmp_path, monkeypatch):
    import orepack.perception as perception

    called = []

    def fake(*a, **k):
        called.append(1)
        raise perception.PerceptionError("no marker (a stand-in)")

    monkeypatch.setattr(perception, "perceive_ore", fake)
    data = bomb_png(100, 100, 128 << 20)  # 128 MB of zeros in ~130 KB
    with make_client(tmp_path) as c:
        t = time.perf_counter()
        r = c.post(
            "/api/ores/perceive", files={"file": ("b.png", data, "image/png")}, data={"kind": "ore"}
        )
        assert time.perf_counter() - t < 5.0
        assert r.status_code == 413 and "100x100" in r.json()["detail"], r.text
        assert not called
        # an honest PNG of that size passes the check (and reaches perception)
        import cv2

        ok = cv2.imencode(".png", np.full((100, 100), 128, np.uint8))[1].tobytes()
        c.post(
            "/api/ores/perceive", files={"file": ("o.png", ok, "image/png")}, data={"kind": "ore"}
        )
        assert called == [1]


def test_a_photo_over_the_request_limit_is_refused_with_what_fits(tmp_path):
    with make_client(tmp_path, max_request_bytes=200 * 2**20) as c:
        from test_app import fake_png_header

        r = c.post(
            "/api/ores/perceive",
            files={"file": ("o.png", fake_png_header(3000, 2000), "image/png")},
            data={"kind": "ore"},
        )
        assert r.status_code == 413, r.text
        assert "3000x2000" in r.json()["detail"] and "pixels fit" in r.json()["detail"]


# ------------------------------------------------------------------ quotas and floods
def test_rotating_ids_from_one_address_yield_to_another_address(tmp_path):
    """Rotating client ids from one address may fill an empty lab, but when it is full a
    newcomer from another address gets room, taken from the address holding the most."""
    with make_client(tmp_path, max_sessions=32) as c:
        lab = c.app.state.lab
        for i in range(3 * 32):
            r = c.post("/api/sessions", json={"policy": "human"}, headers=who(i))
            assert r.status_code == 201, r.text
        assert len(lab.sessions) == 32
        other = TestClient(c.app, client=("10.0.0.9", 40000))
        for i in range(16):
            r = other.post("/api/sessions", json={"policy": "human"}, headers=who(500 + i))
            assert r.status_code == 201, r.text
        assert lab.sessions.holdings() == {"testclient": 16, "10.0.0.9": 16}


@pytest.mark.parametrize("creates", [200, pytest.param(1600, marks=pytest.mark.slow)])
def test_a_paused_player_finds_the_game_after_a_flood(tmp_path, creates):
    """A player two moves into a game, then a flood of creates (the issue's 1,600, marked
    slow: ~35 s here) from rotating ids on the same address (as on loopback): the game is
    still there and playable."""
    with make_client(tmp_path, max_sessions=64) as c:
        r = c.post(
            "/api/games", json={"policy": "bottom-left", "seed": 2, "player": "ann"}, headers=A
        )
        g = r.json()
        for _ in range(2):
            h = g["human"]
            a = h["mask"].index(True)
            W = h["bin_size"][1]
            g = c.post(
                f"/api/games/{g['id']}/move", json={"rotation": a // W, "column": a % W}, headers=A
            ).json()
        for i in range(creates):
            r = c.post("/api/sessions", json={"policy": "human"}, headers=who(i))
            assert r.status_code == 201, r.text
        r = c.get(f"/api/games/{g['id']}", headers=A)
        assert r.status_code == 200 and r.json()["human"]["steps"] == 2
        # a flood of games from rotating ids on the address holding the whole lab: they take
        # the flood's sessions, never the paused game, then are refused
        codes = {
            c.post("/api/games", json={"policy": "bottom-left"}, headers=who(5000 + i)).status_code
            for i in range(80)
        }
        assert codes == {201, 429}
        assert c.get(f"/api/games/{g['id']}", headers=A).status_code == 200


# ------------------------------------------------------------------ fair play
def test_an_op1s_game_shows_no_next_ore_and_no_server_seed_until_it_ends(tmp_path):
    from test_app import play_game

    with make_client(tmp_path) as c:
        r = c.post("/api/games", json={"policy": "greedy-reward", "player": "ann"}, headers=A)
        g = r.json()
        for board in ("human", "agent"):
            st = g[board]
            assert st["next_ore"] is None and st["seed"] is None
            assert {"next_ore", "seed"} <= set(st["withheld"])
        assert g["human"]["ore"] is not None
        # a seed the player chose is theirs to see; OP-2s shows the next ore
        r = c.post(
            "/api/games", json={"mode": "op2s", "seed": 4, "policy": "greedy-reward"}, headers=A
        )
        st = r.json()["human"]
        assert st["seed"] == 4 and st["next_ore"] is not None and st["withheld"] == []
        # after the end everything is shown
        done = play_game(c, headers=A, seed=None)
        assert done["human"]["seed"] is not None and done["human"]["withheld"] == []


# ------------------------------------------------------------------ slow clients
@pytest.mark.parametrize("http", ["httptools", "h11"])
def test_half_sent_requests_are_dropped(tmp_path, http):
    port, vport = free_port(), free_port()
    env = os.environ | {
        "OREPACK_LAB_HTTP": http,
        "OREPACK_LAB_REQUEST_TIMEOUT_S": "1.5",
        "OREPACK_LAB_VISER": "false",
        "OMP_NUM_THREADS": "1",
    }
    p = subprocess.Popen(
        lab_cmd(port, vport, tmp_path), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1) as s:
                    s.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                    if b"200" in s.recv(100):
                        break
            except OSError:
                time.sleep(0.3)
        else:
            pytest.fail("the lab did not start")

        def dropped_after(first: bytes) -> tuple[float, bytes]:
            with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
                s.sendall(first)
                t = time.perf_counter()
                got = b""
                while True:
                    b = s.recv(4096)
                    if not b:
                        return time.perf_counter() - t, got
                    got += b

        dt, got = dropped_after(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-a: b")
        assert dt < 5 and got == b""
        body = b'POST /api/sessions HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{"policy"'
        dt, got = dropped_after(body)
        assert dt < 5 and got.startswith(b"HTTP/1.1 408"), got[:80]
        # after a complete request and answer, a half-sent second one is dropped too
        dt, got = dropped_after(
            b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\nGET /api/health HTTP/1.1\r\n"
        )
        assert dt < 5 and got.count(b"HTTP/1.1 200") == 1
    finally:
        p.terminate()
        p.wait(10)


# ------------------------------------------------------------------ names and ores
def test_player_names_are_nfkc_and_of_one_script(tmp_path):
    with make_client(tmp_path) as c:

        def start(name: str):
            return c.post(
                "/api/games", json={"policy": "bottom-left", "seed": 1, "player": name}, headers=A
            )

        for fake in ("𝕒𝕕𝕞𝕚𝕟", "ａｄｍｉｎ", " admin "):
            r = start(fake)
            assert r.status_code == 201 and r.json()["player"] == "admin", r.text
        r = start("аdmin")  # a Cyrillic а
        assert r.status_code == 422 and "scripts" in r.text and "Cyrillic" in r.text
        for ok in ("Иван", "山田はなこ", "Zoë 2"):
            assert start(ok).status_code == 201, ok


def test_user_ores_live_in_the_database_capped_and_leftovers_go(tmp_path):
    (tmp_path / ".user_library.abc123.tmp").write_text("half a file")
    with make_client(tmp_path, max_user_ores=3) as c:
        assert not list(tmp_path.glob(".user_library.*.tmp"))
        for i in range(3):
            r = c.post("/api/ores", json={"name": f"o{i}", "rows": ["11"]}, headers=A)
            assert r.status_code == 201
        r = c.post("/api/ores", json={"name": "o3", "rows": ["11"]}, headers=A)
        assert r.status_code == 409 and "full" in r.json()["detail"]
    import sqlite3

    db = sqlite3.connect(tmp_path / "lab.sqlite3")
    assert [n for (n,) in db.execute("SELECT name FROM ores ORDER BY seq")] == ["o0", "o1", "o2"]
    db.close()
    # the export is rewritten from the database at start (a stale or missing one)
    (tmp_path / "user_library.json").unlink()
    with make_client(tmp_path) as c:
        assert [o["id"] for o in c.get("/api/ores").json()["ores"]] == ["o0", "o1", "o2"]
        assert (tmp_path / "user_library.json").exists()
        assert c.delete("/api/ores/o1", headers=A).status_code == 204
    from orepack.ores import load_library

    assert load_library(tmp_path / "user_library.json").ids == ["o0", "o2"]


# ------------------------------------------------------------------ schema and behaviour
def test_schema_valid_requests_are_served(tmp_path):
    """What schemathesis found rejected though the schema allows it: integers sent as
    ``206.0``; and what the schema now says of ore rows, of bins (no zero, no leading zero,
    1..512 a side, as the lab reads them) and of a study's game (``study`` and ``player``
    only); a script without cookies keeps its identity."""
    import re

    from orepack.ores import parse_bin

    with make_client(tmp_path) as c:
        schemas = c.get("/openapi.json").json()["components"]["schemas"]
        pattern = schemas["SessionCreate"]["properties"]["bin"]["anyOf"][0]["pattern"]
        form = schemas["Body_perceive_api_ores_perceive_post"]["properties"]["bin"]["anyOf"][0]
        assert form["pattern"] == pattern

        def ok(text: str) -> bool:
            return re.search(pattern, text) is not None

        for bad in ("0", "000000000000000", "01x5", "0x5", "5x0", "513x512", "512x513", " 5x5"):
            assert not ok(bad), bad
            r = c.post("/api/sessions", json={"policy": "human", "bin": bad}, headers=A)
            assert r.status_code == 422, bad
            assert "LxW" in r.json()["detail"] or len(bad) > 7, bad  # else: the length
        assert ok("512x512") and ok("1x1") and ok("")
        # the pattern and the lab agree on every side: 1..512, written without a leading zero
        for n in range(0, 600):
            for text in (f"{n}x20", f"20x{n}", f"0{n}x20"):
                try:
                    L, W = parse_bin(text)
                    read = text == f"{L}x{W}"
                except ValueError:
                    read = False
                assert ok(text) == read, text
        r = c.post("/api/sessions", json={"policy": "human", "bin": "512x512"}, headers=A)
        assert r.status_code == 201 and r.json()["state"]["bin_size"] == [512, 512]
        assert c.delete(f"/api/sessions/{r.json()['id']}", headers=A).status_code == 204
        # a study's game: the study sets the rest, and the schema says so
        study = schemas["StudyGameCreate"]
        assert study["additionalProperties"] is False and study["required"] == ["study"]
        assert set(study["properties"]) == {"study", "player", "practice"}
        assert schemas["GameCreate"]["additionalProperties"] is False
        body = c.get("/openapi.json").json()["paths"]["/api/games"]["post"]["requestBody"]
        assert {x["$ref"] for x in body["content"]["application/json"]["schema"]["oneOf"]} == {
            "#/components/schemas/GameCreate",
            "#/components/schemas/StudyGameCreate",
        }
        r = c.post("/api/games", json={"study": "s1", "player": "x", "seed": 1}, headers=A)
        assert r.status_code == 422 and r.json()["errors"][0]["loc"] == ["body", "seed"]
        r = c.post("/api/games", json={"study": "s1", "player": "x"}, headers=A)
        assert r.status_code == 404  # a study body, read as one: no such study
        # a study's policy and seeds: what the sessions and games say
        sc = schemas["StudyCreate"]["properties"]
        policy = schemas["SessionCreate"]["properties"]["policy"]["pattern"]
        assert sc["policy"]["pattern"] == policy
        assert sc["seeds"]["uniqueItems"] is True

        r = c.post("/api/sessions", json={"policy": "human", "seed": 206.0}, headers=A)
        assert r.status_code == 201 and r.json()["state"]["seed"] == 206
        sid = r.json()["id"]
        a = r.json()["state"]["mask"].index(True)
        r = c.post(f"/api/sessions/{sid}/step", json={"action": float(a)}, headers=A)
        assert r.status_code == 200
        for bad in (206.5, True, "206"):
            r = c.post("/api/sessions", json={"policy": "human", "seed": bad}, headers=A)
            assert r.status_code == 422, bad
        rows = schemas["OreCreate"]["properties"]["rows"]
        assert rows["minItems"] == 1 and rows["items"]["pattern"] == "^[01]+$"
        assert rows["contains"] == {"pattern": "1"}
        assert c.post("/api/ores", json={"name": "e", "rows": []}, headers=A).status_code == 422
        # no cookie, no header, not a browser: the same identity on every request
        script = TestClient(c.app, cookies=None)
        sid = script.post("/api/sessions", json={"policy": "human"}).json()["id"]
        script.cookies.clear()
        assert script.get(f"/api/sessions/{sid}").status_code == 200
        other = TestClient(c.app, headers={"User-Agent": "Mozilla/5.0"})
        assert other.get(f"/api/sessions/{sid}").status_code == 404


def test_redoc_takes_its_logo_from_the_lab(tmp_path):
    with make_client(tmp_path) as c:
        js = c.get("/static/docs/redoc.standalone.js")
        assert js.status_code == 200 and b"cdn.redoc.ly/redoc/logo-mini.svg" not in js.content
        assert b"/static/favicon.svg" in js.content and len(js.content) > 500_000
        csp = c.get("/redoc").headers["content-security-policy"]
        assert "img-src 'self' data:" in csp and "cdn" not in csp


MEASURE = """
import json, sys
import torch
torch.set_num_threads(1)
from orepack_lab.boards import Board
from orepack_lab.sessions import Session
from orepack.ores import load_library
from orepack.policies import make_policy
policy, side = sys.argv[1], int(sys.argv[2])
mode = "op2s" if policy == "lookahead" else "op1s"
lib = load_library("library1")
def rss():
    return int(open("/proc/self/statm").read().split()[1]) * 4096
# the one-time costs of a process (imports, kernels) on a small bin first, as the lab at start
pol = make_policy(policy, library="library1", mode=mode)
Session(lib, "S-20-1", mode, Board(lib, "S-20-1", None, mode, pol), policy, 0, "o").state()
# the peak from here on only (VmHWM reset), so no transient of the start is counted
open("/proc/self/clear_refs", "w").write("5")
before = rss()
pol = make_policy(policy, library="library1", mode=mode, bin=(side, side))
s = Session(lib, "S-20-1", mode, Board(lib, "S-20-1", (side, side), mode, pol), policy, 0, "o")
for _ in range(2):
    s.step()
    s.state()
peak = [int(x.split()[1]) * 1024 for x in open("/proc/self/status") if x.startswith("VmHWM")][0]
print(json.dumps({"grown": peak - before}))
"""


@pytest.mark.parametrize("policy", ["lookahead", pytest.param("agent", marks=pytest.mark.slow)])
def test_a_session_grows_the_process_by_less_than_its_charge(policy):
    """Measured, not assumed: a 64x64 session (built, two steps, its JSON) in a fresh process
    grows the peak RSS by less than :func:`app.costs.session_cost` charges (measured here:
    lookahead 106 to 119 MiB, once 165, against 199.9 charged, agent 17.6 against 22.8)."""
    r = subprocess.run(
        [sys.executable, "-c", MEASURE, policy, "64"],
        capture_output=True,
        text=True,
        timeout=120,
        env=os.environ | {"OMP_NUM_THREADS": "1"},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    import json

    grown = json.loads(r.stdout.strip().splitlines()[-1])["grown"]
    assert 0 < grown <= costs.session_cost(policy, 64, 64).bytes, grown / 2**20
