"""Synthetic top-down photos with known truth, for tests, benchmarks, the lab demo and docs.

Two scenes, both drawn with OpenCV from a known matrix and both seeded:

* :func:`synth_ore_photo`: one ore on a contrasting floor beside an ArUco marker
  (DICT_4X4_50, id 0) with a white paper border. The truth is the ore's outline rasterized
  in the marker's frame by the same coverage rule that :func:`perceive_ore` uses, so the
  test measures perception, not the outline style.
* :func:`synth_bin_photo`: a bin seen from above (ground, a rim of walls, the inner floor of
  L x W cells) holding ores on the cells of a bin matrix. The truth is the bin matrix.

The nuisances are those of a hand-eye camera: scale (camera height), roll, a slight tilt
(a small perspective term), a lighting gradient and vignetting, colour casts, blur, sensor
noise and JPEG compression.

Why this file is long: the synthetic ore and bin photos share the scene model (lighting,
floor texture, marker, camera warp) that makes them testable against a known truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ._types import DEFAULT_THRESHOLD

__all__ = [
    "synth_ore_photo",
    "synth_bin_photo",
    "random_bin_matrix",
    "ore_outline",
    "rasterize_outline",
    "rock_outline",
    "FLOOR_COLOURS",
    "ORE_COLOURS",
]

#: Floors an ore is photographed on (BGR): paper, cloth and mats of both polarities.
FLOOR_COLOURS: dict[str, tuple[int, int, int]] = {
    "white paper": (236, 238, 240),
    "light grey": (196, 198, 196),
    "beige": (186, 214, 228),
    "black cloth": (28, 28, 30),
    "dark grey": (62, 62, 60),
    "green mat": (70, 110, 40),
    "blue mat": (140, 80, 30),
}
#: Rock colours (BGR): greys, browns, reddish iron ores, greenish copper ores, light quartz.
ORE_COLOURS: dict[str, tuple[int, int, int]] = {
    "grey rock": (118, 120, 122),
    "dark rock": (52, 55, 60),
    "brown": (55, 90, 130),
    "red iron": (50, 60, 150),
    "ochre": (40, 130, 180),
    "copper green": (110, 140, 60),
    "quartz": (200, 205, 210),
    "slate blue": (120, 90, 70),
}

#: Tables and floors around a bin (BGR).
GROUND_COLOURS: dict[str, tuple[int, int, int]] = {
    "blue-grey": (120, 140, 150),
    "concrete": (150, 155, 158),
    "wood": (90, 130, 170),
    "green": (60, 110, 70),
    "dark": (40, 40, 45),
    "light": (225, 225, 225),
}

_SS = 4  # fillPoly sub-pixel bits (coordinates in 1/16 px)


def _lab(bgr: tuple[int, int, int] | np.ndarray) -> np.ndarray:
    a = np.asarray(bgr, dtype=np.float32).reshape(1, 1, 3) / 255.0
    return cv2.cvtColor(a, cv2.COLOR_BGR2Lab).reshape(3)


def _delta_e(c1, c2) -> float:
    return float(np.linalg.norm(_lab(c1) - _lab(c2)))


def _pick_colour(
    rng: np.random.Generator,
    palette: dict[str, tuple[int, int, int]],
    away_from: list[tuple[int, int, int]],
    min_de: float,
    jitter: float = 18.0,
) -> tuple[int, int, int]:
    """A palette colour (jittered) at least ``min_de`` (CIE76) from each colour given."""
    names = list(palette)
    away = np.array([_lab(a) for a in away_from]).reshape(-1, 3)
    for _ in range(8):
        # 32 candidates at a time, converted to Lab in one call
        base = np.array(
            [palette[names[int(i)]] for i in rng.integers(len(names), size=32)], dtype=np.float64
        )
        cand = np.clip(base + rng.normal(0, jitter, base.shape), 5, 250).astype(int)
        lab = cv2.cvtColor(
            cand.astype(np.float32).reshape(1, -1, 3) / 255.0, cv2.COLOR_BGR2Lab
        ).reshape(-1, 3)
        d = np.linalg.norm(lab[:, None, :] - away[None, :, :], axis=2).min(axis=1)
        ok = np.flatnonzero(d >= min_de)
        if ok.size:
            c = cand[ok[0]]
            return (int(c[0]), int(c[1]), int(c[2]))
    raise ValueError("no colour in the palette is far enough from the given ones")


# ----------------------------------------------------------------------------- outlines
def ore_outline(
    matrix: np.ndarray,
    style: str = "rounded",
    rng: np.random.Generator | None = None,
    roughness: float = 0.0,
) -> np.ndarray:
    """The outer outline of an ore matrix as a polygon ``(N, 2)`` in cell units (x=col, y=row).

    Args:
        matrix: the ore's 0/1 matrix (one 4-connected piece).
        style: ``"cells"`` (the exact union of the cells), ``"rounded"`` (corners rounded with
            radius 0.15 cell) or ``"smooth"`` (radius 0.45 cell: a rock-like outline whose
            rasterization may differ from ``matrix`` in cells it half covers).
        rng: random source for ``roughness``.
        roughness: amplitude (cells) of a smooth random wobble of the edge.
    """
    m = np.pad(np.asarray(matrix, dtype=np.uint8), 1)
    k = 8  # cells drawn k px wide; contour vertices are then exact cell corners (see below)
    big = cv2.resize(m, (m.shape[1] * k, m.shape[0] * k), interpolation=cv2.INTER_NEAREST)
    cs, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    c = max(cs, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    # A boundary pixel at index p lies on the edge p (its min side) or p + 1 (its max side);
    # rounding to the nearest multiple of k after moving max-side pixels by one gives the
    # exact cell corners.
    c = np.round((c + (np.mod(c, k) == k - 1)) / k) - 1.0
    poly = _dedupe(c)
    if style == "cells":
        pass
    elif style == "rounded":
        poly = _round_corners(poly, 0.15)
    elif style == "smooth":
        poly = _round_corners(poly, 0.45)
    else:
        raise ValueError(f"unknown outline style {style!r} (cells, rounded, smooth)")
    if roughness > 0:
        rng = np.random.default_rng(rng)
        poly = _wobble(poly, roughness, rng)
    return poly


def _dedupe(p: np.ndarray) -> np.ndarray:
    keep = np.ones(len(p), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(p, axis=0)) > 1e-9, axis=1)
    p = p[keep]
    if len(p) > 1 and np.allclose(p[0], p[-1]):
        p = p[:-1]
    return p


def _round_corners(p: np.ndarray, radius: float, n: int = 5) -> np.ndarray:
    """Replace each vertex by a quadratic Bezier arc cut ``radius`` back along both edges."""
    out = []
    N = len(p)
    for i in range(N):
        a, v, b = p[i - 1], p[i], p[(i + 1) % N]
        da, db = a - v, b - v
        la, lb = np.linalg.norm(da), np.linalg.norm(db)
        d = min(radius, la / 2.01, lb / 2.01)
        p1, p2 = v + da / la * d, v + db / lb * d
        for t in np.linspace(0, 1, n):
            out.append((1 - t) ** 2 * p1 + 2 * (1 - t) * t * v + t**2 * p2)
    return np.array(out)


def _wobble(p: np.ndarray, amp: float, rng: np.random.Generator) -> np.ndarray:
    seg = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    total = s[-1]
    n = max(16, int(total / 0.08))
    t = np.linspace(0, total, n, endpoint=False)
    q = np.stack(
        [
            np.interp(t, s, np.append(p[:, 0], p[0, 0])),
            np.interp(t, s, np.append(p[:, 1], p[0, 1])),
        ],
        axis=1,
    )
    nxt = np.roll(q, -1, axis=0) - np.roll(q, 1, axis=0)
    normal = np.stack([nxt[:, 1], -nxt[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
    # smooth periodic noise: a few random Fourier modes
    phase = t / total * 2 * np.pi
    off = np.zeros(n)
    for f in range(2, 9):
        off += rng.normal(0, 1) / f * np.sin(f * phase + rng.uniform(0, 2 * np.pi))
    off *= amp / (np.abs(off).max() + 1e-12)
    return q + normal * off[:, None]


def rock_outline(
    rng: np.random.Generator | int | None, size_mm: tuple[float, float] = (200.0, 150.0)
) -> np.ndarray:
    """A smooth, irregular, star-shaped rock outline ``(N, 2)`` in mm, of about ``size_mm``
    (width, height), with its top-left extent at the origin."""
    rng = np.random.default_rng(rng)
    a = np.linspace(0, 2 * np.pi, 240, endpoint=False)
    r = np.ones_like(a)
    for f in range(2, 7):
        r += rng.normal(0, 0.16 / f) * np.cos(f * a + rng.uniform(0, 2 * np.pi))
    r = np.clip(r, 0.45, None)
    p = np.stack([np.cos(a) * r, np.sin(a) * r], axis=1)
    p -= p.min(axis=0)
    p *= np.asarray(size_mm, dtype=np.float64) / p.max(axis=0)
    return p


def rasterize_outline(
    poly: np.ndarray, threshold: float = DEFAULT_THRESHOLD, ss: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Rasterize a polygon (cell units) on a grid anchored at its bounding box's minimum.

    This is the rule :func:`perceive_ore` applies in the marker's frame: cells of one unit
    from the outline's top-left extent; a cell is occupied when its covered share exceeds
    ``threshold``. Returns ``(matrix, coverage)``, matrix trimmed to its tight box.
    """
    q = poly - poly.min(axis=0)
    ext = q.max(axis=0)
    w, h = max(1, math.ceil(ext[0] - 1e-9)), max(1, math.ceil(ext[1] - 1e-9))
    from matplotlib.path import Path as _Path

    # point-in-polygon at sample centres ((i + 0.5) / ss: never on a cell edge), which is
    # exact where fillPoly's edge rounding is not
    ys, xs = np.mgrid[0 : h * ss, 0 : w * ss]
    pts = np.stack([(xs.ravel() + 0.5) / ss, (ys.ravel() + 0.5) / ss], axis=1)
    inside = _Path(q).contains_points(pts).reshape(h * ss, w * ss)
    cov = inside.reshape(h, ss, w, ss).mean(axis=(1, 3))
    m = (cov > threshold).astype(np.uint8)
    if not m.any():
        return m, cov
    rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
    sl = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    return np.ascontiguousarray(m[sl]), cov[sl]


