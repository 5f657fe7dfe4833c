"""The study, play-in-a-study, replay and leaderboard pages in headless Chromium against a real
``orepack lab``: no page or console errors, no request leaving the lab; the study's results
survive the lab being killed with SIGKILL and started again."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from tests.labproc import free_port, lab_cmd
from tests.test_browser import ARGS, CHROMIUM, PICK

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parent.parent
CHEAP = {  # a cheap analysis: the lab's own settings are timed in tests/test_analysis.py
    "OREPACK_LAB_ANALYSIS_CANDIDATES": "2",
    "OREPACK_LAB_ANALYSIS_ROLLOUTS": "4",
    "OREPACK_LAB_ANALYSIS_HORIZON": "3",
    "OREPACK_LAB_SIMULATOR": "false",
    "OMP_NUM_THREADS": "1",
}


def start_lab(data: Path) -> tuple[subprocess.Popen, str]:
    port, vport = free_port(), free_port()
    proc = subprocess.Popen(
        lab_cmd(port, vport, data),
        cwd=ROOT,
        env=os.environ | CHEAP,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    end = time.monotonic() + 120
    while time.monotonic() < end:
        if proc.poll() is not None:
            pytest.fail("the lab exited")
        try:
            if httpx.get(base + "/api/health").status_code == 200:
                return proc, base
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    pytest.fail("the lab did not start")


def stop(proc: subprocess.Popen, sig=signal.SIGINT) -> None:
    proc.send_signal(sig)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture
def offline(tmp_path):
    """A Chromium context that can reach only the lab (other requests aborted and recorded),
    with its page errors and console errors recorded."""
    if not Path(CHROMIUM).exists():
        pytest.skip("no Chromium at /usr/bin/chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        ctx = b.new_context(viewport={"width": 1400, "height": 950})
        outside: list[str] = []

        def route(r):
            url = r.request.url
            host = url.split("/")[2] if "://" in url else ""
            if host.startswith("127.0.0.1:") or url.startswith(("data:", "blob:")):
                r.continue_()
            else:
                outside.append(url)
                r.abort()

        ctx.route("**/*", route)
        page = ctx.new_page()
        page.set_default_timeout(60_000)
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        yield ctx, page, outside, errors
        ctx.close()
        b.close()


def _client_cookie(ctx) -> dict[str, str]:
    return {c["name"]: c["value"] for c in ctx.cookies() if c["name"] == "orepack_client"}


def test_study_play_results_replay_pages_and_a_kill_9(tmp_path, offline):
    ctx, page, outside, errors = offline
    proc, base = start_lab(tmp_path / "lab")
    try:
        # create a study on its page
        page.goto(base + "/study/new")
        page.locator("#c-policy option").first.wait_for(state="attached")
        page.fill("#c-name", "browser study")
        page.select_option("#c-library", "library1")
        page.select_option("#c-instance", "S-20-1")
        page.select_option("#c-policy", "greedy-reward")
        page.fill("#c-seeds", "21, 22")
        page.click("#c-go")
        page.wait_for_url("**/study/*")
        page.wait_for_function("() => window.orepackStudy && window.orepackResults")
        sid = page.evaluate("() => window.orepackStudy.id")
        assert page.input_value("#share") == f"{base}/study/{sid}"
        assert page.locator("#delete").is_visible()  # the creator may delete it
        # play its first seed from the study page
        page.fill("#player", "browser-p")
        page.click("#play")
        page.wait_for_url("**/play?study=*")
        page.locator("#setup-msg .msg.info").wait_for()
        assert page.locator("#seed").is_hidden()
        page.click("#start")
        page.wait_for_function("() => window.orepackGame && window.orepackGame.human")
        # the study's seed (21) stays hidden until the game ends (fair play)
        assert page.evaluate("() => window.orepackGame.human.seed") is None
        info = page.evaluate(PICK)  # one move by clicking, as a person plays
        b = info["best"]
        for _ in range(b["k"] % 4):
            page.keyboard.press("q")
        box = page.locator("#human").bounding_box()
        cs = box["width"] / info["W"]
        page.mouse.click(
            box["x"] + (b["y"] + (b["w"] - 1) // 2 + 0.5) * cs, box["y"] + box["height"] - 2 * cs
        )
        page.wait_for_function("() => window.orepackGame.human.steps > 0", timeout=15_000)
        # the rest of the game through the API, as this browser's client
        gid = page.evaluate("() => window.orepackGame.id")
        with httpx.Client(base_url=base, cookies=_client_cookie(ctx)) as c:
            g = c.get(f"/api/games/{gid}").json()
            while not g["done"]:
                h = g["human"]
                W = h["bin_size"][1]
                a = h["mask"].index(True)
                g = c.post(
                    f"/api/games/{gid}/move", json={"rotation": a // W, "column": a % W}
                ).json()
        # the study page: results, plots, the game's accuracy once analysed
        page.goto(f"{base}/study/{sid}")
        page.wait_for_function(
            "() => window.orepackResults && window.orepackResults.rows.length === 1 && "
            "window.orepackResults.analysis_pending === 0",
            timeout=120_000,
        )
        res = page.evaluate("() => window.orepackResults")
        assert res["rows"][0]["game"] == gid and res["rows"][0]["accuracy"] is not None
        assert page.locator("#rows tbody tr").count() == 1
        assert page.locator("#pd-plot polyline").count() == 2  # humans' median, the agent
        assert page.locator("#pd-plot polygon").count() == 1  # the humans' band
        assert page.locator("#seed-plot circle").count() == 1
        assert "browser-p" in page.locator("#summary").inner_text()
        page.screenshot(path=str(tmp_path / "study.png"), full_page=True)
        # its replay, from the results
        page.click(f'#rows a[href="/replay/{gid}"]')
        page.wait_for_function(
            "() => window.orepackReplay && window.orepackReplay.status === 'done'"
        )
        n = page.evaluate("() => window.orepackReplay.game.human.placements.length")
        assert page.locator("#moves tbody tr").count() == n
        assert page.locator("#moves tbody .pill").count() == n  # a grade per move
        assert page.locator("#loss-plot rect").count() == n
        page.keyboard.press("ArrowRight")
        assert page.locator("#pos").inner_text() == f"move 2 of {n}"
        assert any(
            gr in page.locator("#verdict").inner_text()
            for gr in ("best", "good", "inaccuracy", "mistake", "blunder")
        )
        page.keyboard.press("End")
        assert page.locator("#pos").inner_text() == f"move {n} of {n}"
        assert page.locator("#accuracy").inner_text().endswith("%")
        page.keyboard.press("Home")
        page.keyboard.press("ArrowRight")
        page.screenshot(path=str(tmp_path / "replay.png"), full_page=True)
        # the leaderboard links the game to its replay
        page.goto(base + "/leaderboard")
        page.locator(f'#table a[href="/replay/{gid}"]').wait_for()
        me = _client_cookie(ctx)  # the study's creator and the game's player
        before = httpx.get(f"{base}/api/studies/{sid}/results", cookies=me).json()
        assert before["rows"][0]["seed"] == 21
        assert not errors, errors
        assert not outside, outside
    finally:
        stop(proc, signal.SIGKILL)  # killed: nothing is flushed on the way out
    proc, base = start_lab(tmp_path / "lab")
    try:
        after = httpx.get(f"{base}/api/studies/{sid}/results", cookies=me).json()
        assert after["rows"] == before["rows"] and after["summary"] == before["summary"]
        r = httpx.get(f"{base}/api/games/{gid}/analysis", cookies=me)
        assert r.status_code == 200 and r.json()["status"] == "done"
    finally:
        stop(proc)
