"""Bin photos to bin matrices: floor corners -> rectify -> each cell occupied or free.

The bin is its own reference: its inner floor is L x W cells. Method:

1. **Candidates.** A small copy of the photo is split into colour classes several ways (Otsu
   on lightness; k-means in Lab with 3 and 4 classes). In each class mask, every hole (a
   region the class surrounds, like the floor inside a rim of walls) and every blob clear of
   the image border is a candidate outline. Each is fitted with a quadrilateral: convex
   hull (an ore that touches a wall only dents the outline inward), four vertices, then each
   side refitted as a line through the outline points near it, so a corner hidden by an ore
   is found where its two sides meet.
2. **Floor.** Among the well-fitted quadrilaterals of the bin's aspect, start from the
   largest (the bin's outer edge, or the floor when the walls leave the frame) and step
   inward while the ring between the two is one colour class (the rim); the innermost is the
   floor. Its corners are ordered top-left, top-right, bottom-right, bottom-left as seen in
   the image: rows (x, length L) run down the image, columns (y, width W) to the right.
3. **Cells.** The floor is rectified with the homography of its four corners (here a full
   homography is right: the four points span the whole region measured). Each cell's core
   (the middle 60 %) is compared with a smooth model of the floor's colour (fitted on the
   cells that look like floor, seeded by the most common cell colour, with more weight on the
   top rows, which the packing fills last); a cell is occupied when more than ``threshold``
   of its core differs from the floor.

Why this file is long: the bin pipeline above is one sequence of steps sharing the same
intermediate images (candidates, outline, sides, floor model); each step is a function, the
file keeps them in reading order.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ..ores import parse_bin
from ._image import delta_e, load_image
from ._types import Perception, PerceptionError, check_threshold, draw_label

__all__ = ["perceive_bin", "find_bin_floor"]

#: Sides of the coarse copy where the floor's outline is found and of the finer copy where
#: its sides are placed (px).
DETECT_SIDE = 640
#: Share of the band outside every side in the rim's colour that settles the floor at once.
RIM_CLEAN = 0.98
#: Largest ratio between the floor's measured aspect (rows/columns) and the bin's asked for:
#: found floors are within 1 % of their bin's; a 10x12 floor read as 20x20 is off by 20 %.
ASPECT_MATCH = 1.08
#: Smallest cell (px) the working copy keeps for a bin that fills the frame.
MIN_CELL_PX = 7
#: Smallest share of the image the floor must cover.
MIN_FLOOR_SHARE = 0.03
#: Largest disagreement between the floor's aspect in the image and L:W (tilt, lens).
ASPECT_TOLERANCE = 1.3


@dataclass
class _Quad:
    corners: np.ndarray  # (4, 2) float, image px of the working copy, ordered TL TR BR BL
    quality: float  # hull area / quad area (1 = a clean quadrilateral)
    area: float
    source: int  # index of the class mask it came from


def _order(c: np.ndarray) -> np.ndarray:
    """Corners ordered clockwise in the image starting at the top-left one."""
    ctr = c.mean(axis=0)
    ang = np.arctan2(c[:, 1] - ctr[1], c[:, 0] - ctr[0])
    idx = np.argsort(ang)  # increasing angle = clockwise on screen (y down)
    c = c[idx]
    ang = ang[idx]
    start = int(np.argmin(np.abs(np.angle(np.exp(1j * (ang + 3 * math.pi / 4))))))
    return np.roll(c, -start, axis=0)


def _line_intersection(l1: tuple[np.ndarray, np.ndarray], l2: tuple[np.ndarray, np.ndarray]):
    (p, d), (q, e) = l1, l2
    A = np.array([d, -e]).T
    if abs(np.linalg.det(A)) < 1e-9:
        return None
    t = np.linalg.solve(A, q - p)
    return p + t[0] * d


def _fit_quad(contour: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The smallest quadrilateral whose four sides lie on long edges of the outline's convex
    hull and that encloses it; ``(corners, hull area / quad area)`` or None.

    Ores only dent the floor's outline inward, so the hull keeps the floor's sides; an ore
    in a corner cuts the hull's corner off, and intersecting the two sides restores it.
    """
    pts = contour.reshape(-1, 2).astype(np.float64)
    hull = cv2.convexHull(contour.reshape(-1, 1, 2)).reshape(-1, 2).astype(np.float64)
    if len(hull) < 4:
        return None
    ha = cv2.contourArea(hull.astype(np.float32))
    if ha <= 0:
        return None
    size = math.sqrt(ha)
    tol = max(1.5, 0.01 * size)
    # hull edges, longest first; pieces of one straight side are merged
    edges = []
    for k in range(len(hull)):
        p0, p1 = hull[k], hull[(k + 1) % len(hull)]
        ln = float(np.linalg.norm(p1 - p0))
        if ln > 0.05 * size:
            edges.append((ln, k, p0, (p1 - p0) / ln))
    edges.sort(key=lambda e: -e[0])
    lines: list[tuple[int, np.ndarray, np.ndarray]] = []  # (hull position, point, direction)
    for _ln, k, p0, d in edges:
        nrm = np.array([-d[1], d[0]])
        if any(
            abs(d @ ld) > math.cos(math.radians(8)) and abs((p0 - lp) @ nrm) < 3 * tol
            for _, lp, ld in lines
        ):
            continue
        # refit the side on the outline points close to its line
        off = (pts - p0) @ nrm
        sel = np.abs(off) < tol
        if sel.sum() >= 8:
            vx, vy, x0, y0 = cv2.fitLine(
                pts[sel].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01
            ).ravel()
            q, e = np.array([x0, y0], np.float64), np.array([vx, vy], np.float64)
            if e @ d < 0:
                e = -e
        else:
            q, e = p0, d
        lines.append((k, q, e))
        if len(lines) == 8:
            break
    if len(lines) < 4:
        return None
    lines.sort(key=lambda t: t[0])  # hull order: consecutive sides meet at the corners
    best = None
    from itertools import combinations

    for combo in combinations(range(len(lines)), 4):
        ls = [lines[i] for i in combo]
        corners = []
        for j in range(4):
            x = _line_intersection(ls[j - 1][1:], ls[j][1:])
            if x is None:
                break
            corners.append(x)
        if len(corners) < 4:
            continue
        c = np.array(corners)
        quad = c.astype(np.float32).reshape(-1, 1, 2)
        if not cv2.isContourConvex(quad):
            continue
        qa = cv2.contourArea(quad)
        if qa < ha * 0.98 or (best is not None and qa >= best[0]):
            continue
        ok = True
        for j in range(4):  # corner angles of a rectangle seen from nearly above
            a, b = c[j - 1] - c[j], c[(j + 1) % 4] - c[j]
            cosang = a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-12)
            if abs(cosang) > math.cos(math.radians(55)):
                ok = False
                break
        if not ok:
            continue
        # it must enclose the hull (up to the fit tolerance)
        if min(cv2.pointPolygonTest(quad, (float(x), float(y)), True) for x, y in hull) < -3 * tol:
            continue
        best = (qa, c)
    if best is None:
        return None
    return _order(best[1]), float(ha / best[0])


