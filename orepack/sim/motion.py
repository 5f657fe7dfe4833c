"""Motion of a step: carry an ore from its pad onto its target cells (``pick_and_place``) with
the tool yaws the arm reaches best (``choose_yaws``).

The grasp point is the ore cell nearest the perceived box centre (a suction cup needs ore under
it); the ore turns by ``k * 90`` degrees on the way, comes to rest above its target, goes
straight down into its gap and is let go just above the floor. docs/sim.md (*Motion*) explains
the choices.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..types import Placement
from .arm import Arm, down_quaternion
from .config import SimConfig
from .geometry import cell_offsets, quat_to_yaw
from .scene import OreBody, Pad, Scene

__all__ = ["choose_yaws", "pick_and_place", "wrap"]


def wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def pick_and_place(
    scene: Scene,
    arm: Arm,
    cfg: SimConfig,
    ob: OreBody,
    pad: Pad,
    m: np.ndarray,
    m_center: np.ndarray,
    placement: Placement,
    lap: Callable[[str], None],
) -> dict[str, Any]:
    """Carry ``ob`` (perceived as ``m``, its box centre at ``m_center``) from ``pad`` so that
    ``rot90(m, k)`` lands with its upper-left cell at (x, y): the placement's rotation, landing
    row and column. Returns the body's target pose (``cells`` ``[x, y, k]``, ``position``,
    ``yaw``, ``pad_error_mm``, ``release_tcp_error_mm``); ``lap(phase)`` is called as each
    phase ends."""
    k, x, y = placement.rotation, placement.row, placement.column
    sc = scene
    g, c, t = sc.grid, sc.cell, sc.thickness
    # Where the perceived matrix says the ore is: box centre m_center on the pad, yaw 0.
    # Grasp at the ore cell nearest to that centre (a suction cup needs ore under it).
    offs = cell_offsets(m, c)
    grasp_off = offs[int(np.argmin(np.linalg.norm(offs, axis=1)))]
    pick_xy = m_center + grasp_off
    ore_top = float(pad.center[2]) + t
    d = wrap(k * math.pi / 2)
    hk, wk = np.rot90(m, k).shape
    box_xy = g.box_center(x, y, hk, wk)
    cz, sz = math.cos(d), math.sin(d)
    place_xy = box_xy + np.array(
        [cz * grasp_off[0] - sz * grasp_off[1], sz * grasp_off[0] + cz * grasp_off[1]]
    )
    place_z = g.floor_z + cfg.place_clearance + t
    yaw_pick, yaw_place, q_pick, q_place = choose_yaws(
        arm, [*pick_xy, ore_top + 0.001], [*place_xy, place_z], d
    )
    travel_z = max(sc.wall_top_z, ore_top) + t + 0.03

    arm.move([*pick_xy, ore_top + 0.04], yaw_pick, seed=q_pick)
    lap("approach")
    arm.move([*pick_xy, ore_top + 0.001], yaw_pick, tol=0.002, waypoint_m=0.02, seed=q_pick)
    lap("descend")
    # (the body's true pose on the pad: for the target's quarter turn and the diagnostics)
    pos0, orn0 = sc.ore_pose(ob)
    arm.grasp(ob.body)
    pad.ore = None
    arm.step_physics(2)
    lap("grasp")
    arm.move([*pick_xy, travel_z], yaw_pick, waypoint_m=0.05, seed=q_pick)
    lap("lift")
    # Come to rest above the target before going down: the ore then descends straight
    # into its gap (neighbours are a few millimetres away) instead of swinging in.
    arm.move([*place_xy, travel_z], yaw_place, seed=q_place, tol=0.0008)
    lap("transfer")
    arm.move([*place_xy, place_z + 0.02], yaw_place, waypoint_m=0.04, seed=q_place, tol=0.0008)
    arm.move([*place_xy, place_z], yaw_place, tol=0.0008, waypoint_m=0.01, seed=q_place)
    lap("place")
    tcp_err = float(np.linalg.norm(arm.tcp_pose()[0][:2] - place_xy))
    arm.release()
    arm.step_physics(cfg.settle_steps)
    arm.move([*place_xy, place_z + 0.03], yaw_place, waypoint_m=0.05)
    lap("release")
    # The body's target: its cells on the target cells. The ore frame is the centre of the
    # bounding box in every quarter turn, so that is box_xy, and the body's yaw is its
    # quarter turn on the pad plus d. (Errors of perception, grasp and motion all show.)
    quarter = round(quat_to_yaw(orn0) / (math.pi / 2)) * (math.pi / 2)
    return {
        "cells": [x, y, k],
        "position": [float(box_xy[0]), float(box_xy[1]), float(g.floor_z)],
        "yaw": float(wrap(quarter + d)),
        "pad_error_mm": float(np.linalg.norm(np.asarray(pos0[:2]) - m_center) * 1000),
        "release_tcp_error_mm": tcp_err * 1000,
    }


def choose_yaws(
    arm: Arm, pick, place, d: float
) -> tuple[float, float, np.ndarray | None, np.ndarray | None]:
    """Tool yaws for the pick and the place (they differ by the ore's turn ``d``).

    A suction cup can take the ore at any yaw, so the pick yaw is free: among a few
    candidates keep the pair whose two poses the arm reaches farthest from its joint
    limits (the last joint has 340 degrees, and a turn of the ore by 180 degrees started
    from the wrong side would run into its stop). Returns the two yaws and the two joint
    solutions (seeds for the moves).
    """
    q0 = arm.joints()
    best: tuple | None = None
    # a half turn may go either way round; other turns take the short way
    turns = (d, -d) if abs(abs(d) - math.pi) < 1e-6 else (d,)
    for j in range(-2, 3):
        yp = wrap(-d / 2 + j * math.pi / 2)
        for turn in turns:
            yl = yp + turn
            if abs(yl) > math.pi + 1e-6:
                continue
            qp, ep = arm.ik(pick, down_quaternion(yp), q0)
            if ep > 5e-4:
                continue
            ql, el = arm.ik(place, down_quaternion(yl), qp)
            if el > 5e-4:
                continue
            score = min(arm.limit_margin(qp), arm.limit_margin(ql)) - 0.01 * (abs(yp) + abs(yl))
            if best is None or score > best[0]:
                best = (score, yp, yl, qp, ql)
    if best is None:  # nothing clean: split the turn and let the check judge the result
        return -d / 2, d / 2, None, None
    return best[1], best[2], best[3], best[4]
