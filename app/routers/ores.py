"""The user ore library: save drawn or perceived ores, list and delete them, and turn a photo
into an ore (or bin) matrix with :mod:`orepack.perception`."""

from __future__ import annotations

import logging
from typing import Annotated, Any, Literal

from fastapi import APIRouter, File, Form, Response, UploadFile

from orepack.errors import OrepackError
from orepack.ores import Ore, parse_bin

from ..deps import LabDep
from ..errors import NotFound, Unavailable
from ..schemas import OreCreate, error_responses
from ..uploads import check_image

router = APIRouter(prefix="/api/ores", tags=["ores"])
log = logging.getLogger("orepack.lab")


@router.get("")
def list_ores(lab: LabDep) -> dict[str, Any]:
    """The user library: its name, file and ores."""
    lib = lab.user_library.library()
    return {
        "library": "user",
        "file": str(lab.user_library.path),
        "ores": [o.to_json() | {"area": o.area} for o in lib.ores] if lib else [],
    }


@router.post("", status_code=201, responses=error_responses(400, 409, 413, 422))
def save_ore(body: OreCreate, lab: LabDep) -> dict[str, Any]:
    """Save a drawn or perceived ore into the user library (persisted). Empty borders are
    trimmed; a name already taken is refused with 409."""
    check_one_piece(Ore.from_rows("ore", body.rows).matrix)
    ore = lab.user_library.add(body.name, body.rows, kind=body.kind)
    return {"library": "user", "ore": ore.to_json() | {"area": ore.area}}


@router.delete("/{name}", status_code=204, responses=error_responses(400, 404, 413, 422))
def delete_ore(name: str, lab: LabDep) -> Response:
    if not lab.user_library.remove(name):
        raise NotFound(f"the user library has no ore {name!r}")
    return Response(status_code=204)


@router.post("/perceive", responses=error_responses(400, 413, 415, 422, 503))
def perceive(
    lab: LabDep,
    file: Annotated[UploadFile, File(description="PNG or JPEG, at most 10 MB, 4096 px a side")],
    kind: Annotated[Literal["ore", "bin"], Form()] = "ore",
    unit_mm: Annotated[float | None, Form(gt=0, le=10_000)] = None,
    marker_mm: Annotated[float | None, Form(gt=0, le=10_000)] = None,
    bin: Annotated[str | None, Form(max_length=16)] = None,
    threshold: Annotated[float | None, Form(ge=0, lt=1)] = None,
) -> dict[str, Any]:
    """A photo -> ``{"rows", "shape", "area_cells", "ms"}``. The bytes are checked (size,
    PNG/JPEG magic, pixel size from the header) before any decoder runs."""
    s = lab.settings
    data = file.file.read(s.max_upload_bytes + 1)
    check_image(data, s.max_upload_bytes, s.max_image_side)
    if kind == "ore" and (unit_mm is None or marker_mm is None):
        raise OrepackError(
            "perceiving an ore needs 'unit_mm' (cell size) and 'marker_mm' "
            "(side of the reference square)"
        )
    size = parse_bin(bin) if kind == "bin" and bin else None
    if kind == "bin" and size is None:
        raise OrepackError("perceiving a bin needs 'bin' (LxW)")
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
    return out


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
