"""Analysis of finished games (and another placement of a move graded), studies (one participant
per client, practice, counterbalancing, instructions, completion codes) and their results
through the lab's API (TestClient)."""

from __future__ import annotations

import csv
import io
import math
import time

import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient
from httpx import Response

from orepack.analysis import game_accuracy, grade_of
from orepack.experiments.statistics import t_quantile
from orepack_lab.main import create_app
from orepack_lab.results import RESULT_COLUMNS, results_csv
from orepack_lab.settings import LabSettings
from orepack_lab.studies import Studies

A = {"X-Orepack-Client": "client-aaaaaaaa"}
B = {"X-Orepack-Client": "client-bbbbbbbb"}
C = {"X-Orepack-Client": "client-cccccccc"}
D = {"X-Orepack-Client": "client-dddddddd"}  # the studies' creator where A, B, C play


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(autouse=True)
def cheap_analysis(monkeypatch):
    """A cheap search for these tests (the lab's settings are measured in test_analysis.py)."""
    monkeypatch.setenv("OREPACK_LAB_ANALYSIS_CANDIDATES", "2")
    monkeypatch.setenv("OREPACK_LAB_ANALYSIS_ROLLOUTS", "4")
    monkeypatch.setenv("OREPACK_LAB_ANALYSIS_HORIZON", "3")


def make_client(tmp_path) -> TestClient:
    return TestClient(create_app(LabSettings(data_dir=tmp_path, viser=False)))


