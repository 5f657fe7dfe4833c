"""Meshes and outlines of cell sets for the Viser scene, and the ore palette.

Scene coordinates: cell ``(x, y)`` of the bin matrix (x = row, 0 at the top, L-1 the bottom
wall) is the square ``[y, y+1] x [L-1-x, L-x]`` times the cell size on the floor (z = 0): the
bin reads like its matrix printed on paper, bottom wall nearest the default camera.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PALETTE", "HEIGHT", "extrude_cells", "outline_segments", "brighten"]

# Ore colours by pool index; no yellows: yellow is kept for the chosen and the last placement.
PALETTE = [
    (66, 133, 244),
    (234, 67, 53),
    (52, 168, 83),
    (171, 71, 188),
    (0, 172, 193),
    (255, 112, 67),
    (92, 107, 192),
    (240, 98, 146),
    (38, 166, 154),
    (141, 110, 99),
    (120, 144, 156),
    (124, 179, 66),
    (41, 182, 246),
    (236, 64, 122),
    (126, 87, 194),
    (0, 137, 123),
    (198, 40, 40),
    (21, 101, 192),
    (46, 125, 50),
    (106, 27, 154),
]
HEIGHT = 0.6  # ore height in cells


def extrude_cells(
    cells: np.ndarray,
    L: int,
    c: float,
    h: float,
    z0: float = 0.0,
    origin: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """A closed-looking mesh of cells ``(n, 2)`` (x, y) raised by ``h``: a top face per cell
    and a side face wherever the neighbour is not in the set (so an ore reads as one piece).

    Returns:
        ``(vertices (V, 3) float32, faces (F, 3) uint32)``.
    """
    cells = np.asarray(cells, int).reshape(-1, 2)
    S = {(int(x), int(y)) for x, y in cells}
    ox, oy = origin
    quads = []
    z1 = z0 + h
    for x, y in S:
        X0, X1 = ox + y * c, ox + (y + 1) * c
        Y0, Y1 = oy + (L - 1 - x) * c, oy + (L - x) * c
        quads.append(((X0, Y0, z1), (X1, Y0, z1), (X1, Y1, z1), (X0, Y1, z1)))
        if (x + 1, y) not in S:
            quads.append(((X0, Y0, z0), (X1, Y0, z0), (X1, Y0, z1), (X0, Y0, z1)))
        if (x - 1, y) not in S:
            quads.append(((X1, Y1, z0), (X0, Y1, z0), (X0, Y1, z1), (X1, Y1, z1)))
        if (x, y - 1) not in S:
            quads.append(((X0, Y1, z0), (X0, Y0, z0), (X0, Y0, z1), (X0, Y1, z1)))
        if (x, y + 1) not in S:
            quads.append(((X1, Y0, z0), (X1, Y1, z0), (X1, Y1, z1), (X1, Y0, z1)))
    V = np.asarray(quads, np.float32).reshape(-1, 3)
    q = np.arange(len(quads), dtype=np.uint32)[:, None] * 4
    F = np.concatenate([q + np.array([0, 1, 2], np.uint32), q + np.array([0, 2, 3], np.uint32)])
    return V, F


def outline_segments(cells: np.ndarray, L: int, c: float, z: float) -> np.ndarray:
    """The outline of a set of cells at height ``z``: ``(N, 2, 3)`` segments along every cell
    side whose neighbour is not in the set (the shape's border, holes included)."""
    S = {(int(x), int(y)) for x, y in np.asarray(cells, int).reshape(-1, 2)}
    segs = []
    for x, y in S:
        X0, X1 = y * c, (y + 1) * c
        Y0, Y1 = (L - 1 - x) * c, (L - x) * c
        if (x + 1, y) not in S:
            segs.append(((X0, Y0, z), (X1, Y0, z)))
        if (x - 1, y) not in S:
            segs.append(((X0, Y1, z), (X1, Y1, z)))
        if (x, y - 1) not in S:
            segs.append(((X0, Y0, z), (X0, Y1, z)))
        if (x, y + 1) not in S:
            segs.append(((X1, Y0, z), (X1, Y1, z)))
    return np.asarray(segs, np.float32).reshape(-1, 2, 3)


def brighten(rgb: tuple[int, int, int], f: float = 0.35) -> tuple[int, int, int]:
    """``rgb`` moved a fraction ``f`` towards white (the last placed ore)."""
    return tuple(int(v + (255 - v) * f) for v in rgb)  # type: ignore[return-value]
