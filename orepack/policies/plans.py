"""What the offline planners (Toledo in :mod:`.exact`, Albano in :mod:`.albano`) return: a
:class:`Plan` of :class:`PlannedPlacement` (ore id, rotation, upper-left cell), and the board
it draws. (The online move of the env is :class:`orepack.types.Placement`.)"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..ores import Ore

__all__ = ["PlannedPlacement", "Plan", "board_of"]


@dataclass(frozen=True)
class PlannedPlacement:
    """Rotation ``rotation`` of ore ``ore`` with its box's upper-left corner at ``(x, y)``."""

    ore: str
    rotation: int
    x: int
    y: int


@dataclass
class Plan:
    """The outcome of an offline planner on one instance.

    ``pd`` is the density of the plan's placements; ``bound`` (Toledo only) a proven upper bound
    on any packing of the instance, ``gap = (bound - pd) / bound``.
    """

    method: str
    library: str
    instance: str | None
    bin: tuple[int, int]
    placements: list[PlannedPlacement]
    pd: float
    solve_s: float
    status: str = ""
    bound: float | None = None
    gap: float | None = None
    bound_valid: bool = True
    restricted_bound: float | None = None
    sequence: list[str] | None = None  # ore ids in placement order (sequence planners)
    actions: list[int] | None = None  # env actions a = k*W + y replaying the plan
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict:
        d = asdict(self)
        d["bin"] = list(self.bin)
        d["placements"] = [asdict(p) for p in self.placements]
        return d


def board_of(plan: Plan, pool: Sequence[Ore]) -> np.ndarray:
    """``(L, W)`` int board: 0 free, ``i + 1`` where placement ``i`` lies.

    Raises:
        ValueError: a placement leaves the bin or overlaps another (a planner bug).
    """
    by_id = {o.id: o for o in pool}
    L, W = plan.bin
    board = np.zeros((L, W), np.int32)
    for i, p in enumerate(plan.placements):
        r = by_id[p.ore].rotation(p.rotation)
        h, w = r.shape
        if p.x < 0 or p.y < 0 or p.x + h > L or p.y + w > W:
            raise ValueError(f"placement {i} ({p}) leaves the {L}x{W} bin")
        win = board[p.x : p.x + h, p.y : p.y + w]
        if ((win > 0) & (r > 0)).any():
            raise ValueError(f"placement {i} ({p}) overlaps an earlier placement")
        win[r > 0] = i + 1
    return board
