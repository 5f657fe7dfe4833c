"""The user ore library: save drawn or perceived ores, list and delete them, and turn a photo
into an ore (or bin) matrix with :mod:`orepack.perception`."""

from __future__ import annotations

import logging
from typing import Annotated, Any, Literal

from fastapi import APIRouter, File, Form, Request, Response, UploadFile

from orepack.errors import OrepackError
from orepack.ores import Ore, parse_bin

from ..costs import PHOTO_PIXEL_BYTES, image_cost
from ..deps import ClientDep, LabDep, blocking
from ..errors import NotFound, TooLarge, Unavailable
from ..middleware import access_of, client_owner
from ..schemas import Bin, OreCreate, error_responses
from ..uploads import check_image

router = APIRouter(prefix="/api/ores", tags=["ores"])
log = logging.getLogger("orepack.lab")


@router.get("")
def list_ores(lab: LabDep, client: ClientDep) -> dict[str, Any]:
    """The user library: its name and ores; ``mine`` marks the ores this client saved (the
    ones it may delete). Server paths are not shown."""
    ul = lab.user_library
    lib = ul.library()
    me = client_owner(client)
    return {
        "library": "user",
        "ores": [o.to_json() | {"area": o.area, "mine": ul.owner_of(o.id) == me} for o in lib.ores]
        if lib
        else [],
    }


@router.post("", status_code=201, responses=error_responses(400, 409, 413, 422))
def save_ore(body: OreCreate, lab: LabDep, client: ClientDep) -> dict[str, Any]:
    """Save a drawn or perceived ore into the user library (persisted), owned by this client.
    Empty borders are trimmed; a name already taken is refused with 409."""
    check_one_piece(Ore.from_rows("ore", body.rows).matrix)
    ore = lab.user_library.add(body.name, body.rows, kind=body.kind, owner=client_owner(client))
    return {"library": "user", "ore": ore.to_json() | {"area": ore.area, "mine": True}}


@router.delete("/{name}", status_code=204, responses=error_responses(400, 403, 404, 413, 422))
def delete_ore(name: str, lab: LabDep, client: ClientDep, request: Request) -> Response:
    """Delete an ore this client saved (403 for another client's ore). With a token, a
    script sending ``Authorization: Bearer TOKEN`` (the operator) may delete any ore."""
    operator = bool(request.scope.get("state", {}).get("token_bearer"))
    if not lab.user_library.remove(
        name,
        owner=client_owner(client),
        operator=operator,
        unowned_ok=access_of(lab).token is None,
    ):
        raise NotFound(f"the user library has no ore {name!r}")
    return Response(status_code=204)


@router.post(
    "/perceive",
    responses=error_responses(400, 413, 415, 422, 429, 503),
    # the photo's part: what it is (the lab reads its bytes' signature, not this header)
    openapi_extra={
        "requestBody": {
            "content": {
                "multipart/form-data": {
                    "encoding": {"file": {"contentType": "image/png, image/jpeg"}}
                }
            }
        }
    },
)
async def perceive(
    lab: LabDep,
    client: ClientDep,
    file: Annotated[UploadFile, File(description="PNG or JPEG, at most 10 MB, 4096 px a side")],
    kind: Annotated[Literal["ore", "bin"], Form()] = "ore",
    unit_mm: Annotated[float | None, Form(gt=0, le=10_000)] = None,
    marker_mm: Annotated[float | None, Form(gt=0, le=10_000)] = None,
    bin: Annotated[Bin | None, Form(description="LxW, with kind 'bin'")] = None,
    threshold: Annotated[float | None, Form(ge=0, lt=1)] = None,
    debug: Annotated[bool, Form(description="also return the debug image")] = False,
) -> dict[str, Any]:
    """A photo -> ``{"rows", "shape", "area_cells", "ms", "kind", "scale"}``, plus
    ``debug_png`` (a ``data:image/png`` URL of what was detected: marker, axes, outline, grid,
    cells) when ``debug`` is true. ``scale`` holds the numbers used (``unit_mm``,
    ``marker_mm``, ``px_per_mm``, ``marker_px``, ``unit_px``, ``threshold`` for an ore).
    ``unit_mm`` and ``marker_mm`` default to the lab's settings (40 and 50 mm). The bytes are
    checked (size, PNG/JPEG magic, pixel size from the header, a PNG's data against that
    size) before any decoder runs; the photo's decoded size is then charged to the memory
    budget (app/costs.py) and the work runs on the stepping workers, like a step."""
    s = lab.settings
    if kind == "ore":
        unit_mm = s.perceive_unit_mm if unit_mm is None else unit_mm
        marker_mm = s.perceive_marker_mm if marker_mm is None else marker_mm
    size = parse_bin(bin) if kind == "bin" and bin else None
    if kind == "bin" and size is None:
        raise OrepackError("perceiving a bin needs 'bin' (LxW)")
    data = await file.read(s.max_upload_bytes + 1)
    _, w, h = check_image(data, s.max_upload_bytes, s.max_image_side)
    cost = image_cost(w, h)
    if cost > s.max_request_bytes:
        side = int(((s.max_request_bytes - image_cost(0, 0)) / PHOTO_PIXEL_BYTES) ** 0.5)
        raise TooLarge(
            f"a {w}x{h} photo needs about {cost / 2**20:.0f} MiB to perceive, over the "
            f"{s.max_request_bytes / 2**20:.0f} MiB one request may take "
            f"(OREPACK_LAB_MAX_REQUEST_BYTES); photos up to about {side}x{side} pixels fit"
        )

    def work() -> dict[str, Any]:
        with lab.sessions.reserve(client, cost, f"a {w}x{h} photo", slot=False):
            return _perceive(data, kind, unit_mm, marker_mm, size, threshold, debug)

    return await blocking(lab, work, large=w * h >= LARGE_PHOTO_PIXELS)


