"""The study, play-in-a-study, replay and leaderboard pages in headless Chromium against a real
``orepack lab``: no page or console errors, no request leaving the lab; the study's results
survive the lab being killed with SIGKILL and started again; at 1 366 and 390 px each person
sees the controls they can use (the creator, a participant, a stranger), one browser is one
participant and never plays a seed twice, and a mistake of a finished game is retried on its
replay, graded by the search."""

from __future__ import annotations

import json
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
    "OREPACK_LAB_ANALYSIS_HORIZON": "end",
    "OREPACK_LAB_SIMULATOR": "false",
    "OMP_NUM_THREADS": "1",
}


def local_only(outside: list[str]):
    """A Playwright route handler that lets the lab's own requests (and data/blob URLs)
    through and aborts anything else, noting its address in ``outside``."""

    def route(r):
        url = r.request.url
        host = url.split("/")[2] if "://" in url else ""
        if host.startswith("127.0.0.1:") or url.startswith(("data:", "blob:")):
            r.continue_()
        else:
            outside.append(url)
            r.abort()

    return route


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
        ctx.route("**/*", local_only(outside))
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
        creator = _client_cookie(ctx)
        # a participant (another browser) plays its first seed from the study page
        ctx.clear_cookies()
        page.goto(f"{base}/study/{sid}")
        page.wait_for_function("() => window.orepackStudy && window.orepackResults")
        page.fill("#player", "browser-p")
        page.click("#play")
        page.wait_for_url("**/play?study=*")
        page.locator("#setup-msg .msg.info").wait_for()
        page.wait_for_function("() => document.getElementById('player').value === 'browser-p'")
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
        me = creator  # the study's creator sees the seeds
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


# ---------------------------------------------------------------------------- who sees what

WIDTHS = {"desktop": (1366, 900), "phone": (390, 844)}

#: the document is no wider than the screen (nothing scrolls sideways)
NO_SIDEWAYS = "() => document.documentElement.scrollWidth <= window.innerWidth"


@pytest.fixture(scope="module")
def lab_base(tmp_path_factory):
    if not Path(CHROMIUM).exists():
        pytest.skip("no Chromium at /usr/bin/chromium")
    proc, base = start_lab(tmp_path_factory.mktemp("people"))
    yield base
    stop(proc)


@pytest.fixture(scope="module")
def chromium():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


class Person:
    """One browser (its own cookies: its own client) at one screen width, its page's errors
    and any request that left the lab recorded."""

    def __init__(self, browser, width: str):
        w, h = WIDTHS[width]
        phone = width == "phone"
        self.ctx = browser.new_context(
            viewport={"width": w, "height": h}, is_mobile=phone, has_touch=phone
        )
        self.errors: list[str] = []
        self.outside: list[str] = []
        route = local_only(self.outside)

        self.ctx.route("**/*", route)
        self.page = self.ctx.new_page()
        self.page.set_default_timeout(60_000)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)

    def api(self, base: str) -> httpx.Client:
        """The REST API as this browser's client (its cookie)."""
        return httpx.Client(base_url=base, cookies=_client_cookie(self.ctx), timeout=60)

    def visible(self, sel: str) -> bool:
        loc = self.page.locator(sel)
        return loc.count() > 0 and loc.first.is_visible()

    def fits(self) -> bool:
        return self.page.evaluate(NO_SIDEWAYS)

    def clean(self) -> None:
        # an expected refusal (the 409 asked for on purpose) is not a page error
        errs = [e for e in self.errors if "409" not in e]
        assert not errs, errs
        assert not self.outside, self.outside
        self.ctx.close()


