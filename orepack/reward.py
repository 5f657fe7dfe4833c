"""The step reward (the paper's Eq. 7) and its terms, batched over bins and candidate actions.

Two named configurations (:data:`REWARD_CONFIGS`, ``RewardConfig.named(name)``):

``"ours"`` (the default, ``RewardConfig()``) - our own reading of Eq. 7's five terms, written
before the paper's text was at hand, for a placement of rotation k of an ore of area ``a`` and
perimeter ``P`` (unit edges) with its box's upper-left corner at ``(x, y)`` in an ``L x W`` bin:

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
density it adds; the terms only rank placements of the same ore.

``"paper"`` - Eq. 7 as the paper writes it (§3.2.3), with ``M_i`` the bin *before* ore ``i``
is placed (the paper's definition of ``M_i``), ``l_i x w_i`` the box of the rotation
(``h_k x w_k``), ``m_i`` the ore:

    r = scale / (L*W) * ( - eta * r_gap - gamma * (l_i + w_i + 1 - sum m_outer + sum m_i)
                          - delta * r_ori - phi * x_i + kappa * (sum m_ref - sum m_i) )

* ``m_outer = M_i[x-1 : x+1+h, y-1 : y+1+w]``, the box grown by one cell on every side; cells
  outside the bin count as occupied (walls are neighbours, as in the NFM's padding). The
  proximity term ``l + w + 1 - sum m_outer + sum m_i`` falls by one for every occupied cell
  or wall cell around (and inside) the box (``paper_prox``).
* ``m_ref = M_i[x : x+h, y : y+w]``, the box itself: ``sum m_ref - sum m_i`` is the number of
  cells of the box already taken (by ores the placement interlocks with) minus the ore's area
  (``paper_fit``).
* ``x_i``: the paper puts the origin at the upper-left corner and says ``-phi * x_i``
  "encourages a lower position", while its landing rule drops an ore as close to the bottom as
  it goes. Taken literally in our frame (x grows toward the bottom, docs/architecture.md, *Conventions*) the term would
  push ores *up*, against both. We read ``x_i`` in the frame the sentence implies, x counted
  from the bottom: ``x_i = L - (x + h_k)``, the free rows between the ore's box and the bottom
  wall (0 when it touches it) (``paper_height``).
* ``r_gap`` and ``r_ori`` are 0/1 without a formula in the paper. ``r_gap = 1`` when the
  placement encloses a hole (our gap term ``> 0``); ``r_ori = 1`` when another rotation of the
  ore has a fuller bottom row than this one (the orientation is not the one best suited to
  lie flat) (``paper_gap``, ``paper_ori``).

Reading ``M_i`` as the bin *after* the placement adds ``a`` to both sums, which shifts the
reward of every action of an ore by the same constant (``(gamma + kappa) * a``): the ranking
of the placements, hence greedy-reward and MWRL's advantage ``r - V(s)``, is the same. The
paper gives no weights. Ours (``REWARD_CONFIGS["paper"]``: ``gamma = 1, kappa = 1, eta = 1,
delta = 2, phi = 0``) are the best of a sweep of greedy-reward's PD on library 1
(``benchmarks/reward_sweep.py``; docs/core.md has the numbers): proximity is the strongest
term, fit and the orientation flag add to it, the height term does not (it only helps a
setting without proximity). The best setting still ranks placements worse than ``"ours"``
(greedy-reward 0.867 against 0.880; MWRL trained 15 000 steps with either ends level, 0.870
against 0.869 on table 1, docs/core.md), so ``"ours"`` stays the default. The paper's Eq. 7 has no
term for the area placed, so its episode return is not the PD (read with the bin before the
placement, every placement even costs ``(gamma + kappa) * a``); ``w_fit`` (0 in ``"paper"``)
adds our density term back if wanted.

``"area"`` (``RewardConfig.area_only()``) keeps the fit term of ``"ours"`` alone (reward =
density gained). A forbidden action places nothing and gets ``-dangerous_penalty``.

Every term is computed from windows of the (padded) bin around the candidate placement, so one
function serves the environment (one action), the vectorized environment (B actions) and the
greedy-reward heuristic (all 4W actions at once).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from .nfm import KernelBank

__all__ = [
    "RewardConfig",
    "REWARD_CONFIGS",
    "placement_terms",
    "all_candidates",
    "combine",
    "TERMS",
    "PAPER_TERMS",
]

TERMS = ("contact", "gap", "height", "orient")
"""terms of the ``"ours"`` scheme"""
PAPER_TERMS = ("paper_gap", "paper_prox", "paper_ori", "paper_height", "paper_fit")
"""terms of the ``"paper"`` scheme (Eq. 7 as written), in cells or 0/1"""
SCHEMES = ("ours", "paper")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of Eq. 7 (see the module docstring for each term's reading).

    ``scheme`` picks the terms: ``"ours"`` uses ``w_*`` (``w_fit`` included), ``"paper"``
    uses ``paper_*`` (the paper's symbols in brackets) and ``w_fit``.
    """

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
    scheme: str = "ours"
    """``"ours"`` or ``"paper"`` (Eq. 7 as written)"""
    paper_gap: float = 0.0
    """(eta) penalty when the placement encloses a hole (``paper`` scheme)"""
    paper_prox: float = 0.0
    """(gamma) weight of ``l + w + 1 - sum m_outer + sum m_i``, a penalty (``paper`` scheme)"""
    paper_ori: float = 0.0
    """(delta) penalty when another rotation lies flatter (``paper`` scheme)"""
    paper_height: float = 0.0
    """(phi) weight of ``x_i``, free rows under the ore's box, a penalty (``paper`` scheme)"""
    paper_fit: float = 0.0
    """(kappa) weight of ``sum m_ref - sum m_i`` (``paper`` scheme)"""

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(
                f"reward scheme must be one of {', '.join(SCHEMES)}, not {self.scheme!r}"
            )

    @property
    def reads_terms(self) -> bool:
        """Whether :func:`combine` reads any placement term (``"area"`` reads none: the
        engine then computes none)."""
        return self.scheme == "paper" or any(
            (self.w_contact, self.w_gap, self.w_height, self.w_orient)
        )

    @classmethod
    def area_only(cls) -> RewardConfig:
        """Reward = density gained (times scale): no shaping terms."""
        return cls(w_contact=0.0, w_gap=0.0, w_height=0.0, w_orient=0.0)

    @classmethod
    def named(cls, name: str) -> RewardConfig:
        """One of :data:`REWARD_CONFIGS` (``"ours"``, ``"paper"``, ``"area"``).

        Raises:
            ValueError: an unknown name.
        """
        if name not in REWARD_CONFIGS:
            raise ValueError(
                f"unknown reward configuration {name!r}: use one of {', '.join(REWARD_CONFIGS)}"
            )
        return REWARD_CONFIGS[name]

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict | None) -> RewardConfig:
        return cls(**(d or {}))


