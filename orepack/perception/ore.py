"""Ore photos to ore matrices: marker -> scale and axes, floor model -> ore mask, cells.

Method (docs/perception.md has the reasoning and the numbers):

1. **Marker.** Find the ArUco marker (DICT_4X4_50, id 0) with sub-pixel corners. Its four
   corners give an *affine* map between the marker's plane (mm, x along the marker's top
   edge, y down its left edge) and the image. The camera looks (nearly) straight down, so an
   affine map is the right model; a homography fitted to a small marker would extrapolate
   its corner noise as false perspective across the ore.
2. **Floor model.** The floor is what most of the photo shows. A smooth (cubic) colour
   surface is fitted to it robustly (trimmed least squares on a small copy, the marker left
   out), so a lighting gradient or vignetting becomes part of the floor, not of the ore.
3. **Ore mask.** Each pixel's colour distance (CIE76 delta E in Lab) to the floor model; the
   threshold is half-way between the floor's and the ore's typical distance (Otsu to split,
   then the two medians), which puts the edge at half contrast where blur spreads it. The
   marker and its white paper are blanked out, specks removed, holes filled. Exactly one
   object must remain, clear of the image border.
4. **Cells.** The mask is resampled into the marker frame (affine warp) on a grid of
   ``unit_mm`` cells anchored at the ore's top-left extent; a cell's coverage is the share
   of it the ore covers (a soft edge from step 3 keeps sub-pixel area), and the cell is
   occupied when ``coverage > threshold``. The matrix is trimmed to its tight box.

Why this file is long: the marker, the floor model, the segmentation and the rasterization
are the steps of one pipeline and share its intermediate images, kept in reading order.
"""

from __future__ import annotations

import math
import time
from typing import Any

import cv2
import numpy as np

from ._image import delta_e, load_image
from ._types import (
    Perception,
    PerceptionError,
    check_threshold,
    draw_label,
)

__all__ = ["perceive_ore", "find_marker", "MARKER_DICT", "MARKER_ID"]

MARKER_DICT = cv2.aruco.DICT_4X4_50
MARKER_ID = 0
#: The marker's white paper is blanked out to this share of the marker side around the black
#: square; keep the ore at least this far from the black square (docs: photo requirements).
MARKER_MARGIN = 0.4
#: Cells smaller than this many pixels cannot be measured in the photo.
MIN_UNIT_PX = 3.0
#: Largest ore matrix side (cells) accepted; more means the unit length is absurdly small.
MAX_CELLS = 256
#: Smallest colour difference (CIE76) between ore and floor that counts as an ore.
MIN_CONTRAST = 10.0

_detector: cv2.aruco.ArucoDetector | None = None


def _aruco() -> cv2.aruco.ArucoDetector:
    global _detector
    if _detector is None:
        params = cv2.aruco.DetectorParameters()
        # sub-pixel corners: the scale of every cell comes from these four points
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 5
        _detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(MARKER_DICT), params)
    return _detector


def find_marker(gray: np.ndarray, marker_id: int = MARKER_ID) -> np.ndarray:
    """Corners ``(4, 2)`` (px; top-left, top-right, bottom-right, bottom-left of the marker's
    black square, in the marker's own orientation) of the one marker with ``marker_id``.

    Raises:
        PerceptionError: no such marker, or more than one.
    """
    corners, ids, _ = _aruco().detectMarkers(gray)
    found = [] if ids is None else [int(i) for i in ids.ravel()]
    hits = [
        c.reshape(4, 2).astype(np.float64)
        for c, i in zip(corners, found, strict=True)
        if i == marker_id
    ]
    if not hits:
        other = f" (found ids {sorted(set(found))})" if found else ""
        raise PerceptionError(
            f"no marker found: expected an ArUco marker DICT_4X4_50 id {marker_id} in the "
            f"photo{other}"
        )
    if len(hits) > 1:
        raise PerceptionError(f"more than one marker id {marker_id} in the photo ({len(hits)})")
    return hits[0]


