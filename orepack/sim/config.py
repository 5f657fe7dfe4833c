"""``SimConfig``, the simulated cell's settings that are not the packing problem, and
``SimError``."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import OrepackError
from .arm import ArmConfig
from .scene import SceneConfig

__all__ = ["SimConfig", "SimError"]


class SimError(OrepackError):
    """The simulated cell cannot go on (for example the camera image cannot be perceived)."""


@dataclass(frozen=True)
class SimConfig:
    """Everything about the simulated cell that is not the packing problem."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    bin_view_height: float | None = None
    """Camera height above the bin floor for the bin image (m); None: fit the bin and its rim."""
    pad_view_height: float | None = None
    """Camera height above the pad for an ore image (m); None: fit the pad."""
    bin_px_per_cell: float = 16.0
    """Resolution of the bin image (pixels per cell at the floor), clipped to 256..720 px."""
    pad_px_per_cell: float = 24.0
    """Resolution of an ore image (pixels per cell), clipped to 256..640 px."""
    place_clearance: float = 0.0015
    """Height above the floor at which the ore is let go (m)."""
    bin_retakes: int = 3
    """Retakes of a bin image whose floor corners perception put elsewhere (0 = never)."""
    corner_tol_cells: float = 0.35
    """Floor corners this far (cells) from their calibrated pixels mean a misdetection."""
    settle_steps: int = 10
    """Physics steps after the release before the arm leaves."""
    failure_cells: float = 0.5
    """A placement further off than this (cells, worst ore cell) is a failure."""
    overlap_m: float = 0.001
    """Penetration deeper than this between two ores is an overlap."""
    random_pad_turns: bool = True
    """Put each ore on the pad in a random quarter turn (the decision must use what the
    camera sees, not the library's orientation)."""
    frame_every: int = 0
    """When > 0, render a third-person frame every this many physics steps (recording)."""
    frame_size: tuple[int, int] = (400, 300)
