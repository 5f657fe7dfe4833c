"""The lab under hostile input: no request gives a 5xx, every error has the one documented
shape (``{"detail": str}`` plus ``errors`` on a failed validation), every status a route can
answer is in the OpenAPI schema. Each finding of the review that broke the lab has a test
here; schemathesis and a hypothesis fuzz cover the rest."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from orepack.ores import parse_bin
from orepack_lab.main import create_app
from orepack_lab.settings import LabSettings
from tests.labproc import free_port

A = {"X-Orepack-Client": "client-hostile-a"}


def make_client(tmp_path: Path, **kw) -> TestClient:
    kw.setdefault("viser", False)
    return TestClient(create_app(LabSettings(data_dir=tmp_path, **kw)))


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with make_client(tmp_path_factory.mktemp("hostile")) as c:
        yield c


def post_raw(c: TestClient, path: str, text: str, headers=A):
    """POST a body written by hand (lone surrogates and NaN are valid in Python's JSON)."""
    return c.post(
        path, content=text.encode(), headers=headers | {"content-type": "application/json"}
    )


def assert_error_shape(r, status: int | None = None) -> dict:
    assert r.status_code < 500, (r.status_code, r.text)
    if status is not None:
        assert r.status_code == status, r.text
    body = json.loads(r.content)  # strict JSON: no NaN, encodable
    assert isinstance(body["detail"], str) and body["detail"]
    assert set(body) <= {"detail", "errors"}
    for e in body.get("errors") or []:
        assert set(e) == {"loc", "msg"} and isinstance(e["msg"], str)
    return body


# ---------------------------------------------------------------------------- findings
SURROGATE_BODIES = [
    ("/api/sessions", '{"library": "\\ud800"}'),
    ("/api/sessions", '{"instance": "\\ud800"}'),
    ("/api/sessions", '{"bin": "\\udfff"}'),
    ("/api/sessions", '{"mode": "\\ud800"}'),
    ("/api/sessions", '{"policy": "\\ud800"}'),
    ("/api/sessions", '{"\\ud800": 1}'),
    ("/api/games", '{"player": "\\ud800"}'),
    ("/api/games", '{"\\udc00x": "y"}'),
    ("/api/ores", '{"name": "\\ud800", "rows": ["1"]}'),
    ("/api/ores", '{"name": "a", "rows": ["\\ud800"]}'),
]


@pytest.mark.parametrize(("path", "text"), SURROGATE_BODIES)
def test_lone_surrogates_anywhere_are_a_422(client, path, text):
    """A lone surrogate made the 422 itself fail to encode (500)."""
    assert_error_shape(post_raw(client, path, text), 422)


@pytest.mark.parametrize("value", ["NaN", "Infinity", "-Infinity"])
def test_nan_and_infinity_in_numbers_are_a_422(client, value):
    """NaN was echoed in the 422 and JSON encoding failed (500), even for unknown ids."""
    sid = client.post("/api/sessions", json={"policy": "bottom-left"}, headers=A).json()["id"]
    for path, text in (
        ("/api/sessions", f'{{"seed": {value}}}'),
        ("/api/games", f'{{"seed": {value}}}'),
        (f"/api/sessions/{sid}/step", f'{{"action": {value}}}'),
        ("/api/sessions/no-such-id/step", f'{{"action": {value}}}'),
        ("/api/games/no-such-id/move", f'{{"rotation": {value}, "column": 0}}'),
        ("/api/games/no-such-id/move", f'{{"rotation": 0, "column": {value}}}'),
    ):
        assert_error_shape(post_raw(client, path, text), 422)


NON_ASCII_BINS = ["²x5", "20x²", "١٢x١٢", "２０x２０", "1\u0662x12"]


@pytest.mark.parametrize("text", NON_ASCII_BINS)
def test_bins_take_ascii_digits_only(client, text, capsys):
    """'²x5' was a 500 (int() fails after isdigit() said yes); '١٢x١٢' was taken as 12x12."""
    with pytest.raises(ValueError, match="not of the form LxW"):
        parse_bin(text)
    body = assert_error_shape(client.post("/api/sessions", json={"bin": text}, headers=A), 422)
    assert "LxW" in body["detail"]
    ok, png = cv2.imencode(".png", np.full((32, 32, 3), 255, np.uint8))
    r = client.post(
        "/api/ores/perceive",
        files={"file": ("b.png", png.tobytes(), "image/png")},
        data={"kind": "bin", "bin": text},
        headers=A,
    )
    assert "LxW" in assert_error_shape(r, 422)["detail"]
    from orepack.cli import main

    assert main(["evaluate", "--policy", "random", "--library", "library1", "--bin", text]) == 2
    assert "LxW" in capsys.readouterr().err


def test_a_bin_with_many_digits_is_out_of_range_not_a_crash():
    with pytest.raises(ValueError, match="out of range"):
        parse_bin("9" * 5000 + "x2")


@pytest.mark.parametrize("name", [".", "..", " .. ", "..."])
def test_ore_names_of_dots_are_refused(client, name):
    """'.' and '..' were saved and then could never be deleted (the browser normalises
    DELETE /api/ores/.. away)."""
    body = assert_error_shape(client.post("/api/ores", json={"name": name, "rows": ["1"]}), 422)
    assert "dots" in body["detail"]


@pytest.mark.parametrize("rows", [["101"], ["10", "01"], ["110", "000", "011"]])
def test_an_ore_in_pieces_is_refused(client, rows):
    body = assert_error_shape(client.post("/api/ores", json={"name": "pieces", "rows": rows}), 422)
    assert "one piece" in body["detail"]
    assert client.post("/api/ores", json={"name": "ell", "rows": ["10", "11"]}).status_code == 201
    assert client.delete("/api/ores/ell").status_code == 204


def test_bounds_of_action_rotation_column_are_in_the_schema(client):
    comp = client.get("/openapi.json").json()["components"]["schemas"]
    action = next(s for s in comp["StepRequest"]["properties"]["action"]["anyOf"] if "type" in s)
    assert action.get("minimum") == 0 and action.get("maximum") == 2047
    mv = comp["MoveRequest"]["properties"]
    assert (mv["rotation"]["minimum"], mv["rotation"]["maximum"]) == (0, 3)
    assert (mv["column"]["minimum"], mv["column"]["maximum"]) == (0, 511)


ROUTE_STATUSES = {
    ("/api/sessions", "post"): {400, 404, 413, 422, 429},
    ("/api/sessions/{session_id}", "get"): {404, 422},
    ("/api/sessions/{session_id}/step", "post"): {400, 404, 409, 413, 422},
    ("/api/sessions/{session_id}/reset", "post"): {400, 404, 413, 422},
    ("/api/sessions/{session_id}", "delete"): {400, 404, 413},
    ("/api/games", "post"): {400, 404, 413, 422, 429},
    ("/api/games/{game_id}", "get"): {404},
    ("/api/games/{game_id}/move", "post"): {400, 404, 409, 413, 422},
    ("/api/ores", "post"): {400, 409, 413, 422},
    ("/api/ores/{name}", "delete"): {400, 404, 413},
    ("/api/ores/perceive", "post"): {400, 413, 415, 422, 503},
}


def test_every_status_is_documented_with_the_error_shape(client):
    """27 contract failures: undocumented codes and 'detail' string vs array."""
    spec = client.get("/openapi.json").json()
    err = spec["components"]["schemas"]["ErrorBody"]
    assert err["properties"]["detail"]["type"] == "string"
    for (path, method), codes in ROUTE_STATUSES.items():
        responses = spec["paths"][path][method]["responses"]
        for code in codes:
            ref = responses[str(code)]["content"]["application/json"]["schema"]["$ref"]
            assert ref.endswith("/ErrorBody"), (path, method, code)
    assert "HTTPValidationError" not in spec["components"]["schemas"]


def test_middleware_refusals_have_the_same_shape(client):
    r = client.post("/api/sessions", content=b"{" + b" " * 300_000 + b"}", headers=A)
    assert_error_shape(r, 413)
    assert_error_shape(client.get("/api/no-such-route"), 404)
    r = client.put("/api/ores/perceive")
    assert_error_shape(r, 405)
    assert r.headers["allow"] == "POST"


# ---------------------------------------------------------------------------- fuzz
def _chars() -> st.SearchStrategy[str]:
    # every code point, lone surrogates included (hypothesis leaves them out by default)
    return st.characters(min_codepoint=0, max_codepoint=0x10FFFF, exclude_categories=())


JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(_chars(), max_size=12)
    | st.sampled_from(["library1", "S-5-1", "20x20", "²x5", "op2s", "human", "random", ".."]),
    lambda inner: (
        st.lists(inner, max_size=3)
        | st.dictionaries(st.text(_chars(), max_size=4), inner, max_size=3)
    ),
    max_leaves=6,
)