# ----------------------------------------------------------------------------- camera
@dataclass
class _Camera:
    """World (mm or cells, x right, y down) to image pixels: a 3x3 homography."""

    H: np.ndarray
    size: tuple[int, int]  # (width, height)

    def apply(self, pts: np.ndarray) -> np.ndarray:
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.perspectiveTransform(p, self.H).reshape(-1, 2)


def _camera(
    rng: np.random.Generator,
    scene_min: np.ndarray,
    scene_max: np.ndarray,
    size: tuple[int, int],
    fill: tuple[float, float],
    roll_deg: float,
    tilt_deg: float,
    height: float,
) -> _Camera:
    """A camera that sees the scene box rotated by up to ``roll_deg``, tilted by up to
    ``tilt_deg`` (``height`` in world units sets the perspective strength) and scaled so the
    box fills a random share in ``fill`` of the image."""
    W, H = size
    c = (scene_min + scene_max) / 2
    half = (scene_max - scene_min) / 2
    th = math.radians(rng.uniform(-roll_deg, roll_deg))
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
    ext = np.abs(corners @ R.T).max(axis=0)  # half extent after rotation
    s_max = min((W / 2) / ext[0], (H / 2) / ext[1])
    s = s_max * rng.uniform(*fill)
    # leave room to shift the scene without leaving the frame
    slack = np.array([W / 2 - ext[0] * s, H / 2 - ext[1] * s]) * 0.8
    shift = rng.uniform(-1, 1, 2) * np.maximum(slack, 0)
    A = np.eye(3)
    A[:2, :2] = R * s
    A[:2, 2] = np.array([W / 2, H / 2]) + shift
    T = np.eye(3)
    T[:2, 2] = -c
    # slight tilt: a plane seen by a camera tilted by alpha at height Z has a perspective
    # term of about tan(alpha)/Z (per world unit) along the tilt direction
    a = math.radians(rng.uniform(0, tilt_deg))
    phi = rng.uniform(0, 2 * np.pi)
    P = np.eye(3)
    P[2, :2] = np.array([math.cos(phi), math.sin(phi)]) * math.tan(a) / height
    Hm = A @ P @ T
    # re-centre: perspective moves the centre; keep the scene centre where A put it
    cc = cv2.perspectiveTransform(c.reshape(1, 1, 2).astype(np.float64), Hm).reshape(2)
    fix = np.eye(3)
    fix[:2, 2] = A[:2, 2] - cc
    return _Camera(fix @ Hm, size)


