"""``orepack sim``: run seeded episodes of the simulated cell, print the numbers, record frames.

``--json`` prints one object with the contract keys ``steps, pd, irregular_ores,
perceived_bin_accuracy, placement_error_cells_max, step_s_median, phase_s {perceive, decide,
move}, failures`` (and more; see :func:`orepack.sim.session.summarize`). ``--record DIR``
writes ``DIR/frames/third_*.png`` (a third-person view every few physics steps),
``DIR/frames/camera_*.png`` (the hand-eye images of each step) and ``DIR/episode.gif``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import OrepackError
from . import _quiet  # noqa: F401  (before .session: pybullet without its banner)
from .session import SimConfig, SimSession, SimStep, summarize

__all__ = ["cli_sim", "run_episodes", "expected_steps", "Recorder"]


class Recorder:
    """Writes the frames of a run as PNGs and assembles an animated GIF at the end.

    Args:
        out: the folder (created).
        gif_frames: at most this many frames go into the GIF (evenly subsampled).
        gif_width: GIF frame width in pixels (frames are scaled down to it).
    """

    def __init__(self, out: str | Path, gif_frames: int = 360, gif_width: int = 560):
        self.out = Path(out)
        self.frames_dir = self.out / "frames"
        try:
            self.frames_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OrepackError(
                f"cannot create the record folder {self.out}: {e.strerror or e}"
            ) from None
        self.gif_frames, self.gif_width = gif_frames, gif_width
        self.third: list[Path] = []
        self.camera: list[Path] = []
        self.caption = ""
        self.step_ends: list[int] = []
        self._last_camera: np.ndarray | None = None

    def third_person(self, frame: np.ndarray) -> None:
        import imageio.v2 as imageio

        path = self.frames_dir / f"third_{len(self.third):05d}.png"
        imageio.imwrite(path, self._compose(frame))
        self.third.append(path)

    def step(self, st: SimStep) -> None:
        import imageio.v2 as imageio

        for kind in ("ore", "bin"):
            path = self.frames_dir / f"camera_{st.index:04d}_{kind}.png"
            imageio.imwrite(path, st.images[kind])
            self.camera.append(path)
        self._last_camera = st.images["bin"]
        self.step_ends.append(len(self.third))  # third-person frames [prev end, this) = step
        self.caption = (
            f"step {st.index + 1}  ore {st.ore_id}  PD {st.pd:.2f}  "
            f"bin acc {st.bin_accuracy:.0%}  err {st.placement_error_cells:.2f} cell"
        )

    def _compose(self, frame: np.ndarray) -> np.ndarray:
        """Third-person view with the last hand-eye bin image beside it and a caption."""
        import cv2

        h = frame.shape[0]
        cam = self._last_camera
        side = (
            np.full((h, h, 3), 40, np.uint8)
            if cam is None
            else cv2.resize(cam, (h, h), interpolation=cv2.INTER_AREA)
        )
        out = np.ascontiguousarray(np.hstack([frame, side]))
        cv2.putText(
            out,
            "hand-eye camera",
            (frame.shape[1] + 8, 18),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        if self.caption:
            cv2.putText(
                out,
                self.caption,
                (8, h - 10),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                (20, 20, 20),
                1,
                cv2.LINE_AA,
            )
        return out

    def finish(self) -> Path | None:
        """Write ``episode.gif`` from (a subsample of) the third-person frames."""
        import cv2
        import imageio.v2 as imageio

        if not self.third:
            return None
        idx = np.unique(
            np.linspace(0, len(self.third) - 1, min(self.gif_frames, len(self.third)))
            .round()
            .astype(int)
        )
        frames = []
        for i in idx:
            f = imageio.imread(self.third[i])
            s = self.gif_width / f.shape[1]
            frames.append(
                cv2.resize(
                    f, (self.gif_width, int(round(f.shape[0] * s))), interpolation=cv2.INTER_AREA
                )
            )
        frames += [frames[-1]] * 12  # hold the last frame
        (self.frames_dir / "steps.json").write_text(json.dumps({"step_ends": self.step_ends}))
        gif = self.out / "episode.gif"
        imageio.mimsave(gif, frames, duration=0.08, loop=0)
        return gif


def _policy_mode(policy: str, library: str, bin: tuple[int, int] | None) -> str:
    """OP-1s unless the named policy plays only OP-2s (the embedded PPO model, say)."""
    from ..policies import make_policy

    try:
        make_policy(policy, library=library, mode="op1s", bin=bin)
        return "op1s"
    except OrepackError:
        make_policy(policy, library=library, mode="op2s", bin=bin)  # raises the real problem
        return "op2s"
    except ImportError as e:
        raise OrepackError(f"policy {policy!r} is not available here ({e})") from None


def run_episodes(
    library: str = "library1",
    instance: str | None = "S-5-1",
    policy: str = "bottom-left",
    episodes: int = 1,
    seed: int = 0,
    *,
    bin: tuple[int, int] | str | None = None,
    mode: str | None = None,
    max_steps: int | None = None,
    record: str | Path | None = None,
    gui: bool = False,
    config: SimConfig | None = None,
    on_step: Callable[[SimStep], None] | None = None,
    on_episode: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` seeded episodes (seeds ``seed, seed+1, ...``) and summarize them.

    Args:
        library, instance, policy, bin, max_steps: what to pack and who decides.
        episodes, seed: how many episodes and the first seed.
        mode: ``"op1s"``/``"op2s"``; None picks what the policy plays (OP-1s first).
        record: a folder for PNG frames and ``episode.gif`` (third-person view every few
            physics steps plus the hand-eye images).
        gui: PyBullet's GUI instead of headless.
        config: the cell's settings.
        on_step: called with every :class:`SimStep`.
        on_episode: called at the start of each episode with its index and
            :func:`expected_steps`.

    Returns:
        :func:`~orepack.sim.session.summarize` of all steps, plus ``record`` (the GIF path).
    """
    cfg = config or SimConfig()
    if mode is None:
        from ..ores import load_library

        mode = _policy_mode(policy, load_library(library).name, None)
    rec = None
    if record is not None:
        rec = Recorder(record)
        if cfg.frame_every <= 0:
            cfg = dataclasses.replace(cfg, frame_every=20)
    session = SimSession(gui=gui, config=cfg)
    if rec is not None:
        session.frame_sink = rec.third_person
    all_steps: list[list[SimStep]] = []
    meta: dict[str, Any] = {}
    try:
        for e in range(episodes):
            session.reset(
                library, instance, policy, seed + e, bin=bin, mode=mode, max_steps=max_steps
            )
            meta = session.meta()
            if on_episode is not None:
                on_episode(e, expected_steps(session.env.engine))
            steps: list[SimStep] = []
            while not session.done:
                st = session.step()
                if rec is not None:
                    rec.step(st)
                if on_step is not None:
                    on_step(st)
                # the summary needs no pixels: do not keep an episode of images in memory
                steps.append(dataclasses.replace(st, images={}, frames=[]))
            all_steps.append(steps)
    finally:
        session.close()
    meta["seed"] = seed
    out = summarize(all_steps, meta)
    if rec is not None:
        gif = rec.finish()
        out["record"] = str(gif) if gif else str(rec.out)
    return out


