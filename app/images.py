"""Crisp panel images for the Viser view: NFM heatmaps, the action strip (mask, probabilities
or scores) and ore thumbnails. Every cell is enlarged to a block of pixels on the server
(nearest neighbour), so the browser never blurs a 20x20 matrix into mush."""

from __future__ import annotations

import numpy as np

__all__ = ["nfm_montage", "nfm_labels", "action_strip", "cell_factor", "FIT_RGB"]

FIT_RGB = np.array([20, 184, 166], np.uint8)  # teal: NFM = 0, the ore fits with this corner
_OVER = np.array(
    [[253, 231, 170], [244, 160, 90], [200, 70, 90], [110, 30, 110], [45, 15, 70]], np.float64
)  # light -> dark as the overlap fraction grows to 1
_BG = np.array([246, 247, 249], np.uint8)
_GRID = np.array([225, 228, 232], np.uint8)
_HI = np.array([255, 196, 0], np.uint8)  # the chosen action


def cell_factor(L: int, W: int, target: int = 150) -> int:
    """Pixels per cell so that the larger side is about ``target`` pixels (at least 2)."""
    return max(2, target // max(L, W))


def _overlap_rgb(v: np.ndarray) -> np.ndarray:
    t = np.clip(v, 0.0, 1.0) * (len(_OVER) - 1)
    i = np.minimum(t.astype(int), len(_OVER) - 2)
    f = (t - i)[..., None]
    return (_OVER[i] * (1 - f) + _OVER[i + 1] * f).astype(np.uint8)


def _enlarge(rgb: np.ndarray, f: int, grid: bool = True) -> np.ndarray:
    big = np.repeat(np.repeat(rgb, f, axis=0), f, axis=1)
    if grid and f >= 5:
        big[::f, :] = _GRID
        big[:, ::f] = _GRID
    return big


def _box(img: np.ndarray, r0: int, c0: int, r1: int, c1: int, rgb, t: int = 2) -> None:
    """Outline rows r0..r1, columns c0..c1 (pixels, exclusive ends) in place."""
    r1, c1 = min(r1, img.shape[0]), min(c1, img.shape[1])
    img[r0 : r0 + t, c0:c1] = rgb
    img[r1 - t : r1, c0:c1] = rgb
    img[r0:r1, c0 : c0 + t] = rgb
    img[r0:r1, c1 - t : c1] = rgb


_FONT_SCALE = 0.4
_LINE = 13  # pixels per label line at that scale


def _text_width(text: str, scale: float = _FONT_SCALE) -> int:
    import cv2

    return int(cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0])


def _label(img: np.ndarray, text: str, org: tuple[int, int], scale: float = _FONT_SCALE) -> None:
    import cv2

    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (55, 65, 81), 1, cv2.LINE_AA)


def nfm_labels(k: int, canonical: int | None) -> list[str]:
    """The label lines over rotation ``k``'s panel (a duplicate says which rotation it
    repeats, on a line of its own so it never runs into the next panel)."""
    lines = [f"k={k}  {90 * k} deg"]
    if canonical is not None and canonical != k:
        lines.append(f"= k={canonical} (masked)")
    return lines


def nfm_montage(
    nfm: np.ndarray,
    canonical: np.ndarray | None = None,
    chosen: tuple[int, int, int] | None = None,
    ore_shapes: list[tuple[int, int]] | None = None,
    target: int = 150,
) -> np.ndarray:
    """The four no-fit matrices in a 2x2 montage, RGB uint8.

    Each panel is at least as wide as its labels, so labels never overlap (a tall, narrow
    bin gets white margins instead).

    Args:
        nfm: ``(4, L, W)`` values in [0, 1].
        canonical: ``(4,)`` int, :func:`orepack.nfm.canonical_rotations` of the ore; a
            duplicate rotation is drawn greyed out and labelled with the rotation it repeats.
        chosen: ``(k, x, y)`` of the chosen placement, outlined with the rotated ore's box.
        ore_shapes: ``(h, w)`` of each rotation (for the outline).
        target: pixels of the larger side of one matrix.
    """
    _, L, W = nfm.shape
    f = cell_factor(L, W, target)
    labels = [nfm_labels(k, None if canonical is None else int(canonical[k])) for k in range(4)]
    gap = 8
    head = 4 + _LINE * max(len(t) for t in labels)
    ph, pw = L * f, W * f
    sw = max(pw, max(_text_width(line) for t in labels for line in t) + 4)  # slot width
    img = np.empty((2 * (ph + head) + gap, 2 * sw + gap, 3), np.uint8)
    img[:] = 255
    for k in range(4):
        r, c = divmod(k, 2)
        top, left = r * (ph + head + gap), c * (sw + gap)
        v = nfm[k]
        rgb = np.where((v <= 1e-6)[..., None], FIT_RGB, _overlap_rgb(v))
        if canonical is not None and int(canonical[k]) != k:
            rgb = (0.35 * rgb + 0.65 * 235).astype(np.uint8)
        img[top + head : top + head + ph, left : left + pw] = _enlarge(rgb, f)
        for i, line in enumerate(labels[k]):
            _label(img, line, (left + 2, top + 11 + _LINE * i))
        if chosen is not None and chosen[0] == k and ore_shapes is not None:
            _, x, y = chosen
            h, w = ore_shapes[k]
            _box(
                img,
                top + head + x * f,
                left + y * f,
                top + head + (x + h) * f,
                left + (y + w) * f,
                _HI,
                t=max(2, f // 4),
            )
    return img


def action_strip(
    mask: np.ndarray,
    weights: np.ndarray | None,
    chosen: int | None,
    W: int,
    target: int = 300,
) -> np.ndarray:
    """The 4W actions as a 4 x W strip (rows: rotation k, columns: y): masked actions grey,
    allowed ones green shaded by ``weights`` (probabilities or normalised scores), the
    chosen one outlined."""
    f = max(4, min(24, target // W))
    m = np.asarray(mask, bool).reshape(4, W)
    rgb = np.empty((4, W, 3), np.uint8)
    rgb[:] = np.array([209, 213, 219], np.uint8)
    if weights is not None:
        w = np.asarray(weights, np.float64).reshape(4, W)
        w = np.where(m & np.isfinite(w), w, np.nan)
        lo, hi = np.nanmin(w) if m.any() else 0, np.nanmax(w) if m.any() else 1
        t = np.nan_to_num((w - lo) / (hi - lo) if hi > lo else np.ones_like(w))
    else:
        t = np.full((4, W), 0.5)
    light, dark = np.array([220, 252, 231], np.float64), np.array([21, 128, 61], np.float64)
    shade = (light * (1 - t[..., None]) + dark * t[..., None]).astype(np.uint8)
    rgb = np.where(m[..., None], shade, rgb)
    img = _enlarge(rgb, f, grid=False)
    # thin separators between cells keep the columns countable
    img[:, ::f] = 255
    img[::f, :] = 255
    if chosen is not None and 0 <= chosen < 4 * W:
        k, y = divmod(int(chosen), W)
        _box(img, k * f, y * f, (k + 1) * f, (y + 1) * f, _HI, t=max(2, f // 5))
    return img
