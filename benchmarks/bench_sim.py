"""Simulation benchmark: whole S-5-1 episodes of the PyBullet cell, headless.

    .venv/bin/python benchmarks/bench_sim.py                       # bottom-left, seed 0
    .venv/bin/python benchmarks/bench_sim.py --policy mwrl --episodes 2 --json out.json
    .venv/bin/python benchmarks/bench_sim.py --policy mwrl --figures docs/figures   # + figures

Prints the issue's numbers (failures, worst perceived-bin accuracy over every step, worst
placement error, median step time) and a Markdown table of the per-phase medians; numbers go
to docs/sim.md. Timings depend on the machine (and on what else runs on its 2 cores): the
benchmark never asserts on them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np
import torch

from orepack.sim import run_episodes

torch.set_num_threads(1)

PHASES = [
    ("view_ore", "move to the pad view"),
    ("perceive_ore", "render + perceive_ore"),
    ("decide", "NFM, mask, policy"),
    ("approach", "approach the ore"),
    ("descend", "descend onto it"),
    ("grasp", "suction on"),
    ("lift", "lift"),
    ("transfer", "carry and turn"),
    ("place", "descend into the bin"),
    ("release", "release, settle, retreat"),
    ("view_bin", "move to the bin view"),
    ("check", "placement check"),
    ("perceive_bin", "render + perceive_bin"),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--library", default="library1")
    ap.add_argument("--instance", default="S-5-1")
    ap.add_argument("--policy", default="bottom-left")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the summary here")
    ap.add_argument(
        "--figures", default=None, help="record the (first) episode and write sim_*.gif/png here"
    )
    a = ap.parse_args()

    t0 = time.perf_counter()
    rec = None
    if a.figures:
        rec = tempfile.mkdtemp(prefix="orepack-sim-rec-")
    res = run_episodes(a.library, a.instance, a.policy, a.episodes, a.seed, record=rec)
    if rec is not None:
        make_figures(rec, a.figures, res["cell_mm"], res["marker_mm"], tuple(res["bin"]))
        print("(recording on: the timings include rendering and writing the frames)")
    wall = time.perf_counter() - t0
    ph = res["phase_s"]
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"wall {wall:.0f} s for {res['episodes']} episode(s)"
    )
    print(
        f"{res['library']} {res['instance']} bin {res['bin'][0]}x{res['bin'][1]} "
        f"({res['cell_mm']:g} mm cells), policy {res['policy']}, seed {res['seed']}\n"
    )
    print("| quantity | value |\n|---|---|")
    rows = [
        ("steps (ores placed or tried)", res["steps"]),
        ("irregular ores placed", res["irregular_ores"]),
        ("PD (referee)", f"{res['pd']:.3f}"),
        ("failed placements", res["failures"]),
        ("perceived bin accuracy, worst step", f"{100 * res['perceived_bin_accuracy']:.2f} %"),
        ("perceived bin accuracy, mean", f"{100 * res['perceived_bin_accuracy_mean']:.2f} %"),
        ("placement error, worst (cells)", f"{res['placement_error_cells_max']:.3f}"),
        ("placement error, median (cells)", f"{res['placement_error_cells_median']:.3f}"),
        ("step time, median (s)", f"{res['step_s_median']:.2f}"),
        ("step time, p95 (s)", f"{res['step_s_p95']:.2f}"),
        (
            "perceive / decide / move, median (s)",
            f"{ph['perceive']:.2f} / {ph['decide']:.4f} / {ph['move']:.2f}",
        ),
        ("physics steps per step, median", f"{res['sim_steps_median']:.0f}"),
        ("bin images retaken (steps)", f"{res['bin_retakes']} ({res['bin_retake_steps']})"),
        ("floor corners vs calibration, worst (cells)", f"{res['bin_corner_error_cells_max']:.2f}"),
    ]
    for k, v in rows:
        print(f"| {k} | {v} |")
    print("\n| phase | what | median s |\n|---|---|---|")
    for key, what in PHASES:
        if key in res["phase_detail_s"]:
            print(f"| {key} | {what} | {res['phase_detail_s'][key]:.3f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


def make_figures(
    record: str | Path,
    out: str | Path,
    cell_mm: float = 22.5,
    marker_mm: float = 45.0,
    bin: tuple[int, int] = (20, 20),
    gif_steps: int = 8,
    width: int = 440,
    camera_step: int | None = None,
) -> None:
    """From a ``--record`` folder: ``sim_episode.gif`` (the first ``gif_steps`` steps at every
    other frame, then the full bin at the episode's end), ``sim_cell.png`` (the last frame)
    and ``sim_camera.png`` (a step's hand-eye images beside what perception drew on them)."""
    from orepack.perception import perceive_bin, perceive_ore

    record, out = Path(record), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    third = sorted((record / "frames").glob("third_*.png"))
    ends = json.loads((record / "frames" / "steps.json").read_text())["step_ends"]
    upto = ends[min(gif_steps, len(ends)) - 1]

    def small(path: Path) -> np.ndarray:
        f = imageio.imread(path)
        h = int(round(f.shape[0] * width / f.shape[1]))
        return cv2.resize(f, (width, h), interpolation=cv2.INTER_AREA)

    frames = [small(third[i]) for i in range(0, upto, 2)]
    frames += [small(third[-1])] * 25  # the end of the episode: the full bin
    imageio.mimsave(out / "sim_episode.gif", frames, duration=0.08, loop=0)
    imageio.imwrite(out / "sim_cell.png", imageio.imread(third[-1]))

    bins = sorted((record / "frames").glob("camera_*_bin.png"))
    k = camera_step if camera_step is not None else len(bins) * 2 // 3
    ore_img = imageio.imread(record / "frames" / f"camera_{k:04d}_ore.png")
    bin_img = imageio.imread(record / "frames" / f"camera_{k:04d}_bin.png")
    po = perceive_ore(ore_img[:, :, ::-1].copy(), unit_mm=cell_mm, marker_mm=marker_mm)
    pb = perceive_bin(bin_img[:, :, ::-1].copy(), bin=bin)
    side = 400

    def sq(img: np.ndarray) -> np.ndarray:
        return cv2.resize(img, (side, side), interpolation=cv2.INTER_AREA)

    top = np.hstack([sq(ore_img), sq(po.debug[:, :, ::-1])])
    bot = np.hstack([sq(bin_img), sq(pb.debug[:, :, ::-1])])
    imageio.imwrite(out / "sim_camera.png", np.vstack([top, bot]))


if __name__ == "__main__":
    main()
