"""Real browser tests in headless Chromium (``/usr/bin/chromium``, WebGL through SwiftShader):
draw and save an ore, play a human game to the end and find it on the leaderboard, open the
Viser view and see the bin rendered; what a person sees at 1366 px and on a 390 px phone
(hidden controls hidden, nothing wider than the screen, the ore and its buttons in view on
/play, a tap that previews before a second tap drops, the final board beside the result, the
studies linked from the front page and the top bar, the Viser view legible before a step)."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.labproc import free_port, lab_cmd

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
# a cheap analysis for the replays these tests open (its quality is tested in test_analysis.py)
CHEAP_ANALYSIS = {
    "OREPACK_LAB_ANALYSIS_CANDIDATES": "2",
    "OREPACK_LAB_ANALYSIS_ROLLOUTS": "2",
    "OREPACK_LAB_ANALYSIS_HORIZON": "2",
}


def _serve_lab(data: Path, *extra: str):
    """Run ``orepack lab`` (no simulator) on free loopback ports until it answers; yield its
    addresses, then stop it with SIGINT (killed after 30 s) so its ports are freed."""
    port, vport = free_port(), free_port()
    proc = subprocess.Popen(
        lab_cmd(port, vport, data, *extra),
        cwd=ROOT,
        env=os.environ | {"OREPACK_LAB_SIMULATOR": "false"} | CHEAP_ANALYSIS,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"
    end = time.monotonic() + 120
    while time.monotonic() < end:
        if proc.poll() is not None:
            pytest.fail("the lab exited:\n" + proc.stdout.read())
        try:
            if httpx.get(base + "/api/health").status_code == 200:
                break
        except httpx.HTTPError:
            time.sleep(0.2)
    yield {"base": base, "viser": f"http://127.0.0.1:{vport}", "data": data}
    proc.send_signal(signal.SIGINT)
    try:
        proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A real ``orepack lab`` on free loopback ports; stopped (and its ports freed) at the end."""
    if not Path(CHROMIUM).exists():
        pytest.skip("no Chromium at /usr/bin/chromium")
    yield from _serve_lab(tmp_path_factory.mktemp("lab"))


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    ctx = browser.new_context(viewport={"width": 1400, "height": 950})
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.errors = errors
    yield pg
    ctx.close()


def test_draw_an_ore_and_save_it(lab, page):
    page.goto(lab["base"] + "/draw")
    canvas = page.locator("#editor")
    canvas.wait_for()
    box = canvas.bounding_box()
    cell = box["width"] / 8
    for i, j in [(2, 2), (2, 3), (3, 3), (4, 3), (4, 4)]:  # an S-shaped ore
        page.mouse.click(box["x"] + (j + 0.5) * cell, box["y"] + (i + 0.5) * cell)
    assert page.locator("#area").inner_text() == "5"
    page.fill("#name", "browser-ore")
    page.click("#save")
    page.locator("#save-msg .msg.ok").wait_for(timeout=10_000)
    page.locator('.thumb[data-name="browser-ore"]').wait_for(timeout=10_000)
    ores = httpx.get(lab["base"] + "/api/ores").json()["ores"]
    assert [o["rows"] for o in ores if o["id"] == "browser-ore"] == [["110", "010", "011"]]
    assert (lab["data"] / "user_library.json").exists()
    # a name already taken is refused on the page, not with a crash
    page.mouse.click(box["x"] + 2.5 * cell, box["y"] + 1.5 * cell)  # (1, 2): still one piece
    page.fill("#name", "browser-ore")
    page.click("#save")
    page.locator("#save-msg .msg.err").wait_for(timeout=10_000)
    assert "already" in page.locator("#save-msg").inner_text()
    assert not page.errors


# The test plays like bottom-left: the deepest landing row, then the leftmost column, found
# from the page's own state (NFM + mask), then clicks that column on the board.
PICK = """() => {
  const g = window.orepackGame, s = g.human, W = s.bin_size[1];
  let best = null;
  for (let a = 0; a < 4 * W; a++) {
    if (!s.mask[a]) continue;
    const k = Math.floor(a / W), y = a % W, col = s.nfm[k];
    let x = -1;
    for (let i = col.length - 1; i >= 0; i--) if (col[i][y] === 0) { x = i; break; }
    if (!best || x > best.x) best = { k, y, x, w: s.ore.rotations[k][0].length };
  }
  return { best, moves: s.steps, done: g.done, W };
}"""


