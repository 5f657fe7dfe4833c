"""The after-state agent: inputs built per candidate placement, and the network that scores them.

Inputs (:func:`build_inputs`, batched over B bins; all candidates of all bins in one batch):
for each bin, its top-K feasible placements of the current ore by edges in contact (ties
bottom-left; K = ``AgentConfig.top_k``, 12, as expectimax-contact), and for each candidate

* four maps ``(4, L, W)``: the bin after the placement; the placed ore's cells; the share of
  the pool's ore rotations that fit with their corner at each cell of the after-state (the
  pool's no-fit matrices on the after-state, pooled); the same for the known next ore (OP-2s;
  zeros when the next ore is not known);
* with ``inputs="v2"`` or ``"v3"`` (:data:`INPUTS`) two more maps, what the pool can still fill
  (:func:`orepack.candidates.after_coverage`): the cells that some fitting position of some
  rotation of some pool ore covers, and the **dead** cells (empty and covered by none: never
  fillable); and three more features: the cells the placement kills (dead after minus dead
  before), the same relative to the bin's best candidate, and the after-state's dead share;
  v2 counts the cells killed over 8, v3 in the pool's mean ore area (:data:`KILLED_UNIT`);
* ``N_FEATS`` cheap features a conv learns slowly: the current ore's edges in contact (share
  of its perimeter and count), enclosed one-cell holes, landing height, its area; the pool's
  mean best next-ore contact on the after-state and the share of pool ores that still fit; a
  "next ore known" flag, the known next ore's best contact and whether it fits; the
  lookahead score (edges now + next-ore term) and both relative to the bin's best candidate.

The network (:class:`AfterStateNet`): a conv encoder shared by all candidates (strided 3x3
convs, global mean+max pooling: no layer is tied to L or W), joined with the encoded
features into a candidate embedding; a pointer (additive attention) scores each candidate
against the bin's context (the mean of its candidates' embeddings); the value head reads a
candidate's embedding and predicts the packing density still to come after that after-state
(the final PD minus the after-state's PD). One set of weights plays OP-1s and OP-2s: the
"next ore known" inputs are zero in OP-1s.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..candidates import Candidates, OreBank, after_coverage, after_terms, expand

__all__ = [
    "AgentConfig",
    "AfterStateNet",
    "Inputs",
    "build_inputs",
    "widen",
    "INPUTS",
    "N_FEATS",
    "N_MAPS",
]

N_MAPS = 4
N_FEATS = 14
#: the input sets: (maps, features) of each. "v1": the maps and features above; "v2": + the
#: coverage and dead-cell maps and the three dead-cell features, the cells killed over 8;
#: "v3": the same inputs, the cells killed counted in the pool's mean ore area (ores' worth of
#: cells: the same scale on a 20x20 bin of 4-cell ores and a 60x60 bin of 130-cell ones)
INPUTS = {"v1": (N_MAPS, N_FEATS), "v2": (N_MAPS + 2, N_FEATS + 3), "v3": (N_MAPS + 2, N_FEATS + 3)}

#: what the cells killed are divided by in each input set (the pool's mean ore area: "area")
KILLED_UNIT = {"v2": 8.0, "v3": "area"}


@dataclass(frozen=True)
class AgentConfig:
    channels: int = 16
    """conv channels of the first layer (the second has twice as many)"""
    hidden: int = 64
    """candidate embedding size"""
    top_k: int = 12
    """candidates per decision: the top-K feasible placements by edges in contact"""
    inputs: str = "v1"
    """the input set (:data:`INPUTS`; checkpoints written before it existed are "v1")"""

    def __post_init__(self):
        if self.inputs not in INPUTS:
            raise ValueError(f"inputs must be one of {', '.join(INPUTS)}, not {self.inputs!r}")

    @property
    def n_maps(self) -> int:
        return INPUTS[self.inputs][0]

    @property
    def n_feats(self) -> int:
        return INPUTS[self.inputs][1]

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> AgentConfig:
        return cls(**d)


@dataclass
class Inputs:
    cand: Candidates
    maps: torch.Tensor  # (C, 4, L, W) float
    feats: torch.Tensor  # (C, N_FEATS) float
    expert: torch.Tensor  # (C,) float: lookahead score (edges now + next term), bl tie-break
    area: torch.Tensor  # (C,) float: the placed ore's area / bin cells


def _segment_max(v: torch.Tensor, seg: torch.Tensor, n: int) -> torch.Tensor:
    out = torch.full((n,), -1e9, dtype=v.dtype)
    return out.scatter_reduce(0, seg, v, reduce="amax", include_self=True)


def build_inputs(
    bins: torch.Tensor,
    bank: OreBank,
    ore: torch.Tensor,
    nxt: torch.Tensor,
    landing: torch.Tensor,
    mask: torch.Tensor,
    top_k: int = 16,
    inputs: str = "v1",
) -> Inputs:
    """Candidates and the agent's inputs for B bins.

    Args:
        bins: ``(B, L, W)``; ore: ``(B,)`` bank index of the current ore; nxt: ``(B,)`` bank
            index of the known next ore or -1 (OP-1s, or none); landing ``(B, 4, W)``,
            mask ``(B, 4W)`` of the current ore.
        inputs: the input set (:data:`INPUTS`, the network's ``cfg.inputs``).
    """
    B, L, W = bins.shape
    c = expand(bins, bank, ore, landing, mask, top_k)
    C = len(c)
    pool = tuple(bank.pool)
    nxt_c = nxt[c.env]
    known = nxt_c >= 0
    shown = torch.unique(nxt_c[known]).tolist()
    # the per-ore fit maps only of the known next ores (the pool's total map is always there)
    t = after_terms(bins, c, bank, pool, map_ores=tuple(j for j in shown if j < len(pool)))
    best, fits = t.best, t.fits
    pool_best = best.mean(dim=1) if C else torch.zeros(0)
    pool_fit = fits.float().mean(dim=1) if C else torch.zeros(0)
    kbest = torch.zeros(C)
    kfit = torch.zeros(C)
    kmap = torch.zeros(C, L, W)
    for j in shown:
        ki = (nxt_c == j).nonzero()[:, 0]
        if j < len(pool):  # a pool ore: its terms are among the pool's
            kb, kf, km = best[ki, j], fits[ki, j], t.fitmap(j)[ki]
        else:  # an ore outside the pool, shown by a caller
            tj = after_terms(bins, c, bank, (j,))
            kb, kf, km = tj.best[ki, 0], tj.fits[ki, 0], tj.fitmap()[ki]
        kbest[ki], kfit[ki], kmap[ki] = kb, kf.float(), km
    fmap = t.fitmap()
    kn = known.float()
    score = c.edges + torch.where(known, kbest, pool_best)
    per = bank.bank.perimeters[c.ore, c.k]
    area = bank.bank.areas[c.ore]
    best_e = _segment_max(c.edges, c.env, B)[c.env]
    best_s = _segment_max(score, c.env, B)[c.env]
    feats = torch.stack(
        [
            c.edges / per,
            c.edges / 8,
            c.holes / 2,
            c.height,
            area / 16,
            pool_best / 8,
            pool_fit,
            kn,
            kbest / 8,
            kfit,
            score / 16,
            (c.edges - best_e) / 4,
            (score - best_s) / 4,
            c.x.float() / L,
        ],
        dim=1,
    )
    maps = [c.after, c.cells, fmap, kmap]
    if inputs in KILLED_UNIT:
        cov = after_coverage(bins, c, bank, pool, fit_b=t.fit_bins)
        dead0 = cov.before  # (B,) the bins' own dead cells
        dead = cov.dead_count
        killed = dead - dead0[c.env]
        least = -_segment_max(-killed, c.env, B)[c.env]
        unit = KILLED_UNIT[inputs]
        if unit == "area":
            unit = float(bank.bank.areas[list(pool)].float().mean()) if pool else 1.0
        extra = [killed / unit, (killed - least) / unit, dead / (L * W) * 4]
        feats = torch.cat([feats, torch.stack(extra, dim=1)], dim=1)
        maps += [cov.covered.float(), cov.dead.float()]
    maps = torch.stack(maps, dim=1)
    tie = c.bl.double() / float(4 * W * L + 1)
    return Inputs(c, maps, feats, (score.double() + 1e-6 * tie).float(), area / (L * W))


class AfterStateNet(nn.Module):
    """Scores candidate placements from their after-states; a value head per after-state."""

    def __init__(self, cfg: AgentConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or AgentConfig()
        ch, h = cfg.channels, cfg.hidden
        self.conv1 = nn.Conv2d(cfg.n_maps, ch, 3, stride=2, padding=1)
        self.conv2 = nn.Conv2d(ch, 2 * ch, 3, stride=2, padding=1)
        self.conv_out = nn.Linear(4 * ch, h)
        self.feat = nn.Sequential(nn.Linear(cfg.n_feats, h), nn.ReLU(), nn.Linear(h, h))
        self.mix = nn.Sequential(nn.ReLU(), nn.Linear(2 * h, h), nn.ReLU())
        self.w_cand = nn.Linear(h, h, bias=False)
        self.w_ctx = nn.Linear(h, h)
        self.v = nn.Linear(h, 1, bias=False)
        self.value_head = nn.Sequential(nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 1))

    def embed(self, maps: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """``(C, 4, L, W)`` maps (walls pad with 1 in the after-state channel), ``(C, F)``
        features -> ``(C, hidden)`` candidate embeddings."""
        x = maps.float()
        # outside the bin is wall: pad the after-state with ones before each conv
        x = F.pad(x, (1, 1, 1, 1))
        x[:, 0, 0, :] = 1
        x[:, 0, -1, :] = 1
        x[:, 0, :, 0] = 1
        x[:, 0, :, -1] = 1
        x = F.relu(F.conv2d(x, self.conv1.weight, self.conv1.bias, stride=2))
        x = F.relu(self.conv2(x))
        pooled = torch.cat([x.mean(dim=(2, 3)), x.amax(dim=(2, 3))], dim=1)
        return self.mix(torch.cat([self.conv_out(pooled), self.feat(feats)], dim=1))

    def forward(
        self, maps: torch.Tensor, feats: torch.Tensor, env: torch.Tensor, n_env: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits ``(C,)`` (softmax within each bin's candidates) and values ``(C,)`` of the
        after-states (PD still to come)."""
        e = self.embed(maps, feats)
        ctx = torch.zeros(n_env, e.shape[1], dtype=e.dtype).index_add_(0, env, e)
        cnt = torch.zeros(n_env, dtype=e.dtype).index_add_(
            0, env, torch.ones_like(env, dtype=e.dtype)
        )
        ctx = ctx / cnt.clamp(min=1)[:, None]
        logits = self.v(torch.tanh(self.w_cand(e) + self.w_ctx(ctx)[env]))[:, 0]
        value = self.value_head(e)[:, 0]
        return logits, value


def widen(net: AfterStateNet, inputs: str = "v2") -> AfterStateNet:
    """A network of the input set ``inputs`` that scores every candidate as ``net`` does: its
    weights copied, those of the new maps and features zero (a warm start for learning what
    the new inputs add). From v2 to v3 (the same inputs, the cells killed in another unit)
    every weight is copied: the scores agree where the pool's mean ore area is 8 cells."""
    cfg = AgentConfig(**{**net.cfg.to_json(), "inputs": inputs})
    out = AfterStateNet(cfg)
    sd = net.state_dict()
    mine = out.state_dict()
    for k, v in sd.items():
        w = torch.zeros_like(mine[k])
        w[tuple(slice(0, n) for n in v.shape)] = v
        mine[k] = w
    out.load_state_dict(mine)
    return out


def segment_log_softmax(logits: torch.Tensor, env: torch.Tensor, n_env: int) -> torch.Tensor:
    """log-softmax of ``logits`` within each segment ``env``."""
    mx = torch.full((n_env,), -1e30, dtype=logits.dtype).scatter_reduce(
        0, env, logits.detach(), reduce="amax", include_self=True
    )
    z = logits - mx[env]
    s = torch.zeros(n_env, dtype=logits.dtype).index_add_(0, env, z.exp())
    return z - s.log()[env]