def _affine_mm_to_px(corners: np.ndarray, marker_mm: float) -> np.ndarray:
    """Least-squares 2x3 affine map from marker-plane mm to image px (4 correspondences)."""
    S = marker_mm
    src = np.array([[0, 0], [S, 0], [S, S], [0, S]], np.float64)
    X = np.hstack([src, np.ones((4, 1))])
    A, *_ = np.linalg.lstsq(X, corners, rcond=None)
    return A.T  # (2, 3)


def _invert_affine(A: np.ndarray) -> np.ndarray:
    return cv2.invertAffineTransform(A)


def _expanded_quad(corners: np.ndarray, margin: float) -> np.ndarray:
    c = corners.mean(axis=0)
    return c + (corners - c) * (1 + 2 * margin)


def _fit_floor(small_f: np.ndarray, exclude: np.ndarray, degree: int = 2) -> np.ndarray:
    """Robust smooth colour surface of the floor, as full-resolution 8-bit-scale Lab floats.

    A quadratic fitted with trimming picks the floor pixels (the floor is the majority);
    the surface itself is a normalized convolution of those pixels (a Gaussian-weighted mean
    of the floor around each point), which follows vignetting into the corners where a
    polynomial swings, and fills the holes the ore and the marker leave.

    Args:
        small_f: a small copy of the photo (about 96 px wide), float32 BGR in [0, 1].
        exclude: full-resolution uint8 mask of pixels never used for the fit (the marker).
        degree: degree of the polynomial that selects the floor pixels.
    """
    h, w = exclude.shape[:2]
    sh, sw = small_f.shape[:2]
    small = small_f.reshape(-1, 3)
    ex = cv2.resize(exclude, (sw, sh), interpolation=cv2.INTER_NEAREST).ravel() > 0
    yy, xx = np.mgrid[0:sh, 0:sw]
    xn = (xx.ravel() + 0.5) / sw * 2 - 1
    yn = (yy.ravel() + 0.5) / sh * 2 - 1
    terms = [xn**i * yn**j for i in range(degree + 1) for j in range(degree + 1 - i)]
    X = np.stack(terms, axis=1)
    # start from the half of the pixels closest to the median colour, then keep what lies
    # within 3 sigma of the floor's own spread around the fit
    d0 = np.linalg.norm(small - np.median(small[~ex], axis=0), axis=1)
    use = (~ex) & (d0 <= np.quantile(d0[~ex], 0.5))
    sigma = 0.07 * sw  # about 1/14 of the width: smooth, yet it follows a vignette
    model = None
    for it in range(6):
        if it < 3:
            Xu = X[use]
            coef = np.linalg.solve(Xu.T @ Xu + 1e-9 * np.eye(X.shape[1]), Xu.T @ small[use])
            model = X @ coef
        else:
            # drop the pixels next to outliers too: in the small copy they blend floor and
            # ore, and would pull the surface into a halo around the ore
            wgt = cv2.erode(use.reshape(sh, sw).astype(np.uint8), np.ones((3, 3), np.uint8))
            wgt = wgt.astype(np.float32)
            num = cv2.GaussianBlur(
                small_f * wgt[:, :, None], (0, 0), sigma, borderType=cv2.BORDER_REFLECT
            )
            den = cv2.GaussianBlur(wgt, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
            model = (num / np.maximum(den, 1e-4)[:, :, None]).reshape(-1, 3)
        res = np.sqrt(((small - model) ** 2).sum(axis=1))
        sig = 1.4826 * float(np.median(res[use]))
        new = (~ex) & (res < max(3.0 * sig, 1.5 / 255))
        if it >= 3 and (new == use).all():
            break
        use = new
    fit = np.clip(model.reshape(sh, sw, 3), 0, 1).astype(np.float32)
    # the floor's colour in 8-bit Lab units (as cvtColor gives for uint8 images), upsampled:
    # the model is smooth, so converting the small copy is exact enough and cheap
    lab = cv2.cvtColor(fit, cv2.COLOR_BGR2Lab)
    lab[:, :, 0] *= 255.0 / 100.0
    lab[:, :, 1:] += 128.0
    return cv2.resize(lab, (w, h), interpolation=cv2.INTER_LINEAR)


def _otsu(values: np.ndarray, bins: int = 256) -> float:
    hi = float(values.max())
    if hi <= 0:
        return 0.0
    hist, edges = np.histogram(values, bins=bins, range=(0, hi))
    p = hist.astype(np.float64) / hist.sum()
    centres = (edges[:-1] + edges[1:]) / 2
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * centres)
    mt = m0[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mt * w0 - m0) ** 2 / (w0 * (1 - w0))
    between[~np.isfinite(between)] = 0
    return float(edges[int(np.argmax(between)) + 1])