def _fill(canvas: np.ndarray, cam: _Camera, poly: np.ndarray, value: int = 255) -> None:
    pts = np.round(cam.apply(poly) * (1 << _SS)).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(canvas, [pts], value, lineType=cv2.LINE_AA, shift=_SS)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: int) -> np.ndarray:
    """Zero-mean, unit-ish smooth noise of about ``cells`` blobs across the larger side."""
    h, w = shape
    gh = max(2, int(cells * h / max(h, w)) + 2)
    gw = max(2, int(cells * w / max(h, w)) + 2)
    g = rng.normal(0, 1, (gh, gw)).astype(np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)


def _finish(
    rng: np.random.Generator,
    img: np.ndarray,
    gradient: float,
    vignette: float,
    tint: float,
    blur: float,
    noise: float,
    jpeg: int | None,
) -> np.ndarray:
    """Lighting gradient, vignetting, a colour cast, blur, noise and JPEG, as a camera would."""
    h, w = img.shape[:2]
    # the light field is smooth: compute it on a coarse grid and resize
    gh, gw = max(2, h // 8), max(2, w // 8)
    yy, xx = np.mgrid[0:gh, 0:gw].astype(np.float32)
    yy = (yy + 0.5) * (h / gh)
    xx = (xx + 0.5) * (w / gw)
    cx, cy = w / 2 + rng.uniform(-0.3, 0.3) * w, h / 2 + rng.uniform(-0.3, 0.3) * h
    phi = rng.uniform(0, 2 * np.pi)
    R = math.hypot(w, h) / 2
    lin = ((xx - w / 2) * math.cos(phi) + (yy - h / 2) * math.sin(phi)) / R
    g = rng.uniform(0, gradient)
    v = rng.uniform(0, vignette)
    light = (1 + g * lin) * (1 - v * (((xx - cx) ** 2 + (yy - cy) ** 2) / R**2))
    # auto exposure: the brightest spot stays just below clipping, as a camera would set it
    light *= rng.uniform(0.85, 1.02) / float(light.max())
    light = cv2.resize(light.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    cast = 1 + rng.uniform(-tint, tint, 3)
    f = img.astype(np.float32)
    f = cv2.multiply(f, cv2.merge([light * float(c) for c in cast]))
    sb = rng.uniform(0.3, blur) if blur > 0.3 else blur
    if sb > 0:
        f = cv2.GaussianBlur(f, (0, 0), sb)
    if noise > 0:
        n = np.empty_like(f)
        cv2.setRNGSeed(int(rng.integers(2**31 - 1)))  # seeded from rng: same photo each time
        cv2.randn(n, 0.0, float(rng.uniform(0.3, 1.0) * noise))
        f = cv2.add(f, n)
    out = np.clip(f, 0, 255).astype(np.uint8)
    if jpeg:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg)])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