def test_play_a_human_game_to_the_end_and_see_it_on_the_leaderboard(lab, page):
    page.goto(lab["base"] + "/play?seed=11")
    page.locator("#policy option").first.wait_for(state="attached")
    page.fill("#player", "browser-player")
    page.select_option("#library", "library1")
    page.select_option("#instance", "S-5-1")
    page.select_option("#policy", "greedy-reward")
    page.fill("#seed", "11")
    page.click("#start")
    page.wait_for_function("() => window.orepackGame && window.orepackGame.human")
    board = page.locator("#human")
    for _ in range(300):
        info = page.evaluate(PICK)
        if info["done"]:
            break
        b = info["best"]
        k_shown = page.evaluate(
            "() => parseInt(document.getElementById('rot').textContent.split('=')[1])"
        )
        for _ in range((b["k"] - k_shown) % 4):
            page.keyboard.press("q")
        box = board.bounding_box()
        cs = box["width"] / info["W"]
        c = b["y"] + (b["w"] - 1) // 2  # the page centres the ore on the pointed column
        page.mouse.click(box["x"] + (c + 0.5) * cs, box["y"] + box["height"] - 2 * cs)
        page.wait_for_function(
            f"() => window.orepackGame.done || window.orepackGame.human.steps > {info['moves']}",
            timeout=15_000,
        )
    assert page.evaluate("() => window.orepackGame.done")
    over = page.locator("#h-over")
    over.wait_for(state="visible")
    assert "agent" in over.inner_text()
    pd = page.evaluate("() => window.orepackGame.human.pd")
    assert pd > 0.5
    # game over: nothing is left to place, so the "Your ore" panel shows no ore
    assert page.locator("#cur-name").inner_text() == "—"
    cur = _rgb(page.locator("#cur").screenshot())
    assert len(np.unique(cur.reshape(-1, 3) // 16, axis=0)) <= 3  # blank, no ore cells
    # the result does not hide the final board: it is under it, every part of the board shows
    _final_board_beside_the_result(page)
    page.set_viewport_size({"width": 390, "height": 844})  # and on a phone
    page.wait_for_function(
        "() => document.getElementById('human').getBoundingClientRect().right <= 390"
    )
    over.scroll_into_view_if_needed()
    _final_board_beside_the_result(page, one_screen=True)
    page.goto(lab["base"] + "/leaderboard")
    page.locator("#table tbody tr td b", has_text="browser-player").wait_for(timeout=10_000)
    row = page.locator("#table tbody tr", has_text="browser-player").first.inner_text()
    assert f"{100 * pd:.1f} %" in row
    assert not page.errors


BOARD_AND_RESULT = """() => {
  const b = document.getElementById('human').getBoundingClientRect();
  const o = document.getElementById('h-over').getBoundingClientRect();
  const hits = [];  // what is on top at the board's centre, corners and edges' middles
  for (const fx of [0.05, 0.5, 0.95]) for (const fy of [0.05, 0.5, 0.95]) {
    const el = document.elementFromPoint(b.left + fx * b.width, b.top + fy * b.height);
    hits.push(el ? el.id : null);
  }
  return { board: [b.top, b.bottom, b.left, b.right], over: [o.top, o.bottom], hits,
           vh: innerHeight, vw: document.documentElement.clientWidth };
}"""


def _final_board_beside_the_result(page, one_screen: bool = False) -> None:
    g = page.evaluate(BOARD_AND_RESULT)
    top, bottom, left, right = g["board"]
    assert g["over"][0] >= bottom, g  # the result below the board, not over it
    assert left >= 0 and right <= g["vw"], g
    if one_screen:  # the board and the result in sight together
        assert top >= 0 and g["over"][1] <= g["vh"], g
    else:
        page.locator("#human").scroll_into_view_if_needed()
        g = page.evaluate(BOARD_AND_RESULT)
    assert set(g["hits"]) == {"human"}, g  # nothing covers any part of the board


def _not_blank(png: bytes) -> tuple[int, float]:
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)
    colours = len(np.unique(img.reshape(-1, 3) // 8, axis=0))
    return colours, float(img.std())


def _legibility(img: np.ndarray) -> dict[str, float]:
    """How an image of the Viser canvas reads: the bin floor (its centre) against the backdrop
    (the top and bottom eighths of its right half), the share of near-white pixels, the
    spread of the colours."""
    h, w, _ = img.shape
    backdrop = np.concatenate([img[: h // 8, w // 2 :], img[-h // 8 :, w // 2 :]])
    floor = img[int(0.45 * h) : int(0.55 * h), int(0.4 * w) : int(0.6 * w)]
    return {
        "contrast": float(floor.mean() - backdrop.mean()),
        "near_white": float((img.min(axis=2) >= 235).mean()),
        "std": float(img.std()),
    }


def test_viser_view_renders_the_bin(lab, browser, tmp_path):
    # a small window: SwiftShader renders every pixel on the CPU (and the CPU may be busy)
    ctx = browser.new_context(viewport={"width": 900, "height": 620})
    page = ctx.new_page()
    page.set_default_timeout(120_000)
    page.goto(lab["viser"] + "/")
    page.get_by_text("New episode").wait_for()
    # before any step: the bin stands out from its backdrop (it was near-white on white) ...
    for _ in range(40):  # the first frames come as SwiftShader renders them
        shot = page.locator("canvas").first.screenshot()
        look = _legibility(_rgb(shot))
        if look["contrast"] > 60 and look["near_white"] < 0.4:
            break
        page.wait_for_timeout(500)
    (tmp_path / "viser-first.png").write_bytes(shot)
    assert look["contrast"] > 60 and look["near_white"] < 0.4 and look["std"] > 40, look
    # ... and Viser's software-WebGL notice does not cover the view's top left
    page.get_by_text("Software WebGL rendering detected").wait_for(state="hidden", timeout=10_000)
    box = page.locator("canvas").first.bounding_box()
    on_top = page.evaluate(
        "([x, y]) => document.elementFromPoint(x, y).tagName", [box["x"] + 40, box["y"] + 40]
    )
    assert on_top == "CANVAS", on_top
    page.get_by_text("Step", exact=True).click()
    page.get_by_text("No-fit matrix per rotation").first.wait_for()
    page.wait_for_timeout(3000)
    canvas = page.locator("canvas").first
    shot = canvas.screenshot()
    (tmp_path / "viser.png").write_bytes(shot)
    colours, std = _not_blank(shot)
    assert colours > 40 and std > 10, (colours, std)
    assert page.get_by_text("PD over steps").count() >= 1
    ctx.close()


def test_viser_view_is_linked_and_embedded(lab, page):
    page.goto(lab["base"] + "/viser")
    frame = page.locator("#frame")
    frame.wait_for()
    page.wait_for_function("() => document.getElementById('frame').src.includes(':')")
    assert lab["viser"].split(":")[-1] in frame.get_attribute("src")
    assert page.locator("#open").get_attribute("href").startswith("http://")


# ---------------------------------------------------------------------------- offline docs
def _offline_page(browser):
    """A page that can reach only the lab: any other request is aborted and recorded."""
    ctx = browser.new_context(viewport={"width": 1300, "height": 900})
    outside: list[str] = []

    def route(r):
        host = r.request.url.split("/")[2] if "://" in r.request.url else ""
        if host.startswith("127.0.0.1:") or r.request.url.startswith(("data:", "blob:")):
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    ctx.route("**/*", route)
    return ctx, ctx.new_page(), outside


def test_docs_work_offline_and_list_the_routes(lab, browser):
    ctx, page, outside = _offline_page(browser)
    page.set_default_timeout(60_000)
    page.goto(lab["base"] + "/docs")
    page.locator(".opblock-summary-path").first.wait_for()
    paths = set(page.locator(".opblock-summary-path").all_inner_texts())
    paths = {p.replace("\u200b", "").strip() for p in paths}
    for p in ("/api/sessions", "/api/games/{game_id}/move", "/api/ores/perceive", "/api/lab"):
        assert p in paths, (p, paths)
    page.goto(lab["base"] + "/redoc")
    page.get_by_text("/api/games/{game_id}/move").first.wait_for(state="attached")
    assert page.get_by_text("Create Session").count() >= 1  # the operations' menu
    assert not outside, outside  # nothing came from a CDN
    ctx.close()


# ---------------------------------------------------------------------------- /play
def _rgb(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)


def test_play_against_the_agent_with_search(lab, page):
    page.goto(lab["base"] + "/play?seed=4")
    page.locator("#policy option").first.wait_for(state="attached")
    page.select_option("#policy", "greedy-reward")
    assert page.locator("#search").is_disabled()  # search is the agent's own
    page.select_option("#policy", "agent")
    page.select_option("#search", "4")
    page.click("#start")
    page.wait_for_function("() => window.orepackGame && window.orepackGame.agent")
    assert page.evaluate("() => window.orepackGame.agent.policy") == "agent + search 4"
    assert page.locator("#a-name").inner_text() == "agent + search 4"
    assert not page.errors


def test_play_chart_shows_both_lines_where_they_coincide(lab, page):
    page.goto(lab["base"] + "/play?seed=5")
    page.locator("#policy option").first.wait_for(state="attached")
    page.select_option("#policy", "greedy-reward")
    page.click("#start")
    page.wait_for_function("() => window.orepackGame && window.orepackChart")
    # the case that hid your line: both players at the same PD after every move
    page.evaluate(
        """() => { const xs = [...Array(12).keys()], ys = xs.map((i) => i / 20);
                   window.orepackChart.setData([xs, ys, ys.slice()]); }"""
    )

    def shot(you: bool, agent: bool) -> np.ndarray:
        page.evaluate(
            f"""() => {{ const c = window.orepackChart;
                c.setSeries(1, {{ show: {str(you).lower()} }});
                c.setSeries(2, {{ show: {str(agent).lower()} }}); }}"""
        )
        page.wait_for_timeout(200)
        return _rgb(page.locator("#chart canvas").first.screenshot())

    none, you, agent, both = (
        shot(False, False),
        shot(True, False),
        shot(False, True),
        shot(True, True),
    )
    # where each line alone is drawn, how much of it still shows with both drawn
    for alone in (you, agent):
        line = np.abs(alone - none).sum(axis=2) > 60
        kept = (np.abs(both - alone).sum(axis=2) < 40) & line
        assert line.sum() > 100 and kept.sum() / line.sum() > 0.3, (line.sum(), kept.sum())
    legend = page.locator("#chart .u-legend").inner_text()
    assert "you" in legend and "agent" in legend
    assert not page.errors


# ---------------------------------------------------------------------------- /draw
def test_draw_photo_default_marker_debug_image_and_stale_messages(lab, page, tmp_path):
    import cv2

    from orepack.perception import synth_ore_photo

    truth = np.array([[1, 1, 0], [0, 1, 1], [0, 1, 0]], np.uint8)
    img, expect = synth_ore_photo(truth, 40.0, 50.0, rng=3, size=(640, 400), outline="cells")
    photo = tmp_path / "ore50.png"
    cv2.imwrite(str(photo), img)
    page.goto(lab["base"] + "/draw")
    page.wait_for_function("() => document.getElementById('marker').value !== ''")
    # one default everywhere: the lab's 50 mm marker and 40 mm cell (docs/perception.md)
    assert page.input_value("#marker") == "50" and page.input_value("#unit") == "40"
    # a stale error from the last action goes when the next one starts
    page.click("#save")
    page.locator("#save-msg .msg.err").wait_for()
    page.set_input_files("#file", str(photo))
    page.click("#perceive")
    page.locator("#photo-msg .msg.ok").wait_for(timeout=30_000)
    assert page.locator("#save-msg").inner_text() == ""
    assert page.locator("#rows").text_content().split() == ["".join(map(str, r)) for r in expect]
    # what was detected, and the scale used
    page.wait_for_function(
        "() => document.getElementById('photo-debug-img').naturalWidth > 100", timeout=10_000
    )
    assert page.locator("#photo-debug").is_visible()
    scale = page.locator("#photo-scale").inner_text()
    assert "marker 50 mm" in scale and "px/mm" in scale and "cell 40 mm" in scale
    # a wrong marker size is visible in the scale line
    page.fill("#marker", "40")
    page.click("#perceive")
    page.wait_for_function(
        "() => document.getElementById('photo-scale').textContent.includes('marker 40 mm')",
        timeout=30_000,
    )
    assert page.locator("#rows").text_content().split() != ["".join(map(str, r)) for r in expect]
    # and the photo message goes when the editor is touched
    page.set_input_files("#file", [])
    page.click("#perceive")
    page.locator("#photo-msg .msg.err").wait_for()
    assert not page.locator("#photo-debug").is_visible()
    box = page.locator("#editor").bounding_box()
    page.mouse.click(box["x"] + 5, box["y"] + 5)
    assert page.locator("#photo-msg").inner_text() == ""
    assert not page.errors


# ---------------------------------------------------------------------------- token
@pytest.fixture(scope="module")
def token_lab(tmp_path_factory):
    """A lab started with --token (as it is off loopback), on free loopback ports."""
    if not Path(CHROMIUM).exists():
        pytest.skip("no Chromium at /usr/bin/chromium")
    token = "browser-token-0123456789"
    for lab in _serve_lab(tmp_path_factory.mktemp("tlab"), "--token", token):
        yield lab | {"token": token}


@pytest.mark.slow  # a second lab with Viser: about 30 s on two busy cores
def test_token_url_opens_the_pages_and_the_viser_view(token_lab, browser):
    ctx = browser.new_context(viewport={"width": 900, "height": 620})
    page = ctx.new_page()
    page.set_default_timeout(120_000)
    # without the token: the page asks for it, and the Viser websocket is refused
    r = page.goto(token_lab["base"] + "/play")
    assert r.status == 401 and page.locator("input[name=token]").count() == 1
    page.goto(token_lab["viser"] + "/")
    page.wait_for_timeout(4000)
    assert page.get_by_text("New episode").count() == 0
    # the printed address: the token goes into a cookie and out of the address bar
    page.goto(token_lab["base"] + f"/play?token={token_lab['token']}")
    assert page.url == token_lab["base"] + "/play"
    page.locator("#policy option").first.wait_for(state="attached")
    page.goto(token_lab["base"] + "/")  # the script example says how to send the token
    page.locator("#token-line").wait_for(state="visible")
    assert "Authorization: Bearer" in page.locator("#token-line").inner_text()
    # the same cookie lets the Viser view (another port, same host) connect
    page.goto(token_lab["base"] + "/viser")
    frame = page.frame_locator("#frame")
    frame.get_by_text("New episode").wait_for()
    ctx.close()


LAYOUT = """() => {
  const vw = document.documentElement.clientWidth;
  const nav = document.querySelector('.nav');
  const links = [...nav.querySelectorAll('a')].map(a => a.getBoundingClientRect());
  return {
    vw, sw: document.documentElement.scrollWidth,
    nav_clipped: nav.scrollWidth > nav.clientWidth || links.some(r => r.right > vw || r.left < 0),
    links: links.length,
  };
}"""


def test_pages_fit_a_390_px_phone(lab, browser, replay_id):
    """/play at a 390 px viewport scrolled sideways and the nav clipped, and /replay was
    1286 px wide: every page now fits the width, the nav wraps, and a game starts with boards
    that fit."""
    ctx = browser.new_context(viewport={"width": 390, "height": 844})
    pg = ctx.new_page()
    try:
        for path in ("/play", "/", "/draw", "/leaderboard", "/study/new", f"/replay/{replay_id}"):
            pg.goto(lab["base"] + path)
            pg.locator(".nav a").first.wait_for()
            _what_a_stranger_sees(pg, path)
            if path.startswith("/replay/"):
                for board in ("#human", "#agent"):
                    box = pg.locator(board).bounding_box()
                    assert box["x"] >= 0 and box["x"] + box["width"] <= 390, (board, box)
            if path == "/play":
                pg.locator("#policy option").first.wait_for(state="attached")
                pg.select_option("#policy", "bottom-left")
                pg.click("#start")
                pg.wait_for_function("() => window.orepackGame && window.orepackGame.human")
            out = pg.evaluate(LAYOUT)
            assert out["sw"] <= out["vw"] == 390, (path, out)
            assert not out["nav_clipped"] and out["links"] >= 4, (path, out)
    finally:
        ctx.close()


# ---------------------------------------------------------------------------- what each sees
def _finished_game(base: str, client: str = "browser-replay-01") -> str:
    """An ordinary game played to its end through the API (the first allowed action each
    move, against bottom-left): its id."""
    with httpx.Client(base_url=base, headers={"X-Orepack-Client": client}, timeout=30) as c:
        g = c.post(
            "/api/games",
            json={
                "player": "replayer",
                "library": "library1",
                "instance": "S-5-1",
                "policy": "bottom-left",
                "seed": 2,
            },
        ).json()
        while not g["done"]:
            s = g["human"]
            a = [i for i, ok in enumerate(s["mask"]) if ok][0]
            W = s["bin_size"][1]
            g = c.post(f"/api/games/{g['id']}/move", json={"rotation": a // W, "column": a % W})
            g = g.json()
        return g["id"]


@pytest.fixture(scope="module")
def replay_id(lab):
    return _finished_game(lab["base"])


SHOWN_HIDDEN = """() => [...document.querySelectorAll('[hidden]')]
  .filter((e) => e.getClientRects().length > 0).map((e) => e.id || e.className || e.tagName)"""


def _what_a_stranger_sees(pg, path: str) -> None:
    """No element with the hidden attribute shows; on an ordinary game's replay no Study
    link; on the new-study form no delete button and no empty plot or result cards."""
    assert pg.evaluate(SHOWN_HIDDEN) == [], path
    if path.startswith("/replay/"):
        pg.locator("#moves tbody tr").first.wait_for()
        assert pg.get_by_role("link", name="Study", exact=True).count() == 0
        assert pg.get_by_role("link", name="Leaderboard", exact=True).first.is_visible()
    if path == "/study/new":
        pg.locator("#c-policy option").first.wait_for(state="attached")
        assert pg.locator("#create").is_visible()
        assert pg.get_by_role("button", name="Delete study").count() == 0
        assert not pg.locator("#plots").is_visible() and not pg.locator("#results").is_visible()


def test_hidden_controls_stay_hidden(lab, browser, replay_id):
    """lab.css set display on .btn and .grid with no [hidden] rule, so /study/new showed
    "Delete study" and empty plot cards, and an ordinary replay a "Study" button to '#'
    (at 390 px: test_pages_fit_a_390_px_phone)."""
    ctx = browser.new_context(viewport={"width": 1366, "height": 768})
    pg = ctx.new_page()
    try:
        for path, ready in (
            ("/", "#kv .k"),
            ("/play", "#policy option"),
            ("/draw", "#editor"),
            ("/leaderboard", ".nav a.active"),
            ("/study/new", "#c-policy option"),
            (f"/replay/{replay_id}", "#moves tbody tr"),
        ):
            pg.goto(lab["base"] + path)
            pg.locator(ready).first.wait_for(state="attached")
            _what_a_stranger_sees(pg, path)
    finally:
        ctx.close()


@pytest.mark.parametrize("width", [1366, 390])
def test_the_front_page_and_the_top_bar_lead_to_the_studies(lab, browser, width):
    ctx = browser.new_context(viewport={"width": width, "height": 844})
    pg = ctx.new_page()
    try:
        pg.goto(lab["base"] + "/")
        card = pg.locator("main a.tool", has_text="Studies")
        assert card.is_visible() and card.get_attribute("href") == "/study/new"
        nav = pg.locator(".nav a", has_text="Studies")
        nav.wait_for()
        box = nav.bounding_box()
        assert box["x"] >= 0 and box["x"] + box["width"] <= width
        nav.click()
        pg.wait_for_url("**/study/new")
        pg.locator("#create").wait_for()
        # the top bar marks where one is, on a study's own page too
        assert "active" in pg.locator(".nav a", has_text="Studies").get_attribute("class")
    finally:
        ctx.close()


IN_VIEW = """(ids) => ids.map((id) => {
  const el = document.getElementById(id), r = el.getBoundingClientRect();
  const hit = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
  return { id, seen: r.top >= 0 && r.bottom <= innerHeight && r.left >= 0
                     && r.right <= document.documentElement.clientWidth,
           uncovered: !!hit && (hit === el || el.contains(hit)) };
})"""

# the colour drawn at a cell of the human board, read from the canvas
CELL_RGB = """([x, y]) => {
  const c = document.getElementById('human'), [L, W] = window.orepackGame.human.bin_size;
  const f = c.width / W;  // bitmap pixels per cell; the column hints sit above the bin
  const d = c.getContext('2d').getImageData(Math.floor((y + 0.5) * f),
                                            Math.floor(c.height - (L - x - 0.5) * f), 1, 1).data;
  return [d[0], d[1], d[2]];
}"""

FLOOR = (248, 250, 252)  # an empty cell (#f8fafc)
GHOST = (142, 204, 200)  # the preview over an empty cell: rgba(13, 148, 136, 0.45) on FLOOR


def _is_ghost(rgb) -> bool:
    return all(abs(a - b) <= 12 for a, b in zip(rgb, GHOST, strict=True))


def test_play_on_a_phone_keeps_the_ore_in_view_and_a_tap_previews(lab, browser):
    """On /play at 390 px after Start, the ore, the rotate buttons and Drop were below the
    screen under a 139 px sticky bar, and a tap dropped at once: the board and its controls
    now share one screen, a first tap previews and a second tap on it drops."""
    ctx = browser.new_context(
        viewport={"width": 390, "height": 844},
        device_scale_factor=2,
        is_mobile=True,
        has_touch=True,
    )
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    controls = ["human", "cur", "rot-ccw", "rot-cw", "drop"]
    try:
        pg.goto(lab["base"] + "/play?seed=7")
        pg.locator("#policy option").first.wait_for(state="attached")
        pg.select_option("#instance", "S-5-1")
        pg.select_option("#policy", "bottom-left")
        pg.tap("#start")
        pg.wait_for_function("() => window.orepackGame && window.orepackGame.human")
        pg.wait_for_timeout(300)  # the scroll to the board
        for c in pg.evaluate(IN_VIEW, controls):
            assert c["seen"] and c["uncovered"], c
        # the rotate buttons turn the ore shown (and stay where they are)
        pg.tap("#rot-cw")
        assert pg.locator("#rot").inner_text().startswith("k = 3")
        pg.tap("#rot-ccw")
        assert pg.locator("#rot").inner_text().startswith("k = 0")
        board = pg.locator("#human")
        for move in range(2):
            info = pg.evaluate(PICK)
            b = info["best"]
            for _ in range(b["k"]):
                pg.tap("#rot-ccw")
            rows = pg.evaluate(f"() => window.orepackGame.human.ore.rotations[{b['k']}]")
            cell = next(
                (b["x"] + i, b["y"] + j)  # b["x"]: the landing row of the ore's top
                for i, r in enumerate(rows)
                for j, v in enumerate(r)
                if v == "1"
            )
            box = board.bounding_box()
            cs = box["width"] / info["W"]
            c = b["y"] + (b["w"] - 1) // 2  # the page centres the ore on the tapped column
            at = {"x": (c + 0.5) * cs, "y": box["height"] - 2 * cs}
            board.tap(position=at)  # the first tap previews: nothing is sent
            pg.wait_for_timeout(150)
            assert pg.evaluate("() => window.orepackGame.human.steps") == info["moves"]
            assert _is_ghost(pg.evaluate(CELL_RGB, list(cell))), pg.evaluate(CELL_RGB, list(cell))
            assert "tap again" in pg.locator("#h-status").inner_text()
            if move == 0:
                board.tap(position=at)  # a second tap on the preview drops the ore
            else:
                pg.tap("#drop")  # or the Drop button
            pg.wait_for_function(
                f"() => window.orepackGame.human.steps > {info['moves']}", timeout=15_000
            )
            rgb = pg.evaluate(CELL_RGB, list(cell))
            assert not _is_ghost(rgb) and tuple(rgb) != FLOOR, rgb  # the ore is there now
            for c in pg.evaluate(IN_VIEW, controls):
                assert c["seen"] and c["uncovered"], c
        assert pg.evaluate("() => document.documentElement.scrollWidth") <= 390
        assert not errors
    finally:
        ctx.close()
