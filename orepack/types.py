"""The observation contract: what every player sees and what a move is.

The env (:class:`orepack.env.OrePackEnv`), the batched rollouts of the experiments, the
simulator and the lab all hand a policy the same two plain dicts, built here and nowhere else:

* :class:`Observation` -- the Gymnasium observation (``bin``, ``nfm``, ``action_mask`` and in
  OP-2s ``next_nfm``), numpy arrays;
* :class:`StepInfo` -- the ``info`` dict (current and next ore, counters, and after a step
  ``valid``, ``landing`` and ``placement``).

They stay plain dicts at run time (Gymnasium's dict observations, JSON-friendly); the
``TypedDict`` classes are the documented, type-checked form of that contract.

Two builders make them: :func:`make_observation` from matrices (a bin and the ore matrices,
e.g. perceived by the camera; the numpy path) and :func:`engine_observation` /
:func:`engine_info` from env ``i`` of a batched :class:`~orepack.vector.PackEngine` (the torch
path that training and the env use). Both give the same keys, shapes and dtypes, and the same
values for the same board (the tests check it).

A move is an action index ``a = k * W + y`` (rotation ``k``: the ore is ``np.rot90(matrix, k)``;
column ``y`` of its bounding box's upper-left cell); the ore lands on the largest feasible row
``x`` (closest to the bottom wall, the last row). :class:`Placement` is the decoded move with
its landing row, the covered cells and the canonical rotation (see docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NotRequired, TypedDict

import numpy as np

from .nfm import canonical_rotations, landing_np, no_fit_matrices

if TYPE_CHECKING:
    from .vector import PackEngine

__all__ = [
    "Observation",
    "StepInfo",
    "Placement",
    "MODES",
    "decode_action",
    "make_observation",
    "make_info",
    "engine_observation",
    "engine_info",
    "make_placement",
    "placement_of",
]

#: The two observation modes: OP-1s (current ore only) and OP-2s (current and next ore).
MODES = ("op1s", "op2s")


class Observation(TypedDict):
    """The env's observation (one bin, numpy)."""

    bin: np.ndarray
    """``(L, W)`` float32, 1 = occupied"""
    nfm: np.ndarray
    """``(4, L, W)`` float32 in [0, 1]: the no-fit matrices of the current ore's 4 rotations
    (share of the ore's cells that would overlap; 0 = fits)"""
    action_mask: np.ndarray
    """``(4W,)`` int8: the action has a landing row and its rotation is not a duplicate"""
    next_nfm: NotRequired[np.ndarray]
    """OP-2s only: ``(4, L, W)`` float32 of the next ore (all ones when none is known)"""


class StepInfo(TypedDict):
    """The env's ``info`` dict (one bin)."""

    action_mask: np.ndarray
    """``(4W,)`` bool, the observation's mask"""
    ore: str | None
    """id of the current ore (None when the episode is over)"""
    ore_matrix: np.ndarray | None
    """its 0/1 matrix (rotation 0)"""
    next_ore: str | None
    """id of the next ore (None when not known)"""
    next_ore_matrix: np.ndarray | None
    pd: float
    """packing density (Eq. 1)"""
    placed: int
    misfits: int
    """ores that fitted nowhere and were set aside"""
    dangerous: int
    """forbidden actions chosen"""
    steps: int
    """decisions taken"""
    mode: str
    valid: NotRequired[bool]
    """after a step: the action was allowed and the ore was placed"""
    landing: NotRequired[tuple[int, int] | None]
    """after a step: ``(x, y)`` of the placed ore's upper-left cell, or None"""
    placement: NotRequired[Placement | None]
    """after a step: the move played, or None when nothing was placed"""


@dataclass(frozen=True)
class Placement:
    """A decoded move of one ore on one bin.

    ``row`` is -1 when the rotated ore fits nowhere in that column (then ``cells`` is empty);
    ``allowed`` is the action mask's verdict (a duplicate rotation can have a landing row and
    still be masked: only its ``canonical`` rotation is allowed).
    """

    action: int
    """``k * W + y``"""
    rotation: int
    """k: the ore is placed as ``np.rot90(matrix, k)``"""
    column: int
    """y of the rotated ore's upper-left cell"""
    row: int
    """x of the upper-left cell: the landing row, -1 where none"""
    canonical: int
    """the smallest rotation index with the same rotated matrix (duplicate-rotation rule)"""
    allowed: bool
    """the action is in the mask"""
    cells: tuple[tuple[int, int], ...]
    """the bin cells ``(x, y)`` the ore covers (empty when ``row`` is -1)"""

    @property
    def feasible(self) -> bool:
        return self.row >= 0

    def to_json(self) -> dict[str, Any]:
        return {
            "action": self.action,
            "rotation": self.rotation,
            "column": self.column,
            "row": self.row,
            "canonical": self.canonical,
            "allowed": self.allowed,
            "cells": [list(c) for c in self.cells],
        }


def decode_action(action: int, W: int) -> tuple[int, int]:
    """``a -> (k, y)`` for a bin of width ``W`` (``a = k * W + y``)."""
    k, y = divmod(int(action), int(W))
    return k, y