def _segment(
    img: np.ndarray,
    corners: np.ndarray,
    px_per_mm: float,
    marker_margin: float,
    min_contrast: float,
) -> dict[str, Any]:
    """The ore's filled mask and soft mask (float, sub-pixel edge), and diagnostics."""
    h, w = img.shape[:2]
    sigma = float(np.clip(0.35 * px_per_mm, 0.8, 2.0))  # about 0.35 mm: noise down, edge kept
    blur = cv2.GaussianBlur(img, (0, 0), sigma)
    f = cv2.resize(blur, (96, max(8, int(round(96 * h / w)))), interpolation=cv2.INTER_AREA)
    f = f.astype(np.float32) / 255.0
    excl = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(excl, np.round(_expanded_quad(corners, marker_margin)).astype(np.int32), 1)
    lab_floor = _fit_floor(f, excl)
    d = delta_e(cv2.cvtColor(blur, cv2.COLOR_BGR2Lab), lab_floor)
    d[excl > 0] = 0
    vals = d[excl == 0][::3]  # a third of the pixels is plenty for the statistics
    k = max(3, int(round(1.5 * px_per_mm)) | 1)  # ~1.5 mm: specks and hairline gaps
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))

    def clean(m: np.ndarray) -> np.ndarray:
        return cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, ker), cv2.MORPH_CLOSE, ker)

    # Otsu splits floor from object; then, as in iterative intermeans, the largest object
    # gives the ore's typical contrast and everything away from it the floor's (median and
    # far tail), and the threshold moves to half-way until it settles (a halo of shaded
    # floor around the ore drops off on the way)
    thr = _otsu(vals)
    ore_d = floor_d = floor_hi = 0.0
    for _ in range(4):
        m0 = clean((d > thr).astype(np.uint8))
        n0, cc0, st0, _ = cv2.connectedComponentsWithStats(m0, connectivity=8)
        if n0 <= 1:
            break
        big = cc0 == 1 + int(np.argmax(st0[1:, cv2.CC_STAT_AREA]))
        core = cv2.erode(big.astype(np.uint8), ker) > 0
        ore_d = float(np.median(d[core if core.any() else big][::4]))  # a quarter will do
        away = (cv2.dilate(big.astype(np.uint8), ker, iterations=3) == 0) & (excl == 0)
        fl = d[away][::3]
        floor_d = float(np.median(fl)) if fl.size else 0.0
        floor_hi = float(np.quantile(fl, 0.995)) if fl.size else 0.0
        new = (floor_d + ore_d) / 2
        if abs(new - thr) < 0.25:
            break
        thr = new
    if ore_d - floor_d < min_contrast:
        raise PerceptionError(
            "no ore found: nothing in the photo contrasts with the floor "
            f"(best contrast {ore_d - floor_d:.1f} delta E, need {min_contrast:g})"
        )
    # pass 2: half contrast puts the edge where blur spreads it (unbiased area); on a
    # blotchy floor move up to its far tail, but never past 70 % of the contrast
    thr = max((floor_d + ore_d) / 2, min(floor_hi, floor_d + 0.7 * (ore_d - floor_d)))
    mask = clean((d > thr).astype(np.uint8))

    n, lab_cc, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    if n <= 1:
        raise PerceptionError("no ore found: nothing in the photo contrasts with the floor")
    # marker paper left over outside the blanked square: components wholly near the marker
    near = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(near, np.round(_expanded_quad(corners, 1.0)).astype(np.int32), 1)
    keep = []
    big = float(areas.max())
    min_area = max(0.02 * big, 12.0 * px_per_mm**2, 30.0)  # debris: < 2 % or ~ 12 mm^2
    for i in range(1, n):
        if areas[i - 1] < min_area:
            continue
        comp = lab_cc == i
        if near[comp].all():
            continue
        keep.append(i)
    if not keep:
        raise PerceptionError("no ore found: only the marker and specks contrast with the floor")
    if len(keep) > 1:
        raise PerceptionError(
            f"more than one ore in the photo ({len(keep)} objects); photograph one ore at a time"
        )
    i = keep[0]
    x, y, bw, bh = stats[i, :4]
    if x <= 1 or y <= 1 or x + bw >= w - 1 or y + bh >= h - 1:
        raise PerceptionError(
            "the ore touches the image border: part of it may be outside the photo"
        )
    comp = (lab_cc == i).astype(np.uint8)
    cs, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contour = max(cs, key=cv2.contourArea)
    filled = np.zeros((h, w), np.uint8)
    cv2.drawContours(filled, [contour], -1, 1, thickness=cv2.FILLED)
    # soft edge: within a thin band around the outline use the contrast ratio, so a pixel
    # half covered by the ore counts half (sub-pixel area under blur)
    band_k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    outer = cv2.dilate(filled, band_k)
    inner = cv2.erode(filled, band_k)
    soft = filled.astype(np.float32)
    band = (outer > 0) & (inner == 0)
    ratio = np.clip((d - floor_d) / max(ore_d - floor_d, 1e-6), 0, 1).astype(np.float32)
    soft[band] = ratio[band]
    return {
        "mask": filled,
        "soft": soft,
        "contour": contour.reshape(-1, 2),
        "contrast": ore_d - floor_d,
        "seg_threshold": thr,
    }


