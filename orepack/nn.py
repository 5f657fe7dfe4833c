"""The actor-critic network of the paper (§3.2.4, Fig. 5), with ablation switches.

Shapes: ``B`` states, a bin of ``L x W`` cells, ``A = 4W`` actions ``a = k*W + y``.

Shared encoder
    * **BFV** (bin feature vector): the bin ``(B, 1, L, W)`` through two 3x3 convolutions, an
      adaptive average pool to ``pool x pool`` cells, and a two-layer tanh MLP. The paper's
      MLP reads the flattened conv output, which ties it to L and W; the adaptive pool is our
      departure so that one checkpoint runs on any bin size.
    * **OFV_i** (one feature vector per action, Eq. 8): column y of rotation k's NFM is read
      by a 1-D convolution along x. Departures, each so the network can see what decides a
      placement's quality: the 1-D convolution gets as input channels the column itself, its
      ``neighbours`` columns on either side (a ``(3, 1 + 2*neighbours)`` 2-D kernel is exactly
      a 1-D convolution along x over those stacked columns; outside the bin reads 1 =
      occupied, like the NFM), a one-hot of the landing row (the largest x with NFM = 0, where
      the env puts the ore: a function of the NFM column alone) and the row coordinate x/L.
      The column's feature map is then reduced over x by reading it at the landing row and by
      a max pool (no layer tied to L). Without these, the values beside the landing row that
      measure contact with the neighbours are not visible to a 1-column convolution.
    * **OP-2s**: the next ore's 4 NFMs (computed on the current bin, as the env gives them) go
      through their own column encoder; their OFVs are pooled (max and mean over the next
      ore's feasible actions) into a next-ore vector that joins the actor's context and the
      critic's input, and, per column y, the max over the next ore's rotations of its OFV at
      y joins OFV_i of every current action at y (what a placement at y takes away from the
      next ore). The paper says only that the next ore's NFM is an extra input.

Critic (Eq. 9): a bidirectional LSTM over the sequence ``[BFV; OFV_i; mask_i]``. Departure:
the paper's sequence runs over the 4W actions; ours runs over the W columns, each element
holding the four actions at that column (``[BFV; OFV_{0..3,y}; mask_{0..3,y}]``, projected to
``lstm_hidden`` features): the same inputs in a 4x shorter sequence, which made the critic
4x cheaper (the LSTM is sequential and dominated training time on the CPU). Its two final
hidden states -> linear -> V(s) (the paper does not say how the sequence is reduced).

Actor (Eq. 10-12, context-based attention, read as additive attention): context
``c = tanh(W_c [BFV; next])`` (Eq. 10), score ``u_i = v^T tanh(W_o OFV_i + W_q c)`` (Eq. 11),
``pi = softmax(u masked)`` (Eq. 12). Masked logits are replaced by ``MASK_LOGIT`` (a large
finite negative number) with ``torch.where``, so no NaN appears and masked actions have
probability 0 and add exactly 0 to the entropy.

Ablations: ``use_nfm=False`` feeds the bin's columns (with the same neighbour channels) and
the raw rotated ore matrix (encoded by a small conv + pool and added to every column's
features) instead of the NFM (no landing row is known then: the column is max- and
mean-pooled); ``use_attention=False`` replaces the attention head by a plain per-action tanh
MLP on OFV_i alone (the actor then ignores the bin context).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "NetConfig",
    "Encoder",
    "ActorCritic",
    "QNetwork",
    "Output",
    "MASK_LOGIT",
    "masked_logits",
    "masked_entropy",
    "landing_rows",
]

MASK_LOGIT = -1e8
"""Logit given to a masked action (finite: softmax stays NaN-free even if all are masked)."""


@dataclass(frozen=True)
class NetConfig:
    """Network sizes and switches (saved in every checkpoint)."""

    channels: int = 16
    """width of the convolutions (bin and column encoders)"""
    pool: int = 4
    """the bin's conv map is average-pooled to pool x pool cells before the MLP"""
    bfv_dim: int = 64
    """size of the bin feature vector"""
    ofv_dim: int = 32
    """size of each action's feature vector"""
    neighbours: int = 1
    """NFM columns on each side of y given to the column encoder"""
    lstm_hidden: int = 16
    """hidden size of each direction of the critic's bi-LSTM"""
    attn_dim: int = 32
    """size of the attention space"""
    next_ore: bool = False
    """OP-2s: the next ore's NFMs are an input"""
    use_nfm: bool = True
    """False: the raw ore matrix replaces the NFM (ablation)"""
    use_attention: bool = True
    """False: a plain per-action MLP head replaces the attention (ablation)"""

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> NetConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown network option(s): {', '.join(sorted(unknown))}")
        return cls(**d)


