"""The step reward (the paper's Eq. 7) and its terms, batched over bins and candidate actions.

The paper names the terms of Eq. 7 (gap, proximity to neighbours, orientation, height, fit)
but does not define them precisely. The reading chosen here, for a placement of rotation k of
an ore of area ``a`` and perimeter ``P`` (unit edges) with its box's upper-left corner at
``(x, y)`` in an ``L x W`` bin:

* **fit** ``= 1``: the placement itself. Multiplied by ``a / (L*W)`` below, the episode's sum
  of fit terms is exactly the final packing density (Eq. 1), the quantity we want.
* **proximity** (``contact``) ``= edges of the ore touching an occupied cell or a wall / P``,
  in [0, 1]: ores pressed against their neighbours leave less unusable space.
* **gap** ``= min(1, holes / a)`` where ``holes`` counts the free cells next to the ore that
  the placement encloses completely (all four neighbours then occupied or wall). No ore of
  our libraries can fill a one-cell hole in a corner of other ores, so these cells are lost.
* **height** ``= (x + h_k) / L``, in (0, 1]: 1 when the ore's box touches the bottom wall
  (x = L - 1 is the bottom, docs/architecture.md). It keeps the packing low, like the landing-row rule.
* **orientation** ``= share of the last row of rot_k that is ore``: the flat side down.

``r = scale * (a / (L*W)) * (w_fit + w_contact*contact + w_height*height + w_orient*orient
- w_gap*gap)``. Scaling every shaping term by the ore's area keeps them commensurate with the
density it adds; the terms only rank placements of the same ore. ``RewardConfig.area_only()``
keeps the fit term alone (reward = density gained), for comparison. A forbidden action places
nothing and gets ``-dangerous_penalty``.

Every term is computed from windows of the (padded) bin around the candidate placement, so one
function serves the environment (one action), the vectorized environment (B actions) and the
greedy-reward heuristic (all 4W actions at once).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from .nfm import KernelBank

__all__ = ["RewardConfig", "placement_terms", "all_candidates", "combine", "TERMS"]

TERMS = ("contact", "gap", "height", "orient")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of Eq. 7 (see the module docstring for each term's reading)."""

    w_fit: float = 1.0
    """weight of the placement itself (area / bin area): the density gained"""
    w_contact: float = 1.0
    """proximity to neighbours and walls (share of the ore's edges in contact)"""
    w_gap: float = 1.0
    """penalty for fully enclosed one-cell holes next to the ore (holes / area)"""
    w_height: float = 0.5
    """closeness of the ore's box to the bottom wall"""
    w_orient: float = 0.1
    """share of the rotation's last row that is ore (flat side down)"""
    scale: float = 10.0
    """overall scale, so that a whole episode's return is about 10 x density"""
    dangerous_penalty: float = 1.0
    """reward -dangerous_penalty for an action the mask forbids (it places nothing)"""

    @classmethod
    def area_only(cls) -> RewardConfig:
        """Reward = density gained (times scale): no shaping terms."""
        return cls(w_contact=0.0, w_gap=0.0, w_height=0.0, w_orient=0.0)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict | None) -> RewardConfig:
        return cls(**(d or {}))


def _windows(maps: torch.Tensor, x: torch.Tensor, y: torch.Tensor, s: int) -> torch.Tensor:
    """``maps (B, C, Lp, Wp)``, ``x, y (B, A)`` -> ``(B, A, C, s, s)`` windows at (x, y)."""
    B, C = maps.shape[:2]
    A = x.shape[1]
    ar = torch.arange(s, device=maps.device)
    rows = (x[:, :, None, None] + ar[None, None, :, None]).expand(B, A, s, s)
    cols = (y[:, :, None, None] + ar[None, None, None, :]).expand(B, A, s, s)
    bidx = torch.arange(B, device=maps.device)[:, None, None, None].expand(B, A, s, s)
    w = maps.permute(0, 2, 3, 1)[bidx, rows, cols]  # (B, A, s, s, C)
    return w.permute(0, 1, 4, 2, 3)


def placement_terms(
    bins: torch.Tensor,
    bank: KernelBank,
    ore: torch.Tensor,
    k: torch.Tensor,
    x: torch.Tensor,
    y: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """Reward terms of candidate placements (A candidates per bin).

    Args:
        bins: ``(B, L, W)`` bins before the placement.
        bank: kernel bank of the pool; ``ore`` ``(B,)`` long indexes it.
        k, x, y: ``(B, A)`` long rotation, row and column of each candidate (a feasible
            placement; entries with ``x < 0`` give meaningless values the caller masks).

    Returns:
        ``{"contact", "gap", "height", "orient"}``, each ``(B, A)`` float.
    """
    B, L, W = bins.shape
    s = bank.size
    b = bins.float()
    kk, xx, yy = k, x.clamp(min=0), y
    # occupied-or-wall map with a border of walls (1 at top/left, s+1 at bottom/right)
    wall = F.pad(b[:, None], (1, s + 1, 1, s + 1), value=1.0)
    # free cells with e = 1..4 ore edges needed to close them: neighbours-occupied == 4 - e
    occn = F.conv2d(
        F.pad(b[:, None], (1, 1, 1, 1), value=1.0),
        torch.tensor([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=torch.float32).view(1, 1, 3, 3),
    )[:, 0]
    free = 1.0 - b
    targets = torch.stack([free * (occn == 4 - e) for e in (1, 2, 3, 4)], dim=1)
    targets = F.pad(targets, (1, s + 1, 1, s + 1), value=0.0)
    maps = torch.cat([wall, targets], dim=1)  # (B, 5, Lp, Wp)
    win = _windows(maps, xx, yy, s + 2)  # (B, A, 5, s+2, s+2)
    edges = bank.edges[ore[:, None], kk]  # (B, A, s+2, s+2)
    contact_edges = (win[:, :, 0] * edges).sum(dim=(-1, -2))
    holes = sum((win[:, :, e] * (edges == e).float()).sum(dim=(-1, -2)) for e in (1, 2, 3, 4))
    per = bank.perimeters[ore[:, None], kk]
    area = bank.areas[ore][:, None]
    h = bank.shapes[ore[:, None], kk, 0].float()
    out = {
        "contact": contact_edges / per,
        "gap": torch.clamp(holes / area, max=1.0),
        "height": (xx.float() + h) / L,
        "orient": bank.bottom_fill[ore[:, None], kk],
    }
    return out


def all_candidates(landing: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(B, 4, W)`` landing rows -> k, x, y of every action a = k*W + y, each ``(B, 4W)``."""
    B, _, W = landing.shape
    dev = landing.device
    k = torch.arange(4, device=dev).repeat_interleave(W)[None].expand(B, -1)
    y = torch.arange(W, device=dev).repeat(4)[None].expand(B, -1)
    return k, landing.reshape(B, -1), y


def combine(
    terms: dict[str, torch.Tensor], cfg: RewardConfig, area: torch.Tensor, bin_cells: int
) -> torch.Tensor:
    """Eq. 7: weighted sum of the terms, scaled by the density the ore adds.

    ``area`` broadcasts against the terms (``(B, 1)`` for ``(B, A)`` terms).
    """
    shaped = (
        cfg.w_fit
        + cfg.w_contact * terms["contact"]
        + cfg.w_height * terms["height"]
        + cfg.w_orient * terms["orient"]
        - cfg.w_gap * terms["gap"]
    )
    return cfg.scale * (area / bin_cells) * shaped
