"""What a step of the simulated cell reports (``SimStep``) and what episodes of steps sum to
(``summarize``: the numbers ``orepack sim --json`` prints)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..policies.base import Decision

__all__ = ["PHASE_GROUP", "SimStep", "summarize"]

#: Phases of a step and the group each one is reported under in ``phase_s``.
PHASE_GROUP = {
    "view_ore": "move",
    "perceive_ore": "perceive",
    "decide": "decide",
    "approach": "move",
    "descend": "move",
    "grasp": "move",
    "lift": "move",
    "transfer": "move",
    "place": "move",
    "release": "move",
    "view_bin": "move",
    "check": "move",
    "perceive_bin": "perceive",
}


@dataclass
class SimStep:
    """What happened in one step: images, perceptions, the decision, poses, timing."""

    index: int
    ore_id: str
    images: dict[
        str, np.ndarray
    ]  # "ore" (pad view), "bin" (after placing), "next_ore" (OP-2s); RGB uint8
    perceived_ore: np.ndarray  # (h, w) uint8, the matrix the decision used
    perceived_next: np.ndarray | None  # (h', w') uint8 in OP-2s
    perceived_bin_before: np.ndarray  # (L, W) uint8, the bin the decision used
    perceived_bin: np.ndarray  # (L, W) uint8, perceived after the placement
    true_bin: np.ndarray  # (L, W) uint8, the referee's bin after the step
    bin_accuracy: float  # share of cells where perceived_bin == true_bin
    decision: Decision
    rotation: int  # k, relative to perceived_ore
    column: int  # y
    row: int  # landing x (-1: the action had no landing row in the perceived bin)
    target: dict[
        str, Any
    ]  # cells (x, y, k), position (ore frame, m), yaw (rad), pad_error_mm, release_tcp_error_mm
    achieved: dict[str, Any]  # position, yaw, tilt_deg
    placement_error_cells: float  # worst ore cell's distance from its target, in cells
    failure: str | None  # None, "off-target", "overlap", "not-flat", "no-landing", "no-room-seen"
    env_valid: bool  # the referee accepted the action
    pd: float  # the referee's packing density after the step
    done: bool
    timing: dict[str, float]  # phase -> seconds
    sim_steps: int  # physics steps in this step
    bin_retakes: int = 0  # bin images retaken because perception found the floor elsewhere
    bin_corner_error_cells: float = 0.0  # perceived floor corners vs calibration (kept image)
    frames: list[np.ndarray] = field(default_factory=list)  # third-person RGB when recording
    ore_kind: str = ""  # the library's kind of the ore ("irregular", ...)

    @property
    def step_s(self) -> float:
        return float(sum(self.timing.values()))

    @property
    def phase_s(self) -> dict[str, float]:
        """Seconds per group: perceive, decide, move."""
        out = {"perceive": 0.0, "decide": 0.0, "move": 0.0}
        for k, v in self.timing.items():
            out[PHASE_GROUP.get(k, "move")] += v
        return out

    def to_json(self) -> dict[str, Any]:
        """Everything but the images, as plain JSON types."""
        rows = lambda m: ["".join("1" if v else "0" for v in r) for r in m]  # noqa: E731
        probs = self.decision.probabilities
        return {
            "index": self.index,
            "ore": self.ore_id,
            "perceived_ore": rows(self.perceived_ore),
            "perceived_next": rows(self.perceived_next)
            if self.perceived_next is not None
            else None,
            "perceived_bin": rows(self.perceived_bin),
            "bin_accuracy": self.bin_accuracy,
            "action": int(self.decision.action),
            "probabilities": None if probs is None else [float(v) for v in probs],
            "value": self.decision.value,
            "rotation": self.rotation,
            "column": self.column,
            "row": self.row,
            "target": self.target,
            "achieved": self.achieved,
            "placement_error_cells": self.placement_error_cells,
            "failure": self.failure,
            "env_valid": self.env_valid,
            "pd": self.pd,
            "done": self.done,
            "timing": self.timing,
            "step_s": self.step_s,
            "phase_s": self.phase_s,
            "sim_steps": self.sim_steps,
            "bin_retakes": self.bin_retakes,
            "bin_corner_error_cells": self.bin_corner_error_cells,
        }


def summarize(episodes: list[list[SimStep]], meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """The contract numbers of ``orepack sim --json`` over episodes (lists of steps).

    ``perceived_bin_accuracy`` is the worst step (the target is >= 98 % after *every*
    step); ``placement_error_cells_max`` the worst placement; ``step_s_median`` and ``phase_s``
    are medians over all steps; ``pd`` is the mean final density (``pd_list`` per episode);
    ``irregular_ores`` counts the irregular ores the referee accepted. ``meta`` (what was
    simulated: :meth:`SimSession.meta`) is copied into the result; it is not changed.
    """
    steps = [s for ep in episodes for s in ep]
    pds = [ep[-1].pd if ep else 0.0 for ep in episodes]
    med = lambda v: float(np.median(v)) if len(v) else 0.0  # noqa: E731
    placed = [s for s in steps if s.failure != "no-landing" and s.row >= 0]
    detail: dict[str, list[float]] = {}
    for s in steps:
        for k2, v in s.timing.items():
            detail.setdefault(k2, []).append(v)
    kinds: dict[str, int] = {}
    for s in steps:
        if s.failure:
            kinds[s.failure] = kinds.get(s.failure, 0) + 1
    out: dict[str, Any] = {
        "steps": len(steps),
        "pd": float(np.mean(pds)) if pds else 0.0,
        "irregular_ores": sum(1 for s in steps if s.env_valid and s.ore_kind == "irregular"),
        "perceived_bin_accuracy": min((s.bin_accuracy for s in steps), default=1.0),
        "placement_error_cells_max": max((s.placement_error_cells for s in placed), default=0.0),
        "step_s_median": med([s.step_s for s in steps]),
        "phase_s": {g: med([s.phase_s[g] for s in steps]) for g in ("perceive", "decide", "move")},
        "failures": sum(1 for s in steps if s.failure is not None),
        "episodes": len(episodes),
        "pd_list": pds,
        "perceived_bin_accuracy_mean": float(np.mean([s.bin_accuracy for s in steps]))
        if steps
        else 1.0,
        "placement_error_cells_median": med([s.placement_error_cells for s in placed]),
        "step_s_p95": float(np.percentile([s.step_s for s in steps], 95)) if steps else 0.0,
        "phase_detail_s": {k2: med(v) for k2, v in detail.items()},
        "sim_steps_median": med([s.sim_steps for s in steps]),
        "failure_kinds": kinds,
        "referee_rejected": sum(1 for s in steps if not s.env_valid),
        "bin_retakes": sum(s.bin_retakes for s in steps),
        "bin_retake_steps": sum(1 for s in steps if s.bin_retakes),
        "bin_corner_error_cells_max": max((s.bin_corner_error_cells for s in steps), default=0.0),
    }
    if meta:
        out.update(meta)
    return out
