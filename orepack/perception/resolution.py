"""The resolution study (the paper's Fig. 3): one ore rasterized at several unit lengths.

A smooth rock outline of known area is photographed (synthetically) once beside the marker
and perceived at each unit length. For each unit the study records the matrix size and the
area error of the matrix, ``(cells * unit^2 - true area) / true area``, for the default
coverage threshold (0.5) and the conservative one (0.0), both from the photo and from the
exact outline (what a perfect camera would give).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ._types import CONSERVATIVE_THRESHOLD, DEFAULT_THRESHOLD
from .ore import perceive_ore
from .synth import rasterize_outline, rock_outline, synth_ore_photo

__all__ = ["resolution_study", "plot_resolution_study"]

UNITS_MM = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0, 80.0)


def _polygon_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2)


def resolution_study(
    units_mm: tuple[float, ...] = UNITS_MM,
    seed: int = 3,
    size_mm: tuple[float, float] = (200.0, 150.0),
    marker_mm: float = 50.0,
) -> dict[str, Any]:
    """Rasterize one rock at each unit length; returns the photo, outline and one row per unit.

    Returns:
        ``{"photo", "outline_mm", "true_area_mm2", "rows": [{"unit_mm", "shape",
        "cells", "area_error", "area_error_conservative", "exact_area_error",
        "exact_area_error_conservative", "matrix", "matrix_conservative"}, ...],
        "perception": <Perception at the first unit>}``.
    """
    outline = rock_outline(seed, size_mm)
    rng = np.random.default_rng(seed)
    photo, _ = synth_ore_photo(
        np.ones((1, 1), np.uint8),
        40.0,
        marker_mm,
        rng,
        outline_mm=outline,
        roll_deg=4.0,
        tilt_deg=1.0,
        fill=(0.8, 0.8),
    )
    area = _polygon_area(outline)
    rows = []
    first = None
    for u in units_mm:
        p = perceive_ore(photo, u, marker_mm, DEFAULT_THRESHOLD)
        pc = perceive_ore(photo, u, marker_mm, CONSERVATIVE_THRESHOLD)
        first = first or p
        ex, _ = rasterize_outline(outline / u, DEFAULT_THRESHOLD)
        exc, _ = rasterize_outline(outline / u, CONSERVATIVE_THRESHOLD)
        rows.append(
            {
                "unit_mm": float(u),
                "shape": list(p.matrix.shape),
                "cells": int(p.matrix.sum()),
                "area_error": float(p.matrix.sum() * u * u / area - 1),
                "area_error_conservative": float(pc.matrix.sum() * u * u / area - 1),
                "exact_area_error": float(ex.sum() * u * u / area - 1),
                "exact_area_error_conservative": float(exc.sum() * u * u / area - 1),
                "matrix": p.matrix,
                "matrix_conservative": pc.matrix,
                "offset": p.info["grid_offset_cells"],
                "offset_conservative": pc.info["grid_offset_cells"],
                "ms": p.ms,
            }
        )
    return {
        "photo": photo,
        "outline_mm": outline,
        "true_area_mm2": area,
        "rows": rows,
        "perception": first,
    }


def plot_resolution_study(
    study: dict[str, Any],
    path: str | Path,
    show_units: tuple[float, ...] = (10.0, 20.0, 40.0, 60.0),
) -> Path:
    """Draw the study as a PNG: the rock with its cells at a few unit lengths, then the area
    error and the matrix size against the unit length."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    rows = study["rows"]
    outline = study["outline_mm"]
    shown = [r for r in rows if r["unit_mm"] in show_units]
    fig = plt.figure(figsize=(12, 6.2), dpi=110)
    gs = fig.add_gridspec(2, max(len(shown), 2) + 1, height_ratios=[1, 1.05])
    ax0 = fig.add_subplot(gs[0, 0])
    ax0.imshow(cv2.cvtColor(study["photo"], cv2.COLOR_BGR2RGB))
    ax0.set_title("synthetic photo", fontsize=9)
    ax0.axis("off")
    for k, r in enumerate(shown):
        ax = fig.add_subplot(gs[0, k + 1])
        u = r["unit_mm"]
        # both matrices sit on the grid anchored at the ore's top-left extent (trimmed rows
        # and columns are put back with their offsets)
        (orr, oc), (crr, cc) = r["offset"], r["offset_conservative"]
        m, mc = r["matrix"], r["matrix_conservative"]
        full = {(i + orr, j + oc) for i, j in zip(*np.nonzero(m), strict=True)}
        for i, j in sorted(full):
            ax.add_patch(
                Rectangle((j * u, i * u), u, u, facecolor="#f4a259", edgecolor="#8c4a12", lw=0.6)
            )
        for i, j in zip(*np.nonzero(mc), strict=True):
            if (i + crr, j + cc) not in full:
                ax.add_patch(
                    Rectangle(
                        ((j + cc) * u, (i + crr) * u),
                        u,
                        u,
                        facecolor="none",
                        edgecolor="#3b6ea5",
                        lw=0.8,
                        ls="--",
                    )
                )
        ax.add_patch(
            Polygon(outline - outline.min(axis=0), closed=True, fill=False, ec="k", lw=1.2)
        )
        ext = outline.max(axis=0) - outline.min(axis=0)
        ax.set_xlim(-u * 0.2, max(ext[0], (mc.shape[1] + cc) * u) + u * 0.2)
        ax.set_ylim(max(ext[1], (mc.shape[0] + crr) * u) + u * 0.2, -u * 0.2)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(
            f"{u:g} mm: {m.shape[0]}x{m.shape[1]}, err {100 * r['area_error']:+.1f}%", fontsize=9
        )
    units = np.array([r["unit_mm"] for r in rows])
    axe = fig.add_subplot(gs[1, : (len(shown) + 1) // 2 + 1])
    axe.axhline(0, color="k", lw=0.6)
    for key, style, colour, label in (
        ("area_error", "o-", "#d9822b", "photo, threshold 0.5"),
        ("exact_area_error", ":", "#d9822b", "exact outline, 0.5"),
        ("area_error_conservative", "s-", "#3b6ea5", "photo, conservative 0.0"),
        ("exact_area_error_conservative", ":", "#3b6ea5", "exact outline, 0.0"),
    ):
        axe.plot(units, [100 * r[key] for r in rows], style, color=colour, label=label)
    axe.set_xlabel("unit standard length (mm per cell)")
    axe.set_ylabel("area error of the matrix (%)")
    axe.legend(fontsize=8)
    axe.grid(alpha=0.3)
    axs = fig.add_subplot(gs[1, (len(shown) + 1) // 2 + 1 :])
    axs.plot(units, [r["shape"][0] * r["shape"][1] for r in rows], "o-", color="#555")
    axs.set_yscale("log")
    axs.set_xlabel("unit standard length (mm per cell)")
    axs.set_ylabel("matrix size h x w (cells, log)")
    for r in rows:
        axs.annotate(
            f"{r['shape'][0]}x{r['shape'][1]}",
            (r["unit_mm"], r["shape"][0] * r["shape"][1]),
            fontsize=7,
            textcoords="offset points",
            xytext=(3, 3),
        )
    axs.grid(alpha=0.3)
    fig.suptitle(
        f"Resolution study: a {outline.max(axis=0)[0]:.0f}x{outline.max(axis=0)[1]:.0f} "
        f"mm rock ({study['true_area_mm2'] / 100:.0f} cm²) at several unit lengths",
        fontsize=11,
    )
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