# ----------------------------------------------------------------------------- ore photos
def synth_ore_photo(
    matrix: np.ndarray,
    unit_mm: float,
    marker_mm: float,
    rng: np.random.Generator | int | None = None,
    *,
    size: tuple[int, int] = (1280, 720),
    outline: str = "rounded",
    roughness: float = 0.03,
    threshold: float = DEFAULT_THRESHOLD,
    floor: tuple[int, int, int] | str | None = None,
    ore_colour: tuple[int, int, int] | str | None = None,
    fill: tuple[float, float] = (0.45, 0.9),
    roll_deg: float = 10.0,
    tilt_deg: float = 3.0,
    camera_height_mm: float = 600.0,
    ore_rotation_deg: float = 0.0,
    gradient: float = 0.35,
    vignette: float = 0.25,
    tint: float = 0.06,
    blur: float = 1.2,
    noise: float = 6.0,
    texture: float = 0.12,
    jpeg: int | None = 90,
    marker_border: tuple[float, float] = (0.15, 0.3),
    gap: tuple[float, float] = (0.5, 1.2),
    extra_ores: int = 0,
    with_marker: bool = True,
    outline_mm: np.ndarray | None = None,
    info: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A seeded photo of one ore beside an ArUco marker, and the matrix it should give.

    Args:
        matrix: the ore's 0/1 matrix (e.g. ``random_ore(rng).matrix``); one cell is
            ``unit_mm`` wide in the world.
        unit_mm: the cell size the ore is built from (and the truth is rasterized at).
        marker_mm: the side of the marker's black square.
        rng: seed or generator; the same seed gives the same photo.
        size: image (width, height) in pixels.
        outline: ``"cells"``, ``"rounded"`` or ``"smooth"`` (see :func:`ore_outline`).
        roughness: edge wobble in cells.
        threshold: coverage rule for the truth (use the one you will perceive with).
        floor, ore_colour: BGR or a palette name; random when None (contrast >= 30 CIE76).
        fill: the scene's share of the image (scale change = camera height).
        roll_deg, tilt_deg: largest camera roll and tilt; ``camera_height_mm`` sets how strong
            a tilt's perspective is.
        ore_rotation_deg: rotation of the ore relative to the marker (the truth follows it).
        gradient, vignette, tint: light falloff across the image, towards the corners, and a
            per-channel colour cast.
        blur, noise, jpeg: largest Gaussian blur sigma (px), largest noise sigma (grey
            levels), JPEG quality (None: no compression).
        texture: relative amplitude of the ore's surface texture.
        marker_border: the white paper border around the black square, as a share of the
            marker side (random in this range).
        gap: distance between the paper and the ore, as a share of the marker side.
        extra_ores: number of further (small) ores to drop on the floor (for error tests).
        with_marker: draw the marker (False: a photo without one, for error tests).
        outline_mm: draw this polygon ``(N, 2)`` (mm, x right, y down) instead of an outline
            made from ``matrix`` (e.g. :func:`rock_outline`); ``matrix`` is then ignored.
        info: a dict to fill with what was drawn: ``outline_mm`` (the ore's polygon, in the
            marker-aligned world frame), ``px_per_mm``, ``floor`` and ``ore_colour``.

    Returns:
        ``(image, truth)``: BGR uint8 image and the truth matrix (uint8, tight box).
    """
    rng = np.random.default_rng(rng)
    m = np.asarray(matrix, dtype=np.uint8)
    S = float(marker_mm)
    u = float(unit_mm)
    floor_c = FLOOR_COLOURS[floor] if isinstance(floor, str) else floor
    if floor_c is None:
        names = list(FLOOR_COLOURS)
        floor_c = FLOOR_COLOURS[names[int(rng.integers(len(names)))]]
    if isinstance(ore_colour, str):
        ore_c = ORE_COLOURS[ore_colour]
    elif ore_colour is None:
        ore_c = _pick_colour(rng, ORE_COLOURS, [floor_c], 30.0)
    else:
        ore_c = ore_colour

    # the ore outline in world mm, possibly rotated relative to the marker
    if outline_mm is not None:
        poly = np.asarray(outline_mm, dtype=np.float64)
    else:
        poly = ore_outline(m, outline, rng, roughness) * u
    if ore_rotation_deg:
        th = math.radians(ore_rotation_deg)
        R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        ctr = poly.mean(axis=0)
        poly = (poly - ctr) @ R.T + ctr
    truth, _ = rasterize_outline(poly / u, threshold)
    omin, omax = poly.min(axis=0), poly.max(axis=0)

    # the marker's black square at a random side of the ore, its paper border around it
    b = rng.uniform(*marker_border) * S
    g = rng.uniform(*gap) * S
    side = int(rng.integers(4))
    oc = (omin + omax) / 2
    half = S / 2 + b
    if side == 0:  # left
        mc = np.array([omin[0] - g - half, oc[1] + rng.uniform(-0.3, 0.3) * (omax[1] - omin[1])])
    elif side == 1:  # right
        mc = np.array([omax[0] + g + half, oc[1] + rng.uniform(-0.3, 0.3) * (omax[1] - omin[1])])
    elif side == 2:  # above
        mc = np.array([oc[0] + rng.uniform(-0.3, 0.3) * (omax[0] - omin[0]), omin[1] - g - half])
    else:  # below
        mc = np.array([oc[0] + rng.uniform(-0.3, 0.3) * (omax[0] - omin[0]), omax[1] + g + half])
    paper = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half + mc
    lo = np.minimum(omin, paper.min(axis=0))
    hi = np.maximum(omax, paper.max(axis=0))
    pad = 0.12 * max(hi - lo)
    extras = []
    for k in range(extra_ores):
        # a pebble of 1-2 cells clear of the ore and the marker, beside the scene's box
        peb = ore_outline(np.ones((1, int(rng.integers(1, 3))), np.uint8), "smooth") * u * 0.8
        side = (int(rng.integers(4)) + k) % 4
        ext = peb.max(axis=0)
        t = rng.uniform(0.2, 0.8)
        if side == 0:
            at = np.array([lo[0] - 0.6 * u - ext[0], lo[1] + t * (hi[1] - lo[1] - ext[1])])
        elif side == 1:
            at = np.array([hi[0] + 0.6 * u, lo[1] + t * (hi[1] - lo[1] - ext[1])])
        elif side == 2:
            at = np.array([lo[0] + t * (hi[0] - lo[0] - ext[0]), lo[1] - 0.6 * u - ext[1]])
        else:
            at = np.array([lo[0] + t * (hi[0] - lo[0] - ext[0]), hi[1] + 0.6 * u])
        extras.append(peb + at)
    if extras:
        allp = np.vstack([lo[None], hi[None], *extras])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
    cam = _camera(rng, lo - pad, hi + pad, size, fill, roll_deg, tilt_deg, camera_height_mm)

    W, H = size
    img = np.empty((H, W, 3), np.float32)
    img[:] = np.array(floor_c, np.float32)
    img *= 1 + 0.03 * _smooth_noise(rng, (H, W), 40)[:, :, None]  # cloth/paper grain

    # ore: colour, texture (blotches and veins), anti-aliased edge
    for pl, colour in [(poly, ore_c)] + [
        (e, _pick_colour(rng, ORE_COLOURS, [floor_c], 30.0)) for e in extras
    ]:
        alpha = np.zeros((H, W), np.uint8)
        _fill(alpha, cam, pl)
        a = alpha.astype(np.float32) / 255.0
        tex = 1 + texture * (
            _smooth_noise(rng, (H, W), 60) * 0.7 + rng.normal(0, 0.5, (H, W)).astype(np.float32)
        )
        tex = np.clip(tex, 0.6, 1.4)
        ore_img = np.array(colour, np.float32)[None, None, :] * tex[:, :, None]
        img = img * (1 - a[:, :, None]) + ore_img * a[:, :, None]

    if with_marker:
        dic = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
        mod = 24
        mk = cv2.aruco.generateImageMarker(dic, 0, 6 * mod, borderBits=1)
        bpx = int(round(b / S * 6 * mod))
        sheet = cv2.copyMakeBorder(mk, bpx, bpx, bpx, bpx, cv2.BORDER_CONSTANT, value=255)
        sheet = cv2.cvtColor(sheet, cv2.COLOR_GRAY2BGR).astype(np.float32)
        sheet = sheet * (0.92 + 0.06 * rng.random()) + 8  # paper is not perfectly white
        n = sheet.shape[0]
        # sheet px -> world mm (the black square's side is 6*mod px = S mm)
        k = S / (6 * mod)
        Msw = np.array([[k, 0, mc[0] - n * k / 2], [0, k, mc[1] - n * k / 2], [0, 0, 1]])
        Hs = cam.H @ Msw
        warped = cv2.warpPerspective(sheet, Hs, (W, H), flags=cv2.INTER_LINEAR)
        ma = cv2.warpPerspective(np.ones((n, n), np.float32), Hs, (W, H), flags=cv2.INTER_LINEAR)
        img = img * (1 - ma[:, :, None]) + warped * ma[:, :, None]

    img = np.clip(img, 0, 255)
    out = _finish(rng, img, gradient, vignette, tint, blur, noise, jpeg)
    if info is not None:
        info.update(
            outline_mm=poly,
            floor=floor_c,
            ore_colour=ore_c,
            px_per_mm=float(math.sqrt(abs(np.linalg.det(cam.H[:2, :2])))),
        )
    return out, truth


# ----------------------------------------------------------------------------- bin photos
def random_bin_matrix(
    rng: np.random.Generator | int | None,
    bin: tuple[int, int] = (10, 10),
    fill: float | None = None,
    ore_size: tuple[int, int] = (4, 4),
) -> tuple[np.ndarray, np.ndarray]:
    """A bin filled by dropping random ores (lowest feasible row, random column and rotation).

    Args:
        rng: seed or generator.
        bin: ``(L, W)`` cells.
        fill: target packing density (random in [0, 0.8] when None).
        ore_size: the largest ore box (see :func:`orepack.ores.random_ore`).

    Returns:
        ``(matrix, labels)``: the ``(L, W)`` uint8 bin matrix and an int32 array of the same
        shape numbering each ore (0 = free).
    """
    from ..ores import random_ore

    rng = np.random.default_rng(rng)
    L, W = bin
    target = rng.uniform(0, 0.8) if fill is None else float(fill)
    M = np.zeros((L, W), np.uint8)
    lab = np.zeros((L, W), np.int32)
    n = 0
    fails = 0
    while M.mean() < target and fails < 30:
        ore = np.rot90(random_ore(rng, ore_size).matrix, int(rng.integers(4)))
        h, w = ore.shape
        if h > L or w > W:
            fails += 1
            continue
        y = int(rng.integers(0, W - w + 1))
        best = -1
        for x in range(L - h, -1, -1):
            if not (M[x : x + h, y : y + w] & ore).any():
                best = x
                break
        if best < 0:
            fails += 1
            continue
        n += 1
        M[best : best + h, y : y + w] |= ore
        lab[best : best + h, y : y + w][ore.astype(bool)] = n
    return M, lab


def synth_bin_photo(
    bin_matrix: np.ndarray,
    rng: np.random.Generator | int | None = None,
    *,
    labels: np.ndarray | None = None,
    size: tuple[int, int] = (1280, 720),
    polarity: str | None = None,
    floor: tuple[int, int, int] | None = None,
    wall: tuple[int, int, int] | None = None,
    ground: tuple[int, int, int] | None = None,
    wall_cells: tuple[float, float] | None = None,
    fill: tuple[float, float] = (0.6, 0.92),
    roll_deg: float = 8.0,
    tilt_deg: float = 3.0,
    camera_height_cells: float = 25.0,
    inset: float = 0.04,
    gradient: float = 0.35,
    vignette: float = 0.25,
    tint: float = 0.06,
    blur: float = 1.2,
    noise: float = 6.0,
    texture: float = 0.1,
    jpeg: int | None = 90,
) -> tuple[np.ndarray, np.ndarray]:
    """A seeded top-down photo of a bin holding ores on the cells of ``bin_matrix``.

    Args:
        bin_matrix: ``(L, W)`` 0/1; rows (x) run down the image, columns (y) to the right.
        rng: seed or generator.
        labels: ore number per cell (ores get their own colours); connected pieces if None.
        size: image (width, height).
        polarity: ``"light-floor"`` (light floor, dark walls) or ``"dark-floor"``; random if
            None. ``floor``, ``wall``, ``ground`` override the colours (BGR).
        wall_cells: rim (wall top) thickness in cells, random in this range; by default
            2.5-7 % of the bin's longer side, at least 0.4 cell (a bin's walls do not get
            thicker with finer cells).
        fill: the bin's share of the image.
        roll_deg, tilt_deg, camera_height_cells: camera roll, tilt and height (cells).
        inset: each ore is drawn this many cells inside its cells (real ores do not fill them).
        gradient, vignette, tint, blur, noise, texture, jpeg: as in :func:`synth_ore_photo`.

    Returns:
        ``(image, truth)``: BGR uint8 image and the bin matrix (uint8) it should give.
    """
    rng = np.random.default_rng(rng)
    M = (np.asarray(bin_matrix) > 0).astype(np.uint8)
    L, W = M.shape
    if polarity is None:
        polarity = "light-floor" if rng.random() < 0.5 else "dark-floor"
    if polarity not in ("light-floor", "dark-floor"):
        raise ValueError(f"polarity must be light-floor or dark-floor, not {polarity!r}")
    light = polarity == "light-floor"
    j = lambda c, s=12: tuple(int(v) for v in np.clip(np.array(c) + rng.normal(0, s, 3), 0, 255))  # noqa: E731
    if floor is None:
        floor = j((215, 218, 220) if light else (45, 48, 52))
    if wall is None:
        wall = j((70, 60, 50) if light else (200, 200, 190))
    if ground is None:
        # the table around the bin: like the floor, like the walls, or clearly unlike both
        # (the photo requirements: the rim contrasts with the floor, and with the
        # surroundings unless it blends into them)
        r = rng.random()
        if r < 0.35:
            ground = j(floor, 10)
        elif r < 0.5:
            ground = j(wall, 10)
        else:
            ground = _pick_colour(rng, GROUND_COLOURS, [floor, wall], 30.0, jitter=20.0)
    if wall_cells is None:
        wall_cells = (max(0.4, 0.025 * max(L, W)), max(0.6, 0.07 * max(L, W)))
    t = rng.uniform(*wall_cells)
    cam = _camera(
        rng,
        np.array([-t, -t]),
        np.array([W + t, L + t]),
        size,
        fill,
        roll_deg,
        tilt_deg,
        camera_height_cells,
    )
    Wpx, Hpx = size
    img = np.empty((Hpx, Wpx, 3), np.float32)
    img[:] = np.array(ground, np.float32)
    img *= 1 + 0.05 * _smooth_noise(rng, (Hpx, Wpx), 30)[:, :, None]

    def paint(poly: np.ndarray, colour, tex: float) -> None:
        # draw on the polygon's bounding box only (a bin holds dozens of ores)
        q = cam.apply(poly)
        x0, y0 = np.floor(q.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(q.max(axis=0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, Wpx), min(y1, Hpx)
        if x1 <= x0 or y1 <= y0:
            return
        alpha = np.zeros((y1 - y0, x1 - x0), np.uint8)
        pts = np.round((q - [x0, y0]) * (1 << _SS)).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(alpha, [pts], 255, lineType=cv2.LINE_AA, shift=_SS)
        a = alpha.astype(np.float32)[:, :, None] / 255.0
        blobs = max(2, int(50 * max(x1 - x0, y1 - y0) / max(Wpx, Hpx)))
        tx = 1 + tex * _smooth_noise(rng, (y1 - y0, x1 - x0), blobs)
        col = np.array(colour, np.float32)[None, None, :] * tx[:, :, None]
        roi = img[y0:y1, x0:x1]
        img[y0:y1, x0:x1] = roi * (1 - a) + col * a

    rect = lambda x0, y0, x1, y1: np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)  # noqa: E731
    paint(rect(-t, -t, W + t, L + t), wall, 0.03)
    paint(rect(0, 0, W, L), floor, 0.02)
    if labels is None:
        _, labels = cv2.connectedComponents(M, connectivity=4)
    labels = np.where(M > 0, labels, 0)
    for k in np.unique(labels[labels > 0]):
        cells = (labels == k).astype(np.uint8)
        colour = _pick_colour(rng, ORE_COLOURS, [floor, wall], 25.0)
        poly = _inset_outline(cells, inset)
        for p in poly:
            paint(p, colour, texture)
    img = np.clip(img, 0, 255)
    out = _finish(rng, img, gradient, vignette, tint, blur, noise, jpeg)
    return out, M.copy()


def _inset_outline(cells: np.ndarray, inset: float) -> list[np.ndarray]:
    """Outlines (cell units, x=col, y=row) of the pieces of ``cells`` shrunk by ``inset``."""
    k = 20
    big = cv2.resize(
        cells, (cells.shape[1] * k, cells.shape[0] * k), interpolation=cv2.INTER_NEAREST
    )
    r = int(round(inset * k))
    if r > 0:
        big = cv2.erode(big, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    cs, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [(c.reshape(-1, 2).astype(np.float64) + 0.5) / k for c in cs if len(c) >= 3]
