"""ESICUP irregular-packing instances rasterized into ore libraries (``orepack import-esicup``).

Input: the JSON form of the ESICUP instances distributed by the jagua-rs project
(``{"name", "strip_height", "items": [{"id", "demand", "allowed_orientations", "shape":
{"type": "simple_polygon", "data": [[x, y], ...]}}]}``, a closed ring in the instance's units).

Conversion, and the readings chosen:

* ``--unit U`` is the number of instance units per grid cell. The instances' units are
  unitless; the library's ``unit_length_mm`` is set to ``U`` (instance units read as mm).
* Each polygon is drawn in the plane the usual way (x to the right, y up) and the grid is laid
  over it as an image: matrix row 0 is the polygon's top (largest y), column 0 its left
  (smallest x). This is a rotation-free, mirror-free mapping, so the shape is the one a plot
  of the polygon shows.
* A cell is ore when at least ``coverage`` (default 0.5) of its area lies inside the polygon,
  measured by 8 x 8 supersampling. An item smaller than half a cell would vanish: it keeps
  the one cell it covers most, and the area error is recorded per ore.
* The environment allows all four quarter turns for every ore, so an item's
  ``allowed_orientations`` are not kept (recorded in ``source``); its ``demand`` is kept as
  metadata only (episodes draw ore types uniformly with replacement, as on every library).
* The library's default bin is square and sized so that it holds about 30 ores at a density
  of 0.75 (``bin_cells = 30 * mean ore area / 0.75``), and at least the largest ore's side;
  a given ``bin`` overrides it. The library's name is the output file's stem, so a file
  written into ``sample_libraries/`` loads by that name.

A PNG preview of the ores is written beside the output JSON.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ._jsonio import read_json
from .ores import Library, LibraryError, parse_bin
from .preview import preview

__all__ = ["rasterize", "convert", "cli_import_esicup", "preview"]

#: Largest ore side (cells) a conversion may produce: beyond it the unit is surely a mistake.
MAX_SIDE = 64
#: Supersampling per cell side for the coverage measure.
SUPERSAMPLE = 8


class EsicupError(LibraryError):
    """An ESICUP file is missing or malformed, or the unit length is unusable."""


def _polygon(item: Any, where: str) -> np.ndarray:
    if not isinstance(item, dict):
        raise EsicupError(f"{where}: item must be an object")
    shape = item.get("shape")
    if not isinstance(shape, dict) or "data" not in shape:
        raise EsicupError(f"{where}: missing 'shape' with 'data'")
    kind = shape.get("type", "simple_polygon")
    if kind != "simple_polygon":
        raise EsicupError(f"{where}: shape type {kind!r} is not supported (only simple_polygon)")
    data = shape["data"]
    try:
        poly = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError):
        raise EsicupError(f"{where}: 'data' must be a list of [x, y] numbers") from None
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise EsicupError(f"{where}: 'data' must be a list of [x, y] pairs")
    if not np.isfinite(poly).all():
        raise EsicupError(f"{where}: 'data' has a non-finite coordinate")
    if len(poly) > 1 and np.allclose(poly[0], poly[-1]):
        poly = poly[:-1]  # closed ring: drop the repeated first point
    if len(poly) < 3:
        raise EsicupError(f"{where}: a polygon needs at least 3 distinct points")
    if _area(poly) <= 0:
        raise EsicupError(f"{where}: polygon has zero area")
    return poly


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2)


def _inside(px: np.ndarray, py: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon for arrays of points."""
    inside = np.zeros(px.shape, dtype=bool)
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if y1 == y2:
            continue
        cond = (y1 > py) != (y2 > py)
        xint = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
        inside ^= cond & (px < xint)
    return inside


def rasterize(poly: np.ndarray, unit: float, coverage: float = 0.5) -> tuple[np.ndarray, float]:
    """Rasterize a polygon (instance units) at ``unit`` units per cell.

    Returns:
        The tight 0/1 matrix (row 0 = top, largest y) and the covered share of each cell
        summed (the exact area in cells, for the error measure).
    """
    x0, y0 = poly.min(axis=0)
    x1, y1 = poly.max(axis=0)
    w = max(1, math.ceil((x1 - x0) / unit - 1e-9))
    h = max(1, math.ceil((y1 - y0) / unit - 1e-9))
    if h > MAX_SIDE or w > MAX_SIDE:
        raise EsicupError(
            f"unit {unit:g} makes an ore {h}x{w} cells (more than {MAX_SIDE} a side); use a larger unit"
        )
    ss = SUPERSAMPLE
    # centre the polygon's box in the cell grid, then sample ss x ss points per cell
    ox = x0 - (w * unit - (x1 - x0)) / 2
    oy = y1 + (h * unit - (y1 - y0)) / 2
    cols = ox + (np.arange(w * ss) + 0.5) * unit / ss
    rows = oy - (np.arange(h * ss) + 0.5) * unit / ss
    px, py = np.meshgrid(cols, rows)
    cov = _inside(px, py, poly).reshape(h, ss, w, ss).mean(axis=(1, 3))
    m = (cov >= coverage).astype(np.uint8)
    if m.sum() == 0:
        m[np.unravel_index(int(np.argmax(cov)), cov.shape)] = 1
    r = np.flatnonzero(m.any(axis=1))
    c = np.flatnonzero(m.any(axis=0))
    return m[r[0] : r[-1] + 1, c[0] : c[-1] + 1], float(cov.sum())


