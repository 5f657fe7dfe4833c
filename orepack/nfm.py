"""No-fit matrix (Eq. 5), landing rows and action mask (Eq. 6): numpy API and batched torch.

Conventions (docs/architecture.md): the bin ``M`` is ``(L, W)`` with 1 = occupied; an ore's rotation k is
``numpy.rot90(m, k)``; ``NFM_k[x, y] = sum(rot_k(m) * M[x:x+h, y:y+w]) / sum(m)`` with the
cells outside the bin counted as occupied, so NFM has the bin's shape and 0 means "fits".

Eq. 6 in the paper reads "any != 0"; the intended meaning (used here) is: action a = k*W + y is
feasible iff column y of NFM_k has at least one zero. A rotation equal to an earlier rotation of
the same ore is masked as well, so probability is not split between identical placements.

Two paths compute the same thing: the batched torch functions (a grouped 2-D correlation;
every rotation of an ore is padded into an ``s x s`` kernel) for training, and the numpy
functions (OpenCV's filter2D) for single decisions. In both the bin is padded with ones on the
bottom/right so a box that sticks out counts as overlap, and overlaps are counted in float32
and rounded, so "fits" is exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .ores import Ore, unique_rotations

__all__ = [
    "KernelBank",
    "overlap_counts",
    "landing_from_counts",
    "mask_from_landing",
    "place_batched",
    "no_fit_matrix",
    "no_fit_matrices",
    "landing_rows",
    "action_mask",
    "place",
    "overlap_counts_np",
    "landing_np",
    "canonical_rotations",
    "analyse",
    "Analysis",
]


@dataclass(frozen=True)
class KernelBank:
    """The rotations of a pool of ores, padded into ``s x s`` tensors (computed once)."""

    kernels: torch.Tensor  # (N, 4, s, s) float32, rotation k at the upper-left corner
    edges: torch.Tensor  # (N, 4, s+2, s+2) float32, ore edges touching each neighbour cell
    areas: torch.Tensor  # (N,) float32
    shapes: torch.Tensor  # (N, 4, 2) int64, (h_k, w_k)
    unique: torch.Tensor  # (N, 4) bool, rotation differs from earlier ones
    perimeters: torch.Tensor  # (N, 4) float32 (the same for every k)
    bottom_fill: torch.Tensor  # (N, 4) float32, share of the last row of rot_k that is ore
    ids: tuple[str, ...]

    @property
    def size(self) -> int:
        return int(self.kernels.shape[-1])

    def __len__(self) -> int:
        return int(self.kernels.shape[0])

    @classmethod
    def build(cls, ores: Sequence[Ore | np.ndarray], size: int | None = None) -> KernelBank:
        mats = [o.matrix if isinstance(o, Ore) else np.asarray(o, dtype=np.uint8) for o in ores]
        ids = tuple(o.id if isinstance(o, Ore) else f"#{i}" for i, o in enumerate(ores))
        s = size or max(max(m.shape) for m in mats)
        n = len(mats)
        kern = np.zeros((n, 4, s, s), np.float32)
        edges = np.zeros((n, 4, s + 2, s + 2), np.float32)
        shapes = np.zeros((n, 4, 2), np.int64)
        uniq = np.zeros((n, 4), bool)
        bottom = np.zeros((n, 4), np.float32)
        for i, m in enumerate(mats):
            uniq[i] = unique_rotations(m)
            for k in range(4):
                r = np.rot90(m, k)
                h, w = r.shape
                kern[i, k, :h, :w] = r
                shapes[i, k] = (h, w)
                bottom[i, k] = r[h - 1].sum() / w
                p = np.zeros((s + 2, s + 2), np.float32)
                p[1 : h + 1, 1 : w + 1] = r
                occ = p > 0
                e = np.zeros_like(p)
                # each ore cell adds one edge to each of its 4 neighbours that is not ore
                for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                    shifted = np.roll(occ, (dx, dy), axis=(0, 1))
                    e += shifted & ~occ
                edges[i, k] = e
        per = edges.sum(axis=(2, 3))
        t = torch.from_numpy
        return cls(
            kernels=t(kern),
            edges=t(edges),
            areas=t(np.array([m.sum() for m in mats], np.float32)),
            shapes=t(shapes),
            unique=t(uniq),
            perimeters=t(per.astype(np.float32)),
            bottom_fill=t(bottom),
            ids=ids,
        )


def overlap_counts(
    bins: torch.Tensor, kernels: torch.Tensor, shared: bool = False, exact: bool = True
) -> torch.Tensor:
    """Number of ore cells that overlap occupied or outside cells, for every position.

    Args:
        bins: ``(B, L, W)`` 0/1 bins.
        kernels: ``(B, K, s, s)`` one set of K kernels per bin, or with ``shared=True``
            ``(K, s, s)`` kernels applied to every bin (K = 4 rotations, or 4 * pool size).
        exact: round to integers (set False to save the rounding when only ``< 0.5`` is
            asked: the float32 sums are off by far less than 0.5).

    Returns:
        ``(B, K, L, W)`` float32 integer-valued counts; 0 where the ore fits.
    """
    B, L, W = bins.shape
    s = kernels.shape[-1]
    x = F.pad(bins.float().unsqueeze(1), (0, s - 1, 0, s - 1), value=1.0)
    if shared:
        K = kernels.shape[0]
        out = F.conv2d(x, kernels.reshape(K, 1, s, s))
    else:
        K = kernels.shape[1]
        out = F.conv2d(
            x.reshape(1, B, L + s - 1, W + s - 1), kernels.reshape(B * K, 1, s, s), groups=B
        )
        out = out.reshape(B, K, L, W)
    return torch.round(out) if exact else out


def landing_from_counts(counts: torch.Tensor) -> torch.Tensor:
    """``(..., L, W)`` overlap counts -> ``(..., W)`` largest x with no overlap, -1 where none.

    The counts are non-negative and integer-valued, up to float error (FFT correlations need
    no rounding first: "no overlap" is a count below 0.5); the deepest row is taken on bytes
    (or int16 past 255 rows), several times faster on CPU than on int64 row indices."""
    L = counts.shape[-2]
    dt = torch.uint8 if L < 256 else torch.int16
    rank = torch.arange(1, L + 1, dtype=dt, device=counts.device).view(L, 1)
    return ((counts < 0.5).to(dt) * rank).amax(dim=-2).long() - 1


def mask_from_landing(landing: torch.Tensor, unique: torch.Tensor) -> torch.Tensor:
    """``(B, 4, W)`` landing rows and ``(B, 4)`` unique flags -> ``(B, 4W)`` bool mask."""
    m = (landing >= 0) & unique.unsqueeze(-1)
    return m.reshape(m.shape[0], -1)


def place_batched(
    bins: torch.Tensor, kernels: torch.Tensor, k: torch.Tensor, x: torch.Tensor, y: torch.Tensor
) -> torch.Tensor:
    """Place rotation ``k[b]`` of each bin's ore with its upper-left corner at (x[b], y[b]).

    Args:
        bins: ``(B, L, W)``; kernels: ``(B, 4, s, s)``; k, x, y: ``(B,)`` long.

    Returns:
        New ``(B, L, W)`` bins (the input is not modified). Positions must be feasible.
    """
    B, L, W = bins.shape
    s = kernels.shape[-1]
    pad = F.pad(bins, (0, s, 0, s))
    ar = torch.arange(s, device=bins.device)
    rows = (x[:, None, None] + ar[None, :, None]).expand(B, s, s)
    cols = (y[:, None, None] + ar[None, None, :]).expand(B, s, s)
    bidx = torch.arange(B, device=bins.device)[:, None, None].expand(B, s, s)
    kern = kernels[torch.arange(B, device=bins.device), k].to(bins.dtype)
    pad[bidx, rows, cols] = torch.maximum(pad[bidx, rows, cols], kern)
    return pad[:, :L, :W]


# ----------------------------------------------------------------------------- numpy API
# The single-bin path (decisions, the lab, the simulator) uses OpenCV's filter2D, which
# correlates with the kernel anchored at its upper-left cell (direct for small kernels, DFT for
# large ones): several times faster than torch for one bin. The batched torch path above is what
# training uses; tests check that the two agree.


_ORE_CACHE: dict[bytes, tuple[list[np.ndarray], list[int | None], np.ndarray]] = {}


def _ore_info(ore: np.ndarray) -> tuple[list[np.ndarray], list[int | None], np.ndarray]:
    """Rotations (float32), the earlier identical rotation of each (or None), unique flags;
    cached per matrix since policies ask for the same few ores again and again."""
    m = np.asarray(ore)
    if m.ndim != 2 or not m.any():
        raise ValueError("ore must be a non-empty 2-D 0/1 matrix")
    key = bytes(m.shape) + m.astype(np.uint8).tobytes()
    hit = _ORE_CACHE.get(key)
    if hit is None:
        rots = [np.ascontiguousarray(np.rot90(m, k), dtype=np.float32) for k in range(4)]
        same = [
            next(
                (j for j in range(k) if rots[j].shape == r.shape and np.array_equal(rots[j], r)),
                None,
            )
            for k, r in enumerate(rots)
        ]
        uniq = np.array([d is None for d in same])
        if len(_ORE_CACHE) > 1024:
            _ORE_CACHE.clear()
        hit = _ORE_CACHE[key] = (rots, same, uniq)
    return hit


def canonical_rotations(ore: np.ndarray) -> np.ndarray:
    """``(4,)`` int: for each rotation k the smallest j with ``rot90(ore, j) == rot90(ore, k)``
    (the duplicate-rotation rule: only rotations with ``canonical[k] == k`` are allowed)."""
    _, same, _ = _ore_info(ore)
    return np.array([k if d is None else d for k, d in enumerate(same)], np.int64)


def overlap_counts_np(bin: np.ndarray, ore: np.ndarray, rotate: bool = True) -> np.ndarray:
    """Overlap counts of one ore's 4 rotations (or of the matrix itself with ``rotate=False``)
    on one bin: ``(4, L, W)`` (or ``(1, L, W)``) float32, integer-valued, 0 = fits."""
    import cv2

    M = np.asarray(bin, dtype=np.float32)
    if M.ndim != 2:
        raise ValueError(f"bin must be 2-D (L, W), got shape {M.shape}")
    L, W = M.shape
    rots, same, _ = _ore_info(ore)
    if not rotate:
        rots = rots[:1]
    s = max(rots[0].shape)
    pad = cv2.copyMakeBorder(M, 0, s - 1, 0, s - 1, cv2.BORDER_CONSTANT, value=1.0)
    out = np.empty((len(rots), L, W), np.float32)
    for k, r in enumerate(rots):
        if same[k] is not None:  # a duplicate rotation has the same NFM
            out[k] = out[same[k]]
            continue
        res = cv2.filter2D(pad, -1, r, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        out[k] = res[:L, :W]
    return np.rint(out, out=out)


def landing_np(counts: np.ndarray) -> np.ndarray:
    """``(..., L, W)`` counts (or NFM) -> ``(..., W)`` largest x with a zero, -1 where none."""
    L = counts.shape[-2]
    rows = np.arange(L).reshape((L, 1))
    return np.where(counts == 0, rows, -1).max(axis=-2)


def no_fit_matrix(bin: np.ndarray, ore: np.ndarray) -> np.ndarray:
    """Eq. 5 for one (already rotated) ore matrix: ``(L, W)`` float in [0, 1], 0 = fits."""
    c = overlap_counts_np(bin, ore, rotate=False)[0]
    return c.astype(np.float64) / float(np.sum(ore))


def no_fit_matrices(bin: np.ndarray, ore: np.ndarray) -> np.ndarray:
    """NFM of the 4 rotations of ``ore``: ``(4, L, W)`` float."""
    return overlap_counts_np(bin, ore).astype(np.float64) / float(np.sum(ore))


def landing_rows(bin: np.ndarray, ore: np.ndarray) -> np.ndarray:
    """``(4, W)`` int: the largest feasible x per rotation and column, -1 where none."""
    return landing_np(overlap_counts_np(bin, ore))


def action_mask(bin: np.ndarray, ore: np.ndarray) -> np.ndarray:
    """``(4W,)`` bool: column y of rotation k has a feasible row and k is not a duplicate."""
    land = landing_rows(bin, ore)
    return ((land >= 0) & _ore_info(ore)[2][:, None]).reshape(-1)


def place(bin: np.ndarray, ore: np.ndarray, rotation: int, x: int, y: int) -> np.ndarray:
    """A copy of ``bin`` with ``rot90(ore, rotation)`` placed at (x, y).

    Raises:
        ValueError: the ore would overlap an occupied cell or leave the bin.
    """
    r = np.rot90(np.asarray(ore, dtype=np.uint8), rotation)
    b = np.array(bin, dtype=np.uint8, copy=True)
    h, w = r.shape
    L, W = b.shape
    if x < 0 or y < 0 or x + h > L or y + w > W:
        raise ValueError(f"placement at ({x}, {y}) leaves the {L}x{W} bin")
    win = b[x : x + h, y : y + w]
    if (win & r).any():
        raise ValueError(f"placement at ({x}, {y}) overlaps occupied cells")
    win |= r
    return b


@dataclass(frozen=True)
class Analysis:
    """NFM, landing rows and mask of one ore on one bin (what policies and the lab show)."""

    nfm: np.ndarray  # (4, L, W) float32
    landing: np.ndarray  # (4, W) int64, -1 where none
    mask: np.ndarray  # (4W,) bool


def analyse(bin: np.ndarray, ore: np.ndarray) -> Analysis:
    """NFM + landing rows + mask of one ore on one bin, in one pass."""
    c = overlap_counts_np(bin, ore)
    land = landing_np(c)
    mask = ((land >= 0) & _ore_info(ore)[2][:, None]).reshape(-1)
    return Analysis(nfm=c / np.float32(np.sum(ore)), landing=land, mask=mask)
