"""Boards (env + policy) in worker processes (orepack_lab/policy_workers.py): the same moves
as in the lab's own process, a killed worker replaced without losing the session (its board
replayed), dropped boards freed in their worker, errors raised as the library raises them,
the workers' CPU counted, and the shipped `orepack lab` stepping and deciding in workers that
end with it (kill -9 included)."""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from orepack.errors import OrepackError
from orepack.ores import load_library
from orepack_lab.lab import Lab
from orepack_lab.policy_workers import PolicyPool, RemoteBoard, remote_cpu
from orepack_lab.settings import LabSettings
from tests.labproc import free_port, lab_cmd

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def labs(tmp_path_factory):
    """A lab deciding in 2 worker processes and one deciding in its own process."""
    out = []
    for n in (2, 0):
        lab = Lab(
            LabSettings(data_dir=tmp_path_factory.mktemp(f"w{n}"), viser=False, policy_workers=n)
        )
        lab.start()
        out.append(lab)
    yield out
    for lab in out:
        lab.stop()


def play(lab: Lab, mode: str, seed: int, search: int = 0, moves: int = 200) -> list[int]:
    s = lab.build_session("c", "library1", "S-5-1", None, mode, "agent", seed, search)
    while not s.done and s.steps < moves:
        s.step()
    return [p["action"] for p in s.placements]


@pytest.mark.parametrize("mode,search", [("op1s", 0), ("op2s", 0), ("op1s", 2)])
def test_workers_play_the_moves_of_the_lab_process(labs, mode, search):
    pooled, local = labs
    s = pooled.build_session("c", "library1", "S-5-1", None, mode, "agent", 3, search)
    assert isinstance(s.board, RemoteBoard) and s.board.name.startswith("agent")
    assert s.policy is None and s.board.bin_size == s.bin == (20, 20)
    moves = 6 if search else 200  # the search's own random futures are seeded alike too
    for seed in (3, 4):
        assert play(pooled, mode, seed, search, moves) == play(local, mode, seed, search, moves)


def test_sessions_spread_over_the_workers_and_dropped_ones_are_freed(labs):
    pool = labs[0].policy_pool
    gc.collect()
    base = pool.ping()
    held = [
        labs[0].build_session("c", "library1", "S-5-1", None, "op1s", "agent", i) for i in range(4)
    ]
    counts = pool.ping()
    assert sum(counts) - sum(base) == 4 and counts[len(pool) :] == base[len(pool) :]
    regular = counts[: len(pool)]
    assert max(regular) - min(regular) <= 1
    del held
    gc.collect()
    assert pool.ping() == base  # the ids went along with the pings


def test_a_killed_worker_is_replaced_and_the_session_goes_on(labs):
    """The board is rebuilt on the new worker and its episode replayed: the same board as
    its twin in the lab's own process, move for move."""
    pooled, local = labs
    s = pooled.build_session("c", "library1", "S-5-1", None, "op1s", "agent", 7)
    twin = local.build_session("c", "library1", "S-5-1", None, "op1s", "agent", 7)
    for _ in range(2):
        s.step()
        twin.step(s.last_action)
    w = s.board._w
    w.proc.kill()
    w.proc.join(5)
    a = int(s.info["action_mask"].nonzero()[0][-1])  # a legal move, not the pending one
    s.step(a)  # rebuilt on the new worker, its 2 moves replayed, then this one
    twin.step(a)
    assert (s.obs["bin"] == twin.obs["bin"]).all() and s.info["pd"] == twin.info["pd"]
    while not s.done:
        s.step()
    assert s.info["pd"] > 0.5 and w.proc.is_alive()


def test_errors_come_back_as_the_library_raises_them():
    pool = PolicyPool(1)
    setup = (load_library("library1"), "S-5-1", None, "op1s")
    try:
        with pytest.raises(OrepackError, match="unknown policy"):
            pool.board(setup, "no-such-policy", mode="op1s")
        with pytest.raises(OrepackError, match="plays op2s"):
            pool.board(setup, "lookahead-contact", mode="op1s")
        with pytest.raises(OrepackError, match="belongs to library"):
            pool.board((load_library("library2"), "S-5-1", None, "op1s"), "agent", mode="op1s")
        assert pool.ping() == [0]  # nothing was left behind
    finally:
        pool.close()


def test_worker_cpu_is_counted_for_the_calling_thread(labs):
    s = labs[0].build_session("c", "library1", "S-20-1", None, "op1s", "agent", 1)
    c = remote_cpu()
    for _ in range(5):
        s.step()
    assert remote_cpu() > c


