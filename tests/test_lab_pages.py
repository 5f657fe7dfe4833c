"""What the pages read right without a browser: /docs and /redoc load only the lab's own
assets, a photo is read with the lab's default cell and marker sizes (one default, 40 and
50 mm, the same as docs/perception.md) and comes back with its debug image and scale."""

from __future__ import annotations

import base64
import re

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from orepack_lab.main import create_app
from orepack_lab.routers.pages import STATIC_DIR
from orepack_lab.settings import PERCEIVE_MARKER_MM, PERCEIVE_UNIT_MM, LabSettings


@pytest.fixture
def client(tmp_path):
    with TestClient(create_app(LabSettings(data_dir=tmp_path, viser=False))) as c:
        yield c


def test_docs_pages_use_only_local_assets(client):
    for path in ("/docs", "/redoc"):
        r = client.get(path)
        assert r.status_code == 200
        assert not re.findall(r"https?://", r.text), path  # no CDN
        assets = re.findall(r'(?:src|href)="([^"]+)"', r.text)
        assert assets and all(a.startswith("/static/") for a in assets), assets
        for a in assets:
            assert client.get(a).status_code == 200, a
        csp = r.headers["content-security-policy"]
        assert "default-src 'self'" in csp and "img-src 'self' data:" in csp


def _photo(marker_mm: float) -> tuple[bytes, list[str]]:
    from orepack.perception import synth_ore_photo

    truth = np.array([[1, 1, 0], [0, 1, 1], [0, 1, 0]], np.uint8)
    img, expect = synth_ore_photo(truth, 40.0, marker_mm, rng=3, size=(640, 400), outline="cells")
    return cv2.imencode(".png", img)[1].tobytes(), ["".join(map(str, r)) for r in expect]


def test_one_default_for_the_photo_settings(client):
    assert (PERCEIVE_UNIT_MM, PERCEIVE_MARKER_MM) == (40.0, 50.0)
    d = client.get("/api/lab").json()["perception_defaults"]
    assert d == {"unit_mm": 40.0, "marker_mm": 50.0}
    # the page takes them from the lab: no second default in its HTML
    html = (STATIC_DIR / "draw.html").read_text()
    assert re.search(r'id="marker"[^>]*value=', html) is None
    assert re.search(r'id="unit"[^>]*value=', html) is None
    # a 50 mm photo read without settings comes back right (a 40 mm default gave 2x2)
    data, expect = _photo(50.0)
    files = {"file": ("ore.png", data, "image/png")}
    r = client.post("/api/ores/perceive", files=files, data={"kind": "ore"})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["rows"] == expect
    assert out["scale"]["marker_mm"] == 50.0 and out["scale"]["unit_mm"] == 40.0
    assert out["scale"]["marker_px"] > 10 and out["scale"]["px_per_mm"] > 0
    assert "debug_png" not in out  # only when asked


def test_perceive_returns_the_debug_image_and_scale(client):
    data, expect = _photo(50.0)
    files = {"file": ("ore.png", data, "image/png")}
    form = {"kind": "ore", "marker_mm": "40", "debug": "true"}
    out = client.post("/api/ores/perceive", files=files, data=form).json()
    assert out["rows"] != expect  # the wrong marker size ...
    assert out["scale"]["marker_mm"] == 40.0  # ... is visible in the scale
    head, b64 = out["debug_png"].split(",", 1)
    assert head == "data:image/png;base64"
    img = cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[1] == 640 and img.shape[0] == 400
    # the debug image draws on the photo (marker outline in green, grid in orange)
    photo = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(img.astype(int) - photo.astype(int)).sum(axis=2).astype(bool).mean() > 0.01
    green = (img[:, :, 1] > 200) & (img[:, :, 0] < 60) & (img[:, :, 2] < 60)
    assert green.sum() > 50


def test_csv_guards_free_text_and_keeps_ids_that_open_the_replay(client):
    """The spreadsheet guard turned a game id starting with '-' into "'-...", which no longer
    opened /replay: it now touches the player's name (free text) only."""
    import csv
    import io

    from orepack_lab.results import RESULT_COLUMNS, results_csv

    gid = "-Zq3_x-8AbCdEfGhIjKlMn"  # ids are URL-safe base64: '-' and '_' among the letters
    row = dict.fromkeys(RESULT_COLUMNS) | {
        "game": gid,
        "player": "=HYPERLINK(1)",
        "seed_index": 0,
        "seed": 3,
        "human_pd": 0.5,
        "agent_pd": 0.75,
        "difference": -0.25,
    }
    out = list(csv.DictReader(io.StringIO(results_csv([row]))))[0]
    assert out["game"] == gid  # intact
    assert out["player"] == "'=HYPERLINK(1)"  # a formula typed as a name stays text
    assert out["difference"] == "-0.25" and out["seed"] == "3"  # numbers are numbers
    assert out["accuracy"] == ""
    # the id as the CSV has it opens the replay page and reaches the API (an unknown game)
    r = client.get(f"/replay/{out['game']}")
    assert r.status_code == 200 and "replay.js" in r.text
    assert client.get(f"/api/games/{out['game']}/analysis").status_code == 404