def make_placement(
    ore: np.ndarray, action: int, landing: np.ndarray, mask: np.ndarray | None = None
) -> Placement:
    """The move ``action`` of ``ore`` given the ``(4, W)`` landing rows of the bin.

    Raises:
        ValueError: the action is outside ``0 .. 4W-1``.
    """
    W = int(landing.shape[-1])
    a = int(action)
    if not 0 <= a < 4 * W:
        raise ValueError(f"action {a} out of range 0..{4 * W - 1} (a = rotation*W + column)")
    k, y = decode_action(a, W)
    x = int(landing[k, y])
    canon = int(canonical_rotations(ore)[k])
    allowed = bool(mask[a]) if mask is not None else (x >= 0 and canon == k)
    cells: tuple[tuple[int, int], ...] = ()
    if x >= 0:
        r = np.argwhere(np.rot90(np.asarray(ore), k) > 0) + np.array([x, y])
        cells = tuple((int(i), int(j)) for i, j in r)
    return Placement(a, k, y, x, canon, allowed, cells)


def placement_of(obs: Observation, info: StepInfo, action: int) -> Placement | None:
    """The move ``action`` of the current ore in an observation (None: no current ore or an
    action out of range)."""
    m = info.get("ore_matrix")
    nfm = np.asarray(obs["nfm"])
    if m is None or not 0 <= int(action) < 4 * nfm.shape[-1]:
        return None
    return make_placement(m, action, landing_np(nfm), np.asarray(obs["action_mask"]))


def _observation(
    bin: np.ndarray, nfm: np.ndarray, mask: np.ndarray, next_nfm: np.ndarray | None, mode: str
) -> Observation:
    obs: Observation = {
        "bin": np.asarray(bin).astype(np.float32, copy=True),
        "nfm": np.asarray(nfm).astype(np.float32, copy=True),
        "action_mask": np.asarray(mask).astype(np.int8),
    }
    if mode == "op2s":
        L, W = obs["bin"].shape
        obs["next_nfm"] = (
            np.asarray(next_nfm).astype(np.float32, copy=True)
            if next_nfm is not None
            else np.ones((4, L, W), np.float32)
        )
    return obs


def make_observation(
    bin: np.ndarray, ore: np.ndarray | None, next_ore: np.ndarray | None, mode: str
) -> Observation:
    """The observation of a bin and the current (and in OP-2s the next) ore matrix.

    ``ore`` None (no current ore) gives all-ones NFMs and an empty mask, like the engine;
    ``next_ore`` None in OP-2s gives an all-ones ``next_nfm`` (no next ore known).

    Raises:
        ValueError: a mode other than ``op1s`` / ``op2s``.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be 'op1s' or 'op2s', not {mode!r}")
    M = np.asarray(bin)
    L, W = M.shape
    if ore is None:
        nfm, mask = np.ones((4, L, W), np.float32), np.zeros(4 * W, bool)
    else:
        nfm = no_fit_matrices(M, ore)
        uniq = canonical_rotations(ore) == np.arange(4)
        mask = ((landing_np(nfm) >= 0) & uniq[:, None]).reshape(-1)
    nxt = no_fit_matrices(M, next_ore) if (mode == "op2s" and next_ore is not None) else None
    return _observation(M, nfm, mask, nxt, mode)


def make_info(
    mask: np.ndarray,
    ore: tuple[str, np.ndarray] | None,
    next_ore: tuple[str, np.ndarray] | None,
    pd: float,
    placed: int,
    misfits: int,
    dangerous: int,
    steps: int,
    mode: str,
) -> StepInfo:
    """The info dict; ``ore`` / ``next_ore`` are ``(id, matrix)`` or None (matrices copied)."""
    return {
        "action_mask": np.asarray(mask).astype(bool),
        "ore": ore[0] if ore else None,
        "ore_matrix": np.array(ore[1], copy=True) if ore else None,
        "next_ore": next_ore[0] if next_ore else None,
        "next_ore_matrix": np.array(next_ore[1], copy=True) if next_ore else None,
        "pd": float(pd),
        "placed": int(placed),
        "misfits": int(misfits),
        "dangerous": int(dangerous),
        "steps": int(steps),
        "mode": mode,
    }


def engine_observation(
    engine: PackEngine, i: int = 0, tensors: dict[str, Any] | None = None
) -> Observation:
    """Env ``i`` of a batched engine as an :class:`Observation` (``tensors``: the engine's
    ``observe()`` when already computed for this state)."""
    o = tensors if tensors is not None else engine.observe()
    nxt = o["next_nfm"][i].cpu().numpy() if "next_nfm" in o else None
    return _observation(
        o["bin"][i].cpu().numpy(),
        o["nfm"][i].cpu().numpy(),
        o["action_mask"][i].cpu().numpy(),
        nxt,
        engine.mode,
    )


def engine_info(engine: PackEngine, i: int = 0, mask: np.ndarray | None = None) -> StepInfo:
    """Env ``i`` of a batched engine as a :class:`StepInfo` (without the after-step keys).

    The next ore is given in OP-2s only: in OP-1s ``next_ore`` / ``next_ore_matrix`` are None,
    so no policy (nor the lab's JSON built from this info) can read it."""
    cur = engine.ore(int(engine.cur[i]))
    nxt = engine.ore(int(engine.nxt[i])) if engine.mode == "op2s" else None
    if mask is None:
        mask = engine.action_masks()[i].cpu().numpy()
    return make_info(
        mask,
        (cur.id, cur.matrix) if cur else None,
        (nxt.id, nxt.matrix) if nxt else None,
        float(engine.pd()[i]),
        int(engine.placed[i]),
        int(engine.misfits[i]),
        int(engine.dangerous[i]),
        int(engine.steps[i]),
        engine.mode,
    )
