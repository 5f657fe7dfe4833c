"""The result type of perception and its error class."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import OrepackError

__all__ = [
    "Perception",
    "PerceptionError",
    "DEFAULT_THRESHOLD",
    "CONSERVATIVE_THRESHOLD",
    "draw_label",
    "check_threshold",
]

#: Default coverage threshold for ore cells: a cell is occupied when the ore covers more than
#: half of it. This is the unbiased rule: along a straight edge the cells gained and lost
#: balance, so the matrix area matches the ore's area best (see docs/perception.md).
DEFAULT_THRESHOLD = 0.5

#: Conservative setting: any covered part makes a cell occupied, so no part of the ore is ever
#: outside its matrix (the matrix over-estimates the ore; a packing made from it never overlaps).
CONSERVATIVE_THRESHOLD = 0.0


def draw_label(img: np.ndarray, text: str) -> None:
    """Write ``text`` in the top-left corner of a debug image, on a dark band."""
    import cv2

    fs = max(0.5, min(img.shape[:2]) / 1100)
    th = max(1, int(round(fs * 1.5)))
    (tw, tht), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, fs, th)
    pad = int(6 * fs)
    cv2.rectangle(img, (0, 0), (tw + 2 * pad, tht + base + 2 * pad), (20, 20, 20), -1)
    cv2.putText(
        img, text, (pad, pad + tht), cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), th, cv2.LINE_AA
    )


class PerceptionError(OrepackError):
    """A photo cannot be turned into a matrix (bad file, no marker, no ore, ...)."""


@dataclass(eq=False)
class Perception:
    """What perception found in one photo.

    ``debug`` is drawn on first access (it is not part of the timed work).
    """

    matrix: np.ndarray  # (h, w) uint8 0/1; an ore: its tight box; a bin: (L, W)
    ms: float  # wall time of the perception itself, milliseconds
    kind: str = "ore"  # "ore" or "bin"
    coverage: np.ndarray | None = None  # same shape as matrix: covered share of each cell
    info: dict[str, Any] = field(default_factory=dict)  # scale, corners, thresholds, ...
    _make_debug: Callable[[], np.ndarray] | None = field(default=None, repr=False)
    _debug: np.ndarray | None = field(default=None, repr=False)

    @property
    def debug(self) -> np.ndarray:
        """BGR image drawing the marker or bin corners, the outline and the cells found."""
        if self._debug is None:
            if self._make_debug is None:
                raise PerceptionError("this perception has no debug image")
            self._debug = self._make_debug()
        return self._debug

    @property
    def rows(self) -> list[str]:
        return ["".join("1" if v else "0" for v in r) for r in self.matrix]

    @property
    def area_cells(self) -> int:
        return int(self.matrix.sum())

    def to_json(self) -> dict[str, Any]:
        """The contract object: ``{"rows", "shape", "area_cells", "ms"}``."""
        return {
            "rows": self.rows,
            "shape": [int(self.matrix.shape[0]), int(self.matrix.shape[1])],
            "area_cells": self.area_cells,
            "ms": round(float(self.ms), 3),
        }

    def text(self) -> str:
        """The matrix for a terminal: '#' occupied, '.' free, and a summary line."""
        h, w = self.matrix.shape
        lines = ["".join("#" if v else "." for v in r) for r in self.matrix]
        what = "ore" if self.kind == "ore" else "bin"
        lines.append(f"{what} {h}x{w} cells, {self.area_cells} occupied, {self.ms:.1f} ms")
        return "\n".join(lines)


def check_threshold(threshold: float | None) -> float:
    """The coverage threshold to use (None: :data:`DEFAULT_THRESHOLD`); must lie in [0, 1).

    The one check of the threshold of ore and bin perception: a cell is occupied when more
    than this share of it is covered (by the ore, or by what differs from the floor)."""
    if threshold is None:
        return DEFAULT_THRESHOLD
    try:
        t = float(threshold)
    except (TypeError, ValueError):
        raise PerceptionError(f"threshold must be a number in [0, 1), got {threshold!r}") from None
    if not (0.0 <= t < 1.0):
        raise PerceptionError(
            f"threshold {threshold!r} out of range: a cell is occupied when its covered share "
            f"exceeds it, so it must lie in [0, 1) ({CONSERVATIVE_THRESHOLD} = conservative)"
        )
    return t