def _windows(maps: torch.Tensor, x: torch.Tensor, y: torch.Tensor, s: int) -> torch.Tensor:
    """``maps (B, C, Lp, Wp)``, ``x, y (B, A)`` -> ``(B, A, C, s, s)`` windows at (x, y)."""
    B, C = maps.shape[:2]
    A = x.shape[1]
    Lp, Wp = maps.shape[2:]
    ar = torch.arange(s, device=maps.device)
    bidx = torch.arange(B, device=maps.device)[:, None, None, None]
    rows = x[:, :, None, None] + ar[None, None, :, None]
    cols = y[:, :, None, None] + ar[None, None, None, :]
    flat = ((bidx * Lp + rows) * Wp + cols).reshape(-1)  # (B*A*s*s,) cell indices
    # index_select of whole C-rows: several times faster on CPU than 3-tensor indexing
    w = maps.permute(0, 2, 3, 1).reshape(-1, C).index_select(0, flat)
    return w.view(B, A, s, s, C).permute(0, 1, 4, 2, 3)


def contact_edges(
    bins: torch.Tensor,
    bank: KernelBank,
    ore: torch.Tensor,
    k: torch.Tensor,
    x: torch.Tensor,
    y: torch.Tensor,
) -> torch.Tensor:
    """Edges in contact (ore edges touching a wall or an occupied cell) of candidate
    placements, ``(B, A)``: :func:`placement_terms`' ``contact`` times the perimeter, alone
    (a single window per candidate, for ranking many candidates cheaply)."""
    s = bank.size
    wall = F.pad(bins.float()[:, None], (1, s + 1, 1, s + 1), value=1.0)
    win = _windows(wall, x.clamp(min=0), y, s + 2)[:, :, 0]
    return (win * bank.edges[ore[:, None], k]).sum(dim=(-1, -2))


