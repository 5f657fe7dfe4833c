"""Perception quality and speed on seeded synthetic photos (the numbers of docs/perception.md).

Ore photos (1280 x 720, one ore beside a 50 mm ArUco marker on a random floor, with light
gradients, vignetting, colour casts, blur, noise, JPEG, camera roll up to 10 degrees, tilt up
to 3 degrees and scale changes), three sets:

* ``cells``: ores from ``random_ore`` (up to 6 x 6 cells of 40 mm) with slightly rounded
  corners and a rough edge; truth = the ore's matrix.
* ``rotated``: the same ores with smooth (rock-like) outlines, turned by up to 12 degrees
  against the marker, so many cells are partly covered; truth = the outline rasterized in
  the marker's frame with the same rule (coverage > 0.5).
* ``rocks``: natural rock outlines (80-250 mm) perceived at 20 mm per cell.

For each: mean IoU with the truth, share of exact matches, and for the conservative setting
(threshold 0) the share of the true ore area left outside the matrix.

Bin photos (1280 x 720): random bins of 5-20 x 5-20 cells filled by dropping random ores,
both floor polarities; share of cells correct and of bins exactly right; plus the large
bins of library2 (40 x 60, 80 x 60) at 1280 x 720 and 1920 x 1080.

Timing: median and 95th percentile per photo of ``perceive_ore`` / ``perceive_bin`` (the
``ms`` they report: decoding excluded, the array is in memory), OpenCV on one thread.

    .venv/bin/python benchmarks/bench_perception.py              # full (100 + 100 photos)
    .venv/bin/python benchmarks/bench_perception.py --quick      # 20 + 20
    .venv/bin/python benchmarks/bench_perception.py --figures docs/figures
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from orepack.ores import random_ore
from orepack.perception import (
    CONSERVATIVE_THRESHOLD,
    PerceptionError,
    perceive_bin,
    perceive_ore,
    plot_resolution_study,
    random_bin_matrix,
    resolution_study,
    synth_bin_photo,
    synth_ore_photo,
)
from orepack.perception.synth import rasterize_outline, rock_outline

UNIT, MARKER = 40.0, 50.0


def iou(a: np.ndarray, b: np.ndarray) -> float:
    h, w = max(a.shape[0], b.shape[0]), max(a.shape[1], b.shape[1])
    A = np.zeros((h, w), bool)
    B = np.zeros((h, w), bool)
    A[: a.shape[0], : a.shape[1]] = a > 0
    B[: b.shape[0], : b.shape[1]] = b > 0
    return float((A & B).sum() / max(1, (A | B).sum()))


def ore_set(name: str, n: int, seed0: int = 0):
    """Yield (photo, truth, outline in cells or None, unit) for one set."""
    for s in range(n):
        rng = np.random.default_rng(seed0 + s)
        info: dict = {}
        if name == "cells":
            m = random_ore(rng, (6, 6)).matrix
            img, truth = synth_ore_photo(m, UNIT, MARKER, rng, info=info)
            u = UNIT
        elif name == "rotated":
            m = random_ore(rng, (6, 6)).matrix
            rot = float(rng.uniform(-12, 12))
            img, truth = synth_ore_photo(
                m, UNIT, MARKER, rng, outline="smooth", ore_rotation_deg=rot, info=info
            )
            u = UNIT
        elif name == "rocks":
            u = 20.0
            size = rng.uniform(80, 250, 2)
            poly = rock_outline(rng, (float(size[0]), float(size[1])))
            img, truth = synth_ore_photo(
                np.ones((1, 1), np.uint8), u, MARKER, rng, outline_mm=poly, info=info
            )
        else:
            raise ValueError(name)
        yield img, truth, info["outline_mm"] / u, u


def bench_ores(n: int) -> list[dict]:
    rows = []
    for name in ("cells", "rotated", "rocks"):
        ious, exact, ms, errors, miss0, outside0 = [], 0, [], 0, [], []
        extra0: list[float] = []
        for img, truth, outline, u in ore_set(name, n):
            try:
                p = perceive_ore(img, u, MARKER)
            except PerceptionError:
                errors += 1
                ious.append(0.0)
                continue
            ms.append(p.ms)
            ious.append(iou(p.matrix, truth))
            exact += p.matrix.shape == truth.shape and bool((p.matrix == truth).all())
            # the conservative setting against the exact outline: the cells it touches
            # (t = 0) that the matrix leaves out, and the share of the ore's true area in
            # them
            truth0, cov0 = rasterize_outline(outline, CONSERVATIVE_THRESHOLD)
            p0 = perceive_ore(img, u, MARKER, threshold=CONSERVATIVE_THRESHOLD)
            h = max(truth0.shape[0], p0.matrix.shape[0])
            w = max(truth0.shape[1], p0.matrix.shape[1])
            T = np.zeros((h, w), bool)
            P = np.zeros((h, w), bool)
            C = np.zeros((h, w))
            T[: truth0.shape[0], : truth0.shape[1]] = truth0 > 0
            C[: cov0.shape[0], : cov0.shape[1]] = cov0
            P[: p0.matrix.shape[0], : p0.matrix.shape[1]] = p0.matrix > 0
            miss0.append(int((T & ~P).sum()))
            outside0.append(float(C[T & ~P].sum() / C.sum()))
            extra0.append(float(P.sum() * u * u / (C.sum() * u * u) - 1))
        rows.append(
            {
                "set": name,
                "photos": len(ious),
                "mean_iou": float(np.mean(ious)),
                "exact_share": exact / len(ious),
                "errors": errors,
                "ms_median": float(np.median(ms)),
                "ms_p95": float(np.percentile(ms, 95)),
                "conservative_cells_missed_mean": float(np.mean(miss0)),
                "conservative_area_outside_mean": float(np.mean(outside0)),
                "conservative_area_outside_max": float(np.max(outside0)),
                "conservative_area_excess_mean": float(np.mean(extra0)),
            }
        )
    return rows


def bench_bins(n: int) -> list[dict]:
    rows = []
    cases = [
        ("5-20 cells", (1280, 720), None, n),
        ("40x60", (1280, 720), (40, 60), max(5, n // 5)),
        ("80x60", (1280, 720), (80, 60), max(5, n // 5)),
        ("80x60", (1920, 1080), (80, 60), max(5, n // 5)),
    ]
    for name, size, shape, count in cases:
        correct = total = exact = errors = 0
        ms = []
        for s in range(count):
            rng = np.random.default_rng(1000 + s)
            L, W = shape or (int(rng.integers(5, 21)), int(rng.integers(5, 21)))
            M, labels = random_bin_matrix(
                rng, (L, W), ore_size=(4, 4) if shape is None else (10, 10)
            )
            img, truth = synth_bin_photo(M, rng, labels=labels, size=size)
            total += truth.size
            try:
                p = perceive_bin(img, (L, W))
            except PerceptionError:
                errors += 1
                continue
            ms.append(p.ms)
            correct += int((p.matrix == truth).sum())
            exact += bool((p.matrix == truth).all())
        rows.append(
            {
                "set": name,
                "image": f"{size[0]}x{size[1]}",
                "photos": count,
                "cells_correct": correct / total,
                "exact_share": exact / count,
                "errors": errors,
                "ms_median": float(np.median(ms)) if ms else None,
                "ms_p95": float(np.percentile(ms, 95)) if ms else None,
            }
        )
    return rows


def make_figures(out: Path) -> None:
    """The docs' figures: resolution study (Fig. 3), one ore photo and one bin photo with
    their debug images (JPEG, to keep the repository small)."""
    out.mkdir(parents=True, exist_ok=True)
    plot_resolution_study(resolution_study(), out / "resolution.png")
    m = random_ore(60, (6, 6)).matrix
    img, truth = synth_ore_photo(m, UNIT, MARKER, 60)
    p = perceive_ore(img, UNIT, MARKER)
    q = [cv2.IMWRITE_JPEG_QUALITY, 85]
    cv2.imwrite(str(out / "ore_photo.jpg"), img, q)
    cv2.imwrite(str(out / "ore_debug.jpg"), p.debug, q)
    M, labels = random_bin_matrix(8, (10, 12), fill=0.5)
    bimg, btruth = synth_bin_photo(M, 8, labels=labels)
    b = perceive_bin(bimg, (10, 12))
    cv2.imwrite(str(out / "bin_photo.jpg"), bimg, q)
    cv2.imwrite(str(out / "bin_debug.jpg"), b.debug, q)
    (out / "perception_examples.json").write_text(
        json.dumps(
            {
                "ore": {"truth": ["".join(map(str, r)) for r in truth], **p.to_json()},
                "bin": {"truth": ["".join(map(str, r)) for r in btruth], **b.to_json()},
            },
            indent=1,
        )
        + "\n"
    )
    print(f"figures written to {out}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="20 ore and 20 bin photos per set")
    ap.add_argument("-n", type=int, default=None, help="photos per set (default 100)")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (default 1)")
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument("--figures", default=None, help="write the docs figures to this folder")
    a = ap.parse_args(argv)
    cv2.setNumThreads(a.threads)
    if a.figures:
        make_figures(Path(a.figures))
        return 0
    n = a.n or (20 if a.quick else 100)
    t0 = time.perf_counter()
    ores = bench_ores(n)
    bins = bench_bins(n)
    print(f"\nOre photos (1280x720, OpenCV threads={a.threads})")
    print(
        f"{'set':<9}{'photos':>7}{'mean IoU':>10}{'exact':>8}{'errors':>8}"
        f"{'ms med':>9}{'ms p95':>9} | conservative: {'missed':>7}{'out mean':>10}"
        f"{'out max':>9}{'excess':>8}"
    )
    for r in ores:
        print(
            f"{r['set']:<9}{r['photos']:>7}{r['mean_iou']:>10.4f}{r['exact_share']:>8.0%}"
            f"{r['errors']:>8}{r['ms_median']:>9.1f}{r['ms_p95']:>9.1f} |"
            f"{r['conservative_cells_missed_mean']:>22.2f}"
            f"{100 * r['conservative_area_outside_mean']:>9.2f}%"
            f"{100 * r['conservative_area_outside_max']:>8.2f}%"
            f"{100 * r['conservative_area_excess_mean']:>7.0f}%"
        )
    print(
        "  missed: cells the exact outline touches that the conservative matrix leaves out"
        " (mean per photo);\n  out: share of the ore's true area in them; excess: matrix"
        " area over the true area."
    )
    print("\nBin photos")
    print(
        f"{'set':<12}{'image':>11}{'photos':>8}{'cells ok':>10}{'exact':>8}{'errors':>8}"
        f"{'ms med':>9}{'ms p95':>9}"
    )
    for r in bins:
        med = "-" if r["ms_median"] is None else f"{r['ms_median']:.1f}"
        p95 = "-" if r["ms_p95"] is None else f"{r['ms_p95']:.1f}"
        print(
            f"{r['set']:<12}{r['image']:>11}{r['photos']:>8}{r['cells_correct']:>10.2%}"
            f"{r['exact_share']:>8.0%}{r['errors']:>8}{med:>9}{p95:>9}"
        )
    print(f"\n({time.perf_counter() - t0:.0f} s in all)")
    if a.json:
        Path(a.json).write_text(json.dumps({"ores": ores, "bins": bins}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