@dataclass
class Output:
    logits: torch.Tensor  # (B, A) masked logits
    value: torch.Tensor | None  # (B,) critic's value (None when not asked for)
    q: torch.Tensor | None = None  # (B, A) Q-values (DQN heads only)


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Replace the logits of masked actions by ``MASK_LOGIT`` (no in-place write, no -inf)."""
    return torch.where(mask, logits, torch.full_like(logits, MASK_LOGIT))


def masked_entropy(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Entropy of the masked softmax; masked actions contribute exactly 0."""
    logp = torch.log_softmax(logits, dim=-1)
    p = logp.exp()
    return -torch.where(mask, p * logp, torch.zeros_like(p)).sum(-1)


def landing_rows(nfm: torch.Tensor) -> torch.Tensor:
    """``(..., L, W)`` NFM -> ``(..., W)`` long: the largest x with NFM = 0, -1 where none."""
    L = nfm.shape[-2]
    feas = nfm <= 1e-6
    ar = torch.arange(L, device=nfm.device).view(L, 1)
    return torch.where(feas, ar, torch.full_like(ar, -1)).amax(dim=-2)


class ColumnEncoder(nn.Module):
    """One feature vector per (rotation, column) from the NFM (see the module docstring).

    A 1-D convolution along x (two layers, kernel 3) over the column and its neighbours is read
    at the landing row x*. Only its value there is used, so it is computed on the
    ``2*radius + 1`` rows around x* (the same numbers, a fraction of the work: this is what
    keeps a 60x60 decision within a few ms). The column's mean over x joins as a summary.
    """

    radius = 2  # two kernel-3 convolutions see x* - 2 .. x* + 2

    def __init__(self, cfg: NetConfig):
        super().__init__()
        c, n = cfg.channels, cfg.neighbours
        self.n = n
        self.cin = 2 * n + 2  # 2n+1 columns + the row coordinate
        # the two kernel-3 1-D convolutions, evaluated only where they are read (three rows of
        # the first, one of the second) as matmuls: the same function as nn.Conv1d, without
        # the per-call overhead of tens of thousands of length-5 convolutions
        self.conv1 = nn.Linear(3 * self.cin, c)
        self.conv2 = nn.Linear(3 * c, c)
        self.out = nn.Linear(c + 2 * n + 2, cfg.ofv_dim)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        """``maps (B, R, L, W)`` NFMs -> ``(B, R*W, ofv_dim)`` (R = 4 rotations)."""
        B, R, L, W = maps.shape
        n, r = self.n, self.radius
        k = 2 * n + 1
        land = landing_rows(maps)  # (B, R, W)
        feasible = land >= 0
        x0 = land.clamp(min=0)
        # outside the bin reads 1 = occupied, like the NFM's own outside cells
        pad = F.pad(maps, (n, n, r, r), value=1.0)  # (B, R, L+2r, W+2n)
        cols = pad.unfold(-1, k, 1)  # (B, R, L+2r, W, k), a view
        rows = x0[:, :, None, :] + torch.arange(2 * r + 1, device=maps.device).view(1, 1, -1, 1)
        win = torch.gather(cols, 2, rows[..., None].expand(B, R, 2 * r + 1, W, k))  # (B,R,5,W,k)
        coord = (rows.float() - r) / max(L - 1, 1)  # (B, R, 5, W)
        x = torch.cat([win, coord[..., None]], dim=-1).permute(0, 1, 3, 2, 4)  # (B, R, W, 5, cin)
        x3 = torch.cat([x[..., i : i + 3, :].flatten(-2)[..., None, :] for i in range(3)], dim=-2)
        h = torch.relu(self.conv1(x3))  # (B, R, W, 3, c): rows x*-1, x*, x*+1
        h = torch.relu(self.conv2(h.flatten(-2)))  # (B, R, W, c): row x*
        summary = pad[:, :, r : r + L].mean(dim=2).unfold(-1, k, 1)  # column means (B, R, W, k)
        f = torch.cat([h, summary, feasible[..., None].float()], dim=-1).reshape(B, R * W, -1)
        return torch.tanh(self.out(f))