FIELDS = {
    "/api/sessions": ["library", "instance", "bin", "mode", "policy", "seed"],
    "/api/games": ["library", "instance", "mode", "seed", "policy", "player"],
    "step": ["action"],
    "move": ["rotation", "column"],
    "/api/ores": ["name", "rows", "kind"],
}


@pytest.mark.slow
@settings(
    max_examples=150,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    route=st.sampled_from(sorted(FIELDS)),
    body=st.dictionaries(
        st.sampled_from(sum(FIELDS.values(), [])) | st.text(_chars(), max_size=4),
        JSON_VALUES,
        max_size=4,
    ),
)
def test_fuzz_every_body_field_with_arbitrary_json(client, route, body):
    """Arbitrary JSON values (NaN, huge integers, surrogates, nesting) in every field of every
    JSON body: never a 5xx, always the error shape."""
    if route in ("step", "move"):
        ids = _ids(client)
        path = (
            f"/api/sessions/{ids['session']}/step"
            if route == "step"
            else f"/api/games/{ids['game']}/move"
        )
    else:
        path = route
    text = json.dumps(body, ensure_ascii=True, allow_nan=True)
    r = post_raw(client, path, text, headers={"X-Orepack-Client": "client-fuzz-01"})
    if r.status_code >= 400:
        assert_error_shape(r)
    else:
        json.loads(r.content)
    if route == "/api/ores" and r.status_code == 201:
        assert client.delete(f"/api/ores/{r.json()['ore']['id']}").status_code == 204


