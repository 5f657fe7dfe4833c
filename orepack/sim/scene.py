"""The PyBullet scene: floor, bin, ore pads with an ArUco marker, the Panda arm and ore bodies.

Layout (world frame, metres; the arm's base is at the origin, +X points at the bin):

* the bin floor is ``L x W`` cells, columns along +X and rows along -Y (so the bin matrix
  reads like a page seen from above), its near edge ``bin_near`` in front of the base;
* one ore pad (two in OP-2s: the current and the next ore) beside the arm, each a white plate
  with a black ArUco marker (DICT_4X4_50, id 0) printed on it and a slot where ores are put;
* a plain dark floor, so the bright bin floor and pads stand out in the camera images.

Scale. A Panda reaches about 0.75 m straight down from a fixed base, so a 20 x 20 bin of the
paper's 40 mm units (0.8 m wide) is out of reach. The scene is therefore a *scale model*:
the cell edge is the library's unit, shrunk where needed so that the longer side of the bin is
at most ``max_bin_extent`` (0.45 m; 22.5 mm cells for 20 x 20). The marker is scaled with it,
so perception, which only uses the ratio of the unit to the marker side, sees the same image
as at full scale.

Why this file is long: every body of the scene (the bin, the pads with their marker, the ores)
is built from the one layout and scale above, which each of them reads.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from ..errors import OrepackError
from .geometry import BinGrid, merge_rectangles, ore_mesh, quat_multiply, yaw_quaternion

__all__ = ["SceneConfig", "Scene", "OreBody", "Pad", "ORE_COLORS"]

#: Rock colours (brown, copper green, ochre, grey rock, red iron ore), far (in Lab) from the
#: white bin floor and pads and from the blue rim and ground. Neighbouring ores get different
#: colours (they are given in turn), so a row of ores along a wall is not one colour region
#: that a bin detector could take for a rim.
ORE_COLORS = [
    (0.51, 0.35, 0.22, 1.0),
    (0.24, 0.55, 0.43, 1.0),
    (0.71, 0.51, 0.16, 1.0),
    (0.48, 0.47, 0.46, 1.0),
    (0.59, 0.24, 0.20, 1.0),
]

#: The floor around the bin has the rim's colour: seen from above the bin is then a bright
#: floor inside one dark-blue surround (the rim and the ground are one colour class).
FLOOR_RGBA = (0.14, 0.22, 0.40, 1.0)
BIN_FLOOR_RGBA = (0.93, 0.93, 0.90, 1.0)
BIN_WALL_RGBA = (0.16, 0.26, 0.48, 1.0)
PAD_RGBA = (0.96, 0.96, 0.96, 1.0)

# Collision groups: the arm collides with nothing (it is position-controlled and carries the
# ore by a constraint; the hand never touches the ores it does not hold), ores collide with the
# static scene and with each other.
GROUP_STATIC, GROUP_ORE, GROUP_ARM = 1, 2, 4


@dataclass(frozen=True)
class SceneConfig:
    """Sizes and physics of the scene (lengths in cells are multiples of the cell edge)."""

    max_bin_extent: float = 0.45
    """Longest side of the bin floor in metres (the scale model's limit, see module doc)."""
    bin_near: float = 0.25
    """Distance from the arm's base to the bin's near edge (m)."""
    ore_thickness: float = 0.4
    """Ore slab thickness, in cells (thin slabs keep the top faces close to the floor plane,
    so the perspective of the camera moves their image little)."""
    wall_height: float = 1.2
    """Bin wall height above the floor, in cells."""
    wall_width: float = 1.0
    """Bin wall thickness, in cells."""
    collision_margin: float = 0.1
    """Each collision box is shrunk by this many cells per side (2.25 mm at 22.5 mm cells):
    real ores do not fill their cells, and the gap lets an ore placed with a millimetre or two
    of perception and motion error go down beside its neighbours and the walls instead of
    landing on an edge. The visual mesh keeps the full outline."""
    ore_density: float = 2700.0
    """kg/m^3 (rock)."""
    friction: float = 0.8
    wall_friction: float = 0.2
    """Smooth (steel) walls: an ore that brushes a wall on the way down slides, not sticks."""
    time_step: float = 1 / 240
    solver_iterations: int = 30
    marker_cells: float = 2.0
    """Side of the marker's black square, in cells."""


@dataclass
class Pad:
    """An ore pad: a white plate with a marker and a slot whose centre ``slot`` takes an ore."""

    index: int
    center: np.ndarray  # (3,) world position of the plate's top centre
    slot: np.ndarray  # (2,) world XY where an ore's frame is put
    marker_center: np.ndarray  # (2,) world XY of the marker's centre
    size: tuple[float, float]  # plate extent (X, Y) in metres
    body: int = -1
    ore: OreBody | None = None  # the ore lying on it


@dataclass
class OreBody:
    """A PyBullet body made from an ore matrix."""

    body: int
    ore_id: str
    matrix: np.ndarray  # (h, w) uint8, the library matrix (rotation 0)
    rgba: tuple[float, float, float, float]
    mesh_vertices: np.ndarray  # (n, 3) float32, ore frame
    mesh_faces: np.ndarray  # (m, 3) int32
    rects: list[tuple[int, int, int, int]]
    com: np.ndarray  # (3,) centre of mass in the ore frame
    serial: int = 0  # unique in the scene's life (PyBullet reuses the ids of removed bodies)
    placed: bool = False


class Scene:
    """The simulated world for one bin size and one library unit.

    Args:
        L, W: bin size in cells.
        unit_mm: the library's unit length (the cell edge unless the bin must be scaled down).
        max_ore_cells: the largest ore dimension of the pool (sizes the pads).
        pads: 1 (OP-1s) or 2 (OP-2s: current and next ore).
        gui: open PyBullet's GUI instead of DIRECT.
        config: sizes and physics.
    """

    def __init__(
        self,
        L: int,
        W: int,
        unit_mm: float,
        max_ore_cells: int,
        pads: int = 1,
        gui: bool = False,
        config: SceneConfig | None = None,
    ):
        self.cfg = cfg = config or SceneConfig()
        if (
            gui
            and sys.platform.startswith("linux")
            and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        ):
            # PyBullet's GUI without an X server prints an error and then hangs
            raise OrepackError("--gui needs a display (no DISPLAY set); run headless without it")
        try:
            self.client = p.connect(p.GUI if gui else p.DIRECT)
        except p.error as e:  # no display for the GUI, or PyBullet cannot start
            raise OrepackError(
                f"cannot start PyBullet{' with its GUI (is there a display?)' if gui else ''}: {e}"
            ) from None
        if self.client < 0:
            raise OrepackError(
                "cannot start PyBullet" + (" with its GUI (is there a display?)" if gui else "")
            )
        self.gui = gui
        c = self.client
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=cfg.time_step,
            numSolverIterations=cfg.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        if gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=c)
        self.library_unit = unit_mm / 1000.0
        self.cell = min(self.library_unit, cfg.max_bin_extent / max(L, W))
        self.thickness = cfg.ore_thickness * self.cell
        # at least 2 cm: small cells (big bins) would make the marker too small to read
        self.marker_side = max(cfg.marker_cells * self.cell, 0.02)
        self._tmp = tempfile.TemporaryDirectory(prefix="orepack-sim-")
        self.statics: list[dict] = []  # static parts for link_poses: box primitives
        self.ores: list[OreBody] = []
        self._color_i = 0
        self._marker_tex: int | None = None
        self._serial = 0
        self.marker_image: np.ndarray | None = None  # (240, 240) uint8
        self._build_floor()
        self.grid = self._build_bin(L, W)
        self.pads = [self._build_pad(i, max_ore_cells) for i in range(pads)]
        self.robot = p.loadURDF(
            "franka_panda/panda.urdf",
            [0, 0, 0],
            useFixedBase=True,
            flags=p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES,
            physicsClientId=c,
        )
        for j in range(-1, p.getNumJoints(self.robot, physicsClientId=c)):
            p.setCollisionFilterGroupMask(self.robot, j, GROUP_ARM, 0, physicsClientId=c)

    # ------------------------------------------------------------------ static parts
    def _static_box(self, name: str, center, half, rgba, texture: int | None = None) -> int:
        c = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=c)
        b = p.createMultiBody(0, col, vis, basePosition=center, physicsClientId=c)
        p.setCollisionFilterGroupMask(
            b, -1, GROUP_STATIC, GROUP_STATIC | GROUP_ORE, physicsClientId=c
        )
        p.changeDynamics(b, -1, lateralFriction=self.cfg.friction, physicsClientId=c)
        self.statics.append(
            {
                "name": name,
                "kind": "box",
                "dimensions": [float(2 * h) for h in half],
                "rgba": [float(v) for v in rgba],
                "position": [float(v) for v in center],
                "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
                "body": b,
            }
        )
        return b

    def _build_floor(self) -> None:
        self._static_box("floor", [0.2, 0, -0.01], [1.5, 1.5, 0.01], FLOOR_RGBA)

    def _build_bin(self, L: int, W: int) -> BinGrid:
        cfg, c = self.cfg, self.cell
        X, Y = W * c, L * c
        cx = cfg.bin_near + X / 2
        floor_t = 0.006
        self._static_box(
            "bin/floor", [cx, 0, floor_t / 2], [X / 2, Y / 2, floor_t / 2], BIN_FLOOR_RGBA
        )
        wh, ww = cfg.wall_height * c, cfg.wall_width * c
        zc = floor_t + wh / 2
        for name, center, half in (
            ("top", [cx, Y / 2 + ww / 2, zc], [X / 2 + ww, ww / 2, wh / 2]),
            ("bottom", [cx, -Y / 2 - ww / 2, zc], [X / 2 + ww, ww / 2, wh / 2]),
            ("left", [cx - X / 2 - ww / 2, 0, zc], [ww / 2, Y / 2, wh / 2]),
            ("right", [cx + X / 2 + ww / 2, 0, zc], [ww / 2, Y / 2, wh / 2]),
        ):
            b = self._static_box(f"bin/wall_{name}", center, half, BIN_WALL_RGBA)
            p.changeDynamics(b, -1, lateralFriction=cfg.wall_friction, physicsClientId=self.client)
        self.wall_top_z = floor_t + wh
        return BinGrid(L=L, W=W, cell=c, origin=(cx - X / 2, Y / 2), floor_z=floor_t)

    def _marker_texture(self) -> int:
        """The ArUco marker (DICT_4X4_50, id 0) as a PyBullet texture (made once per scene)."""
        import cv2

        if self._marker_tex is None:
            d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
            self.marker_image = cv2.aruco.generateImageMarker(d, 0, 240)
            path = Path(self._tmp.name) / "aruco_4x4_50_id0.png"
            cv2.imwrite(str(path), self.marker_image)
            self._marker_tex = p.loadTexture(str(path), physicsClientId=self.client)
        return self._marker_tex

    def _build_pad(self, index: int, max_ore_cells: int) -> Pad:
        """A square white plate: the marker on the arm's side, the ore slot beyond it.

        The plate is square and the pad view sees only the plate, because perception models
        the floor as what most of the photo shows.
        """
        c, cfg = self.cell, self.cfg
        slot_side = (max_ore_cells + 2) * c
        msz = self.marker_side
        gap = 1.0 * c
        # the pad view sees the middle 92 % of the plate: keep the marker clear of that edge
        edge = max(gap, 0.09 * (slot_side + msz + gap))
        side_len = edge + msz + gap + slot_side
        size = (side_len, side_len)
        side = 1 if index == 0 else -1
        # Beside the arm (joint 1 turns about 80 degrees), about 0.42 m from the base, and
        # clear of the bin view (which sees a rim and a margin around the bin).
        clear = self.grid.size[1] / 2 + (cfg.wall_width + 3) * c + side_len / 2
        center_xy = np.array([0.08, side * max(0.42, clear)])
        t = 0.004
        self._static_box(
            f"pad{index}/plate", [*center_xy, t / 2], [size[0] / 2, size[1] / 2, t / 2], PAD_RGBA
        )
        marker_xy = np.array([center_xy[0] - side_len / 2 + edge + msz / 2, center_xy[1]])
        slot_xy = np.array([center_xy[0] + side_len / 2 - slot_side / 2, center_xy[1]])
        # The marker lies on a block as thick as the ores, so it is in the plane of an ore's
        # top face: the scale perception reads from it is the scale of what it measures.
        mh = self.thickness
        self._static_box(
            f"pad{index}/marker_block",
            [*marker_xy, t + mh / 2],
            [msz / 2 + gap / 2, msz / 2 + gap / 2, mh / 2],
            PAD_RGBA,
        )
        self._marker_plane(index, marker_xy, t + mh + 0.0003)
        return Pad(
            index=index,
            center=np.array([*center_xy, t]),
            slot=slot_xy,
            marker_center=marker_xy,
            size=size,
        )

    def _marker_plane(self, index: int, xy: np.ndarray, z: float) -> None:
        """The marker as a textured square mesh (UVs set so the image reads upright from above,
        image up = world +Y)."""
        c = self.client
        s = self.marker_side / 2
        verts = [[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]]
        uvs = [[0, 0], [1, 0], [1, 1], [0, 1]]
        idx = [0, 1, 2, 0, 2, 3]
        normals = [[0, 0, 1]] * 4
        vis = p.createVisualShape(
            p.GEOM_MESH, vertices=verts, indices=idx, uvs=uvs, normals=normals, physicsClientId=c
        )
        b = p.createMultiBody(0, -1, vis, basePosition=[xy[0], xy[1], z], physicsClientId=c)
        p.changeVisualShape(
            b, -1, textureUniqueId=self._marker_texture(), rgbaColor=[1, 1, 1, 1], physicsClientId=c
        )
        self.statics.append(
            {
                "name": f"pad{index}/marker",
                "kind": "marker",
                "dimensions": [2 * s, 2 * s, 0.0],
                "rgba": [1.0, 1.0, 1.0, 1.0],
                "position": [float(xy[0]), float(xy[1]), float(z)],
                "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
                "body": b,
                "aruco": {"dictionary": "DICT_4X4_50", "id": 0},
            }
        )

    # ------------------------------------------------------------------ ores
    def spawn_ore(self, ore_id: str, matrix: np.ndarray, pad: Pad, quarter: int = 0) -> OreBody:
        """Put a new ore body on ``pad``'s slot, turned by ``quarter * 90`` degrees."""
        cfg, c, cl = self.cfg, self.cell, self.client
        m = np.asarray(matrix, dtype=np.uint8)
        h, w = m.shape
        t = self.thickness
        rects = merge_rectangles(m)
        margin = cfg.collision_margin * c
        half, pos = [], []
        for i0, j0, rh, rw in rects:
            half.append([rw * c / 2 - margin, rh * c / 2 - margin, t / 2])
            pos.append([(j0 + rw / 2 - w / 2) * c, -(i0 + rh / 2 - h / 2) * c, t / 2])
        ii, jj = np.nonzero(m)
        com = np.array([((jj + 0.5).mean() - w / 2) * c, -((ii + 0.5).mean() - h / 2) * c, t / 2])
        # Collision frames are given relative to the link frame (the ore frame) here.
        col = p.createCollisionShapeArray(
            [p.GEOM_BOX] * len(rects),
            halfExtents=half,
            collisionFramePositions=pos,
            physicsClientId=cl,
        )
        mesh = ore_mesh(m, c, t, inset=0.02 * c)
        rgba = ORE_COLORS[self._color_i % len(ORE_COLORS)]
        self._color_i += 1
        normals = np.repeat(mesh.face_normals, 3, axis=0)
        vis = p.createVisualShape(
            p.GEOM_MESH,
            vertices=mesh.vertices.tolist(),
            indices=mesh.faces.reshape(-1).tolist(),
            normals=normals.tolist(),
            rgbaColor=rgba,
            physicsClientId=cl,
        )
        mass = cfg.ore_density * float(m.sum()) * c * c * t
        z = float(pad.center[2]) + 0.0005
        body = p.createMultiBody(
            mass,
            col,
            vis,
            basePosition=[pad.slot[0], pad.slot[1], z],
            baseOrientation=yaw_quaternion(quarter * math.pi / 2),
            baseInertialFramePosition=com.tolist(),
            physicsClientId=cl,
        )
        p.setCollisionFilterGroupMask(
            body, -1, GROUP_ORE, GROUP_STATIC | GROUP_ORE, physicsClientId=cl
        )
        p.changeDynamics(
            body,
            -1,
            lateralFriction=cfg.friction,
            restitution=0.0,
            activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING,
            physicsClientId=cl,
        )
        ob = OreBody(
            body=body,
            ore_id=ore_id,
            matrix=m.copy(),
            rgba=rgba,
            mesh_vertices=np.asarray(mesh.vertices, np.float32),
            mesh_faces=np.asarray(mesh.faces, np.int32),
            rects=rects,
            com=com,
            serial=self._serial,
        )
        self._serial += 1
        self.ores.append(ob)
        pad.ore = ob
        return ob

    def remove_ore(self, ob: OreBody) -> None:
        """Take an ore body out of the world (an ore set aside, or a reset)."""
        p.removeBody(ob.body, physicsClientId=self.client)
        self.ores = [o for o in self.ores if o is not ob]
        for pad in self.pads:
            if pad.ore is ob:
                pad.ore = None

    def clear_ores(self) -> None:
        for ob in list(self.ores):
            self.remove_ore(ob)
        self._color_i = 0

    def ore_pose(self, ob: OreBody) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        """World pose (position of the ore frame's origin, quaternion xyzw) of an ore."""
        pos, orn = p.getBasePositionAndOrientation(ob.body, physicsClientId=self.client)
        # PyBullet reports the centre of mass; the ore frame is the COM minus the offset.
        R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.asarray(pos) - R @ ob.com, orn

    def settle(self, steps: int) -> None:
        for _ in range(steps):
            p.stepSimulation(physicsClientId=self.client)

    def close(self) -> None:
        try:
            p.disconnect(physicsClientId=self.client)
        except p.error:
            pass
        self._tmp.cleanup()


def compose(pos_a, quat_a, pos_b, quat_b):
    """Pose product ``A * B`` of two (position, xyzw quaternion) poses."""
    R = np.array(p.getMatrixFromQuaternion(quat_a)).reshape(3, 3)
    return np.asarray(pos_a) + R @ np.asarray(pos_b), quat_multiply(quat_a, quat_b)