def _play_through_api(c: httpx.Client, g: dict, worst: bool = False) -> dict:
    """Play a started game to its end: the first allowed move, or with ``worst`` the allowed
    move whose ore lands highest (holes left under it: mistakes the analysis grades)."""
    while not g["done"]:
        h = g["human"]
        W = h["bin_size"][1]
        ok = [a for a, m in enumerate(h["mask"]) if m]
        a = min(ok, key=lambda a: h["landing"][a // W][a % W]) if worst else ok[0]
        r = c.post(f"/api/games/{g['id']}/move", json={"rotation": a // W, "column": a % W})
        assert r.status_code == 200, r.text
        g = r.json()
    return g


@pytest.mark.parametrize("width", list(WIDTHS))
def test_each_person_sees_only_the_controls_they_can_use(lab_base, chromium, width):
    base = lab_base
    creator, part, stranger = (Person(chromium, width) for _ in range(3))
    pg = creator.page
    # the creator: /study/new is the form alone, set up like /play
    pg.goto(base + "/study/new")
    pg.locator("#c-policy option").first.wait_for(state="attached")
    pg.wait_for_function("() => document.getElementById('c-instance').value === 'S-5-1'")
    assert pg.input_value("#c-library") == "library1"
    assert not creator.visible("#delete") and not creator.visible("#plots")
    assert not creator.visible("#results") and not creator.visible("#join")
    assert creator.fits()
    pg.fill("#c-name", f"people {width}")
    pg.select_option("#c-instance", "S-20-1")  # the fewest moves a game
    pg.select_option("#c-policy", "greedy-reward")
    pg.fill("#c-seeds", "41, 42")
    pg.fill("#c-instructions", "Pack as densely as you can.\n\nEach seed once.")
    pg.check("#c-counter")
    pg.click("#c-go")
    pg.wait_for_url("**/study/*")
    pg.wait_for_function("() => window.orepackStudy && window.orepackResults")
    sid = pg.evaluate("() => window.orepackStudy.id")
    assert pg.evaluate("() => document.body.dataset.viewer") == "creator"
    assert creator.visible("#delete") and creator.visible("#owner") and creator.visible("#practice")
    assert not creator.visible("#join") and not creator.visible("#complete")
    assert not creator.visible("#plots")  # no game yet: no empty plot cards
    assert "41, 42" in pg.locator("#seeds").inner_text()
    assert pg.input_value("#share") == f"{base}/study/{sid}"
    assert creator.fits()
    # a stranger: the instructions, a name to take part under, no creator's controls
    sp = stranger.page
    sp.goto(f"{base}/study/{sid}")
    sp.wait_for_function("() => window.orepackStudy && window.orepackResults")
    assert sp.evaluate("() => document.body.dataset.viewer") == "new"
    assert "Each seed once." in sp.locator("#instructions").inner_text()
    assert stranger.visible("#join") and sp.locator("#play").inner_text() == "Play your first seed"
    for sel in ("#delete", "#owner", "#practice", "#complete", "#plots"):
        assert not stranger.visible(sel), sel
    assert sp.locator("#seeds").inner_text() == "2"  # how many, not which
    assert stranger.fits()
    # a participant from a panel: the id in the link is the name; the first seed from the page
    pp = part.page
    pp.goto(f"{base}/study/{sid}?participant=PID-{width}")
    pp.wait_for_function("() => window.orepackStudy && window.orepackResults")
    assert pp.input_value("#player") == f"PID-{width}"
    assert pp.locator("#player").get_attribute("readonly") is not None
    assert part.visible("#instructions") and not part.visible("#delete")
    pp.click("#play")
    pp.wait_for_url("**/play?study=*")
    pp.locator("#setup-msg .msg.info").wait_for()
    pp.click("#start")
    pp.wait_for_function("() => window.orepackGame && window.orepackGame.study")
    first = pp.evaluate("() => window.orepackGame")
    assert first["study"]["position"] == 0 and first["human"]["seed"] is None
    with part.api(base) as c:
        _play_through_api(c, first)
        # one browser, one participant: another name is refused, naming the first
        r = c.post("/api/games", json={"study": sid, "player": "someone-else"})
        assert r.status_code == 409 and f"'PID-{width}'" in r.json()["detail"]
    # the page continues under the first name, whatever the link says
    pp.goto(f"{base}/study/{sid}?participant=someone-else")
    pp.wait_for_function("() => window.orepackStudy && window.orepackResults")
    assert pp.evaluate("() => document.body.dataset.viewer") == "participant"
    assert pp.input_value("#player") == f"PID-{width}"
    assert "someone-else" in pp.locator("#join-note").inner_text()
    assert pp.locator("#play").inner_text() == "Play your next seed (2 of 2)"
    assert part.fits()
    pp.click("#play")
    pp.wait_for_url("**/play?study=*")
    pp.locator("#setup-msg .msg.info").wait_for()
    pp.click("#start")
    pp.wait_for_function("() => window.orepackGame && window.orepackGame.study")
    second = pp.evaluate("() => window.orepackGame")
    # counterbalanced: the other seed, never the one played
    assert second["study"]["position"] == 1
    assert second["study"]["seed_index"] != first["study"]["seed_index"]
    with part.api(base) as c:
        done = _play_through_api(c, second)
    # the page shows the end as its next move's answer would: the game's final state
    pp.route(
        f"**/api/games/{second['id']}/move",
        lambda r: r.fulfill(status=200, content_type="application/json", body=json.dumps(done)),
    )
    pp.keyboard.press("Enter")
    pp.locator("#h-over").wait_for(state="visible")
    # after the last seed no "Next seed": the way on is the completion page
    assert not part.visible("#again") and not part.visible("#start")
    assert "completion code" in pp.locator("#study-next").inner_text()
    pp.click("#study-next")
    pp.wait_for_function("() => window.orepackStudy && window.orepackResults")
    me = pp.evaluate("() => window.orepackStudy.me")
    assert me["complete"] and pp.locator("#code").inner_text() == me["code"]
    assert not part.visible("#join") and not part.visible("#play")  # nothing left to play
    assert part.visible("#plots")
    assert pp.locator("#rows a", has_text="replay").count() == 2  # their own seeds open
    assert part.fits()
    # the stranger sees the results, but no replay it may not open
    sp.reload()
    sp.wait_for_function("() => window.orepackResults && window.orepackResults.rows.length === 2")
    assert sp.locator("#rows a", has_text="replay").count() == 0
    # the creator: no start button for a counted game on /play, the participant's order and
    # completion code on the study's page, and a practice game
    pg.goto(f"{base}/play?study={sid}")
    pg.locator("#setup-msg .msg.ok", has_text="practice").wait_for()
    assert not creator.visible("#start")
    pg.goto(f"{base}/study/{sid}")
    pg.wait_for_function("() => window.orepackStudy && window.orepackResults")
    parts = pg.locator("#parts tbody").inner_text()
    assert f"PID-{width}" in parts and me["code"] in parts
    pg.click("#practice")
    pg.wait_for_url("**/play?study=*practice=1")
    pg.locator("#setup-msg .msg.info", has_text="Practice").wait_for()
    pg.click("#start")
    pg.wait_for_function("() => window.orepackGame && window.orepackGame.study")
    assert pg.evaluate("() => window.orepackGame.study.practice") is True
    # a study game's replay links to its study
    pp.goto(f"{base}/replay/{done['id']}")
    pp.wait_for_function("() => window.orepackReplay")
    assert pp.locator("#study-link").get_attribute("href") == f"/study/{sid}"
    for who in (creator, part, stranger):
        who.clean()


@pytest.mark.parametrize("width", list(WIDTHS))
def test_retry_a_mistake_on_the_replay(lab_base, chromium, width):
    base = lab_base
    me = Person(chromium, width)
    pg = me.page
    pg.goto(base + "/")  # the lab's cookie
    with me.api(base) as c:
        r = c.post("/api/games", json={"instance": "S-20-1", "seed": 7, "policy": "greedy-reward"})
        g = _play_through_api(c, r.json(), worst=True)
    pg.goto(f"{base}/replay/{g['id']}")
    pg.wait_for_function("() => window.orepackReplay && window.orepackReplay.status === 'done'")
    # an ordinary game: no "Study" button
    assert pg.locator("#study-link").count() == 0
    moves = pg.evaluate("() => window.orepackReplay.moves")
    best = next(m for m in moves if m["grade"] == "best")
    bad = next(m for m in moves if m["grade"] in ("mistake", "blunder"))
    pg.locator(f'#moves tbody tr[data-move="{best["move"]}"]').click()
    assert not me.visible("#retry")  # offered at a mistake or a blunder only
    pg.locator(f'#moves tbody tr[data-move="{bad["move"]}"]').click()
    assert me.visible("#retry")
    pg.click("#retry")
    pg.wait_for_function("() => window.orepackRetry && window.orepackRetry.move !== undefined")
    assert me.visible("#retry-card")
    # a click (a tap) on the board previews where the ore lands; it does not commit
    board = pg.locator("#human")
    box = board.bounding_box()
    start = pg.evaluate("() => window.orepackRetry")
    W = 20
    target = (start["y"] + 7) % W
    board.click(position={"x": (target + 0.5) * box["width"] / W, "y": box["height"] / 2})
    after = pg.evaluate("() => window.orepackRetry")
    assert after["result"] is None and after["y"] != start["y"]
    if not after["ok"]:  # not a column where this rotation fits: step to one that does
        for _ in range(W):
            pg.click("#r-left")
            if pg.evaluate("() => window.orepackRetry.ok"):
                break
    assert pg.evaluate("() => window.orepackRetry.ok")
    pg.click("#r-grade")
    pg.wait_for_function("() => window.orepackRetry && window.orepackRetry.result")
    res = pg.evaluate("() => window.orepackRetry.result")
    assert res["move"] == bad["move"] and res["grade"] in (
        "best",
        "good",
        "inaccuracy",
        "mistake",
        "blunder",
    )
    assert res["played"]["loss"] >= bad["loss"] - 1e-6  # the set now holds the retry too
    assert "loss" in pg.locator("#retry-result").inner_text()
    assert me.fits()
    pg.click("#r-cancel")
    assert not me.visible("#retry-card")
    me.clean()
