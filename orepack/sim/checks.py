"""The placement check of the simulated cell: is the settled ore on its target cells, clear of
the other ores and flat (``check_placement``); then it is frozen in place (``freeze``).

A placement is a failure when its worst cell is more than ``failure_cells`` from its target
(``off-target``), when it does not lie flat (tilted over 5 degrees or raised by a third of its
thickness: ``not-flat``), or when it overlaps another placed ore by more than ``overlap_m``
(``overlap``); see docs/sim.md (*The loop*).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pybullet as p

from .config import SimConfig
from .geometry import cell_offsets, quat_to_yaw
from .scene import OreBody, Scene

__all__ = ["check_placement", "freeze"]


def check_placement(
    scene: Scene, ob: OreBody, target: dict[str, Any], cfg: SimConfig
) -> tuple[float, str | None, dict[str, Any]]:
    """Compare the settled ore with its target (``position``, ``yaw``: the pose
    :func:`~orepack.sim.motion.pick_and_place` returns): ``(worst cell error in cells,
    failure or None, achieved pose)``."""
    sc = scene
    c = sc.cell
    pos, orn = sc.ore_pose(ob)
    yaw = quat_to_yaw(orn)
    R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
    tilt = math.degrees(math.acos(float(np.clip(R[2, 2], -1, 1))))
    offs = cell_offsets(ob.matrix, c)
    cy, sy = math.cos(yaw), math.sin(yaw)
    got = pos[:2] + offs @ np.array([[cy, sy], [-sy, cy]])
    ty = target["yaw"]
    cty, sty = math.cos(ty), math.sin(ty)
    want = np.asarray(target["position"][:2]) + offs @ np.array([[cty, sty], [-sty, cty]])
    err = float(np.linalg.norm(got - want, axis=1).max() / c)
    failure = None
    if err > cfg.failure_cells:
        failure = "off-target"
    elif tilt > 5.0 or abs(pos[2] - target["position"][2]) > 0.3 * sc.thickness:
        failure = "not-flat"
    else:
        for other in sc.ores:
            if other is ob or not other.placed:
                continue
            pts = p.getClosestPoints(ob.body, other.body, 0.0, physicsClientId=sc.client)
            if any(pt[8] < -cfg.overlap_m for pt in pts):
                failure = "overlap"
                break
    achieved = {"position": [float(v) for v in pos], "yaw": float(yaw), "tilt_deg": tilt}
    return err, failure, achieved


def freeze(scene: Scene, ob: OreBody) -> None:
    """Mark a checked ore placed and make it static where it lies.

    A settled ore is frozen (mass 0: static). Otherwise every ore in the bin, each within
    Bullet's contact threshold of its neighbours, would stay in one awake island and the
    physics of a step would grow with the fill; a frozen ore still collides, so a later ore
    that hits it is the one that fails. (Its velocity is zeroed too: a mass-0 body keeps the
    velocity it had and drifts.)
    """
    ob.placed = True
    p.changeDynamics(ob.body, -1, mass=0.0, physicsClientId=scene.client)
    p.resetBaseVelocity(ob.body, [0, 0, 0], [0, 0, 0], physicsClientId=scene.client)