def play(c: TestClient, g: dict, headers=A, pick=None) -> dict:
    """Play a started game to its end: the first allowed move, or ``pick(state)``."""
    for _ in range(1000):
        if g["done"]:
            return g
        h = g["human"]
        W = h["bin_size"][1]
        a = pick(h) if pick else h["mask"].index(True)
        r = c.post(
            f"/api/games/{g['id']}/move",
            json={"rotation": a // W, "column": a % W},
            headers=headers,
        )
        assert r.status_code == 200, r.text
        g = r.json()
    raise AssertionError("the game did not end")


def last_allowed(h: dict) -> int:
    return len(h["mask"]) - 1 - h["mask"][::-1].index(True)


def wait_analysis(c: TestClient, gid: str, timeout: float = 120, headers=A) -> dict:
    end = time.monotonic() + timeout
    seen_running = False
    while time.monotonic() < end:
        r = c.get(f"/api/games/{gid}/analysis", headers=headers)
        body = r.json()
        if body["status"] == "done":
            assert r.status_code == 200
            body["seen_running"] = seen_running
            return body
        assert body["status"] == "running" and r.status_code == 202, body
        p = body["progress"]
        assert 0 <= p["done"] <= p["total"] and len(body["moves"]) == p["done"]
        seen_running = True
        time.sleep(0.2)
    raise AssertionError("the analysis did not finish")


def test_a_finished_game_is_analysed_in_the_background_and_cached(tmp_path):
    with make_client(tmp_path) as c:
        r = c.post(
            "/api/games",
            json={"library": "library1", "instance": "S-5-1", "seed": 3, "policy": "greedy-reward"},
            headers=A,
        )
        g = r.json()
        # not finished yet: nothing to analyse; its player hears 409 (the game exists), the
        # others 404 (ids do not leak between clients)
        r = c.get(f"/api/games/{g['id']}/analysis", headers=A)
        assert r.status_code == 409 and "in progress" in r.json()["detail"]
        assert c.get(f"/api/games/{g['id']}/analysis", headers=B).status_code == 404
        g = play(c, g)
        n = len(g["human"]["placements"])
        res = wait_analysis(c, g["id"])
        assert res["seen_running"]
        assert len(res["moves"]) == n  # one entry per human placement
        for m, p in zip(res["moves"], g["human"]["placements"], strict=True):
            assert (m["human"]["rotation"], m["human"]["column"]) == (p["rotation"], p["column"])
            assert m["human"]["cells"] == p["cells"]
            assert m["loss"] >= 0 and m["best"]["q"] >= m["human"]["q"]
            assert m["grade"] == grade_of(m["loss"])
        assert res["accuracy"] == pytest.approx(
            game_accuracy([m["loss"] for m in res["moves"]]), abs=0.01
        )
        assert res["settings"] == {
            "candidates": 2,
            "rollouts": 4,
            "horizon": 3,
            "base": "greedy-contact",
        }
        game = res["game"]
        assert game["player"] == "player" and game["policy"] == "greedy-reward"
        assert game["agent"]["placements"] == g["agent"]["placements"]
        assert game["human"]["pd_history"] == pytest.approx(g["human"]["pd_history"], abs=1e-5)
        # anyone may read a finished game's analysis; the second answer comes from the cache
        r2 = c.get(f"/api/games/{g['id']}/analysis", headers=B)
        assert r2.status_code == 200 and r2.json()["moves"] == res["moves"]
        assert c.get("/api/games/nope/analysis").status_code == 404
        assert c.get(f"/replay/{g['id']}").status_code == 200
        # the leaderboard row and the record are the same game
        row = c.get("/api/leaderboard").json()[0]
        assert row["id"] == g["id"] and row["human_pd"] == pytest.approx(game["human_pd"])
    with make_client(tmp_path) as c:  # cached in the database: done at once after a restart
        r = c.get(f"/api/games/{g['id']}/analysis")
        assert r.status_code == 200 and r.json()["moves"] == res["moves"]


def test_analysis_of_an_op2s_game_against_another_policy(tmp_path):
    with make_client(tmp_path) as c:
        r = c.post(
            "/api/games",
            json={"mode": "op2s", "instance": "S-10-1", "seed": 8, "policy": "lookahead"},
            headers=A,
        )
        g = play(c, r.json(), pick=last_allowed)
        res = wait_analysis(c, g["id"])
        assert len(res["moves"]) == len(g["human"]["placements"]) > 0
        assert res["game"]["mode"] == "op2s"


def study_body(**kw) -> dict:
    return {
        "name": "pilot",
        "library": "library1",
        "instance": "S-5-1",
        "mode": "op1s",
        "seeds": [11, 12, 13],
        "policy": "greedy-reward",
        "search": 0,
    } | kw


def test_study_refusals_and_ownership(tmp_path):
    with make_client(tmp_path) as c:
        for bad, word in (
            ({"seeds": []}, "seeds"),
            ({"seeds": [1, 1]}, "distinct"),
            ({"seeds": [-1]}, "seeds"),
            ({"name": "  "}, "name"),
            ({"library": "nope"}, "library"),
            ({"instance": "S-99"}, "instance"),
            ({"policy": "human"}, "human"),
            ({"policy": "nope"}, "policy"),
            ({"policy": "greedy-reward", "search": 4}, "search"),
            ({"mode": "op3s"}, "mode"),
            ({"extra": 1}, "extra"),
        ):
            r = c.post("/api/studies", json=study_body(**bad), headers=A)
            assert r.status_code == 422, (bad, r.text)
            assert word in r.json()["detail"], (bad, r.json())
        r = c.post("/api/studies", json=study_body(), headers=A)
        assert r.status_code == 201, r.text
        s = r.json()
        assert s["mine"] and s["seeds"] == [11, 12, 13] and s["url"] == f"/study/{s['id']}"
        assert c.get(f"/api/studies/{s['id']}", headers=B).json()["mine"] is False
        assert [x["id"] for x in c.get("/api/studies", headers=A).json()] == [s["id"]]
        assert c.get("/api/studies", headers=B).json() == []
        assert c.get(f"/study/{s['id']}").status_code == 200
        # with a study the study sets the game
        r = c.post("/api/games", json={"study": s["id"], "player": "x", "seed": 1}, headers=B)
        assert r.status_code == 422 and "seed" in r.json()["detail"]
        assert (
            c.post("/api/games", json={"study": "nope", "player": "x"}, headers=B).status_code
            == 404
        )
        # a name belongs to the client that first played under it in the study
        assert (
            c.post("/api/games", json={"study": s["id"], "player": "eve"}, headers=B).status_code
            == 201
        )
        r = c.post("/api/games", json={"study": s["id"], "player": "eve"}, headers=C)
        assert r.status_code == 409 and "taken" in r.json()["detail"]
        # only the creator deletes it
        r = c.delete(f"/api/studies/{s['id']}", headers=B)
        assert r.status_code == 403 and "another client" in r.json()["detail"]
        assert c.delete(f"/api/studies/{s['id']}", headers=A).status_code == 204
        assert c.get(f"/api/studies/{s['id']}").status_code == 404
        assert c.delete(f"/api/studies/{s['id']}", headers=A).status_code == 404


def _csv_rows(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


def _check_summary(summary: dict, rows: list[dict]) -> None:
    """The summary recomputed from CSV rows."""
    h = np.array([float(r["human_pd"]) for r in rows])
    a = np.array([float(r["agent_pd"]) for r in rows])
    d = h - a
    assert [float(r["difference"]) for r in rows] == pytest.approx(d.tolist(), abs=2e-6)
    n = len(rows)
    assert summary["n"] == n
    assert summary["human_mean"] == pytest.approx(h.mean(), abs=1e-6)
    assert summary["agent_mean"] == pytest.approx(a.mean(), abs=1e-6)
    assert summary["difference_mean"] == pytest.approx(d.mean(), abs=1e-6)
    half = t_quantile(n - 1) * d.std(ddof=1) / math.sqrt(n)
    assert summary["ci95"] == pytest.approx([d.mean() - half, d.mean() + half], abs=1e-6)
    assert summary["human_win_share"] == pytest.approx(((d > 0) + 0.5 * (d == 0)).mean())


def test_a_study_of_3_seeds_by_two_participants_and_its_results_survive_a_restart(tmp_path):
    with make_client(tmp_path) as c:
        s = c.post("/api/studies", json=study_body(), headers=D).json()
        sid = s["id"]
        played: dict[str, list[dict]] = {"ann": [], "bob": []}
        for player, headers, pick in (("ann", A, None), ("bob", B, last_allowed)):
            for i in range(3):
                r = c.post("/api/games", json={"study": sid, "player": player}, headers=headers)
                assert r.status_code == 201, r.text
                g = r.json()
                # the experimenter's seed is not shown until the game ends (fair play)
                assert g["study"]["seed_index"] == i and g["human"]["seed"] is None
                assert "seed" in g["human"]["withheld"] and "seed" in g["agent"]["withheld"]
                assert g["agent"]["policy"] == "greedy-reward" and g["human"]["instance"] == "S-5-1"
                if i == 1:  # the same unfinished game again while the lab holds it
                    r = c.post("/api/games", json={"study": sid, "player": player}, headers=headers)
                    assert r.status_code == 200 and r.json()["id"] == g["id"]
                if player == "bob":  # ann's game on this seed opens to bob once he played it
                    ann_game = played["ann"][i]["id"]
                    r = c.get(f"/api/games/{ann_game}/analysis", headers=B)
                    assert r.status_code == 403 and "played that seed" in r.json()["detail"]
                    board = c.get("/api/leaderboard?limit=500").json()
                    mine = [x for x in board if x["id"] == ann_game]
                    assert mine and mine[0]["seed"] is None and mine[0]["study_game"]
                played[player].append(play(c, g, headers, pick))
                if player == "bob":
                    r = c.get(f"/api/games/{ann_game}/analysis", headers=B)
                    assert r.status_code in (200, 202), r.text
            r = c.post("/api/games", json={"study": sid, "player": player}, headers=headers)
            assert r.status_code == 409 and "all 3 seeds" in r.json()["detail"]
        # the same seeds in the same order, and the same agent game on each seed
        for i in range(3):
            a, b = played["ann"][i], played["bob"][i]
            assert a["human"]["seed"] == b["human"]["seed"] == s["seeds"][i]
            assert a["agent"]["placements"] == b["agent"]["placements"]
        parts = {
            p["player"]: p["done"]
            for p in c.get(f"/api/studies/{sid}", headers=D).json()["participants"]
        }
        assert parts == {"ann": 3, "bob": 3}
        # the seeds to the study's creator only: a participant sees how many and which index
        seen_by_bob = c.get(f"/api/studies/{sid}", headers=B).json()
        assert seen_by_bob["seeds"] is None and seen_by_bob["n_seeds"] == 3
        theirs = c.get(f"/api/studies/{sid}/results", headers=B).json()
        assert all(r["seed"] is None for r in theirs["rows"] + theirs["per_seed"])
        their_csv = _csv_rows(c.get(f"/api/studies/{sid}/results.csv", headers=B).text)
        assert len(their_csv) == 6 and all(r["seed"] == "" for r in their_csv)
        res = c.get(f"/api/studies/{sid}/results", headers=D).json()
        rows = res["rows"]
        assert len(rows) == 6
        games = {g["id"]: g for p in played.values() for g in p}
        for r in rows:
            g = games[r["game"]]
            assert r["player"] == g["player"] and r["seed"] == g["human"]["seed"]
            assert r["human_pd"] == pytest.approx(g["human"]["pd"], abs=1e-6)
            assert r["agent_pd"] == pytest.approx(g["agent"]["pd"], abs=1e-6)
            assert r["moves"] == len(g["human"]["placements"]) and r["seconds_per_move"] > 0
        text = c.get(f"/api/studies/{sid}/results.csv", headers=D).text
        csv_rows = _csv_rows(text)
        assert [r["game"] for r in csv_rows] == [r["game"] for r in rows]
        _check_summary(res["summary"]["pooled"], csv_rows)
        for part in res["summary"]["participants"]:
            _check_summary(part, [r for r in csv_rows if r["player"] == part["player"]])
        # plots: the per-seed differences and PD over moves
        for ps in res["per_seed"]:
            mine = [
                float(r["difference"]) for r in csv_rows if int(r["seed_index"]) == ps["seed_index"]
            ]
            assert ps["differences"] == pytest.approx(mine, abs=1e-6) and len(mine) == 2
        cur = res["curves"]
        assert len(cur["moves"]) == len(cur["human_median"]) == len(cur["agent"])
        assert all(
            lo <= m <= hi
            for lo, m, hi in zip(cur["human_lo"], cur["human_median"], cur["human_hi"], strict=True)
        )
        # the results queued the games' analyses; once done, accuracy is in the rows
        for gid in games:
            wait_analysis(c, gid)
        res = c.get(f"/api/studies/{sid}/results", headers=D).json()
        assert res["analysis_pending"] == 0
        assert all(r["accuracy"] is not None for r in res["rows"])
        before = res
    with make_client(tmp_path) as c:  # a new lab on the same folder
        res = c.get(f"/api/studies/{sid}/results", headers=D).json()
        assert res["rows"] == before["rows"] and res["summary"] == before["summary"]
        r = c.post("/api/games", json={"study": sid, "player": "ann"}, headers=A)
        assert r.status_code == 409
        r = c.post("/api/games", json={"study": sid, "player": "cy"}, headers=C)
        assert r.status_code == 201 and r.json()["study"]["seed_index"] == 0
        assert r.json()["human"]["seed"] is None
        # the study's creator knows the seeds: its games would not be blind
        r = c.post("/api/games", json={"study": sid, "player": "dee"}, headers=D)
        assert r.status_code == 403 and "practice" in r.json()["detail"]


def _study(c: TestClient, headers=D, **kw) -> dict:
    r = c.post("/api/studies", json=study_body(**kw), headers=headers)
    assert r.status_code == 201, r.text
    return r.json()


def _next(c: TestClient, sid: str, player: str, headers) -> Response:
    return c.post("/api/games", json={"study": sid, "player": player}, headers=headers)


def test_one_browser_is_one_participant_and_never_plays_a_seed_twice(tmp_path):
    with make_client(tmp_path) as c:
        s = _study(c, seeds=[11, 12])
        sid = s["id"]
        g = _next(c, sid, "bob", B).json()
        first = play(c, g, B)
        assert first["human"]["seed"] == 11
        # a second name from the same browser: refused, naming the first
        r = _next(c, sid, "bob2", B)
        assert r.status_code == 409 and "'bob'" in r.json()["detail"]
        assert "one participant per browser" in r.json()["detail"]
        # continuing as bob deals the next seed, never the one bob played
        g = _next(c, sid, "bob", B).json()
        assert g["study"]["position"] == 1 and g["study"]["seed_index"] == 1
        second = play(c, g, B)
        assert second["human"]["seed"] == 12
        for name in ("bob", "bob2", "bob3"):
            assert _next(c, sid, name, B).status_code == 409
        # what each person sees: the participant its standing and, once complete, its code
        me = c.get(f"/api/studies/{sid}", headers=B).json()["me"]
        assert me["player"] == "bob" and me["done"] == 2 and me["complete"] and me["next"] is None
        assert len(me["code"]) == 8
        stranger = c.get(f"/api/studies/{sid}", headers=C).json()
        assert stranger["me"] is None and stranger["participants"] == [{"player": "bob", "done": 2}]
        creator = c.get(f"/api/studies/{sid}", headers=D).json()
        assert creator["me"] is None and creator["seeds"] == [11, 12]
        (p,) = creator["participants"]
        assert p["code"] == me["code"] and p["order"] == [0, 1] and p["complete"]
        # a replay link only where it opens: bob's own seeds, the creator's all, a stranger's none
        for who, opens in ((B, True), (D, True), (C, False)):
            rows = c.get(f"/api/studies/{sid}/results", headers=who).json()["rows"]
            assert len(rows) == 2 and all(r["open"] is opens for r in rows)
        # a game the lab loses unfinished (here a restart) is not dealt again
        g = _next(c, sid, "cy", C).json()
        assert g["study"]["seed_index"] == 0
        h = g["human"]
        a = h["mask"].index(True)
        W = h["bin_size"][1]
        c.post(f"/api/games/{g['id']}/move", json={"rotation": a // W, "column": a % W}, headers=C)
    with make_client(tmp_path) as c:
        r = _next(c, sid, "cy", C)
        assert r.status_code == 201 and r.json()["study"]["lost"] is True
        assert r.json()["study"]["seed_index"] == 1  # seed 0 was shown to cy: not again
        play(c, r.json(), C)
        me = c.get(f"/api/studies/{sid}", headers=C).json()["me"]
        assert (me["done"], me["lost"], me["complete"]) == (1, 1, True) and me["code"]
        assert _next(c, sid, "cy", C).status_code == 409
        rows = c.get(f"/api/studies/{sid}/results", headers=D).json()["rows"]
        assert sorted((r["player"], r["seed_index"]) for r in rows) == [
            ("bob", 0),
            ("bob", 1),
            ("cy", 1),
        ]


def test_the_creator_practices_on_the_setup_without_being_counted(tmp_path):
    with make_client(tmp_path) as c:
        s = _study(c)
        sid = s["id"]
        body = {"study": sid, "player": "me", "practice": True}
        r = c.post("/api/games", json=body, headers=B)
        assert r.status_code == 403 and "creator" in r.json()["detail"]
        r = c.post("/api/games", json=body, headers=D)
        assert r.status_code == 201, r.text
        g = r.json()
        assert g["study"]["practice"] is True and g["agent"]["policy"] == "greedy-reward"
        assert g["human"]["instance"] == "S-5-1"
        g = play(c, g, D)
        assert g["human"]["seed"] not in s["seeds"]  # no participant's ores on the board
        res = c.get(f"/api/studies/{sid}/results", headers=D).json()
        assert res["rows"] == [] and c.get(f"/api/studies/{sid}").json()["participants"] == []
        assert c.get(f"/api/games/{g['id']}/analysis", headers=B).status_code in (200, 202)
        r = c.post("/api/games", json=body | {"practice": "yes"}, headers=D)
        assert r.status_code == 422


def test_a_counterbalanced_study_rotates_each_order_and_pairs_by_seed(tmp_path):
    with make_client(tmp_path) as c:
        s = _study(c, seeds=[31, 32, 33], counterbalance=True, instance="S-20-1")
        assert s["counterbalance"] is True
        sid = s["id"]
        who = {"p0": A, "p1": B, "p2": C}
        for k, (player, headers) in enumerate(who.items()):
            for j in range(3):
                g = _next(c, sid, player, headers).json()
                assert g["study"]["position"] == j
                assert g["study"]["seed_index"] == (k + j) % 3  # row k of the Latin square
                g = play(c, g, headers)
                assert g["human"]["seed"] == s["seeds"][(k + j) % 3]
        creator = c.get(f"/api/studies/{sid}", headers=D).json()
        assert [p["order"] for p in creator["participants"]] == [[0, 1, 2], [1, 2, 0], [2, 0, 1]]
        res = c.get(f"/api/studies/{sid}/results", headers=D).json()
        # each seed once at each place; the results pair by seed
        assert sorted((r["position"], r["seed_index"]) for r in res["rows"]) == [
            (p, i) for p in range(3) for i in range(3)
        ]
        for ps in res["per_seed"]:
            diffs = [r["difference"] for r in res["rows"] if r["seed_index"] == ps["seed_index"]]
            assert ps["differences"] == diffs and len(diffs) == 3
        text = c.get(f"/api/studies/{sid}/results.csv", headers=D).text
        rows = _csv_rows(text)
        assert "position" in rows[0]
        assert {(r["player"], r["position"], r["seed_index"]) for r in rows} == {
            (r["player"], str(r["position"]), str(r["seed_index"])) for r in res["rows"]
        }


def test_instructions_and_their_refusals(tmp_path):
    with make_client(tmp_path) as c:
        text = "Pack densely.\r\n\r\nYou play 3 seeds.  "
        s = _study(c, instructions=text)
        assert s["instructions"] == "Pack densely.\n\nYou play 3 seeds."
        assert (
            c.get(f"/api/studies/{s['id']}", headers=B).json()["instructions"] == s["instructions"]
        )
        for bad in ("a\x00b", "x" * 4001):
            r = c.post("/api/studies", json=study_body(instructions=bad), headers=D)
            assert r.status_code == 422 and "instructions" in r.json()["detail"], r.text
        r = c.post("/api/studies", json=study_body(counterbalance=1), headers=D)
        assert r.status_code == 422 and "counterbalance" in r.json()["detail"]


def test_the_csv_guard_is_for_free_text_and_game_ids_stay_whole():
    row = {k: 0 for k in RESULT_COLUMNS} | {"game": "-Ab_c", "player": "=HYPERLINK(1)"}
    (out,) = _csv_rows(results_csv([row]))
    assert out["game"] == "-Ab_c" and out["player"] == "'=HYPERLINK(1)"


def test_a_database_of_an_older_lab_gets_the_new_columns(tmp_path):
    import sqlite3

    db = sqlite3.connect(tmp_path / "lab.sqlite3")
    db.executescript(
        "CREATE TABLE studies (id TEXT PRIMARY KEY, name TEXT NOT NULL, owner TEXT NOT NULL, "
        "library TEXT NOT NULL, instance TEXT, mode TEXT NOT NULL, seeds TEXT NOT NULL, "
        "policy TEXT NOT NULL, search INTEGER NOT NULL, created_at REAL NOT NULL);"
        "CREATE TABLE study_players (study TEXT NOT NULL, player TEXT NOT NULL, owner TEXT "
        "NOT NULL, joined_at REAL NOT NULL, PRIMARY KEY (study, player));"
        "CREATE TABLE study_games (game_id TEXT PRIMARY KEY, study TEXT NOT NULL, player TEXT "
        "NOT NULL, seed_index INTEGER NOT NULL, started_at REAL NOT NULL, finished INTEGER NOT "
        "NULL DEFAULT 0);"
        "INSERT INTO studies VALUES ('s1', 'old', 'o', 'library1', 'S-5-1', 'op1s', '[1, 2]', "
        "'greedy-reward', 0, 0);"
        "INSERT INTO study_players VALUES ('s1', 'ann', 'x', 0);"
        "INSERT INTO study_games VALUES ('g1', 's1', 'ann', 0, 0, 1);"
    )
    db.commit()
    db.close()
    st = Studies(tmp_path / "lab.sqlite3")
    s = st.study("s1")
    assert s.instructions == "" and s.counterbalance is False and s.order(1) == [0, 1]
    assert st.standing(s, "ann") | {} == {
        "done": 1,
        "lost": 0,
        "total": 2,
        "complete": False,
        "next": 1,
    }
    assert len(st.participant_of("s1", "x")["code"]) == 8
    st.close()


def _finished_game(c: TestClient, headers=A) -> dict:
    r = c.post(
        "/api/games",
        json={"instance": "S-10-1", "seed": 5, "policy": "greedy-reward"},
        headers=headers,
    )
    return play(c, r.json(), headers, pick=last_allowed)


def test_retry_a_move_on_its_state_graded_as_the_analysis_grades(tmp_path):
    with make_client(tmp_path) as c:
        g = _finished_game(c)
        res = wait_analysis(c, g["id"])
        bad = max(res["moves"], key=lambda m: (m["loss"], -m["move"]))
        assert bad["loss"] > 0
        i = bad["move"]
        st = c.get(f"/api/games/{g['id']}/analysis/moves/{i}", headers=B)
        assert st.status_code == 200, st.text
        st = st.json()
        p = g["human"]["placements"][i]
        assert st["ore"]["id"] == p["ore"] and st["placements"] == g["human"]["placements"][:i]
        assert st["next_ore"] is None  # OP-1s: the player did not know it
        W = st["bin_size"][1]
        k = st["ore"]["canonical"][p["rotation"]]
        assert st["mask"][k * W + p["column"]] and st["landing"][k][p["column"]] == p["row"]
        assert st["played"]["cells"] == p["cells"]
        url = f"/api/games/{g['id']}/analysis/moves/{i}/retry"
        # the placement played, retried: the analysis's own grade
        same = c.post(url, json={"rotation": p["rotation"], "column": p["column"]}, headers=B)
        assert same.status_code == 200, same.text
        same = same.json()
        assert same["loss"] == pytest.approx(bad["loss"], abs=1e-6)
        assert same["grade"] == bad["grade"] and same["gain"] == 0
        assert same["best"]["q"] == pytest.approx(bad["best"]["q"], abs=1e-9)
        # the search's best: no loss, and the gain is the loss of the move played
        b = bad["best"]
        r = c.post(url, json={"rotation": b["rotation"], "column": b["column"]}, headers=B).json()
        assert r["loss"] == 0 and r["grade"] == "best" and r["retry"]["cells"] == b["cells"]
        assert r["gain"] == pytest.approx(bad["loss"], abs=1e-6)
        assert r["played"]["loss"] == pytest.approx(bad["loss"], abs=1e-6)
        # where the ore does not fit, outside the bin, outside the game: refused
        masked = next(a for a, ok in enumerate(st["mask"]) if not ok and a // W == k)
        r = c.post(url, json={"rotation": k, "column": masked % W}, headers=B)
        assert r.status_code == 409 and "does not fit" in r.json()["detail"]
        r = c.post(url, json={"rotation": 0, "column": W}, headers=B)
        assert r.status_code == 409 and "out of range" in r.json()["detail"]
        n = len(g["human"]["placements"])
        r = c.get(f"/api/games/{g['id']}/analysis/moves/{n}", headers=B)
        assert r.status_code == 404 and f"{n} moves" in r.json()["detail"]
        assert c.post(url, json={"rotation": 4, "column": 0}).status_code == 422
        assert c.get("/api/games/nope/analysis/moves/0").status_code == 404


def test_retry_of_a_study_game_opens_as_its_analysis_does(tmp_path):
    with make_client(tmp_path) as c:
        s = _study(c, seeds=[11])
        g = play(c, _next(c, s["id"], "ann", A).json(), A)
        url = f"/api/games/{g['id']}/analysis/moves/0"
        assert c.get(url, headers=B).status_code == 403  # has not played that seed
        assert c.get(url, headers=A).status_code == 200
        assert c.get(url, headers=D).status_code == 200  # the creator
