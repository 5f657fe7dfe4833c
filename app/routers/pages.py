"""The browser pages (plain HTML/JS/CSS in ``static/``, no build step)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse

from orepack._resources import data_dir

# ``static/`` at the repository root, package data of the lab package in the wheel
STATIC_DIR = data_dir(__name__.partition(".")[0], "static")

router = APIRouter(tags=["pages"], include_in_schema=False)

_PAGES = {
    "/": "index.html",
    "/draw": "draw.html",
    "/play": "play.html",
    "/leaderboard": "leaderboard.html",
    "/viser": "viser.html",
}


def _page(fname: str):
    def page() -> FileResponse:
        return FileResponse(
            STATIC_DIR / fname, media_type="text/html", headers={"Cache-Control": "no-cache"}
        )

    return page


for _path, _fname in _PAGES.items():
    router.add_api_route(_path, _page(_fname), methods=["GET"], name=f"page:{_fname}")