def placement_terms(
    bins: torch.Tensor,
    bank: KernelBank,
    ore: torch.Tensor,
    k: torch.Tensor,
    x: torch.Tensor,
    y: torch.Tensor,
    *,
    paper: bool = True,
) -> dict[str, torch.Tensor]:
    """Reward terms of candidate placements (A candidates per bin).

    Args:
        bins: ``(B, L, W)`` bins before the placement.
        bank: kernel bank of the pool; ``ore`` ``(B,)`` long indexes it.
        k, x, y: ``(B, A)`` long rotation, row and column of each candidate (a feasible
            placement; entries with ``x < 0`` give meaningless values the caller masks).
        paper: also the :data:`PAPER_TERMS` (False: the :data:`TERMS` alone, all that the
            ``"ours"`` scheme reads).

    Returns:
        ``{"contact", "gap", "height", "orient"}`` (+ :data:`PAPER_TERMS`), each ``(B, A)``
        float.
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
    hw = bank.shapes[ore[:, None], kk]  # (B, A, 2)
    h, w = hw[..., 0], hw[..., 1]
    out = {
        "contact": contact_edges / per,
        "gap": torch.clamp(holes / area, max=1.0),
        "height": (xx.float() + h.float()) / L,
        "orient": bank.bottom_fill[ore[:, None], kk],
    }
    if not paper:
        return out
    # Eq. 7 as written: window sums over the box (m_ref) and the box grown by one (m_outer)
    ar = torch.arange(s + 2, device=bins.device)
    r_in = ar[None, None, :] < (h + 2)[..., None]  # (B, A, s+2): rows x-1 .. x+h
    c_in = ar[None, None, :] < (w + 2)[..., None]
    outer = r_in[..., :, None] & c_in[..., None, :]
    inner = ((ar[None, None, :] >= 1) & (ar[None, None, :] <= h[..., None]))[..., :, None] & (
        (ar[None, None, :] >= 1) & (ar[None, None, :] <= w[..., None])
    )[..., None, :]
    occ = win[:, :, 0]
    sum_outer = (occ * outer).sum(dim=(-1, -2))
    sum_ref = (occ * inner).sum(dim=(-1, -2))
    fill = bank.bottom_fill[ore] * bank.unique[ore]  # (B, 4)
    out["paper_gap"] = (holes > 0).float()
    out["paper_prox"] = (h + w + 1).float() - sum_outer + area
    out["paper_ori"] = (out["orient"] < fill.max(dim=1).values[:, None] - 1e-6).float()
    out["paper_height"] = (L - xx - h).float()
    out["paper_fit"] = sum_ref - area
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
    """Eq. 7: the weighted sum of the terms of ``cfg.scheme``.

    ``"ours"``: scaled by the density the ore adds; ``"paper"``: the terms are in cells, scaled
    by ``scale / bin_cells`` (plus ``w_fit`` times the density added). ``area`` broadcasts
    against the terms (``(B, 1)`` for ``(B, A)`` terms).
    """
    if not cfg.reads_terms:
        return cfg.scale * (area / bin_cells) * cfg.w_fit
    if cfg.scheme == "paper":
        cells = (
            cfg.w_fit * area
            - cfg.paper_gap * terms["paper_gap"]
            - cfg.paper_prox * terms["paper_prox"]
            - cfg.paper_ori * terms["paper_ori"]
            - cfg.paper_height * terms["paper_height"]
            + cfg.paper_fit * terms["paper_fit"]
        )
        return cfg.scale * cells / bin_cells
    shaped = (
        cfg.w_fit
        + cfg.w_contact * terms["contact"]
        + cfg.w_height * terms["height"]
        + cfg.w_orient * terms["orient"]
        - cfg.w_gap * terms["gap"]
    )
    return cfg.scale * (area / bin_cells) * shaped


#: The named reward configurations. ``"paper"``'s weights: the best of the greedy-reward sweep
#: on library 1 (``benchmarks/reward_sweep.py``; docs/core.md has the numbers).
REWARD_CONFIGS: dict[str, RewardConfig] = {
    "ours": RewardConfig(),
    "paper": RewardConfig(
        w_fit=0.0,
        scheme="paper",
        paper_gap=1.0,
        paper_prox=1.0,
        paper_ori=2.0,
        paper_height=0.0,
        paper_fit=1.0,
    ),
    "area": RewardConfig.area_only(),
}
