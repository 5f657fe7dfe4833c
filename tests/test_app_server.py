"""The real servers: ``orepack lab`` starts FastAPI and Viser on 127.0.0.1, stops cleanly and
frees both ports; a taken port is refused with a clear message and exit status 2."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from orepack_lab.lab import Lab, LabStartupError
from orepack_lab.main import create_app, start_view
from orepack_lab.settings import LabSettings
from tests.labproc import free_port, lab_cmd
from tests.test_app import play_game

ROOT = Path(__file__).resolve().parent.parent


def port_is_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def wait_until(fn, timeout: float = 90.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if fn():
                return True
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    return False


def test_lab_starts_serves_and_frees_both_ports(tmp_path):
    port, vport = free_port(), free_port()
    env = os.environ | {"PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        lab_cmd(port, vport, tmp_path),
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        ok = wait_until(lambda: httpx.get(f"http://127.0.0.1:{port}/api/health").status_code == 200)
        assert ok, proc.stdout.read() if proc.poll() is not None else "lab did not start"
        assert httpx.get(f"http://127.0.0.1:{vport}/").status_code == 200  # the Viser client
        info = httpx.get(f"http://127.0.0.1:{port}/api/lab").json()
        assert info["viser_port"] == vport
        # bound to loopback only
        assert not port_is_free(port) and not port_is_free(vport)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            pytest.fail("the lab did not stop on SIGINT:\n" + out)
    assert "orepack lab ready" in out and "Traceback" not in out, out
    assert proc.returncode in (0, 130), out
    assert wait_until(lambda: port_is_free(port) and port_is_free(vport), timeout=10)


@pytest.mark.parametrize("which", ["port", "viser-port"])
def test_taken_port_is_refused_with_exit_2(tmp_path, which):
    port, vport = free_port(), free_port()
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", port if which == "port" else vport))
    blocker.listen(1)
    try:
        r = subprocess.run(
            lab_cmd(port, vport, tmp_path), cwd=ROOT, capture_output=True, text=True, timeout=120
        )
    finally:
        blocker.close()
    assert r.returncode == 2, r.stderr
    taken = port if which == "port" else vport
    assert f"port {taken}" in r.stderr and f"--{which}" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert port_is_free(port) and port_is_free(vport)


def test_same_port_twice_is_refused(tmp_path):
    from orepack.cli import main

    assert main(["lab", "--port", "8123", "--viser-port", "8123", "--data-dir", str(tmp_path)]) == 2


def test_viser_moving_to_another_port_is_caught(tmp_path):
    """Viser silently takes the next port when its port is taken: get_port() is checked."""
    port = free_port()
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", port))
    blocker.listen(1)
    lab = Lab(LabSettings(data_dir=tmp_path, viser_port=port))
    lab.start()
    try:
        with pytest.raises(LabStartupError, match=f"{port}.*--viser-port") as e:
            start_view(lab)
    finally:
        blocker.close()
        lab.stop()
    assert lab.viser is None
    moved = int(str(e.value).split("moved to ")[1].split(")")[0])
    assert moved != port
    assert wait_until(lambda: port_is_free(moved), timeout=10)  # released again


def test_lifespan_starts_and_stops_viser(tmp_path):
    app = create_app(LabSettings(data_dir=tmp_path, viser_port=0))
    with TestClient(app) as c:
        vport = c.get("/api/lab").json()["viser_port"]
        assert vport and not port_is_free(vport)
        assert httpx.get(f"http://127.0.0.1:{vport}/").status_code == 200
    assert app.state.lab.viser is None
    assert wait_until(lambda: port_is_free(vport), timeout=10)


def test_finished_game_survives_a_crash(tmp_path):
    """A game the API answered as finished is in SQLite even when the lab is killed -9."""
    import sqlite3

    port, vport = free_port(), free_port()
    proc = subprocess.Popen(
        lab_cmd(port, vport, tmp_path),
        cwd=ROOT,
        env=os.environ | {"OREPACK_LAB_VISER": "false"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        assert wait_until(lambda: httpx.get(base + "/api/health").status_code == 200)
        with httpx.Client(
            base_url=base, headers={"X-Orepack-Client": "crash-test-01"}, timeout=30
        ) as c:
            g = play_game(
                c, headers=c.headers, instance="S-5-2", policy="bottom-left", seed=4, player="crash"
            )
            for i in range(5):  # acknowledged ores survive too, with their owner
                r = c.post("/api/ores", json={"name": f"crash-{i}", "rows": ["11", "01"]})
                assert r.status_code == 201
    finally:
        proc.kill()  # no shutdown, no lifespan: a crash
        proc.wait(timeout=30)
    rows = (
        sqlite3.connect(tmp_path / "lab.sqlite3")
        .execute("SELECT player, human_pd FROM games")
        .fetchall()
    )
    assert rows == [("crash", pytest.approx(g["human"]["pd"]))]
    from orepack_lab.middleware import client_owner
    from orepack_lab.store import UserLibrary

    lib = UserLibrary(tmp_path / "user_library.json")
    assert [o.id for o in lib.library().ores] == [f"crash-{i}" for i in range(5)]
    assert {lib.owner_of(f"crash-{i}") for i in range(5)} == {client_owner("crash-test-01")}
