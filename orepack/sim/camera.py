"""The hand-eye camera of the simulated cell: where it looks from, and what perception makes of
its images (bin images with the corner check and retakes, pad images located in the world).

The camera comes back to the same pose for every bin image, so the floor's corners must come
back to the same pixels. :meth:`HandEye.calibrate` (the empty bin, at reset) measures the
floor's colour and corners; :meth:`HandEye.perceive_bin` gives the colour to every later
perception (which then needs no free floor in view to tell floor from ore) and retakes an image
whose corners perception put elsewhere. docs/sim.md explains why.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pybullet as p

from ..errors import OrepackError
from .arm import Arm, render
from .config import SimConfig, SimError
from .scene import Pad, Scene

__all__ = ["HandEye", "load_perception", "third_person_image"]


def load_perception() -> dict[str, Callable]:
    """``{"ore": perceive_ore, "bin": perceive_bin}`` from :mod:`orepack.perception`."""
    try:
        from ..perception import perceive_bin, perceive_ore
    except ImportError as e:
        raise SimError(
            f"the simulator needs orepack.perception (perceive_ore, perceive_bin): {e}"
        ) from None
    return {"ore": perceive_ore, "bin": perceive_bin}


def floor_color(bgr: np.ndarray, corners: np.ndarray) -> tuple[int, int, int]:
    """Median BGR colour of the floor inside its corners (shrunk by a fifth, off the walls)."""
    import cv2

    c = corners.mean(axis=0)
    quad = np.round(c + (corners - c) * 0.8).astype(np.int32)
    mask = np.zeros(bgr.shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, quad, 1)
    med = np.median(bgr[mask > 0].reshape(-1, 3), axis=0)
    return (int(med[0]), int(med[1]), int(med[2]))


class HandEye:
    """The arm's camera over one scene: view poses, images and their perception.

    Args:
        scene, arm: the cell.
        cfg: the cell's settings (view heights, resolutions, retakes, corner tolerance).
        perceive: :func:`load_perception`'s functions.
    """

    def __init__(self, scene: Scene, arm: Arm, cfg: SimConfig, perceive: dict[str, Callable]):
        self.scene, self.arm, self.cfg = scene, arm, cfg
        self._perceive = perceive
        self.floor_color: tuple[int, int, int] | None = None
        self.corners: np.ndarray | None = None  # (4, 2) floor corners of the empty bin

    # ------------------------------------------------------------------ geometry of views
    def bin_view_eye(self) -> np.ndarray:
        sc = self.scene
        g = sc.grid
        if self.cfg.bin_view_height is not None:
            h = self.cfg.bin_view_height
        else:
            # Fit the floor plus its rim and a cell of margin into the field of view.
            half = max(g.size) / 2 + (sc.cfg.wall_width + 1.5) * g.cell
            h = half / math.tan(math.radians(self.cfg.arm.fov_deg) / 2)
        return np.array([*g.center, g.floor_z + h])

    def bin_image_px(self) -> int:
        sc = self.scene
        eye = self.bin_view_eye()
        view_w = 2 * (eye[2] - sc.grid.floor_z) * math.tan(math.radians(self.cfg.arm.fov_deg) / 2)
        px = view_w / sc.cell * self.cfg.bin_px_per_cell
        return int(np.clip(round(px / 8) * 8, 256, 720))

    def move_to_bin_view(self) -> None:
        eye = self.bin_view_eye()
        self.arm.move(self.arm.tcp_for_camera(eye, 0.0), 0.0)

    def pad_view_height(self, pad: Pad) -> float:
        if self.cfg.pad_view_height is not None:
            return self.cfg.pad_view_height
        # The view stays inside the plate (perception takes the floor to be most of the photo).
        half = 0.46 * min(pad.size)
        return half / math.tan(math.radians(self.cfg.arm.fov_deg) / 2)

    def pad_image_px(self, pad: Pad) -> int:
        view_w = 2 * self.pad_view_height(pad) * math.tan(math.radians(self.cfg.arm.fov_deg) / 2)
        px = view_w / self.scene.cell * self.cfg.pad_px_per_cell
        return int(np.clip(round(px / 8) * 8, 256, 640))

    def move_to_pad_view(self, pad: Pad) -> None:
        eye = np.array([pad.center[0], pad.center[1], pad.center[2] + self.pad_view_height(pad)])
        self.arm.move(self.arm.tcp_for_camera(eye, 0.0), 0.0)

    # ------------------------------------------------------------------ perception
    def calibrate(self) -> tuple[np.ndarray, np.ndarray]:
        """Perceive the empty bin and keep its floor's colour and corners; ``(M, image)``."""
        M, img, _, _ = self._bin(calibrate=True)
        return M, img

    def perceive_bin(self) -> tuple[np.ndarray, np.ndarray, int, float]:
        """Bin image -> bin matrix; returns ``(M, image, retakes, corner error in cells)``.

        When perception reports the floor's corners away from the calibration (it took some
        other quadrilateral for the floor), the picture is retaken at another resolution, up
        to ``bin_retakes`` times, and the attempt nearest the calibration is kept.
        """
        return self._bin(calibrate=False)

    def _bin(self, calibrate: bool) -> tuple[np.ndarray, np.ndarray, int, float]:
        L, W = self.scene.grid.L, self.scene.grid.W
        base = self.bin_image_px()
        sizes = (
            [base]
            if calibrate
            else [base]
            + [int(round(base * f / 8) * 8) for f in (1.15, 0.87, 1.3)[: self.cfg.bin_retakes]]
        )
        best: tuple[float, np.ndarray, np.ndarray, int] | None = None
        for i, size in enumerate(sizes):
            img = self.arm.camera_image(size)
            bgr = img[:, :, ::-1].copy()
            try:
                res = self._perceive["bin"](
                    bgr, bin=(L, W), floor_color=None if calibrate else self.floor_color
                )
            except OrepackError as e:
                if i + 1 < len(sizes):
                    continue
                if best is not None:
                    break
                raise SimError(f"the bin image could not be perceived: {e}") from None
            M = np.asarray(res.matrix, dtype=np.uint8)
            if M.shape != (L, W):
                raise SimError(f"bin perception returned shape {M.shape}, expected {(L, W)}")
            corners = np.asarray(res.info["corners"], float) / size  # in image widths
            if calibrate:
                self.floor_color = floor_color(bgr, corners * size)
                self.corners = corners
                return M, img, 0, 0.0
            dev = float(np.abs(corners - self.corners).max() * base)  # px at the base size
            if best is None or dev < best[0]:
                best = (dev, M, img, i)
            if dev <= self.cfg.corner_tol_cells * self.cfg.bin_px_per_cell:
                break
        dev, M, img, i = best
        return M, img, i, dev / self.cfg.bin_px_per_cell

    def perceive_pad(self, pad: Pad) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Image of the pad -> (ore matrix, bounding-box centre (world XY), image)."""
        sc = self.scene
        img = self.arm.camera_image(self.pad_image_px(pad))
        try:
            res = self._perceive["ore"](
                img[:, :, ::-1].copy(), unit_mm=sc.cell * 1000.0, marker_mm=sc.marker_side * 1000.0
            )
        except OrepackError as e:
            raise SimError(f"the ore on pad {pad.index} could not be perceived: {e}") from None
        m = np.asarray(res.matrix, dtype=np.uint8)
        # Perception reports the matrix's upper-left corner in the marker frame (mm; x along
        # the marker's top edge = world +X, y down its left edge = world -Y): the pad fixture
        # knows where its marker is, so this locates the ore in the world.
        ox, oy = np.asarray(res.info["grid_origin_mm"], dtype=float) / 1000.0
        h, w = m.shape
        corner = pad.marker_center + np.array([-sc.marker_side / 2, sc.marker_side / 2])
        center = corner + np.array([ox + w * sc.cell / 2, -(oy + h * sc.cell / 2)])
        return m, center, img


def third_person_image(scene: Scene, width: int = 640, height: int = 480) -> np.ndarray:
    """An RGB view of the whole cell from beyond the bin's far corner (recordings, lab): the
    bin in front, the arm reaching over it, the pads behind."""
    g = scene.grid
    X, Y = g.size
    far = g.center[0] + X / 2
    eye = [far + 0.55, -Y / 2 - 0.55, 0.95]
    tgt = [g.center[0] - 0.14, 0.05, 0.26]
    view = p.computeViewMatrix(eye, tgt, [0, 0, 1], physicsClientId=scene.client)
    proj = p.computeProjectionMatrixFOV(45, width / height, 0.05, 5.0, physicsClientId=scene.client)
    return render(scene.client, width, height, view, proj)