_IDS: dict[int, dict[str, str]] = {}


def _ids(client) -> dict[str, str]:
    h = {"X-Orepack-Client": "client-fuzz-01"}
    ids = _IDS.get(id(client))
    ok = ids and client.get(f"/api/sessions/{ids['session']}", headers=h).status_code == 200
    if not ok:
        s = client.post("/api/sessions", json={"policy": "bottom-left"}, headers=h).json()
        g = client.post("/api/games", json={"policy": "bottom-left"}, headers=h).json()
        ids = _IDS[id(client)] = {"session": s["id"], "game": g["id"]}
    return ids


# ---------------------------------------------------------------------------- schemathesis
@pytest.fixture(scope="module")
def live_lab(tmp_path_factory):
    """The lab served by uvicorn on 127.0.0.1 (a free port) in a thread of this process."""
    import uvicorn

    port = free_port()
    app = create_app(LabSettings(data_dir=tmp_path_factory.mktemp("st"), viser=False, port=port))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    t = threading.Thread(target=server.run, daemon=True)
    t.start()
    deadline = time.monotonic() + 60
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    t.join(timeout=10)


@pytest.mark.slow
def test_schemathesis_finds_no_server_error_and_no_contract_failure(live_lab, tmp_path):
    """Every operation of /openapi.json with every check (``--checks all``), bounded (seed 1,
    8 examples per operation, the coverage and fuzzing phases, one worker; about 6 s):
    zero server errors, zero contract failures (before: 27 failures, undocumented codes,
    ``detail`` string vs array, no bounds).

    ``positive_data_acceptance`` (every schema-valid request accepted) runs too, with the
    repository's ``schemathesis.toml``: it allows, per operation, only the documented
    rejections a static schema cannot carry, each with its reason there: 410 for a session
    or game the lab let go (the fuzzer's own per-client cap evicts them), 422 where a setup
    names what the running lab has or ties its fields together (library, instance, bin,
    policy, search, a player's name), 413 for a session's bin and policy over what one
    request may take, 422 for ore rows of unequal length, 415 and 422 for a file that is no
    PNG or JPEG and a photo perception cannot read.
    """
    exe = Path(sys.executable).with_name("schemathesis")
    if not exe.exists():
        pytest.skip("schemathesis is not installed (pip install -e '.[test]')")
    config = Path(__file__).resolve().parents[1] / "schemathesis.toml"
    cmd = [
        str(exe),
        f"--config-file={config}",
        "run",
        f"{live_lab}/openapi.json",
        "--seed=1",
        "--max-examples=8",
        "--phases=coverage,fuzzing",
        "--workers=1",
        "--checks=all",
        "--header=X-Orepack-Client: schemathesis-01",
        "--no-color",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    tail = r.stdout[-6000:] + r.stderr[-2000:]
    assert r.returncode == 0, tail
    assert "Configuration:" in r.stdout and str(config) in r.stdout, tail  # it was read
    assert "Tested:" in r.stdout, tail
    assert "failures" not in r.stdout.split("SUMMARY")[-1].lower(), tail
