"""The Panda arm: inverse kinematics on a kinematic twin, joint-space motion under physics, a
suction-style grasp (a fixed constraint) and the hand-eye camera.

Motion is never a teleport: every move sends joint targets to the position-controlled motors and
steps the physics until the arm is there. To keep a pick-and-place cheap the arm moves fast
(strong motors, a waypoint every few centimetres, a few physics steps per waypoint); the only
careful moves are the last centimetres of a descent.

IK runs on a *twin*: a second PyBullet client with the same robot whose joints may be set
freely, so the iterative IK can be refined from a seed without disturbing the simulated arm.

Why this file is long: :class:`Arm` is one robot: its IK twin, joint-space motion, grasp and
camera share the PyBullet bodies and the arm's state, which split apart they would pass around.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data

from .geometry import quat_multiply, yaw_quaternion

__all__ = ["Arm", "ArmConfig", "down_quaternion"]

_DOWN = (1.0, 0.0, 0.0, 0.0)  # rotation by pi about X: the tool's +Z points at the floor


def down_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Tool orientation pointing straight down, turned by ``yaw`` about the world's +Z."""
    return quat_multiply(yaw_quaternion(yaw), _DOWN)


@dataclass(frozen=True)
class ArmConfig:
    """Motion and camera settings of the arm."""

    waypoint_m: float = 0.06
    """Cartesian distance between IK waypoints of a move (m)."""
    waypoint_rad: float = 0.3
    """Yaw change between waypoints (rad)."""
    max_waypoint_jump: float = 0.6
    """Largest joint change (rad) between neighbouring waypoints of a straight line; a larger
    one means the IK changed branch, and the line is replanned in joint space."""
    steps_per_waypoint: int = 4
    """Physics steps spent on each intermediate waypoint (the motors are chasing the next)."""
    settle_tol: float = 0.004
    """A move ends when every joint is within this many radians of its target."""
    max_final_steps: int = 400
    motor_force: float = 300.0
    position_gain: float = 0.25
    max_joint_velocity: float = 6.0
    camera_offset: tuple[float, float, float] = (0.065, 0.0, -0.03)
    """Hand-eye camera position in the tool frame: beside the suction tip, a little above it,
    so neither the fingers nor a held ore are in its view."""
    fov_deg: float = 60.0


