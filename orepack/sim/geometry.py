"""Pure geometry of the simulated scene: ore shapes from matrices, and the grid <-> world maps.

Conventions (shared with docs/architecture.md): a matrix row index grows *down* the page and a column
index grows to the *right*. Seen from above (world +Z towards the viewer), the scene maps the
page onto the world as right = +X and down = -Y, so ``numpy.rot90(m, k)`` (counter-clockwise on
the page) is a rotation of ``k * 90`` degrees about +Z. An ore's own frame (the "ore frame")
has its origin at the centre of its bounding box, on its bottom face; cell ``(i, j)`` of an
``(h, w)`` matrix has its centre at ``((j + 0.5 - w/2) c, -(i + 0.5 - h/2) c)`` in that frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

__all__ = [
    "merge_rectangles",
    "ore_mesh",
    "cell_offsets",
    "yaw_quaternion",
    "quat_multiply",
    "quat_to_yaw",
    "BinGrid",
]


def merge_rectangles(m: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover the 1-cells of ``m`` by disjoint axis-aligned rectangles (greedy, row-major).

    Each rectangle is ``(i0, j0, h, w)``. The collision shape of an ore is one box per
    rectangle: a concave ore becomes a compound of convex parts, so its notches stay open
    (a convex hull would fill them) and nothing has to be decomposed at load time.
    """
    m = np.asarray(m, dtype=bool)
    free = m.copy()
    out: list[tuple[int, int, int, int]] = []
    H, W = m.shape
    for i in range(H):
        for j in range(W):
            if not free[i, j]:
                continue
            w = 1
            while j + w < W and free[i, j + w]:
                w += 1
            h = 1
            while i + h < H and free[i + h, j : j + w].all():
                h += 1
            free[i : i + h, j : j + w] = False
            out.append((i, j, h, w))
    return out


def cell_offsets(m: np.ndarray, cell: float) -> np.ndarray:
    """``(n, 2)`` XY centres of the 1-cells of ``m`` in the ore frame (metres), row-major."""
    h, w = np.asarray(m).shape
    ii, jj = np.nonzero(np.asarray(m))
    return np.stack([(jj + 0.5 - w / 2) * cell, -(ii + 0.5 - h / 2) * cell], axis=1)


def ore_mesh(m: np.ndarray, cell: float, thickness: float, inset: float = 0.0) -> trimesh.Trimesh:
    """The visual mesh of an ore: its cell outline extruded by ``thickness`` (trimesh).

    The outline is the exact union of the cells (a non-convex polygon, holes allowed); the
    triangulation shares the grid corners, so only the outer boundary gets side walls.
    ``inset`` shrinks every cell towards the ore's inside by that many metres on the sides that
    face empty space, leaving a thin visible seam between neighbouring ores.

    Returns:
        A watertight mesh in the ore frame (bottom face at z = 0), with face-unmerged vertices
        so flat shading gives every face one colour.
    """
    m = np.asarray(m, dtype=bool)
    h, w = m.shape
    index: dict[tuple[int, int], int] = {}
    verts: list[tuple[float, float]] = []
    faces: list[list[int]] = []

    def occupied(i: int, j: int) -> bool:
        return 0 <= i < h and 0 <= j < w and bool(m[i, j])

    def corner(i: int, j: int) -> int:
        # Grid corner (i, j) sits between cells (i-1..i, j-1..j); pull it inwards where the
        # neighbouring cells on a side are empty, so the outline is inset by ``inset``.
        if (i, j) not in index:
            x = j * cell
            y = -i * cell
            if inset > 0:
                ul, ur = occupied(i - 1, j - 1), occupied(i - 1, j)
                ll, lr = occupied(i, j - 1), occupied(i, j)
                # Move away from the empty cells around the corner (straight edges move
                # sideways, convex and concave corners diagonally).
                x += inset * float(np.sign((ur + lr) - (ul + ll)))
                y += inset * float(np.sign((ul + ur) - (ll + lr)))
            index[(i, j)] = len(verts)
            verts.append((x - w * cell / 2, y + h * cell / 2))
        return index[(i, j)]

    for i in range(h):
        for j in range(w):
            if m[i, j]:
                a, b, c, d = corner(i, j), corner(i, j + 1), corner(i + 1, j + 1), corner(i + 1, j)
                faces += [[a, d, c], [a, c, b]]
    mesh = trimesh.creation.extrude_triangulation(np.array(verts), np.array(faces), thickness)
    mesh.unmerge_vertices()
    return mesh


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion ``(x, y, z, w)`` (PyBullet order) of a rotation by ``yaw`` about +Z."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def quat_multiply(a, b) -> tuple[float, float, float, float]:
    """Hamilton product ``a * b`` of two ``(x, y, z, w)`` quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_to_yaw(q) -> float:
    """Yaw (rotation about +Z) of an ``(x, y, z, w)`` quaternion, in (-pi, pi]."""
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass(frozen=True)
class BinGrid:
    """Where the bin's cells are in the world.

    Cell ``(x, y)`` of the bin matrix (row x, column y; docs/architecture.md) is the square whose
    upper-left corner (as seen from above, +Y up) is ``origin + (y c, -x c)``.
    """

    L: int
    W: int
    cell: float  # metres per cell
    origin: tuple[float, float]  # world XY of the floor's upper-left corner (row 0, column 0)
    floor_z: float  # world Z of the bin floor's top face

    def cell_center(self, x: float, y: float) -> np.ndarray:
        """World XY of the centre of cell (x, y) (fractional cells allowed)."""
        return np.array(
            [self.origin[0] + (y + 0.5) * self.cell, self.origin[1] - (x + 0.5) * self.cell]
        )

    def box_center(self, x: int, y: int, h: int, w: int) -> np.ndarray:
        """World XY of the centre of an ``h x w`` box whose upper-left cell is (x, y)."""
        return np.array(
            [self.origin[0] + (y + w / 2) * self.cell, self.origin[1] - (x + h / 2) * self.cell]
        )

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Fractional (row, column) of world XY points ``(..., 2)`` (cell centres are at .5)."""
        xy = np.asarray(xy, dtype=float)
        col = (xy[..., 0] - self.origin[0]) / self.cell
        row = (self.origin[1] - xy[..., 1]) / self.cell
        return np.stack([row, col], axis=-1)

    @property
    def center(self) -> np.ndarray:
        """World XY of the centre of the floor."""
        return np.array(
            [self.origin[0] + self.W * self.cell / 2, self.origin[1] - self.L * self.cell / 2]
        )

    @property
    def size(self) -> tuple[float, float]:
        """Floor extent ``(X, Y)`` in metres (columns along X, rows along Y)."""
        return self.W * self.cell, self.L * self.cell