def _check_length(value: Any, name: str, option: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PerceptionError(f"{name} must be a number of mm ({option}), got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise PerceptionError(f"absurd {name}: {value!r} mm ({option} must be positive)")
    if v > 10_000:
        raise PerceptionError(f"absurd {name}: {v:g} mm ({option} above 10 m)")
    return v


def perceive_ore(
    image: Any,
    unit_mm: float,
    marker_mm: float,
    threshold: float | None = None,
    *,
    marker_id: int = MARKER_ID,
    marker_margin: float = MARKER_MARGIN,
    min_contrast: float = MIN_CONTRAST,
) -> Perception:
    """Turn a top-down photo of one ore beside an ArUco marker into the ore's matrix.

    Args:
        image: a path, the file's bytes, or a BGR / gray array.
        unit_mm: the unit standard length: side of one cell in mm.
        marker_mm: side of the marker's black square in mm.
        threshold: coverage threshold: a cell is occupied when the ore covers more than this
            share of it. None = :data:`DEFAULT_THRESHOLD` (0.5, area-faithful);
            :data:`CONSERVATIVE_THRESHOLD` (0.0) marks every touched cell, so no part of
            the ore lies outside its cells.
        marker_id: the marker's id in DICT_4X4_50.
        marker_margin: share of the marker side blanked out around its black square (the
            white paper); the ore must lie farther from the black square than this.
        min_contrast: smallest ore-to-floor colour difference (CIE76 delta E).

    Returns:
        A :class:`Perception`; ``matrix`` is the ore's tight box (rows down the marker's left
        edge, columns along its top edge); ``coverage`` the covered share of each cell;
        ``info`` holds ``px_per_mm``, ``unit_px``, ``marker_corners``, ``threshold``.

    Raises:
        PerceptionError: not an image, no marker, no ore, more than one ore, an ore touching
            the border, an absurd unit length.
    """
    t_start = time.perf_counter()
    u = _check_length(unit_mm, "unit length", "--unit-mm")
    S = _check_length(marker_mm, "marker size", "--marker-mm")
    thr = check_threshold(threshold)
    img = load_image(image)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    corners = find_marker(gray, marker_id)
    A = _affine_mm_to_px(corners, S)
    px_per_mm = math.sqrt(abs(np.linalg.det(A[:, :2])))
    unit_px = u * px_per_mm
    if unit_px < MIN_UNIT_PX:
        raise PerceptionError(
            f"absurd unit length: {u:g} mm is {unit_px:.1f} px in this photo "
            f"({px_per_mm:.2f} px/mm); a cell needs at least {MIN_UNIT_PX:g} px"
        )
    seg = _segment(img, corners, px_per_mm, marker_margin, min_contrast)

    # ore extent in the marker frame (mm), from its outline
    Ainv = _invert_affine(A)
    c_mm = seg["contour"].astype(np.float64) @ Ainv[:, :2].T + Ainv[:, 2]
    lo, hi = c_mm.min(axis=0), c_mm.max(axis=0)
    ext = hi - lo
    if max(ext) / u > MAX_CELLS:
        raise PerceptionError(
            f"absurd unit length: {u:g} mm makes the ore {math.ceil(ext[1] / u)}x"
            f"{math.ceil(ext[0] / u)} cells (at most {MAX_CELLS} a side)"
        )

    # 1) fine canvas in the marker frame around the ore, to find its extent to a pixel
    q = max(px_per_mm, 8.0 / u)  # samples per mm: the photo's resolution, >= 8 per cell
    q = min(q, 4096.0 / max(ext.max() + 4 / px_per_mm, 1e-6))  # keep the canvas bounded
    pad = 3.0 / px_per_mm  # 3 px around the outline
    o = lo - pad
    cw, ch = int(math.ceil((ext[0] + 2 * pad) * q)), int(math.ceil((ext[1] + 2 * pad) * q))
    soft = seg["soft"]

    def warp(origin: np.ndarray, step_mm: float, size: tuple[int, int]) -> np.ndarray:
        # canvas (i, j) centre -> mm (origin + (j+0.5, i+0.5)*step) -> px via A
        G = np.array(
            [
                [step_mm, 0, origin[0] + 0.5 * step_mm],
                [0, step_mm, origin[1] + 0.5 * step_mm],
                [0, 0, 1],
            ]
        )
        M = (np.vstack([A, [0, 0, 1]]) @ G)[:2]
        return cv2.warpAffine(
            soft,
            M,
            size,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )

    fine = warp(o, 1.0 / q, (cw, ch))
    cols = np.flatnonzero(fine.max(axis=0) >= 0.5)
    rows = np.flatnonzero(fine.max(axis=1) >= 0.5)
    if cols.size == 0 or rows.size == 0:
        raise PerceptionError("no ore found: the outline vanished when resampled")
    # sub-sample edge: the first column's covered share moves the edge inside that column
    x0 = o[0] + (cols[0] + 1 - fine[:, cols[0]].max()) / q
    y0 = o[1] + (rows[0] + 1 - fine[rows[0], :].max()) / q
    x1 = o[0] + (cols[-1] + fine[:, cols[-1]].max()) / q
    y1 = o[1] + (rows[-1] + fine[rows[-1], :].max()) / q

    # 2) the grid: cells of u mm from the ore's top-left extent, n x n samples per cell
    nw = max(1, math.ceil((x1 - x0) / u - 1e-6))
    nh = max(1, math.ceil((y1 - y0) / u - 1e-6))
    n = int(np.clip(math.ceil(u * px_per_mm), 8, 48))
    n = max(1, min(n, 4096 // max(nw, nh)))
    grid = warp(np.array([x0, y0]), u / n, (nw * n, nh * n))
    cov_full = grid.reshape(nh, n, nw, n).mean(axis=(1, 3))
    # The conservative setting (0) cannot mean "any trace": blur spreads every edge about
    # half a pixel beyond itself. A cell counts when the ore covers more than a strip of one
    # photo pixel along it, so at most about a pixel of the ore's edge is left outside.
    eff = max(thr, 1.0 / unit_px) if thr < 1.0 / unit_px else thr
    occ = cov_full > eff
    if not occ.any():
        raise PerceptionError(
            f"absurd unit length: at {u:g} mm per cell no cell is more than {thr:g} covered "
            f"(the ore is {ext[0]:.0f}x{ext[1]:.0f} mm)"
        )
    r_idx, c_idx = np.flatnonzero(occ.any(1)), np.flatnonzero(occ.any(0))
    sl = (slice(r_idx[0], r_idx[-1] + 1), slice(c_idx[0], c_idx[-1] + 1))
    matrix = np.ascontiguousarray(occ[sl].astype(np.uint8))
    coverage = np.ascontiguousarray(cov_full[sl])
    origin = np.array([x0 + c_idx[0] * u, y0 + r_idx[0] * u])
    ms = (time.perf_counter() - t_start) * 1000.0

    info = {
        "px_per_mm": px_per_mm,
        "unit_px": unit_px,
        "unit_mm": u,
        "marker_mm": S,
        "threshold": thr,
        "marker_corners": corners.tolist(),
        "affine_mm_to_px": A.tolist(),
        "grid_origin_mm": origin.tolist(),
        "grid_offset_cells": [int(r_idx[0]), int(c_idx[0])],
        "ore_extent_mm": [float(x1 - x0), float(y1 - y0)],
        "ore_area_mm2": float(seg["soft"].sum() / px_per_mm**2),
        "contrast": seg["contrast"],
    }

    def make_debug() -> np.ndarray:
        return _draw_ore_debug(img, corners, A, seg["contour"], matrix, coverage, origin, u, info)

    return Perception(
        matrix=matrix, ms=ms, kind="ore", coverage=coverage, info=info, _make_debug=make_debug
    )


def _draw_ore_debug(
    img: np.ndarray,
    corners: np.ndarray,
    A: np.ndarray,
    contour: np.ndarray,
    matrix: np.ndarray,
    coverage: np.ndarray,
    origin: np.ndarray,
    u: float,
    info: dict[str, Any],
) -> np.ndarray:
    out = img.copy()
    h, w = matrix.shape

    def px(pts_mm: np.ndarray) -> np.ndarray:
        return pts_mm @ A[:, :2].T + A[:, 2]

    overlay = out.copy()
    for i in range(h):
        for j in range(w):
            if matrix[i, j]:
                cell = origin + np.array([[j, i], [j + 1, i], [j + 1, i + 1], [j, i + 1]]) * u
                cv2.fillConvexPoly(
                    overlay,
                    np.round(px(cell) * 16).astype(np.int32),
                    (0, 200, 255),
                    lineType=cv2.LINE_AA,
                    shift=4,
                )
    cv2.addWeighted(overlay, 0.35, out, 0.65, 0, dst=out)
    lw = max(1, int(round(min(out.shape[:2]) / 500)))
    for i in range(h + 1):
        a, b = px(origin + np.array([[0, i], [w, i]]) * u)
        cv2.line(
            out,
            tuple(np.round(a).astype(int)),
            tuple(np.round(b).astype(int)),
            (0, 160, 255),
            lw,
            cv2.LINE_AA,
        )
    for j in range(w + 1):
        a, b = px(origin + np.array([[j, 0], [j, h]]) * u)
        cv2.line(
            out,
            tuple(np.round(a).astype(int)),
            tuple(np.round(b).astype(int)),
            (0, 160, 255),
            lw,
            cv2.LINE_AA,
        )
    cv2.polylines(
        out, [contour.reshape(-1, 1, 2).astype(np.int32)], True, (0, 0, 255), lw + 1, cv2.LINE_AA
    )
    cv2.polylines(
        out,
        [np.round(corners).astype(np.int32).reshape(-1, 1, 2)],
        True,
        (0, 255, 0),
        lw + 1,
        cv2.LINE_AA,
    )
    # marker axes: x (columns) red-ish, y (rows) blue-ish, each one marker side long
    S = info["marker_mm"]
    o, ax, ay = px(np.array([[0.0, 0.0], [S, 0.0], [0.0, S]]))
    for end, colour in ((ax, (60, 60, 255)), (ay, (255, 120, 60))):
        cv2.arrowedLine(
            out,
            tuple(np.round(o).astype(int)),
            tuple(np.round(end).astype(int)),
            colour,
            lw + 1,
            cv2.LINE_AA,
            tipLength=0.15,
        )
    text = (
        f"ore {h}x{w} cells @ {u:g} mm, {int(matrix.sum())} occupied, "
        f"t={info['threshold']:g}, {info['px_per_mm']:.2f} px/mm"
    )
    draw_label(out, text)
    return out