def expected_steps(engine: Any) -> int:
    """About how many decisions an episode takes: as many ores of the pool's mean area as
    would fill the bin (ores arrive uniformly from the pool), at most the step cap. A
    progress estimate: a policy that packs loosely ends earlier, misfits add a few."""
    mean_area = sum(o.area for o in engine.pool) / len(engine.pool)
    return max(1, min(int(engine.max_steps), round(engine.L * engine.W / mean_area)))


def _report(res: dict[str, Any]) -> str:
    ph = res["phase_s"]
    lines = [
        f"sim: {res['library']} {res['instance'] or ''} bin {res['bin'][0]}x{res['bin'][1]} "
        f"({res['cell_mm']:g} mm cells), policy {res['policy']}, {res['episodes']} episode(s), "
        f"seed {res['seed']}",
        f"  steps {res['steps']}  PD {res['pd']:.3f}  irregular ores placed {res['irregular_ores']}"
        f"  failures {res['failures']}",
        f"  perceived bin accuracy: worst {res['perceived_bin_accuracy']:.1%}, "
        f"mean {res['perceived_bin_accuracy_mean']:.1%}",
        f"  placement error: max {res['placement_error_cells_max']:.3f} cell, "
        f"median {res['placement_error_cells_median']:.3f} cell",
        f"  step {res['step_s_median']:.2f} s median (perceive {ph['perceive']:.2f}, "
        f"decide {ph['decide']:.3f}, move {ph['move']:.2f})",
    ]
    if res.get("record"):
        lines.append(f"  recording: {res['record']}")
    return "\n".join(lines)


def cli_sim(args: argparse.Namespace) -> int:
    """``orepack sim``: see the module docstring."""
    expected = {"steps": 0}

    def episode(e: int, n: int) -> None:
        expected["steps"] = n
        print(f"episode {e + 1}/{args.episodes}: about {n} steps expected", file=sys.stderr)

    def notice(st: SimStep) -> None:
        # progress on stderr, with --json too: step i of the expected ~n (stdout keeps the
        # result alone)
        print(
            f"  step {st.index + 1}/~{expected['steps']}: {st.ore_id} -> k={st.rotation} "
            f"y={st.column} x={st.row}  acc {st.bin_accuracy:.0%}  err "
            f"{st.placement_error_cells:.2f}  {st.step_s:.2f} s"
            + (f"  FAILURE {st.failure}" if st.failure else ""),
            file=sys.stderr,
        )

    res = run_episodes(
        library=args.library,
        instance=args.instance or None,
        policy=args.policy,
        episodes=args.episodes,
        seed=args.seed,
        record=args.record,
        gui=args.gui,
        bin=getattr(args, "bin", None),
        max_steps=getattr(args, "max_steps", None),
        mode=getattr(args, "mode", None),
        on_step=notice,
        on_episode=episode,
    )
    print(json.dumps(res) if args.json else _report(res))
    return 0