class MapColumnEncoder(nn.Module):
    """The use_nfm=False ablation: the bin's columns (with neighbours and the row coordinate)
    through the same 1-D convolution along x, over the whole column (no landing row is known
    without the NFM), plus the rotated ore's encoding; reduced over x by mean and max pools."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        c, n = cfg.channels, cfg.neighbours
        self.n = n
        self.conv1 = nn.Conv2d(2, c, kernel_size=(3, 1 + 2 * n), padding=(1, 0))
        self.conv2 = nn.Conv2d(c, c, kernel_size=(3, 1), padding=(1, 0))
        self.ore_conv = nn.Conv2d(1, c, 3, padding=1)
        self.ore_out = nn.Linear(c, c)
        self.out = nn.Linear(2 * c, cfg.ofv_dim)

    def forward(self, bins: torch.Tensor, ore: torch.Tensor) -> torch.Tensor:
        """``bins (B, L, W)``, ``ore (B, 4, s, s)`` rotations -> ``(B, 4W, ofv_dim)``."""
        B, L, W = bins.shape
        n, s = self.n, ore.shape[-1]
        e = torch.relu(self.ore_conv(ore.reshape(B * 4, 1, s, s))).amax(dim=(2, 3))
        e = self.ore_out(e)[:, :, None, None]  # (B*4, c, 1, 1)
        m = bins[:, None].expand(B, 4, L, W).reshape(B * 4, 1, L, W)
        coord = (torch.arange(L, device=bins.device, dtype=torch.float32) / max(L - 1, 1)).view(
            1, 1, L, 1
        )
        x = torch.cat(
            [F.pad(m, (n, n, 0, 0), value=1.0), F.pad(coord.expand(B * 4, 1, L, W), (n, n, 0, 0))],
            1,
        )
        h = torch.relu(self.conv1(x) + e)
        h = torch.relu(self.conv2(h))  # (B*4, c, L, W)
        f = torch.cat([h.mean(dim=2), h.amax(dim=2)], dim=1)  # (B*4, 2c, W)
        f = f.reshape(B, 4, -1, W).permute(0, 1, 3, 2).reshape(B, 4 * W, -1)
        return torch.tanh(self.out(f))


class Encoder(nn.Module):
    """The shared encoder: context ``(B, ctx_dim)`` (BFV [+ next-ore vector]) and OFV ``(B, A, d)``."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg.channels
        # BFV
        # strided from the first layer: the BFV is a coarse summary of the bin (the per-action
        # detail comes from the NFM columns), and full-resolution convs dominated training time
        self.bin_conv1 = nn.Conv2d(1, c, 4, stride=2, padding=1)
        self.bin_conv2 = nn.Conv2d(c, c, 3, stride=2, padding=1)
        self.bin_mlp = nn.Sequential(
            nn.Linear(c * cfg.pool * cfg.pool, cfg.bfv_dim),
            nn.Tanh(),
            nn.Linear(cfg.bfv_dim, cfg.bfv_dim),
            nn.Tanh(),
        )
        # OFV
        self.columns = ColumnEncoder(cfg) if cfg.use_nfm else MapColumnEncoder(cfg)
        d = cfg.ofv_dim
        self.ctx_dim = cfg.bfv_dim
        if cfg.next_ore:
            self.next_columns = ColumnEncoder(cfg)
            self.next_mix = nn.Linear(2 * d, d)
            self.ctx_dim += 2 * d

    def forward(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """-> context ``(B, ctx)`` (BFV, plus the next-ore vector in OP-2s) and OFV ``(B, A, d)``."""
        cfg = self.cfg
        b = obs["bin"].float()
        B, L, W = b.shape
        h = torch.relu(self.bin_conv1(b[:, None]))
        h = torch.relu(self.bin_conv2(h))
        h = F.adaptive_avg_pool2d(h, cfg.pool).flatten(1)
        ctx = self.bin_mlp(h)
        if cfg.use_nfm:
            ofv = self.columns(obs["nfm"].float())
        else:
            ofv = self.columns(b, obs["ore"].float())  # ore: (B, 4, s, s) raw rotations
        if cfg.next_ore:
            nn_ = obs["next_nfm"].float()
            nofv = self.next_columns(nn_)  # (B, 4W, d)
            nmask = (nn_ <= 1e-6).any(dim=2).reshape(B, 4 * W)  # next ore's feasible actions
            d = nofv.shape[-1]
            big = torch.where(nmask[..., None], nofv, torch.full_like(nofv, -2.0))
            percol = big.reshape(B, 4, W, d).amax(dim=1)  # (B, W, d): best over its rotations
            n_max = percol.amax(dim=1)  # = the max over all its feasible actions
            n_max = torch.where(nmask.any(1, keepdim=True), n_max, torch.zeros_like(n_max))
            cnt = nmask.sum(1, keepdim=True).clamp(min=1)
            n_mean = (nofv * nmask[..., None]).sum(1) / cnt
            ctx = torch.cat([ctx, n_max, n_mean], dim=1)
            # per column y: the next ore's best feature at y, joined to OFV_i of every action at y
            # (next_mix on [OFV_i; percol_y], computed as two matmuls so the column part is
            # done once per column, not once per rotation)
            percol = torch.where(percol > -2.0, percol, torch.zeros_like(percol))
            w = self.next_mix.weight
            col_part = F.linear(percol, w[:, d:]).repeat(1, 4, 1)  # action a = k*W + y -> y
            ofv = torch.tanh(F.linear(ofv, w[:, :d], self.next_mix.bias) + col_part)
        return ctx, ofv


class ActorCritic(nn.Module):
    """The paper's actor-critic (module docstring); ``forward(obs, mask)`` -> :class:`Output`."""

    def __init__(self, cfg: NetConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or NetConfig()
        self.encoder = Encoder(cfg)
        d, ctx_in = cfg.ofv_dim, self.encoder.ctx_dim
        # critic
        # one sequence element per column y: [BFV; OFV of the 4 actions at y; their 4 mask bits],
        # projected to lstm_hidden features. The LSTM runs step by step, so a W-long sequence
        # (not 4W) of narrow inputs is what keeps the critic affordable on the CPU.
        self.lstm_in = nn.Linear(ctx_in + 4 * d + 4, cfg.lstm_hidden)
        self.lstm = nn.LSTM(cfg.lstm_hidden, cfg.lstm_hidden, batch_first=True, bidirectional=True)
        self.v_head = nn.Linear(2 * cfg.lstm_hidden, 1)
        # actor
        if cfg.use_attention:
            self.w_c = nn.Linear(ctx_in, cfg.attn_dim)
            self.w_q = nn.Linear(cfg.attn_dim, cfg.attn_dim, bias=False)
            self.w_o = nn.Linear(d, cfg.attn_dim)
            self.v_att = nn.Linear(cfg.attn_dim, 1, bias=False)
        else:
            self.mlp_head = nn.Sequential(
                nn.Linear(d, cfg.attn_dim), nn.Tanh(), nn.Linear(cfg.attn_dim, 1)
            )

    def encode(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        return self.encoder(obs)

    # ------------------------------------------------------------------ heads
    def actor_logits(self, ctx: torch.Tensor, ofv: torch.Tensor) -> torch.Tensor:
        if self.cfg.use_attention:
            c = torch.tanh(self.w_c(ctx))  # Eq. 10
            u = self.v_att(torch.tanh(self.w_o(ofv) + self.w_q(c)[:, None]))  # Eq. 11
        else:
            u = self.mlp_head(ofv)
        return u[..., 0]

    def critic(self, ctx: torch.Tensor, ofv: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        B, A, d = ofv.shape
        W = A // 4
        per_col = ofv.reshape(B, 4, W, d).permute(0, 2, 1, 3).reshape(B, W, 4 * d)
        m = mask.reshape(B, 4, W).transpose(1, 2).float()
        seq = torch.cat([ctx[:, None].expand(B, W, ctx.shape[1]), per_col, m], -1)
        _, (h, _) = self.lstm(
            torch.tanh(self.lstm_in(seq))
        )  # h: (2, B, H), the final states of both directions
        return self.v_head(torch.cat([h[0], h[1]], dim=-1))[:, 0]  # Eq. 9

    def forward(
        self, obs: dict[str, torch.Tensor], mask: torch.Tensor | None = None, value: bool = True
    ) -> Output:
        """Masked logits and (if ``value``) the state value.

        Args:
            obs: ``bin (B,L,W)``, ``nfm (B,4,L,W)`` (or ``ore (B,4,s,s)`` without NFM), and in
                OP-2s ``next_nfm (B,4,L,W)``.
            mask: ``(B, 4W)`` bool; defaults to ``obs["action_mask"]``.
        """
        if mask is None:
            mask = obs["action_mask"]
        mask = mask.bool()
        ctx, ofv = self.encode(obs)
        logits = masked_logits(self.actor_logits(ctx, ofv), mask)
        v = self.critic(ctx, ofv, mask) if value else None
        return Output(logits, v)


class QNetwork(nn.Module):
    """The DQN family's Q-network on the same encoder (``dueling`` adds the value stream).

    Q_i = MLP([c; OFV_i]) per action (plain), or V(s) + A_i - mean_j A_j (dueling, with V from
    the context). No mask: the DQN learners of the paper choose among all 4W actions.
    """

    def __init__(self, cfg: NetConfig | None = None, dueling: bool = False):
        super().__init__()
        self.cfg = cfg = cfg or NetConfig()
        self.encoder = Encoder(cfg)
        ctx_in = self.encoder.ctx_dim
        self.dueling = dueling
        self.adv = nn.Sequential(
            nn.Linear(ctx_in + cfg.ofv_dim, cfg.attn_dim), nn.Tanh(), nn.Linear(cfg.attn_dim, 1)
        )
        if dueling:
            self.val = nn.Sequential(
                nn.Linear(ctx_in, cfg.attn_dim), nn.Tanh(), nn.Linear(cfg.attn_dim, 1)
            )

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        ctx, ofv = self.encoder(obs)
        B, A, _ = ofv.shape
        a = self.adv(torch.cat([ctx[:, None].expand(B, A, ctx.shape[1]), ofv], -1))[..., 0]
        if self.dueling:
            return self.val(ctx) + a - a.mean(dim=1, keepdim=True)
        return a