LARGE_PHOTO_PIXELS = 4 * 1024**2
"""Photos of at least this many pixels run on the large-work limiter (with its cool-down):
a 4096x4096 photo takes about 5 s of CPU."""


def _perceive(
    data: bytes,
    kind: str,
    unit_mm: float | None,
    marker_mm: float | None,
    size: tuple[int, int] | None,
    threshold: float | None,
    debug: bool,
) -> dict[str, Any]:
    """The perception of a checked upload (on a stepping worker, its memory reserved)."""
    try:
        from orepack import perception
    except ImportError as e:
        raise Unavailable(f"perception is not installed ({e})") from None
    try:
        if kind == "ore":
            res = perception.perceive_ore(
                data, unit_mm=unit_mm, marker_mm=marker_mm, threshold=threshold
            )
        else:
            res = perception.perceive_bin(data, bin=size)
    except OrepackError:
        raise
    except Exception as e:  # a decoder failing on a crafted file is bad input, not a crash
        log.warning("perception failed on a %d-byte upload: %r", len(data), e)
        raise OrepackError(f"could not read the image ({e.__class__.__name__})") from None
    out = res.to_json()
    out["kind"] = kind
    out["scale"] = _scale(res.info)
    if debug:
        try:
            out["debug_png"] = _debug_png(res.debug)
        except Exception as e:  # the matrix is fine; only the drawing failed
            log.warning("debug image failed: %r", e)
            out["debug_png"] = None
    return out


def _scale(info: dict[str, Any]) -> dict[str, float]:
    keys = ("unit_mm", "marker_mm", "px_per_mm", "unit_px", "threshold", "cell_px")
    out = {k: round(float(info[k]), 4) for k in keys if isinstance(info.get(k), int | float)}
    if "px_per_mm" in out and "marker_mm" in out:
        out["marker_px"] = round(out["px_per_mm"] * out["marker_mm"], 1)
    return out


def _debug_png(img: Any, max_side: int = 1024) -> str:
    """The BGR debug image as a PNG data URL, at most ``max_side`` pixels a side."""
    import base64

    import cv2

    h, w = img.shape[:2]
    f = max_side / max(h, w)
    if f < 1:
        img = cv2.resize(img, (round(w * f), round(h * f)), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OrepackError("could not encode the debug image")
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode()


def check_one_piece(m: Any) -> None:
    """Refuse an ore whose cells are not one 4-connected piece (an ore is one stone).

    Raises:
        OrepackError: the cells fall apart into several pieces (422).
    """
    import numpy as np

    m = np.asarray(m, bool)
    cells = list(zip(*np.nonzero(m), strict=True))
    if not cells:
        return
    seen = {cells[0]}
    todo = [cells[0]]
    while todo:
        x, y = todo.pop()
        for n in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            if 0 <= n[0] < m.shape[0] and 0 <= n[1] < m.shape[1] and m[n] and n not in seen:
                seen.add(n)
                todo.append(n)
    if len(seen) != len(cells):
        raise OrepackError(
            f"the ore's cells are not one piece: {len(cells) - len(seen)} of its {len(cells)} "
            "cells do not touch the rest side by side (an ore is one 4-connected piece)"
        )