def _class_masks(small: np.ndarray) -> list[np.ndarray]:
    lab = cv2.cvtColor(small, cv2.COLOR_BGR2Lab)
    masks = []
    _, m = cv2.threshold(lab[:, :, 0], 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    masks += [m, 1 - m]
    px = lab.reshape(-1, 3).astype(np.float32)
    sample = px[:: max(1, len(px) // 20000)]
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    for k in (3, 4):
        cv2.setRNGSeed(k)  # deterministic: the same photo gives the same answer
        _, _, centres = cv2.kmeans(sample, k, None, crit, 2, cv2.KMEANS_PP_CENTERS)
        img_f = px.reshape(small.shape)
        dist = [
            cv2.transform(
                cv2.pow(cv2.subtract(img_f, (float(c[0]), float(c[1]), float(c[2]), 0.0)), 2),
                np.ones((1, 3), np.float32),
            )
            for c in centres
        ]
        lab_k = np.argmin(np.stack(dist, axis=-1), axis=-1)
        for c in range(k):
            masks.append((lab_k == c).astype(np.uint8))
        # a lighting gradient can split the rim into a lit and a shaded class: also try
        # the union of two classes of similar colour
        for a in range(k):
            for b in range(a + 1, k):
                dab = centres[a] - centres[b]
                dab[0] *= 100.0 / 255.0
                if float(np.linalg.norm(dab)) < 35.0:
                    masks.append(((lab_k == a) | (lab_k == b)).astype(np.uint8))
    ker = np.ones((3, 3), np.uint8)
    return [
        cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, ker), cv2.MORPH_CLOSE, ker)
        for m in masks
    ]


def _candidates(masks: list[np.ndarray], min_area: float) -> list[_Quad]:
    h, w = masks[0].shape
    out: list[_Quad] = []
    for si, m in enumerate(masks):
        cs, hier = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        if hier is None:
            continue
        for c, hh in zip(cs, hier[0], strict=True):
            area = cv2.contourArea(c)
            if area < min_area:
                continue
            if hh[3] < 0:  # an outer boundary: a blob; skip those cut by the image border
                x, y, bw, bh = cv2.boundingRect(c)
                if x <= 1 or y <= 1 or x + bw >= w - 1 or y + bh >= h - 1:
                    continue
            fit = _fit_quad(c)
            if fit is None:
                continue
            corners, quality = fit
            qa = float(cv2.contourArea(corners.astype(np.float32)))
            if quality < 0.85 or quality > 1.08:
                continue
            out.append(_Quad(corners, quality, qa, si))
    return out


def _poly_mask(shape: tuple[int, int], corners: np.ndarray) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(m, np.round(corners * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    return m


def _aspect(c: np.ndarray) -> float:
    """(length of the left/right sides) / (length of the top/bottom sides)."""
    tl, tr, br, bl = c
    return float(
        (np.linalg.norm(bl - tl) + np.linalg.norm(br - tr))
        / (np.linalg.norm(tr - tl) + np.linalg.norm(br - bl))
    )


def find_bin_floor(img: np.ndarray, bin: tuple[int, int]) -> np.ndarray:
    """The floor's corners ``(4, 2)`` in image px: top-left, top-right, bottom-right,
    bottom-left (rows of the bin matrix run from the top side to the bottom side).

    Raises:
        PerceptionError: no quadrilateral floor of the bin's aspect inside a rim was found.
    """
    L, W = bin
    h, w = img.shape[:2]

    def shrink(side: int) -> tuple[np.ndarray, float]:
        f = min(1.0, side / max(h, w))
        im = (
            cv2.resize(
                img,
                (max(1, int(round(w * f))), max(1, int(round(h * f)))),
                interpolation=cv2.INTER_AREA,
            )
            if f < 1
            else img.copy()
        )
        return cv2.GaussianBlur(im, (0, 0), 1.0), f

    # find the outline on a coarse copy (colour classes, contours), then place its sides
    # on a finer one
    # a floor filling the frame should keep cells of >= MIN_CELL_PX in the working copy
    side = int(max(DETECT_SIDE, MIN_CELL_PX * max(L, W) / 0.8 * max(h, w) / min(h, w)))
    coarse, s1 = shrink(side)
    small, s = coarse, s1
    sh, sw = coarse.shape[:2]
    masks = _class_masks(coarse)
    quads = _candidates(masks, MIN_FLOOR_SHARE * sh * sw)
    want = L / W
    fits = [
        q for q in quads if 1 / ASPECT_TOLERANCE <= _aspect(q.corners) / want <= ASPECT_TOLERANCE
    ]
    if not fits:
        swapped = [
            q
            for q in quads
            if 1 / ASPECT_TOLERANCE <= _aspect(q.corners) * want <= ASPECT_TOLERANCE
        ]
        if swapped and L != W:
            raise PerceptionError(
                f"bin corners not found for a {L}x{W} bin: the floor in the photo looks "
                f"{W}x{L} (rows run down the image); check --bin or rotate the photo"
            )
        raise PerceptionError(
            "bin corners not found: no four-cornered floor inside a contrasting rim "
            "(photograph the bin from above with the whole rim in view)"
        )
    # one candidate per outline (several class masks find the same floor)
    fits.sort(key=lambda q: -q.quality)
    uniq: list[tuple[_Quad, np.ndarray]] = []
    for q in fits:
        pm = _poly_mask((sh, sw), q.corners)
        dup = False
        for _, um in uniq:
            inter = np.count_nonzero(pm & um)
            if inter / max(1, np.count_nonzero(pm | um)) > 0.98:
                dup = True
                break
        if not dup:
            uniq.append((q, pm))
    ranked = _select_floor([q for q, _ in uniq], [m for _, m in uniq], masks)
    lab_small = _lab_f(small)
    k = s / s1
    # place the sides of the best few outlines on the rim, then keep the one with the
    # cleanest rim all round (the first in rank order on ties)
    best: tuple[float, int, _Quad] | None = None
    tried: list[np.ndarray] = []
    for r, cand in enumerate(ranked):
        if len(tried) == 6:
            break
        # outlines that several class masks found alike need one try
        cm = _poly_mask(coarse.shape[:2], cand.corners)
        if any(np.count_nonzero(cm & t) / max(1, np.count_nonzero(cm | t)) > 0.9 for t in tried):
            continue
        tried.append(cm)
        sel = _Quad(cand.corners * k, cand.quality, cand.area * k * k, cand.source)
        sel = _inner_of_rim(lab_small, sel, want)
        for _ in range(3):  # a side far off may need a second step
            new = _refine_with_rim(lab_small, sel, want)
            moved = float(np.abs(new.corners - sel.corners).max())
            sel = new
            if moved < 0.5:
                break
        score = round(_rim_all_round(lab_small, sel), 2)
        if best is None or (score, -r) > (best[0], -best[1]):
            best = (score, r, sel)
        if score >= RIM_CLEAN:
            break  # a clean rim all round: no other outline can do better
    sel = best[2]
    got = _aspect(sel.corners)
    if not 1 / ASPECT_MATCH <= got / want <= ASPECT_MATCH:
        raise PerceptionError(
            f"the bin floor in the photo does not match a {L}x{W} bin: its sides are in the "
            f"ratio {got:.2f} (rows/columns), a {L}x{W} bin's are {want:.2f}; check --bin "
            "(rows x columns of the floor as photographed)"
        )
    return sel.corners / s


def _lab_f(bgr: np.ndarray) -> np.ndarray:
    """CIE Lab as float32 with L in 0..100 (so distances are CIE76 delta E)."""
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2Lab).astype(np.float32)
    lab[:, :, 0] *= 100.0 / 255.0
    return lab


def _rim_all_round(small: np.ndarray, q: _Quad) -> float:
    """How much just outside every side of ``q`` lies one colour (the rim): the smallest
    per-side share of band points near the band's median colour. A wrong side (through
    ores, or out on the table) scores low."""
    lab = small  # CIE Lab, float32 (see _lab_f)
    h, w = lab.shape[:2]
    pts = _side_samples(q.corners, 3.0, 40)
    x = np.clip(np.round(pts[..., 0]).astype(int), 0, w - 1)
    y = np.clip(np.round(pts[..., 1]).astype(int), 0, h - 1)
    c = lab[y, x]
    rim = np.median(c.reshape(-1, 3), axis=0)
    d = np.linalg.norm(c - rim, axis=2)
    tau = float(np.clip(3.0 * float(np.median(d)) + 6.0, 10.0, 25.0))
    return float((d < tau).mean(axis=1).min())


def _inner_of_rim(small: np.ndarray, q: _Quad, want: float) -> _Quad:
    """If ``q`` is the bin's outer edge (one uniform colour just inside all four sides, the
    rim, and another outside), return the floor: the hole in the mask of the rim's colour.

    The colour classes can miss the floor when dark ores along the walls merge with dark
    walls; a mask of the rim's own colour, read off this outline, separates them. (A floor
    whose ores touch no wall also has one colour inside all its sides, but then there is no
    rectangular hole of the bin's aspect inside it, so it stays.)
    """
    lab = small  # CIE Lab, float32 (see _lab_f)
    h, w = lab.shape[:2]
    band_in = _side_samples(q.corners, -3.0, 40)
    band_out = _side_samples(q.corners, 3.0, 40)
    ok = (
        (band_in[..., 0] >= 0)
        & (band_in[..., 0] < w)
        & (band_in[..., 1] >= 0)
        & (band_in[..., 1] < h)
    )
    if ok.sum(axis=1).min() < 20:
        return q

    def look(pts: np.ndarray) -> np.ndarray:
        x = np.clip(np.round(pts[..., 0]).astype(int), 0, w - 1)
        y = np.clip(np.round(pts[..., 1]).astype(int), 0, h - 1)
        return lab[y, x]

    cin, cout = look(band_in), look(band_out)
    rim = np.median(cin[ok], axis=0)
    d_in = np.linalg.norm(cin - rim, axis=2)
    spread = float(np.median(d_in[ok]))
    tau = float(np.clip(3.0 * spread + 6.0, 10.0, 25.0))
    if min(float((d_in[k][ok[k]] < tau).mean()) for k in range(4)) < 0.8:
        return q  # not one colour all round just inside: not a rim
    if float(np.linalg.norm(np.median(cout.reshape(-1, 3), axis=0) - rim)) < 15.0:
        return q  # no edge between inside and outside
    d = np.linalg.norm(lab - rim, axis=2)
    mask = (d < tau).astype(np.uint8)
    ker = np.ones((3, 3), np.uint8)
    mask = cv2.morphologyEx(cv2.morphologyEx(mask, cv2.MORPH_OPEN, ker), cv2.MORPH_CLOSE, ker)
    qm = _poly_mask((h, w), q.corners)
    mask &= qm
    cs, hier = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hier is None:
        return q
    best = None
    for c, hh in zip(cs, hier[0], strict=True):
        if hh[3] < 0:
            continue
        a = cv2.contourArea(c)
        if a < 0.4 * q.area or (best is not None and a <= best.area):
            continue
        fit = _fit_quad(c)
        if fit is None:
            continue
        corners, quality = fit
        area = float(cv2.contourArea(corners.astype(np.float32)))
        if not (0.85 <= quality <= 1.08) or not (
            1 / ASPECT_TOLERANCE <= _aspect(corners) / want <= ASPECT_TOLERANCE
        ):
            continue
        best = _Quad(corners, quality, area, -1)
    return best or q


def _refine_with_rim(small: np.ndarray, q: _Quad, want: float) -> _Quad:
    """Move each side of the floor estimate onto the rim's inner edge.

    The colour classes may lump a dark ore with dark walls (or a light one with light
    walls); an ore along a whole side then pulls that side inward. The rim's colour is read
    just outside the four sides (a median: right if most of the outline is right), and each
    side is replaced by the nearby straight line with rim colour just outside it and a
    colour change across it, which an ore's inner edge does not have.
    """
    lab = small  # CIE Lab, float32 (see _lab_f)
    h, w = lab.shape[:2]

    def colours(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.clip(np.round(pts[..., 0]).astype(int), 0, w - 1)
        y = np.clip(np.round(pts[..., 1]).astype(int), 0, h - 1)
        inside = (pts[..., 0] >= 0) & (pts[..., 0] < w) & (pts[..., 1] >= 0) & (pts[..., 1] < h)
        return lab[y, x], inside

    c = q.corners
    band, ok = colours(_side_samples(c, 3.0, 40))
    if ok.sum() < 40:
        return q
    rim = np.median(band[ok], axis=0)
    spread = float(np.median(np.linalg.norm(band[ok] - rim, axis=1)))
    tau = float(np.clip(3.0 * spread + 6.0, 10.0, 25.0))
    side_len = min(np.linalg.norm(c[(k + 1) % 4] - c[k]) for k in range(4))
    r = int(max(3, round(0.12 * side_len)))
    t = np.linspace(0.06, 0.94, 40)

    def best_shift(
        p0: np.ndarray, p1: np.ndarray, nrm: np.ndarray, offs: np.ndarray, a0: float, b0: float
    ) -> tuple[float, float]:
        # candidate lines: the side's ends moved along the normal by (a, b)
        A, B = np.meshgrid(a0 + offs, b0 + offs, indexing="ij")
        A, B = A.ravel(), B.ravel()
        base = p0[None, None, :] + t[None, :, None] * (p1 - p0)[None, None, :]
        shift = (A[:, None] * (1 - t)[None, :] + B[:, None] * t[None, :])[:, :, None] * nrm
        on = base + shift  # (candidates, 40, 2)
        out_c, ok_o = colours(on + 2.0 * nrm)
        in_c, ok_i = colours(on - 2.0 * nrm)
        rimlike = np.linalg.norm(out_c - rim, axis=2) < tau
        step = np.minimum(np.linalg.norm(out_c - in_c, axis=2), 40.0)
        score = (rimlike * step * ok_o * ok_i).mean(axis=1)
        i = int(np.argmax(score))
        return float(A[i]), float(B[i])

    lines = []
    coarse = np.arange(-r, r + 1, 3, dtype=np.float64)
    fine = np.arange(-2, 3, dtype=np.float64)
    for k in range(4):
        p0, p1 = c[k], c[(k + 1) % 4]
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        nrm = np.array([d[1], -d[0]])  # outward
        a, b = best_shift(p0, p1, nrm, coarse, 0.0, 0.0)  # coarse, then to the pixel
        a, b = best_shift(p0, p1, nrm, fine, a, b)
        q0 = p0 + a * nrm
        q1 = p1 + b * nrm
        lines.append((q0, (q1 - q0) / np.linalg.norm(q1 - q0)))
    corners = []
    for k in range(4):
        x = _line_intersection(lines[k - 1], lines[k])
        if x is None:
            return q
        corners.append(x)
    corners = np.array(corners)
    quad = corners.astype(np.float32)
    if not cv2.isContourConvex(quad.reshape(-1, 1, 2)):
        return q
    area = float(cv2.contourArea(quad))
    if not (1 / ASPECT_TOLERANCE <= _aspect(corners) / want <= ASPECT_TOLERANCE):
        return q
    if not (0.7 * q.area <= area <= 1.6 * q.area):
        return q
    return _Quad(corners, q.quality, area, -1)


def _side_samples(c: np.ndarray, offset: float, n: int = 24) -> np.ndarray:
    """``(4, n, 2)`` points along each side of quad ``c`` (clockwise), ``offset`` px outward."""
    out = []
    t = np.linspace(0.12, 0.88, n)[:, None]
    for k in range(4):
        p0, p1 = c[k], c[(k + 1) % 4]
        d = (p1 - p0) / (np.linalg.norm(p1 - p0) + 1e-12)
        nrm = np.array([d[1], -d[0]])  # outward for clockwise corners on a y-down screen
        out.append(p0 + t * (p1 - p0) + offset * nrm)
    return np.array(out)


def _look_up(mask: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    ij = np.round(pts).astype(int)
    inside = (ij[..., 0] >= 0) & (ij[..., 0] < w) & (ij[..., 1] >= 0) & (ij[..., 1] < h)
    v = np.zeros(pts.shape[:-1], bool)
    v[inside] = mask[ij[..., 1][inside], ij[..., 0][inside]] > 0
    return v


def _look_up_colour(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    ij = np.round(pts).astype(int)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    return img[ij[ok, 1], ij[ok, 0]]


def _band(q: _Quad, masks: list[np.ndarray], within: np.ndarray | None = None) -> float:
    """How much the band just outside ``q`` is one colour class all round: the smallest
    per-side share of the best class (0..1). With ``within``, band points must also lie
    inside that mask (the outer outline of a rim)."""
    pts = _side_samples(q.corners, 3.0)
    ok = np.ones(pts.shape[:2], bool) if within is None else _look_up(within, pts)
    best = 0.0
    for m in masks:
        hit = _look_up(m, pts) & ok
        best = max(best, float(hit.mean(axis=1).min()))
    return best


def _select_floor(
    quads: list[_Quad], qmasks: list[np.ndarray], masks: list[np.ndarray]
) -> list[_Quad]:
    """The outlines ranked as the floor: first the inner one of a pair with a rim of one
    colour class between them (the wall tops); with no such pair, the outline with the most
    uniform band around it (the walls left the frame, or the ground blends with them)."""
    pairs = []
    for i, q in enumerate(quads):
        for j, p in enumerate(quads):
            if i == j or not (0.4 * p.area <= q.area <= 0.97 * p.area):
                continue
            if np.count_nonzero(qmasks[i] & (1 - qmasks[j])) > 0.02 * q.area:
                continue  # q is not inside p
            if _band(q, masks, within=qmasks[j]) >= 0.8:
                pairs.append((j, i))
    inner = {i for _, i in pairs}
    outer = {j for j, _ in pairs}
    # innermost: inside a rim, not itself around another rim (the bin's outer edge is);
    # then the other inner ones; then the rest by how uniform the band around them is
    band = [round(_band(q, masks), 1) for q in quads]

    def rank(ids) -> list[int]:
        return sorted(ids, key=lambda i: (band[i], quads[i].area), reverse=True)

    first = rank(i for i in inner if i not in outer)
    order = first + rank(i for i in inner if i not in first)
    order += rank(i for i in range(len(quads)) if i not in order)
    return [quads[i] for i in order]


def _refuse_ore_photo(img: np.ndarray) -> None:
    """Refuse a photo that shows the ores' reference marker anywhere: an ore photo, whose
    floor-like outlines are the paper or the table, not a bin."""
    from .ore import MARKER_ID, _aruco

    _, ids, _ = _aruco().detectMarkers(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    if ids is not None and MARKER_ID in {int(i) for i in ids.ravel()}:
        raise PerceptionError(
            f"no bin floor in the photo: it shows the ores' reference marker (ArUco id "
            f"{MARKER_ID}), so it is an ore photo (use --kind ore), not a photo of the bin"
        )


def _refuse_marker(img: np.ndarray, corners: np.ndarray) -> None:
    """An ArUco marker's black square inside its white paper looks like a floor in a rim;
    refuse that (an ore photo given as a bin photo) instead of reading its bits as ores."""
    from .ore import _aruco

    x, y, w, h = cv2.boundingRect(corners.astype(np.float32))
    if w * h > 0.25 * img.shape[0] * img.shape[1]:
        return
    pad = int(0.3 * max(w, h))
    x0, y0 = max(0, x - pad), max(0, y - pad)
    roi = cv2.cvtColor(img[y0 : y + h + pad, x0 : x + w + pad], cv2.COLOR_BGR2GRAY)

    found, ids, _ = _aruco().detectMarkers(roi)
    floor = corners.astype(np.float32).reshape(-1, 1, 2)
    area = cv2.contourArea(floor)
    for c in found or ():
        c = c.reshape(4, 2) + np.array([x0, y0])
        ctr = tuple(float(v) for v in c.mean(axis=0))
        if (
            cv2.pointPolygonTest(floor, ctr, False) > 0
            and cv2.contourArea(c.astype(np.float32)) > 0.2 * area
        ):
            raise PerceptionError(
                "bin corners not found: the only floor-like outline is an ArUco marker "
                "(is this an ore photo? use --kind ore)"
            )


def _floor_model(
    cell_lab: np.ndarray,
    weights: np.ndarray,
    floor_lab: np.ndarray | None,
    rim_lab: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Smooth floor colour per cell (up to quadratic in the cell position) and the floor cells.

    Without ``floor_lab`` the floor's colour is the cell colour that is common (weighted by
    ``weights``) and far in lightness from the rim (``rim_lab``): the photo requirements ask
    for a floor that contrasts with its rim, while ores are usually mid-tone.
    """
    L, W, _ = cell_lab.shape
    flat = cell_lab.reshape(-1, 3)
    wts = weights.ravel()

    # the most common cell colour (weighted): the floor, seen in the free cells
    # (on at most 1500 x 1500 cells: the mode does not need every pair)
    sub = np.arange(0, len(flat), max(1, len(flat) // 1500))
    D = delta_e(flat[sub][:, None, :], flat[sub][None, :, :])
    score = ((D < 12.0) * wts[sub][None, :]).sum(axis=1)
    if floor_lab is not None:
        # a known floor colour picks the mode near it (light and white balance shift it)
        near = delta_e(flat[sub], floor_lab[None]) < 30.0
        if not near.any():
            return np.repeat(floor_lab[None], L * W, axis=0).reshape(L, W, 3), np.zeros(
                (L, W), bool
            )
        score = np.where(near, score, -1.0)
    elif rim_lab is not None:
        contrast = np.abs(flat[sub][:, 0] - rim_lab[0]) * (100.0 / 255.0)
        score = score * (np.maximum(contrast, 5.0) / 100.0) ** 2
    seed = flat[sub][int(np.argmax(score))]
    floor = delta_e(flat, seed[None]) < 12.0
    xx, yy = np.meshgrid(np.linspace(-1, 1, W), np.linspace(-1, 1, L))
    X = np.stack(
        [
            np.ones(L * W),
            xx.ravel(),
            yy.ravel(),
            xx.ravel() ** 2,
            yy.ravel() ** 2,
            (xx * yy).ravel(),
        ],
        axis=1,
    )
    model = np.repeat(seed[None], L * W, axis=0)
    for _ in range(4):
        # the model's order follows the evidence: few free cells cannot carry a quadratic
        nf = int(floor.sum())
        k = 6 if nf >= 40 else 3 if nf >= 10 else 0
        if k:
            Xf = X[floor][:, :k]
            coef = np.linalg.solve(Xf.T @ Xf + 1e-6 * np.eye(k), Xf.T @ flat[floor])
            model = X[:, :k] @ coef
        elif floor.any():
            model = np.repeat(flat[floor].mean(axis=0)[None], L * W, axis=0)
        r = delta_e(flat, model)
        sig = 1.4826 * float(np.median(r[floor])) if floor.any() else 3.0
        # the floor may shade across the bin, but never turns into another colour
        # (cell medians of true floor lie within a few delta E of a good model: a wide
        # threshold would let dark or pale ores in and the model drift towards them)
        new = (r < float(np.clip(4.0 * sig, 6.0, 12.0))) & (delta_e(flat, seed[None]) < 35.0)
        if (new == floor).all():
            break
        floor = new
    return model.reshape(L, W, 3).astype(np.float32), floor.reshape(L, W)


def perceive_bin(
    image: Any,
    bin: tuple[int, int] | str,
    threshold: float | None = None,
    *,
    floor_color: tuple[int, int, int] | None = None,
    samples: int = 16,
) -> Perception:
    """Turn a top-down photo of the bin into its bin matrix (1 = occupied).

    Args:
        image: a path, the file's bytes, or a BGR / gray array.
        bin: ``(L, W)`` cells of the inner floor (or ``"LxW"``); rows (x, the length L) run
            down the image from the bin's top side, columns (y) to the right.
        threshold: share of a cell's core that must differ from the floor for the cell to be
            occupied (default 0.5).
        floor_color: the floor's colour (BGR) when known; otherwise it is taken from the
            cells, which needs some free floor in view (see docs/perception.md).
        samples: samples per cell side in the rectified floor.

    Returns:
        A :class:`Perception` with the ``(L, W)`` matrix, ``coverage`` (the differing share of
        each cell's core) and ``info["corners"]`` (the floor's corners in image px).

    Raises:
        PerceptionError: not an image, or the floor's corners cannot be found.
    """
    t_start = time.perf_counter()
    L, W = parse_bin(bin)
    thr = check_threshold(threshold)
    img = load_image(image)
    if img.ndim == 3:
        _refuse_ore_photo(img)
    corners = find_bin_floor(img, (L, W))
    _refuse_marker(img, corners)
    n = max(3, min(int(samples), 4096 // max(L, W)))
    dst = np.array([[0, 0], [W * n, 0], [W * n, L * n], [0, L * n]], np.float32)
    Hm = cv2.getPerspectiveTransform(corners.astype(np.float32), dst)
    cell_px = math.sqrt(cv2.contourArea(corners.astype(np.float32)) / (L * W))
    src = img
    if cell_px > 2 * n:  # anti-alias before sampling the cell at n x n
        src = cv2.GaussianBlur(img, (0, 0), 0.4 * cell_px / n)
    rect = cv2.warpPerspective(
        src, Hm, (W * n, L * n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    # a little smoothing: pixel noise down, so the floor/ore split can sit close to the floor
    rect = cv2.GaussianBlur(rect, (0, 0), max(0.8, n / 16))
    lab8 = cv2.cvtColor(rect, cv2.COLOR_BGR2Lab)
    m0, m1 = int(round(0.2 * n)), n - int(round(0.2 * n))
    cells = lab8.reshape(L, n, W, n, 3)[:, m0:m1, :, m0:m1, :].astype(np.float32)
    cell_lab = np.median(
        cells.reshape(L, m1 - m0, W, m1 - m0, 3).transpose(0, 2, 1, 3, 4).reshape(L, W, -1, 3),
        axis=2,
    )
    weights = np.repeat((1.0 + (L - 1 - np.arange(L)) / max(L - 1, 1))[:, None], W, axis=1)
    floor_lab = None
    if floor_color is not None:
        fc = np.array(floor_color, np.uint8).reshape(1, 1, 3)
        floor_lab = cv2.cvtColor(fc, cv2.COLOR_BGR2Lab).reshape(3).astype(np.float32)
    # the rim's colour, just outside the floor's sides
    rim_pts = _side_samples(corners, max(3.0, 0.12 * cell_px)).reshape(-1, 2)
    rim_px = _look_up_colour(img, rim_pts)
    rim_lab = None
    if len(rim_px):
        rim_lab = (
            cv2.cvtColor(
                np.median(rim_px, axis=0).astype(np.uint8).reshape(1, 1, 3), cv2.COLOR_BGR2Lab
            )
            .reshape(3)
            .astype(np.float32)
        )
    model, floor_cells = _floor_model(cell_lab, weights, floor_lab, rim_lab)
    # per-pixel difference from the floor model, in each cell's core
    model_px = np.repeat(np.repeat(model, n, axis=0), n, axis=1)
    d = delta_e(lab8, model_px)
    dcore = d.reshape(L, n, W, n)[:, m0:m1, :, m0:m1]
    fl = dcore.transpose(0, 2, 1, 3)[floor_cells]
    # the floor's own spread (noise, texture, what the smooth model misses): the pixel
    # distances are chi-like, so 3x their median is far in their tail
    tau = float(np.clip(3.0 * float(np.median(fl)), 8.0, 20.0)) if fl.size else 12.0
    share = (dcore > tau).mean(axis=(1, 3))
    matrix = (share > thr).astype(np.uint8)
    ms = (time.perf_counter() - t_start) * 1000.0
    info = {
        "corners": corners.tolist(),
        "cell_px": cell_px,
        "threshold": thr,
        "delta_e": tau,
        "bin": [L, W],
    }

    def make_debug() -> np.ndarray:
        return _draw_bin_debug(img, corners, Hm, matrix, L, W, n, info)

    return Perception(
        matrix=matrix,
        ms=ms,
        kind="bin",
        coverage=share.astype(np.float32),
        info=info,
        _make_debug=make_debug,
    )


def _draw_bin_debug(img, corners, Hm, matrix, L, W, n, info) -> np.ndarray:
    out = img.copy()
    Hinv = np.linalg.inv(Hm)

    def px(p: np.ndarray) -> np.ndarray:
        return cv2.perspectiveTransform(p.reshape(-1, 1, 2).astype(np.float64), Hinv).reshape(-1, 2)

    lw = max(1, int(round(min(out.shape[:2]) / 600)))
    overlay = out.copy()
    for i in range(L):
        for j in range(W):
            if matrix[i, j]:
                cell = np.array([[j, i], [j + 1, i], [j + 1, i + 1], [j, i + 1]], float) * n
                cv2.fillConvexPoly(
                    overlay, np.round(px(cell) * 16).astype(np.int32), (0, 0, 255), cv2.LINE_AA, 4
                )
    cv2.addWeighted(overlay, 0.3, out, 0.7, 0, dst=out)
    grid = [[[0, i * n], [W * n, i * n]] for i in range(L + 1)]  # rows, then columns
    grid += [[[j * n, 0], [j * n, L * n]] for j in range(W + 1)]
    for seg in grid:
        a, b = px(np.array(seg, float))
        cv2.line(
            out,
            tuple(np.round(a).astype(int)),
            tuple(np.round(b).astype(int)),
            (0, 220, 255),
            lw,
            cv2.LINE_AA,
        )
    for k, c in enumerate(corners):
        cv2.circle(out, tuple(np.round(c).astype(int)), 4 * lw + 2, (0, 255, 0), -1, cv2.LINE_AA)
        cv2.putText(
            out,
            "TL TR BR BL".split()[k],
            tuple(np.round(c).astype(int) + 6),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (0, 255, 0),
            1,
            cv2.LINE_AA,
        )
    draw_label(out, f"bin {L}x{W}, {int(matrix.sum())} occupied")
    return out
