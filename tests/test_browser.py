"""Real browser tests in headless Chromium (``/usr/bin/chromium``, WebGL through SwiftShader):
draw and save an ore, play a human game to the end and find it on the leaderboard, open the
Viser view and see the bin rendered."""

from __future__ import annotations

import io
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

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


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A real ``orepack lab`` on free loopback ports; stopped (and its ports freed) at the end."""
    if not Path(CHROMIUM).exists():
        pytest.skip("no Chromium at /usr/bin/chromium")
    data = tmp_path_factory.mktemp("lab")
    port, vport = free_port(), free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orepack.cli",
            "lab",
            "--port",
            str(port),
            "--viser-port",
            str(vport),
            "--data-dir",
            str(data),
        ],
        cwd=ROOT,
        env=os.environ | {"OREPACK_LAB_SIMULATOR": "false"},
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
    page.mouse.click(box["x"] + 0.5 * cell, box["y"] + 0.5 * cell)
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
    page.goto(lab["base"] + "/leaderboard")
    page.locator("#table tbody tr td b", has_text="browser-player").wait_for(timeout=10_000)
    row = page.locator("#table tbody tr", has_text="browser-player").first.inner_text()
    assert f"{100 * pd:.1f} %" in row
    assert not page.errors


def _not_blank(png: bytes) -> tuple[int, float]:
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)
    colours = len(np.unique(img.reshape(-1, 3) // 8, axis=0))
    return colours, float(img.std())


def test_viser_view_renders_the_bin(lab, browser, tmp_path):
    # a small window: SwiftShader renders every pixel on the CPU (and the CPU may be busy)
    ctx = browser.new_context(viewport={"width": 900, "height": 620})
    page = ctx.new_page()
    page.set_default_timeout(120_000)
    page.goto(lab["viser"] + "/")
    page.get_by_text("New episode").wait_for()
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