def convert(
    data: Any,
    unit: float,
    name: str,
    coverage: float = 0.5,
    bin: str | tuple[int, int] | None = None,
    source_file: str | None = None,
) -> dict:
    """Convert a parsed ESICUP instance into a library JSON object (validated).

    Args:
        data: the parsed ESICUP JSON.
        unit: instance units per cell (> 0).
        name: the library's name.
        coverage: share of a cell inside the polygon for it to be ore, in (0, 1].
        bin: default bin ``LxW``; None sizes it for about 30 ores (module docstring).
        source_file: recorded in ``source``.

    Raises:
        EsicupError: malformed data, a bad unit or coverage.
    """
    where = source_file or "ESICUP data"
    if not isinstance(unit, int | float) or not math.isfinite(unit) or unit <= 0:
        raise EsicupError(
            f"unit must be a positive number of instance units per cell, got {unit!r}"
        )
    if not 0 < coverage <= 1:
        raise EsicupError(f"coverage must be in (0, 1], got {coverage!r}")
    if not isinstance(data, dict) or not isinstance(data.get("items"), list) or not data["items"]:
        raise EsicupError(f"{where}: expected an object with a non-empty list 'items'")
    inst_name = str(data.get("name", name))
    ores, seen = [], set()
    errors = []
    for i, item in enumerate(data["items"]):
        item_id = item.get("id", i) if isinstance(item, dict) else i
        poly = _polygon(item, f"{where}: item {item_id!r}")
        oid = f"{inst_name}-{item_id}"
        if oid in seen:
            raise EsicupError(f"{where}: duplicate item id {item_id!r}")
        seen.add(oid)
        m, exact_cells = rasterize(poly, float(unit), coverage)
        err = (int(m.sum()) - exact_cells) / exact_cells
        errors.append(abs(err))
        demand = item.get("demand", 1)
        ores.append(
            {
                "id": oid,
                "kind": "esicup",
                "train_only": False,
                "rows": ["".join("1" if v else "0" for v in r) for r in m],
                "demand": int(demand) if isinstance(demand, int | float) else 1,
                "area_units": round(_area(poly), 6),
                "area_error": round(err, 4),
            }
        )
    mats = [np.array([[c == "1" for c in r] for r in o["rows"]]) for o in ores]
    if bin is None:
        mean_area = float(np.mean([m.sum() for m in mats]))
        side = math.ceil(math.sqrt(30 * mean_area / 0.75))
        side = max(side, max(max(m.shape) for m in mats))
        L, W = side, side
    else:
        L, W = parse_bin(bin)
    lib = {
        "name": name,
        "unit_length_mm": float(unit),
        "bins": {"default": [L, W]},
        "ores": ores,
        "source": {
            "format": "ESICUP (jagua-rs JSON)",
            "file": source_file,
            "instance": inst_name,
            "unit": float(unit),
            "coverage": coverage,
            "strip_height": data.get("strip_height"),
            "orientations": "all four quarter turns (allowed_orientations not kept)",
            "mean_abs_area_error": round(float(np.mean(errors)), 4),
        },
    }
    Library.from_json(lib, source=where)  # the same validation as any library file
    return lib


def import_file(
    file: str | Path,
    unit: float,
    out: str | Path,
    coverage: float = 0.5,
    bin: str | None = None,
) -> dict:
    """Read an ESICUP file, convert it and write ``out`` (JSON) and ``out`` with ``.png``."""
    p = Path(file)
    data = read_json(p, EsicupError)
    outp = Path(out)
    if outp.suffix != ".json":
        raise EsicupError(f"output {outp} must be a .json file")
    if not outp.parent.exists():
        raise EsicupError(f"output folder {outp.parent} does not exist")
    lib = convert(data, unit, outp.stem, coverage, bin, source_file=p.name)
    outp.write_text(json.dumps(lib, indent=1) + "\n")
    preview(lib, outp.with_suffix(".png"))
    return lib


def cli_import_esicup(args: argparse.Namespace) -> int:
    """``orepack import-esicup FILE --unit U --out LIB.json``."""
    lib = import_file(
        args.file,
        args.unit,
        args.out,
        coverage=getattr(args, "coverage", None) or 0.5,
        bin=getattr(args, "bin", None),
    )
    areas = [sum(r.count("1") for r in o["rows"]) for o in lib["ores"]]
    sides = [max(len(o["rows"]), len(o["rows"][0])) for o in lib["ores"]]
    L, W = lib["bins"]["default"]
    print(
        f"{lib['name']}: {len(lib['ores'])} ores, {min(sides)}-{max(sides)} cells a side, "
        f"area {min(areas)}-{max(areas)} cells (mean area error "
        f"{100 * lib['source']['mean_abs_area_error']:.1f}%), default bin {L}x{W}; "
        f"wrote {args.out} and {Path(args.out).with_suffix('.png')}"
    )
    return 0
