"""Who may use the lab: Host and Origin checks (DNS rebinding, other sites' pages), the token
off loopback (Jupyter-like: ?token= sets a cookie, Authorization: Bearer for scripts), the
same checks on the Viser websocket, ore owners in the user library, the data folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from orepack_lab.main import create_app
from orepack_lab.middleware import Access, viser_refusal
from orepack_lab.settings import LabSettings, default_data_dir, is_loopback

ROOT = Path(__file__).resolve().parent.parent
A = {"X-Orepack-Client": "client-aaaa-0001"}
B = {"X-Orepack-Client": "client-bbbb-0002"}


def make(tmp_path, **kw) -> TestClient:
    return TestClient(create_app(LabSettings(data_dir=tmp_path, viser=False, **kw)))


# ---------------------------------------------------------------------------- Host / Origin
def test_dns_rebinding_host_is_refused(tmp_path):
    with make(tmp_path) as c:
        for host in ("attacker.example", "attacker.example:8000", "evil.localhost.example"):
            r = c.get("/api/lab", headers={"Host": host})
            assert r.status_code == 403, host
            assert "--allowed-host" in r.json()["detail"]
            assert c.get("/", headers={"Host": host}).status_code == 403
        for host in ("127.0.0.1:8000", "localhost:8000", "[::1]:8000", "10.1.2.3", "testserver"):
            assert c.get("/api/lab", headers={"Host": host}).status_code == 200, host
    with make(tmp_path, allowed_hosts=["lab.example.org"]) as c:
        assert c.get("/api/lab", headers={"Host": "lab.example.org:8000"}).status_code == 200
        assert c.get("/api/lab", headers={"Host": "attacker.example"}).status_code == 403
    with make(tmp_path, allowed_hosts=["*"]) as c:
        assert c.get("/api/lab", headers={"Host": "anything.example"}).status_code == 200


def test_this_machines_full_name_is_served(tmp_path, monkeypatch):
    import socket

    import orepack_lab.middleware as mw

    monkeypatch.setattr(socket, "getfqdn", lambda: "lab-box.example.net")
    mw._machine_names.cache_clear()
    try:
        with make(tmp_path) as c:
            assert (
                c.get("/api/lab", headers={"Host": "lab-box.example.net:8000"}).status_code == 200
            )
            assert c.get("/api/lab", headers={"Host": "box.example.net"}).status_code == 403
    finally:
        mw._machine_names.cache_clear()


def test_other_sites_pages_cannot_post(tmp_path):
    ore = {"name": "o1", "rows": ["11"]}
    with make(tmp_path) as c:
        r = c.post("/api/ores", json=ore, headers=A | {"Origin": "http://evil.example"})
        assert r.status_code == 403 and "evil.example" in r.json()["detail"]
        r = c.post("/api/ores", json=ore, headers=A | {"Origin": "null"})
        assert r.status_code == 403
        # the lab's own page (same origin) and scripts (no Origin) are fine
        r = c.post("/api/ores", json=ore, headers=A | {"Origin": "http://testserver"})
        assert r.status_code == 201, r.text
        r = c.post("/api/ores", json=ore | {"name": "o2"}, headers=A)
        assert r.status_code == 201
        # a GET from another page is harmless (CORS keeps its answer from that page)
        assert c.get("/api/ores", headers={"Origin": "http://evil.example"}).status_code == 200


def test_origin_rules():
    acc = Access(token=None, allowed_hosts=frozenset(), ports={8000, 8080})
    assert acc.origin_allowed(None, "127.0.0.1:8080")
    assert acc.origin_allowed("http://127.0.0.1:8080", "127.0.0.1:8080")
    assert acc.origin_allowed("http://127.0.0.1:8000", "127.0.0.1:8080")  # the pages port
    assert not acc.origin_allowed("http://127.0.0.1:9999", "127.0.0.1:8080")
    assert not acc.origin_allowed("http://evil.example", "127.0.0.1:8080")
    assert not acc.origin_allowed("http://evil.example:8080", "127.0.0.1:8080")
    assert not acc.origin_allowed("file://", "127.0.0.1:8080")
    assert not acc.origin_allowed("http://[bad", "127.0.0.1:8080")
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")


# ---------------------------------------------------------------------------- token
def test_loopback_needs_no_token_other_hosts_do(tmp_path):
    assert LabSettings(data_dir=tmp_path).host == "127.0.0.1"  # loopback unless told
    from orepack.cli import build_parser

    assert build_parser().parse_args(["lab"]).host == "127.0.0.1"
    assert not LabSettings(data_dir=tmp_path).token_required
    assert LabSettings(data_dir=tmp_path, host="0.0.0.0").token_required
    assert LabSettings(data_dir=tmp_path, token="abcdefgh12").token_required  # set: always
    assert not LabSettings(data_dir=tmp_path, host="0.0.0.0", no_token=True).token_required
    with make(tmp_path) as c:
        assert c.get("/api/lab").status_code == 200
        assert c.get("/api/lab").json()["token"] is False


def test_token_like_jupyter(tmp_path):
    app = create_app(LabSettings(data_dir=tmp_path, viser=False, host="0.0.0.0"))
    tok = app.state.lab.access.token
    assert tok and len(tok) >= 32  # generated at start
    with TestClient(app) as c:
        r = c.get("/api/lab")
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert "token" in r.json()["detail"]
        assert c.get("/api/health").status_code == 200  # open for health checks
        # a browser without the token gets a page asking for it, not a JSON error
        r = c.get("/play", headers={"Accept": "text/html"})
        assert r.status_code == 401 and '<form method="get"' in r.text
        assert c.get("/docs").status_code == 401
        assert c.get("/openapi.json").status_code == 401
        # scripts: Authorization: Bearer
        assert c.get("/api/lab", headers={"Authorization": f"Bearer {tok}"}).status_code == 200
        r = c.get("/api/lab", headers={"Authorization": "Bearer wrong-token"})
        assert r.status_code == 401
        assert c.get("/api/lab?token=wrong-token").status_code == 401
        # the printed address: ?token= sets the cookie and drops the token from the address
        r = c.get(
            f"/play?seed=3&token={tok}", headers={"Accept": "text/html"}, follow_redirects=False
        )
        assert r.status_code == 303 and r.headers["location"] == "/play?seed=3"
        assert "orepack_token_" in r.headers["set-cookie"]
        assert "HttpOnly" in r.headers["set-cookie"]
        # ... after which the cookie alone is enough, for pages and API
        assert c.get("/play", headers={"Accept": "text/html"}).status_code == 200
        assert c.get("/api/lab").json()["token"] is True
        assert c.get("/docs").status_code == 200
    # a script may also pass ?token= on an API call
    with TestClient(app) as c2:
        assert c2.get(f"/api/lab?token={tok}").status_code == 200
        assert c2.get("/api/lab").status_code == 200  # and got the cookie


def test_token_set_and_no_token(tmp_path):
    app = create_app(LabSettings(data_dir=tmp_path, viser=False, token="my-secret-token"))
    assert app.state.lab.access.token == "my-secret-token"
    with TestClient(app) as c:
        assert c.get("/api/lab").status_code == 401
        h = {"Authorization": "Bearer my-secret-token"}
        assert c.get("/api/lab", headers=h).status_code == 200
    app = create_app(LabSettings(data_dir=tmp_path, viser=False, host="0.0.0.0", no_token=True))
    assert app.state.lab.access.token is None and app.state.lab.access.warn_open
    with TestClient(app) as c:
        assert c.get("/api/lab").status_code == 200


def test_cli_refuses_bad_token_options(tmp_path):
    from orepack.errors import OrepackError
    from orepack_lab.main import run_lab

    with pytest.raises(OrepackError, match="exclude"):
        run_lab(port=0, viser_port=0, data_dir=tmp_path, token="abcdefgh12", no_token=True)
    with pytest.raises(OrepackError, match="8 to 256 characters"):
        run_lab(port=0, viser_port=0, data_dir=tmp_path, token="short")
    r = subprocess.run(
        [sys.executable, "-m", "orepack.cli", "lab", "--token", "a b", "--data-dir", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "--token" in r.stderr and "Traceback" not in r.stderr
    with pytest.raises(OrepackError, match="OREPACK_LAB_TOKEN"):
        os.environ["OREPACK_LAB_TOKEN"] = "a;b"  # goes into a cookie: refused in one line
        try:
            run_lab(port=0, viser_port=0, data_dir=tmp_path)
        finally:
            del os.environ["OREPACK_LAB_TOKEN"]


# ---------------------------------------------------------------------------- ore owners
def test_an_ore_belongs_to_the_client_that_saved_it(tmp_path):
    with make(tmp_path) as c:
        assert (
            c.post("/api/ores", json={"name": "a1", "rows": ["11"]}, headers=A).status_code == 201
        )
        assert c.post("/api/ores", json={"name": "b1", "rows": ["1"]}, headers=B).status_code == 201
        listed = c.get("/api/ores", headers=A)
        assert {o["id"]: o["mine"] for o in listed.json()["ores"]} == {"a1": True, "b1": False}
        # no server paths in the listing
        assert "file" not in listed.json() and str(tmp_path) not in listed.text
        r = c.delete("/api/ores/b1", headers=A)
        assert r.status_code == 403 and "another client" in r.json()["detail"]
        assert c.delete("/api/ores/a1", headers=B).status_code == 403
        assert c.delete("/api/ores/a1", headers=A).status_code == 204
    # owners survive a restart (they are in the library file, hashed)
    text = (tmp_path / "user_library.json").read_text()
    assert "client-bbbb-0002" not in text and "owners" in json.loads(text)
    with make(tmp_path) as c:
        assert c.delete("/api/ores/b1", headers=A).status_code == 403
        assert c.delete("/api/ores/b1", headers=B).status_code == 204


def test_no_server_paths_in_answers(tmp_path):
    d = tmp_path / "checkpoints"
    d.mkdir()
    (d / "bad.json").write_text(json.dumps({"not": "a checkpoint"}))
    with make(tmp_path) as c:
        c.post("/api/ores", json={"name": "p1", "rows": ["1"]}, headers=A)
        answers = [
            c.get("/api/ores", headers=A),
            c.get("/api/lab"),
            c.get("/api/libraries"),
            c.get("/api/policies"),
            c.post("/api/sessions", json={"policy": "bad.json"}, headers=A),
            c.post("/api/sessions", json={"policy": "nope.json"}, headers=A),
        ]
        for r in answers:
            assert str(tmp_path) not in r.text, r.text
        assert "checkpoints/bad.safetensors" in answers[4].json()["detail"]


def test_operator_with_the_token_deletes_any_ore(tmp_path):
    with make(tmp_path, token="operator-token-1") as c:
        cookie = {"Cookie": "orepack_token_80=operator-token-1"}
        assert (
            c.post("/api/ores", json={"name": "x1", "rows": ["1"]}, headers=A | cookie).status_code
            == 201
        )
        # another browser user holding the cookie is not the operator
        assert c.delete("/api/ores/x1", headers=B | cookie).status_code == 403
        op = {"Authorization": "Bearer operator-token-1"}
        assert c.delete("/api/ores/x1", headers=B | op).status_code == 204


def test_ores_saved_before_owners_existed(tmp_path):
    """A library file without ``owners`` (an older lab): any client may delete those ores
    while the lab has no token; with a token only the operator may."""
    (tmp_path / "user_library.json").write_text(
        json.dumps({"name": "user", "unit_length_mm": 40, "ores": [{"id": "old", "rows": ["1"]}]})
    )
    with make(tmp_path, token="operator-token-1") as c:
        cookie = {"Cookie": "orepack_token_80=operator-token-1"}
        assert c.delete("/api/ores/old", headers=A | cookie).status_code == 403
    with make(tmp_path) as c:
        assert c.get("/api/ores", headers=A).json()["ores"][0]["mine"] is False
        assert c.delete("/api/ores/old", headers=A).status_code == 204


# ---------------------------------------------------------------------------- data folder
def test_data_dir_is_the_users_data_folder_wherever_the_lab_starts(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("OREPACK_LAB_DATA_DIR", raising=False)
    here = default_data_dir()
    assert here == tmp_path / "xdg" / "orepack" / "lab"
    monkeypatch.chdir(tmp_path)
    assert LabSettings().data_dir == here
    os.makedirs(tmp_path / "elsewhere")
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert LabSettings().data_dir == here  # not ./lab_data of the current folder
    monkeypatch.setenv("OREPACK_LAB_DATA_DIR", str(tmp_path / "mine"))
    assert LabSettings().data_dir == tmp_path / "mine"


def test_startup_lines_say_where_and_print_the_token_url(tmp_path):
    from tests.labproc import free_port, lab_cmd

    port = free_port()
    proc = subprocess.Popen(
        lab_cmd(port, free_port(), tmp_path / "d", "--token", "printed-token-1"),
        cwd=ROOT,
        env=os.environ | {"OREPACK_LAB_VISER": "false", "PYTHONUNBUFFERED": "1"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end:
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            if line.strip().startswith("data"):
                break
        out = "".join(lines)
        assert f"http://127.0.0.1:{port}/?token=printed-token-1" in out, out
        assert str((tmp_path / "d").resolve()) in out
        import httpx

        base = f"http://127.0.0.1:{port}"
        assert httpx.get(base + "/api/lab").status_code == 401
        assert httpx.get(base + "/api/lab?token=printed-token-1").status_code == 200
    finally:
        proc.kill()
        proc.wait(timeout=30)


# ---------------------------------------------------------------------------- Viser websocket
def test_viser_refusal_rules():
    acc = Access(token=None, allowed_hosts=frozenset(), ports={8000, 8080})
    ok = [("Host", "127.0.0.1:8080"), ("Origin", "http://127.0.0.1:8080")]
    assert viser_refusal(acc, ok, "/") is None
    assert "origin" in viser_refusal(acc, [ok[0], ("Origin", "http://evil.example")], "/")
    assert "host" in viser_refusal(acc, [("Host", "attacker.example:8080")], "/")
    acc.token = "viser-token-1"
    assert "token" in viser_refusal(acc, ok, "/")
    assert viser_refusal(acc, [*ok, ("Cookie", "orepack_token_8000=viser-token-1")], "/") is None
    assert viser_refusal(acc, [*ok, ("Authorization", "Bearer viser-token-1")], "/") is None
    assert viser_refusal(acc, ok, "/?token=viser-token-1") is None
    assert "token" in viser_refusal(acc, [*ok, ("Cookie", "orepack_token_8000=nope")], "/")


@pytest.fixture
def viser_lab(tmp_path, request):
    from orepack_lab.lab import Lab

    kw = getattr(request, "param", {})
    from orepack_lab.main import start_view

    lab = Lab(LabSettings(data_dir=tmp_path, viser_port=0, simulator=False, **kw))
    lab.start()
    start_view(lab)
    yield lab
    lab.stop()


def _ws(port: int, headers: dict[str, str], origin: str | None):
    """Connect like the Viser client and read its first message: ("open", None, 1) when one
    comes (Viser sends its scene at once), ("closed", code, 0) when the lab closes first."""
    import viser
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with connect(
        f"ws://127.0.0.1:{port}/",
        subprotocols=[f"viser-v{viser.__version__}"],
        additional_headers=headers,
        origin=origin,
        open_timeout=20,
    ) as ws:
        try:
            ws.recv(timeout=20)
        except ConnectionClosed as e:
            return ("closed", e.rcvd.code if e.rcvd else None, 0)
        return ("open", None, 1)


def test_viser_websocket_refuses_other_origins_and_hosts(viser_lab):
    port = viser_lab.viser.port
    own = f"http://127.0.0.1:{port}"
    assert _ws(port, {}, own)[0] == "open"
    assert _ws(port, {}, None)[0] == "open"  # a script
    state, code, n = _ws(port, {}, "http://evil.example")
    assert (state, code, n) == ("closed", 1008, 0)  # no message reached the page
    state, code, n = _ws(
        port, {"Host": f"attacker.example:{port}"}, f"http://attacker.example:{port}"
    )
    assert (state, code, n) == ("closed", 1008, 0)


@pytest.mark.parametrize("viser_lab", [{"token": "viser-token-1"}], indirect=True)
def test_viser_websocket_needs_the_token(viser_lab):
    port = viser_lab.viser.port
    own = f"http://127.0.0.1:{port}"
    assert _ws(port, {}, own)[:2] == ("closed", 1008)
    assert _ws(port, {"Cookie": "orepack_token_8000=wrong"}, own)[:2] == ("closed", 1008)
    assert _ws(port, {"Cookie": "orepack_token_8000=viser-token-1"}, own)[0] == "open"
    assert _ws(port, {"Authorization": "Bearer viser-token-1"}, None)[0] == "open"
