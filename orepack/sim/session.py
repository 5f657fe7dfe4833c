"""``SimSession``: the perceive -> decide -> pick-and-place loop of the simulated packing cell.

One step (one ore):

1. **Perceive.** The hand-eye camera looks down at the pad (and, in OP-2s, at the second pad
   with the next ore); :func:`orepack.perception.perceive_ore` turns the image into the ore
   matrix ``m`` and tells where the ore lies relative to the marker. The bin matrix ``M`` comes
   from the bin image taken at the end of the previous step (:func:`perceive_bin`). The
   simulator never reads a matrix from the environment.
2. **Decide.** The observation is built from ``M`` and ``m`` by the contract's
   :func:`orepack.types.make_observation` (the environment's no-fit matrices and action mask)
   and handed to the policy; its :class:`~orepack.policies.Decision` carries the move as a
   :class:`~orepack.types.Placement` decoded on the perceived bin.
3. **Move.** The placement's rotation ``k``, column ``y`` and landing row ``x`` give the ore's
   target pose; the
   arm approaches the ore, descends, grasps it (suction: a fixed constraint), lifts, carries
   and turns it, descends into the bin, releases it, and goes to the bin view pose while the
   physics settles; then the bin is perceived again.
4. **Check.** A placement whose ore ends more than half a cell from its target, overlaps
   another ore or does not lie flat is a failure. An :class:`~orepack.env.OrePackEnv` with the
   same library, instance and seed runs alongside as the referee: it draws the ore sequence
   and holds the true bin, which the perceived bin is compared with after every step.

The environment's rotation index refers to the library's matrix; the simulator's refers to the
matrix it perceived (the ore lies on the pad in any quarter turn). The referee is told the
rotation that gives the same rotated matrix, so both place the same shape at the same cells.

The parts live in files of their own: :mod:`.camera` (views, perception, retakes),
:mod:`.motion` (pick and place), :mod:`.checks` (the placement check), :mod:`.summary`
(``SimStep`` and ``summarize``), :mod:`.config` (``SimConfig``, ``SimError``).

Why this file is long: :class:`SimSession` is the one loop above, its four steps in order with
the referee beside them; the parts that stand alone already live in the files named above.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..env import OrePackEnv
from ..errors import OrepackError
from ..ores import Library
from ..policies.base import Decision, Policy
from ..types import Observation, Placement, StepInfo, make_info, make_observation, placement_of
from .arm import Arm
from .camera import HandEye, load_perception, third_person_image
from .checks import check_placement, freeze
from .config import SimConfig, SimError
from .motion import pick_and_place
from .scene import OreBody, Pad, Scene
from .summary import SimStep, summarize

# SimConfig, SimStep, SimError and summarize live in config.py and summary.py; they stay
# importable from here for callers that import them from the session (orepack/sim/cli.py).
__all__ = ["SimConfig", "SimSession", "SimStep", "SimError", "summarize"]


def _rot_equal(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b))


class SimSession:
    """A simulated packing cell: Panda, hand-eye camera, bin, pads, a policy and a referee.

    Typical use::

        s = SimSession()
        s.reset("library1", "S-5-1", "bottom-left", seed=0)
        while not s.done:
            st = s.step()
        print(s.summary())
        s.close()

    Args:
        gui: open PyBullet's GUI (local use; headless otherwise).
        config: the cell's settings.
    """

    def __init__(self, gui: bool = False, config: SimConfig | None = None):
        self.cfg = config or SimConfig()
        self.gui = gui
        self.scene: Scene | None = None
        self.arm: Arm | None = None
        self.env: OrePackEnv | None = None
        self.policy: Policy | None = None
        self.steps: list[SimStep] = []
        self.done = True
        self.frame_sink: Callable[[np.ndarray], None] | None = None
        self._frames: list[np.ndarray] = []
        self._scene_key: tuple | None = None
        self._bin_M: np.ndarray | None = None
        self._bin_image: np.ndarray | None = None
        self.camera: HandEye | None = None
        self._perceive: dict[str, Callable] = {}
        self._rng = np.random.default_rng(0)
        self.library: Library | None = None
        self.instance: str | None = None
        self.seed = 0
        self.mode = "op1s"
        self.policy_name = ""

    # ------------------------------------------------------------------ setup
    def reset(
        self,
        library: str | Library = "library1",
        instance: str | None = "S-5-1",
        policy: str | Policy = "bottom-left",
        seed: int = 0,
        *,
        bin: tuple[int, int] | str | None = None,
        mode: str = "op1s",
        max_steps: int | None = None,
    ) -> None:
        """Start an episode: build (or reuse) the scene, reset the referee and the policy, and
        take the first bin image.

        Args:
            library: sample library name, file, or :class:`~orepack.ores.Library`.
            instance: instance id (its pool and bin), or None for the whole library.
            policy: a policy name or checkpoint path (``make_policy``), or a :class:`Policy`.
            seed: seeds the ore sequence, the policy and the pad turns.
            bin: override the bin size (``(L, W)`` or ``"LxW"``).
            mode: ``"op1s"`` or ``"op2s"`` (a second pad shows the next ore).
            max_steps: cap on decisions (default: the environment's).

        Raises:
            OrepackError: bad library, instance, bin, policy or mode.
        """
        if not self._perceive:
            self._perceive = load_perception()
        env = OrePackEnv(library, instance, bin=bin, mode=mode, max_steps=max_steps)
        self.env = env
        self.library = env.engine.library
        self.instance = env.engine.instance
        self.mode = mode
        self.seed = int(seed)
        L, W = env.bin_size
        if isinstance(policy, str):
            self.policy = _make_policy(policy, self.library, self.instance, mode, (L, W))
            self.policy_name = policy
        else:
            self.policy = policy
            self.policy_name = getattr(policy, "name", type(policy).__name__)
        if mode not in getattr(self.policy, "modes", ("op1s", "op2s")):
            raise OrepackError(f"policy {self.policy_name!r} cannot play {mode}")
        self.policy.reset(seed)
        self._obs, self._info = env.reset(seed=seed)
        self._rng = np.random.default_rng(seed)

        max_cells = max(max(o.shape) for o in env.pool)
        pads = 2 if mode == "op2s" else 1
        key = (L, W, float(self.library.unit_length_mm), max_cells, pads)
        if self.scene is None or key != self._scene_key:
            self._close_scene()
            self.scene = Scene(
                L,
                W,
                self.library.unit_length_mm,
                max_cells,
                pads=pads,
                gui=self.gui,
                config=self.cfg.scene,
            )
            self.arm = Arm(self.scene.client, self.scene.robot, self.cfg.arm)
            self.arm.on_steps = self._on_physics_steps
            self.camera = HandEye(self.scene, self.arm, self.cfg, self._perceive)
            self._scene_key = key
        else:
            self.arm.release()
            self.scene.clear_ores()
            self.arm.home()
        self.steps = []
        self._frames = []
        self.done = bool(self._info["ore"] is None)
        # First look at the (empty) bin: the first decision uses it.
        self.camera.move_to_bin_view()
        self._bin_M, self._bin_image = self.camera.calibrate()

    # ------------------------------------------------------------------ pads
    def _ensure_pads(self) -> tuple[Pad, Pad | None]:
        """Put the current (and in OP-2s the next) ore on the pads; return their pads."""
        sc, info = self.scene, self._info
        cur, nxt = info["ore"], info.get("next_ore") if self.mode == "op2s" else None
        pads = sc.pads
        cur_pad = next((pad for pad in pads if pad.ore is not None and pad.ore.ore_id == cur), None)
        for pad in pads:  # ores the referee set aside (misfits) leave the pads
            if (
                pad.ore is not None
                and pad is not cur_pad
                and (self.mode == "op1s" or pad.ore.ore_id != nxt)
            ):
                sc.remove_ore(pad.ore)
        if cur_pad is None:
            cur_pad = next(pad for pad in pads if pad.ore is None)
            self._spawn(cur, cur_pad)
        nxt_pad = None
        if nxt is not None:
            nxt_pad = next(pad for pad in pads if pad is not cur_pad)
            if nxt_pad.ore is None:
                self._spawn(nxt, nxt_pad)
        return cur_pad, nxt_pad

    def _spawn(self, ore_id: str, pad: Pad) -> OreBody:
        m = self.library[ore_id].matrix
        q = int(self._rng.integers(4)) if self.cfg.random_pad_turns else 0
        ob = self.scene.spawn_ore(ore_id, m, pad, quarter=q)
        self.scene.settle(2)
        return ob

    # ------------------------------------------------------------------ the step
    def step(self) -> SimStep:
        """Perceive, decide, pick and place one ore, settle, perceive the bin, check.

        Raises:
            SimError: the episode is over, or an image could not be perceived.
        """
        if self.env is None or self.done:
            raise SimError("the episode is over: call reset() first")
        arm, env, cam = self.arm, self.env, self.camera
        timing: dict[str, float] = {}
        steps0 = arm.sim_steps
        self._frames = []
        clock = [time.perf_counter()]

        def lap(name: str) -> None:
            now = time.perf_counter()
            timing[name] = timing.get(name, 0.0) + now - clock[0]
            clock[0] = now

        cur_pad, nxt_pad = self._ensure_pads()
        ore_body = cur_pad.ore
        # 1. perceive the ore(s)
        cam.move_to_pad_view(cur_pad)
        lap("view_ore")
        m, m_center, ore_img = cam.perceive_pad(cur_pad)
        lap("perceive_ore")
        m_next = next_img = None
        if nxt_pad is not None:
            cam.move_to_pad_view(nxt_pad)
            lap("view_ore")
            m_next, _, next_img = cam.perceive_pad(nxt_pad)
            lap("perceive_ore")
        M = self._bin_M

        # 2. decide, on the perceived matrices, through the observation contract
        obs, info = self._observation(M, m, m_next)
        decision = self.policy.decide(obs, info)
        pl = self._placement(decision, obs, info)
        k, y, x = (pl.rotation, pl.column, pl.row) if pl is not None else (-1, -1, -1)
        lap("decide")

        target: dict[str, Any] = {"cells": [x, y, k]}
        achieved: dict[str, Any] = {}
        failure: str | None = None
        err_cells = 0.0
        stop = False
        if x < 0:
            # The policy chose a move with no landing row in the perceived bin; with an empty mask the
            # camera sees no room for this ore although the referee offered it (it offers
            # only ores that fit): the cell stops rather than loop on it.
            failure = "no-landing" if obs["action_mask"].any() else "no-room-seen"
            stop = failure == "no-room-seen"
        else:
            target = pick_and_place(
                self.scene, arm, self.cfg, ore_body, cur_pad, m, m_center, pl, lap
            )

        # 3. look at the bin (the physics settles on the way), check, perceive
        cam.move_to_bin_view()
        lap("view_bin")
        if x >= 0:
            err_cells, failure, achieved = check_placement(self.scene, ore_body, target, self.cfg)
            freeze(self.scene, ore_body)
            lap("check")
        M_after, bin_img, retakes, corner_err = cam.perceive_bin()
        lap("perceive_bin")

        # 4. the referee places the same shape at the same column (an action out of range
        # goes to it as it is: it rejects it)
        W = M.shape[1]
        a_env = self._env_rotation(m, k) * W + y if pl is not None else int(decision.action)
        _, _, term, trunc, self._info = env.step(a_env)
        true_bin = env.bin
        acc = float((M_after == true_bin).mean())
        self._bin_M, self._bin_image = M_after, bin_img
        self.done = bool(term or trunc or stop)
        st = SimStep(
            index=len(self.steps),
            ore_id=ore_body.ore_id,
            images={"ore": ore_img, "bin": bin_img}
            | ({"next_ore": next_img} if next_img is not None else {}),
            perceived_ore=m,
            perceived_next=m_next,
            perceived_bin_before=M,
            perceived_bin=M_after,
            true_bin=true_bin,
            bin_accuracy=acc,
            decision=decision,
            rotation=k,
            column=y,
            row=x,
            target=target,
            achieved=achieved,
            placement_error_cells=float(err_cells),
            failure=failure,
            env_valid=bool(self._info.get("valid", False)),
            pd=float(self._info["pd"]),
            done=self.done,
            timing=timing,
            sim_steps=arm.sim_steps - steps0,
            frames=self._frames,
            bin_retakes=retakes,
            bin_corner_error_cells=corner_err,
            ore_kind=self.library[ore_body.ore_id].kind,
        )
        self._frames = []
        self.steps.append(st)
        return st

    def _observation(
        self, M: np.ndarray, m: np.ndarray, m_next: np.ndarray | None
    ) -> tuple[Observation, StepInfo]:
        """The env's observation and info, built from the perceived matrices only (the ore
        ids and counters come from the referee, the density from the perceived bin)."""
        obs = make_observation(M, m, m_next, self.mode)
        ri = self._info
        info = make_info(
            obs["action_mask"],
            (ri["ore"], m),
            (ri.get("next_ore"), m_next) if m_next is not None else None,
            float(M.mean()),
            ri["placed"],
            ri["misfits"],
            ri["dangerous"],
            ri["steps"],
            self.mode,
        )
        return obs, info

    def _placement(self, decision: Decision, obs: Observation, info: StepInfo) -> Placement | None:
        """The move of ``decision`` on the perceived bin: the placement it carries, or for a
        policy that leaves it out the contract's decoding of its action (None: out of range).

        Raises:
            SimError: the decision's placement is not the move of its action.
        """
        pl = decision.placement
        if pl is None:
            return placement_of(obs, info, decision.action)
        if pl.action != int(decision.action):
            raise SimError(
                f"policy {self.policy_name!r} returned action {int(decision.action)} with the "
                f"placement of action {pl.action}"
            )
        return pl

    def _env_rotation(self, m: np.ndarray, k: int) -> int:
        """The referee's rotation index that gives the same rotated matrix as ``rot90(m, k)``."""
        m0 = np.asarray(self._info["ore_matrix"])
        want = np.rot90(m, k)
        for j in range(4):
            if _rot_equal(np.rot90(m0, j), want):
                return j
        return k  # perception got the shape wrong; the referee will judge the result

    # ------------------------------------------------------------------ recording
    def _on_physics_steps(self, total: int) -> None:
        fe = self.cfg.frame_every
        if fe > 0 and total % fe == 0:
            frame = self.third_person_image(*self.cfg.frame_size)
            self._frames.append(frame)
            if self.frame_sink is not None:
                self.frame_sink(frame)

    def third_person_image(self, width: int = 640, height: int = 480) -> np.ndarray:
        """An RGB view of the whole cell from beyond the bin's far corner (recordings, lab):
        the bin in front, the arm reaching over it, the pads behind."""
        return third_person_image(self.scene, width, height)

    # ------------------------------------------------------------------ summaries
    def summary(self) -> dict[str, Any]:
        """The contract numbers (see :func:`summarize`) of this episode's steps so far."""
        return summarize([self.steps], self.meta())

    def meta(self) -> dict[str, Any]:
        """What was simulated: library, instance, policy, seed, mode, scale."""
        sc = self.scene
        return {
            "library": self.library.name if self.library else None,
            "instance": self.instance,
            "policy": self.policy_name,
            "seed": self.seed,
            "mode": self.mode,
            "bin": list(self.env.bin_size) if self.env else None,
            "cell_mm": round(sc.cell * 1000, 3) if sc else None,
            "marker_mm": round(sc.marker_side * 1000, 3) if sc else None,
            "library_unit_mm": self.library.unit_length_mm if self.library else None,
        }

    # ------------------------------------------------------------------ mirroring
    def link_poses(self, geometry: bool = True) -> list[dict[str, Any]]:
        """Every visual part of the cell with its pose, for another viewer to mirror.

        Each entry: ``name`` (stable), ``kind`` (``"mesh"`` with ``vertices`` (n, 3) and
        ``faces`` (m, 3) in the part's frame; ``"box"`` with ``dimensions`` (full extents);
        ``"marker"``: a square of ``dimensions[0]`` with the ArUco marker ``aruco``), ``rgba``,
        ``position`` (world, m) and ``quaternion_wxyz``. With ``geometry=False`` the vertices
        and faces are left out (send them once, then only poses).
        """
        from ._mirror import link_poses

        return link_poses(self, geometry)

    def close(self) -> None:
        """Disconnect the physics (the session can be reset again afterwards)."""
        self._close_scene()
        self.env = None
        self.done = True

    def _close_scene(self) -> None:
        if self.arm is not None:
            self.arm.close()
        if self.scene is not None:
            self.scene.close()
        self.arm = self.scene = self.camera = None
        self._scene_key = None

    def __enter__(self) -> SimSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _make_policy(
    name: str, library: Library, instance: str | None, mode: str, bin: tuple[int, int]
) -> Policy:
    """The policy for the library and instance played (its pool feeds the agent's chance
    terms and search futures)."""
    from ..policies import make_policy

    try:
        return make_policy(name, library=library, mode=mode, bin=bin, instance=instance)
    except ImportError as e:
        raise OrepackError(
            f"policy {name!r} is not available here ({e}); try bottom-left or greedy-contact"
        ) from None