def test_user_library_agent_plays_its_own_pool(labs):
    """The agent's chance terms and search futures draw from the pool played: an instance's
    pool, the user library's own ores (not library 1's)."""
    local = labs[1]
    s = local.build_session("c", "library1", "S-5-1", None, "op1s", "agent", 0)
    assert len(s.policy.bank.pool) == 5
    local.user_library.add("L3", ["11", "10"])
    local.user_library.add("I3", ["111"])
    s = local.build_session("c", "user", None, "12x12", "op1s", "agent", 0)
    assert len(s.policy.bank.pool) == len(local.user_library.library().ores) == 2


def _name(d: Path) -> str:
    try:
        return (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_orepack_lab_decides_in_workers_that_end_with_it(tmp_path):
    port, vport = free_port(), free_port()
    env = os.environ | {"OREPACK_LAB_POLICY_WORKERS": "2", "OREPACK_LAB_SIMULATOR": "false"}
    proc = subprocess.Popen(lab_cmd(port, vport, tmp_path), cwd=ROOT, env=env)
    base = f"http://127.0.0.1:{port}"
    kids: list[int] = []
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end:
            try:
                if httpx.get(base + "/api/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        with httpx.Client(base_url=base, timeout=60) as c:
            r = c.post(
                "/api/sessions",
                json={"library": "library1", "instance": "S-5-1", "policy": "agent", "seed": 0},
            )
            assert r.status_code == 201, r.text
            sid = r.json()["id"]
            for _ in range(3):
                r = c.post(f"/api/sessions/{sid}/step", json={})
                assert r.status_code == 200, r.text
        kids = [
            int(d.name)
            for d in Path("/proc").iterdir()
            if d.name.isdigit() and _parent(d) == proc.pid and "multiprocessing" in _name(d)
        ]
        assert len([k for k in kids if "spawn_main" in _name(Path(f"/proc/{k}"))]) >= 2
    finally:
        proc.send_signal(signal.SIGKILL)  # the hardest stop: no clean-up runs in the lab
        proc.wait(30)
    end = time.monotonic() + 20
    while time.monotonic() < end and any(Path(f"/proc/{k}").exists() and _alive(k) for k in kids):
        time.sleep(0.2)
    assert not [k for k in kids if Path(f"/proc/{k}").exists() and _alive(k)]


def _parent(d: Path) -> int:
    try:
        return int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return -1


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_each_worker_has_its_own_step_queue(labs):
    pooled, local = labs
    a, b = pooled.limiter_for((20, 20), 0), pooled.limiter_for((20, 20), 1)
    assert a is not b and a is pooled.limiter_for((20, 20), 0)
    assert a.total_tokens == pooled.settings.policy_worker_threads
    assert pooled.limiter_for((20, 20), None) is pooled.limiter  # human boards, creates
    assert pooled.limiter_for((200, 200), 0) is pooled.large_limiter  # big bins: their own
    assert local.limiter_for((20, 20), 0) is local.limiter  # no pool: one queue


def _step_out(s) -> None:
    while not s.done:
        s.step()


def test_pipelined_requests_reach_their_own_boards_and_survive_a_kill(labs):
    """Six sessions on the two workers stepped from six threads at once (their requests
    queue in the workers' pipes) play the moves they play alone; a worker killed while
    they are in flight is replaced, its boards replayed, and they play on the same."""
    import threading

    pooled, local = labs
    seeds = range(20, 26)
    runs = [
        [pooled.build_session("c", "library1", "S-5-1", None, "op1s", "agent", k) for k in seeds]
        for _ in range(2)
    ]
    for kill in (False, True):
        sessions = runs[kill]
        threads = [threading.Thread(target=_step_out, args=(s,)) for s in sessions]
        for t in threads:
            t.start()
        if kill:
            end = time.monotonic() + 30
            while sessions[0].steps < 2 and time.monotonic() < end:
                time.sleep(0.001)
            w = sessions[0].board._w
            w.proc.kill()
            assert not sessions[0].done  # killed in flight
            killed = w.generation
        for t in threads:
            t.join(120)
        assert not any(t.is_alive() for t in threads)
        for s, k in zip(sessions, seeds, strict=True):
            assert [p["action"] for p in s.placements] == play(local, "op1s", k), (kill, k)
    assert w.generation == killed + 1 and w.proc.is_alive()  # replaced once


def test_big_bins_have_a_worker_of_their_own(labs):
    """A big bin's step holds its worker for long: its board lives on the big bins' worker,
    so no small board waits in a pipe behind it."""
    lab = labs[0]
    pool = lab.policy_pool
    assert len(pool.workers) == len(pool) + 1 == 3
    small = lab.build_session("c", "library1", "S-5-1", None, "op1s", "bottom-left", 0)
    big = lab.build_session("c", "library1", None, "100x100", "op1s", "bottom-left", 0)
    assert big.bin[0] * big.bin[1] >= lab.settings.large_bin_cells
    assert big.worker == len(pool) and small.worker < len(pool)
    big.step()
    assert big.steps == 1 and len(big.placements) == 1
    assert lab.limiter_for(big.bin, big.worker) is lab.large_limiter
