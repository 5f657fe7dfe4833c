"""The ``agent`` policy: the after-state network behind the Policy protocol, with optional
decision-time search.

``make_agent(library, instance, bin, mode, search=0)`` loads the embedded checkpoint
(``orepack/models/agent-library1.json``) or ``checkpoint=PATH``. One set of weights plays
OP-1s and OP-2s (the "next ore known" inputs are zero in OP-1s) on any bin size.

``search=N`` (N > 0): decision-time search over the network's top-N candidates, of one of
two kinds (``search_kind``):

* ``"rollout"`` (the default): each candidate's after-state is played out by greedy-contact
  (:mod:`orepack.playouts`) on ``rollouts`` (8) sampled ore futures, the same futures
  for every candidate (in OP-2s each starts with the known next ore), to the end of the
  episode or for ``horizon`` placements (``"auto"``, the default: to the end on bins of up to
  ``AUTO_CELLS`` cells, ``AUTO_HORIZON`` placements on larger ones); the candidate with the
  best mean PD at the playouts' end is played, only if it beats the network's own choice by
  more than ``margin`` (``DEFAULT_MARGIN``, half a PD point). The futures are drawn from a
  generator seeded by :meth:`AgentPolicy.reset`.
* ``"value"``: expectimax, ``Q(c) = area(c) + E_next[max_p (area(p) + V(after(c, p)))]``:
  in OP-2s the next ore is the known one; in OP-1s a chance node averages over the pool's
  ores (an ore that fits nowhere contributes ``V(after(c))``, it would be set aside). The
  next ore's placements p are its top ``leaf_k`` (4) by edges in contact, ``V`` is the
  value head (the density still to come, with the ore after that unknown).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..candidates import OreBank, observed, pool_bank
from ..errors import OrepackError
from ..nfm import landing_from_counts, mask_from_landing, overlap_counts
from ..ores import Library
from ..playouts import BASES, Rollouts, sample_streams
from ..policies.base import Decision, decision
from .checkpoint import load_agent
from .net import AfterStateNet, build_inputs

__all__ = ["AgentPolicy", "make_agent", "DEFAULT_AGENT", "search_values"]

SEARCH_KINDS = ("rollout", "value")

#: ``horizon="auto"``: playouts to the end of the episode on bins of at most AUTO_CELLS cells,
#: cut after AUTO_HORIZON placements on larger ones (the decision budget: with the compiled
#: playouts a 60x60 search to the end takes 3x greedy-contact's decision; docs/agent.md)
AUTO_CELLS = 4096
AUTO_HORIZON = 6
#: rollout search plays a candidate other than the network's choice only when its mean playout
#: PD is higher by more than this (half a PD point; docs/agent.md has the screen behind it)
DEFAULT_MARGIN = 0.005


def parse_horizon(v: str) -> int | str:
    """A horizon as typed (CLI, benchmark specs): a number of placements >= 1, ``auto`` or
    ``end`` (to the end of the episode).

    Raises:
        ValueError: anything else.
    """
    if v in ("auto", "end"):
        return v
    try:
        n = int(v)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"expected a number of placements >= 1, auto or end, got {v!r}")
    return n


DEFAULT_AGENT = Path(__file__).resolve().parent.parent / "models" / "agent-library1.json"


def _segment_argmax(v: torch.Tensor, seg: torch.Tensor, n: int) -> torch.Tensor:
    mx = torch.full((n,), -1e30, dtype=v.dtype).scatter_reduce(
        0, seg, v, reduce="amax", include_self=True
    )
    hit = (v >= mx[seg]).nonzero()[:, 0]
    out = torch.full((n,), -1, dtype=torch.long)
    return out.scatter_reduce(0, seg[hit], hit, reduce="amin", include_self=False)


def search_values(
    net: AfterStateNet,
    bank: OreBank,
    after: torch.Tensor,
    area: torch.Tensor,
    value: torch.Tensor,
    next_ore: int,
    leaf_k: int = 4,
) -> torch.Tensor:
    """Q of candidates with after-states ``after (N, L, W)``, placed areas ``area (N,)`` (as a
    share of the bin) and values ``value (N,)`` (density to come): expectimax over the next ore
    (``next_ore`` >= 0: that one; -1: the pool, uniform), leaves scored by the value head."""
    N, L, W = after.shape
    ores = [next_ore] if next_ore >= 0 else list(bank.pool)
    M = len(ores)
    bins = after.repeat_interleave(M, dim=0)  # (N*M, L, W): candidate-major
    j = torch.tensor(ores, dtype=torch.long).repeat(N)
    counts = overlap_counts(bins, bank.kernels[j])
    land = landing_from_counts(counts)
    mask = mask_from_landing(land, bank.bank.unique[j])
    inp = build_inputs(bins, bank, j, torch.full_like(j, -1), land, mask, leaf_k, net.cfg.inputs)
    c = inp.cand
    best = torch.zeros(N * M)
    fits = c.count > 0
    if len(c):
        _, v = net(inp.maps, inp.feats, c.env, N * M)
        q_leaf = inp.area + v / 10
        pick = _segment_argmax(q_leaf, c.env, N * M)
        ok = pick >= 0
        best[ok] = q_leaf[pick[ok]]
    rest = value.repeat_interleave(M)  # an ore that fits nowhere is set aside
    best = torch.where(fits, best, rest)
    return area + best.reshape(N, M).mean(dim=1)


class AgentPolicy:
    """The after-state agent playing by the Policy protocol.

    Args:
        net: the network; bank: the kernel bank of the pool the env draws from;
        mode: ``"op1s"`` (the next ore is hidden from the network) or ``"op2s"``;
        search: N > 0 for decision-time expectimax over the top-N candidates.
    """

    modes: tuple[str, ...] = ("op1s", "op2s")

    def __init__(
        self,
        net: AfterStateNet,
        bank: OreBank,
        mode: str = "op1s",
        search: int = 0,
        leaf_k: int = 4,
        name: str = "agent",
        search_kind: str = "rollout",
        rollouts: int = 8,
        horizon: int | str | None = "auto",
        base: str = "greedy-contact",
        margin: float = DEFAULT_MARGIN,
    ):
        if mode not in ("op1s", "op2s"):
            raise OrepackError(f"mode must be op1s or op2s, not {mode!r}")
        if search < 0:
            raise OrepackError(f"search must be >= 0, not {search}")
        if search_kind not in SEARCH_KINDS:
            raise OrepackError(
                f"search kind must be one of {', '.join(SEARCH_KINDS)}, not {search_kind!r}"
            )
        if rollouts < 1:
            raise OrepackError(f"rollouts must be >= 1, not {rollouts}")
        if horizon == "end":
            horizon = None
        if (
            horizon != "auto"
            and horizon is not None
            and (isinstance(horizon, (str, bool)) or horizon < 1)
        ):
            raise OrepackError(
                f"horizon must be >= 1, 'auto', 'end' or None (to the end), not {horizon!r}"
            )
        self.net, self.bank, self.mode, self.search, self.leaf_k = net, bank, mode, search, leaf_k
        self.search_kind, self.rollouts, self.horizon = search_kind, rollouts, horizon
        self.margin = float(margin)
        self.name = name if not search else f"{name} (search {search}, {search_kind})"
        self.notes: list[str] = []
        if base not in BASES:
            raise OrepackError(f"rollout base must be one of {', '.join(BASES)}, not {base!r}")
        self._roll = Rollouts(bank, base) if search and search_kind == "rollout" else None
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        # the sampled futures of rollout search: reproducible per episode seed
        self._rng = np.random.default_rng([0 if seed is None else seed, 0x5EA])

    def decide(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Decision:
        mask = np.asarray(obs["action_mask"]).astype(bool)
        A = mask.shape[0]
        probs = np.zeros(A)
        scores = np.full(A, -np.inf)
        if not mask.any():
            return Decision(action=0, probabilities=probs, scores=scores)
        with torch.inference_mode():
            L, W = np.asarray(obs["bin"]).shape
            bins, landing, ore, m = observed(obs, info, self.bank)
            nm = info.get("next_ore_matrix") if self.mode == "op2s" else None
            nxt = torch.tensor([self.bank.index(nm) if nm is not None else -1])
            inp = build_inputs(
                bins, self.bank, ore, nxt, landing, m, self.net.cfg.top_k, self.net.cfg.inputs
            )
            c = inp.cand
            logits, value = self.net(inp.maps, inp.feats, c.env, 1)
            p = torch.softmax(logits, dim=0)
            act = c.action.numpy()
            probs[act] = p.numpy()
            scores[act] = logits.numpy()
            best = int(torch.argmax(logits))
            extra: dict[str, Any] = {}
            if self.search and len(c) > 1 and self.search_kind == "rollout":
                top = torch.topk(logits, min(self.search, len(c))).indices
                q = self._rollout_values(c.after[top], int(nxt[0]))
                i = int(torch.argmax(q))
                # leave the network's choice only for a gain larger than the margin
                best = int(top[i] if q[i] - q[0] > self.margin else top[0])
                extra["search_q"] = {
                    int(c.action[t]): float(v) for t, v in zip(top, q, strict=True)
                }
            elif self.search and len(c) > 1:
                top = torch.topk(logits, min(self.search, len(c))).indices
                q = search_values(
                    self.net,
                    self.bank,
                    c.after[top],
                    inp.area[top],
                    value[top] / 10,
                    int(nxt[0]),
                    self.leaf_k,
                )
                best = int(top[int(torch.argmax(q))])
                extra["search_q"] = {
                    int(c.action[t]): float(v) for t, v in zip(top, q, strict=True)
                }
            pd_now = float(bins.sum()) / (L * W)
            v = pd_now + float(inp.area[best]) + float(value[best]) / 10
        return decision(
            obs, info, int(act[best]), probabilities=probs, value=v, scores=scores, extra=extra
        )

    def stream_length(self, L: int, W: int) -> int:
        """Ores drawn per sampled future: enough to fill the bin twice with the pool's
        smallest ore, + 64 set aside."""
        areas = self.bank.bank.areas[self.bank.pool]
        return 2 * int(np.ceil(L * W / float(areas.min()))) + 64

    def horizon_for(self, L: int, W: int) -> int | None:
        """The playouts' horizon on an LxW bin (None: to the end of the episode);
        ``"auto"``: to the end up to ``AUTO_CELLS`` cells, else ``AUTO_HORIZON``."""
        if self.horizon == "auto":
            return None if L * W <= AUTO_CELLS else AUTO_HORIZON
        return self.horizon

    def _rollout_values(self, after: torch.Tensor, next_ore: int) -> torch.Tensor:
        """Mean PD of each after-state ``(N, L, W)`` at the end of its playouts (the episode's
        end or the horizon) over ``self.rollouts`` sampled ore futures, the same futures for
        every candidate (the known next ore first in OP-2s)."""
        N, L, W = after.shape
        M = self.rollouts
        T = self.stream_length(L, W)
        first = next_ore if 0 <= next_ore < len(self.bank.pool) else -1
        streams = sample_streams(self._rng, len(self.bank.pool), M, T, first)
        pd = self._roll.run(
            after.repeat_interleave(M, dim=0), streams.repeat(N, 1), self.horizon_for(L, W)
        )
        return pd.reshape(N, M).mean(dim=1)


def make_agent(
    library: str | Library | None = None,
    instance: str | None = None,
    bin: tuple[int, int] | None = None,
    mode: str = "op1s",
    search: int = 0,
    checkpoint: str | Path | None = None,
    notice=None,
    search_kind: str = "rollout",
    rollouts: int = 8,
    horizon: int | str | None = "auto",
    base: str = "greedy-contact",
    margin: float = DEFAULT_MARGIN,
) -> AgentPolicy:
    """The agent for a library/instance (its pool feeds the OP-1s chance terms).

    Raises:
        OrepackError: no embedded agent (with the command that trains one), a bad checkpoint.
    """
    path = Path(checkpoint) if checkpoint else DEFAULT_AGENT
    if checkpoint is None and not path.exists():
        raise OrepackError(
            f"no embedded agent at {path}; train one with: orepack train --algo agent --mode op1s --library library1 --steps 9600 --out runs/agent"
        )
    net, meta = load_agent(path)
    pol = AgentPolicy(
        net,
        pool_bank(library, instance),
        mode=mode,
        search=search,
        search_kind=search_kind,
        rollouts=rollouts,
        horizon=horizon,
        base=base,
        margin=margin,
    )
    tb = meta.get("env", {}).get("bin")
    if bin is not None and tb and list(bin) != list(tb):
        pol.notes.append(f"agent was trained on {tb[0]}x{tb[1]} bins, playing {bin[0]}x{bin[1]}")
    if notice:
        notice(f"agent: {path.stem} (trained on {meta.get('env', {}).get('library')} {tb})")
    return pol