class Arm:
    """Controls the Panda of a :class:`~orepack.sim.scene.Scene`.

    Args:
        client: the scene's PyBullet client.
        robot: the Panda body id.
        config: motion and camera settings.
    """

    TCP = 11  # panda_grasptarget: between the finger tips, where the suction cup holds
    JOINTS = tuple(range(7))
    FINGERS = (9, 10)
    HOME = (0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.785)

    def __init__(self, client: int, robot: int, config: ArmConfig | None = None):
        self.cfg = config or ArmConfig()
        self.client, self.robot = client, robot
        self.twin_client = p.connect(p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.twin_client)
        self.twin = p.loadURDF(
            "franka_panda/panda.urdf",
            [0, 0, 0],
            useFixedBase=True,
            physicsClientId=self.twin_client,
        )
        info = [p.getJointInfo(robot, j, physicsClientId=client) for j in self.JOINTS]
        self.lower = [i[8] for i in info]
        self.upper = [i[9] for i in info]
        self.ranges = [u - lo for u, lo in zip(self.upper, self.lower, strict=True)]
        self.constraint: int | None = None
        self.held = None
        self.sim_steps = 0
        self.replans = 0  # moves that left the straight line (see move)
        self.on_steps: Callable[[int], None] | None = None  # called after each physics step
        self._yaw = 0.0
        self.home()

    # ------------------------------------------------------------------ state
    def home(self) -> None:
        """Put the arm in its home posture (only at setup: this one is a reset, not a move)."""
        for j, q in zip(self.JOINTS, self.HOME, strict=True):
            p.resetJointState(self.robot, j, q, physicsClientId=self.client)
        for f in self.FINGERS:
            p.resetJointState(self.robot, f, 0.0, physicsClientId=self.client)
            p.setJointMotorControl2(
                self.robot,
                f,
                p.POSITION_CONTROL,
                targetPosition=0.0,
                force=50,
                physicsClientId=self.client,
            )
        self._command(np.array(self.HOME))
        self._yaw = self.tcp_yaw()

    def joints(self) -> np.ndarray:
        st = p.getJointStates(self.robot, self.JOINTS, physicsClientId=self.client)
        return np.array([s[0] for s in st])

    def tcp_pose(self) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        """World position and orientation (xyzw) of the tool centre point."""
        ls = p.getLinkState(
            self.robot, self.TCP, computeForwardKinematics=True, physicsClientId=self.client
        )
        return np.asarray(ls[4]), ls[5]

    def tcp_yaw(self) -> float:
        _, q = self.tcp_pose()
        R = np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)
        return math.atan2(R[1, 0], R[0, 0])

    # ------------------------------------------------------------------ IK
    def ik(self, pos, quat, seed: np.ndarray) -> tuple[np.ndarray, float]:
        """Joint angles putting the TCP at ``pos`` with orientation ``quat``, near ``seed``.

        PyBullet's damped-least-squares IK is refined by restarting it from its own answer.
        The null-space variant (joint limits, a rest posture facing the target) goes first;
        where it stalls, the plain variant refines from there, and a solution is kept only if
        it is within the joint limits.

        Returns:
            ``(q, error)``: the 7 joint angles and the remaining error: position (m) plus
            0.02 m per radian of orientation error.
        """
        pos = [float(v) for v in pos]
        quat = [float(v) for v in quat]
        rest = [float(v) for v in seed]
        rest[0] = math.atan2(pos[1], pos[0])  # face the target: keeps the elbow up and out
        best_q, best_err = np.asarray(seed, dtype=float), float("inf")
        for start, nullspace in ((seed, True), (None, False), (self._facing(pos), True)):
            q, err = self._refine(pos, quat, best_q if start is None else start, nullspace, rest)
            if err < best_err:
                best_q, best_err = q, err
            if best_err < 2e-4:
                break
        return best_q, best_err

    def _facing(self, pos) -> np.ndarray:
        q = np.array(self.HOME, dtype=float)
        q[0] = math.atan2(pos[1], pos[0])
        return q

    def _refine(self, pos, quat, start, nullspace: bool, rest) -> tuple[np.ndarray, float]:
        tc, tw = self.twin_client, self.twin
        q = np.clip(np.asarray(start, dtype=float), self.lower, self.upper)
        for j in self.JOINTS:
            p.resetJointState(tw, j, float(q[j]), physicsClientId=tc)
        err = float("inf")
        for _ in range(6):
            kw = (
                dict(
                    lowerLimits=self.lower,
                    upperLimits=self.upper,
                    jointRanges=self.ranges,
                    restPoses=rest,
                )
                if nullspace
                else {}
            )
            sol = p.calculateInverseKinematics(
                tw,
                self.TCP,
                pos,
                quat,
                maxNumIterations=80,
                residualThreshold=1e-7,
                physicsClientId=tc,
                **kw,
            )
            q = np.asarray(sol[:7])
            if (q < np.asarray(self.lower) - 1e-3).any() or (
                q > np.asarray(self.upper) + 1e-3
            ).any():
                return q, float("inf")  # outside the joint limits: not a solution
            q = np.clip(q, self.lower, self.upper)
            for j in self.JOINTS:
                p.resetJointState(tw, j, float(q[j]), physicsClientId=tc)
            got = p.getLinkState(tw, self.TCP, computeForwardKinematics=True, physicsClientId=tc)
            err = float(np.linalg.norm(np.asarray(got[4]) - np.asarray(pos)))
            # the tool's orientation counts too: 0.02 m per radian (1 degree ~ 0.35 mm)
            dot = min(1.0, abs(float(np.dot(got[5], quat))))
            err += 0.02 * 2 * math.acos(dot)
            if err < 1e-4:
                break
        return q, err

    def limit_margin(self, q: np.ndarray) -> float:
        """Smallest distance (rad) of any joint from its limits."""
        q = np.asarray(q)
        return float(min((q - np.asarray(self.lower)).min(), (np.asarray(self.upper) - q).min()))

    # ------------------------------------------------------------------ motion
    def _command(self, q: np.ndarray) -> None:
        for j in self.JOINTS:
            p.setJointMotorControl2(
                self.robot,
                j,
                p.POSITION_CONTROL,
                targetPosition=float(q[j]),
                force=self.cfg.motor_force,
                positionGain=self.cfg.position_gain,
                maxVelocity=self.cfg.max_joint_velocity,
                physicsClientId=self.client,
            )

    def step_physics(self, n: int) -> None:
        """Advance the physics ``n`` steps (the arm holds its motor targets)."""
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
            self.sim_steps += 1
            if self.on_steps is not None:
                self.on_steps(self.sim_steps)

    _step = step_physics

    def move(
        self,
        pos,
        yaw: float,
        *,
        tol: float | None = None,
        waypoint_m: float | None = None,
        seed: np.ndarray | None = None,
    ) -> float:
        """Move the TCP along a straight line to ``pos`` (pointing down, turned by ``yaw``).

        The waypoints are planned on the twin first. If the straight line cannot be followed
        (a waypoint out of reach or against a joint limit, or the IK jumping to another branch
        between two waypoints: the branch the line starts on can run into the last joint's
        stop while another reaches the goal), the move is replanned as a joint-space path to a
        solution of the goal itself, over the top if the direct one would dip.

        Args:
            pos: target TCP position (world, m).
            yaw: target tool yaw (rad).
            tol: joint tolerance at the end (defaults to the config's).
            waypoint_m: spacing of the waypoints (smaller = straighter, slower).
            seed: a joint-space guess for the goal (tried when the line fails).

        Returns:
            The IK error at the goal (m; see :meth:`ik`).
        """
        cfg = self.cfg
        start, _ = self.tcp_pose()
        pos = np.asarray(pos, dtype=float)
        y0 = self._yaw
        dist = float(np.linalg.norm(pos - start))
        n = max(
            1,
            math.ceil(dist / (waypoint_m or cfg.waypoint_m)),
            math.ceil(abs(yaw - y0) / cfg.waypoint_rad),
        )
        q0 = self.joints()
        plan: list[np.ndarray] = []
        q, err = q0, 0.0
        for i in range(1, n + 1):
            a = i / n
            prev = q
            q, err = self.ik(start + a * (pos - start), down_quaternion(y0 + a * (yaw - y0)), q)
            if err <= 1e-3 and float(np.abs(q - prev).max()) > cfg.max_waypoint_jump:
                err = float("inf")  # the IK jumped to another branch: the arm would sweep
            if err > 1e-3:
                break
            plan.append(q)
        if err > 1e-3:
            plan, err = self._joint_plan(q0, start, pos, yaw, seed)
            self.replans += 1
        self._execute(plan, tol)
        self._yaw = yaw
        return err

    def _joint_plan(self, q0, start, pos, yaw, seed) -> tuple[list[np.ndarray], float]:
        """A joint-space path to ``pos``; through a point high above both ends if the straight
        joint interpolation would dip below them (a carried ore must not sweep the bin)."""
        cfg = self.cfg
        goal = down_quaternion(yaw)
        seeds = [q0, self._facing(pos)] + ([seed] if seed is not None else [])
        sols = [self.ik(pos, goal, s_) for s_ in seeds]
        q, err = min(sols, key=lambda t: (t[1] > 1e-3, float(np.abs(t[0] - q0).sum())))
        if err > 1e-3:  # unreachable: stay rather than swing somewhere else
            return [q0], err

        def interp(a, b):
            n = max(2, math.ceil(float(np.abs(b - a).max()) / cfg.waypoint_rad))
            return [a + (b - a) * (i / n) for i in range(1, n + 1)]

        path = interp(q0, q)
        floor = min(float(start[2]), float(pos[2])) - 0.005
        if min(self._fk_z(qi) for qi in path) >= floor:
            return path, err
        # up, across high, down (the straight parts planned on the twin like any line)
        high = max(float(start[2]), float(pos[2])) + 0.15
        up_q, e1 = self.ik([start[0], start[1], high], down_quaternion(self._yaw), q0)
        over_q, e2 = self.ik([pos[0], pos[1], high], goal, q)
        if max(e1, e2) > 1e-3:
            return path, err  # no better way found: take the direct one
        return interp(q0, up_q) + interp(up_q, over_q) + interp(over_q, q), err

    def _fk_z(self, q) -> float:
        for j in self.JOINTS:
            p.resetJointState(self.twin, j, float(q[j]), physicsClientId=self.twin_client)
        st = p.getLinkState(
            self.twin, self.TCP, computeForwardKinematics=True, physicsClientId=self.twin_client
        )
        return float(st[4][2])

    def _execute(self, plan: list[np.ndarray], tol: float | None) -> None:
        cfg = self.cfg
        dt = p.getPhysicsEngineParameters(physicsClientId=self.client)["fixedTimeStep"]
        per_step = 0.8 * cfg.max_joint_velocity * dt  # what the slowest joint covers in a step
        prev = self.joints()
        for i, qi in enumerate(plan):
            self._command(qi)
            if i < len(plan) - 1:
                # give each waypoint the time its largest joint change needs, so the joints
                # arrive together and the tool follows the planned path instead of sagging
                need = math.ceil(float(np.abs(qi - prev).max()) / per_step)
                self._step(max(cfg.steps_per_waypoint, need))
            prev = qi
        q = plan[-1]
        tol = cfg.settle_tol if tol is None else tol
        for _ in range(cfg.max_final_steps // 2):
            self._step(2)
            if np.abs(self.joints() - q).max() < tol:
                break

    # ------------------------------------------------------------------ suction
    def grasp(self, body: int) -> None:
        """Hold ``body`` by a fixed constraint at its current pose relative to the TCP."""
        c = self.client
        ls = p.getLinkState(self.robot, self.TCP, computeForwardKinematics=True, physicsClientId=c)
        ppos, porn = ls[0], ls[1]  # the link's inertial (COM) frame: constraints use it
        cpos, corn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        ipos, iorn = p.invertTransform(ppos, porn)
        rpos, rorn = p.multiplyTransforms(ipos, iorn, cpos, corn)
        self.constraint = p.createConstraint(
            self.robot,
            self.TCP,
            body,
            -1,
            p.JOINT_FIXED,
            [0, 0, 0],
            parentFramePosition=rpos,
            childFramePosition=[0, 0, 0],
            parentFrameOrientation=rorn,
            childFrameOrientation=[0, 0, 0, 1],
            physicsClientId=c,
        )
        p.changeConstraint(self.constraint, maxForce=200, physicsClientId=c)
        self.held = body

    def release(self) -> None:
        if self.constraint is not None:
            p.removeConstraint(self.constraint, physicsClientId=self.client)
        self.constraint = None
        self.held = None

    # ------------------------------------------------------------------ camera
    def camera_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eye position, viewing direction and image-up direction of the hand-eye camera."""
        pos, orn = self.tcp_pose()
        R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        eye = pos + R @ np.asarray(self.cfg.camera_offset)
        return eye, R[:, 2], -R[:, 1]

    def tcp_for_camera(self, eye, yaw: float) -> np.ndarray:
        """The TCP position that puts the camera's eye at ``eye`` with the tool at ``yaw``."""
        R = np.array(p.getMatrixFromQuaternion(down_quaternion(yaw))).reshape(3, 3)
        return np.asarray(eye, dtype=float) - R @ np.asarray(self.cfg.camera_offset)

    def camera_image(self, size: int, fov_deg: float | None = None) -> np.ndarray:
        """A top-down RGB image ``(size, size, 3)`` uint8 from the hand-eye camera."""
        eye, fwd, up = self.camera_pose()
        view = p.computeViewMatrix(
            eye.tolist(), (eye + fwd).tolist(), up.tolist(), physicsClientId=self.client
        )
        proj = p.computeProjectionMatrixFOV(
            fov_deg or self.cfg.fov_deg, 1.0, 0.02, 3.0, physicsClientId=self.client
        )
        return render(self.client, size, size, view, proj, flat=True)

    def close(self) -> None:
        try:
            p.disconnect(physicsClientId=self.twin_client)
        except p.error:
            pass


def render(client: int, width: int, height: int, view, proj, flat: bool = False) -> np.ndarray:
    """Render with the tiny renderer, without shadows (a shadow would read as ore).

    ``flat`` is the hand-eye camera's light: a diffuse ring light round the lens, so every
    face of a part shows nearly its own colour (walls look like their rim, an ore's sides like
    its top); otherwise a light from above and to the side shades the parts for people.
    """
    light = ([0.0, 0.0, 1.0], 0.85, 0.15) if flat else ([0.4, 0.3, 1.0], 0.6, 0.4)
    img = p.getCameraImage(
        width,
        height,
        view,
        proj,
        renderer=p.ER_TINY_RENDERER,
        shadow=0,
        lightDirection=light[0],
        lightAmbientCoeff=light[1],
        lightDiffuseCoeff=light[2],
        lightSpecularCoeff=0.0,
        flags=p.ER_NO_SEGMENTATION_MASK,
        physicsClientId=client,
    )
    rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))
    return np.ascontiguousarray(rgba[:, :, :3])
