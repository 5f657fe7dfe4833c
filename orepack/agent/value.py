"""Low-variance value targets for the agent's decision-time search: paired rollouts.

At sampled states of the agent's own episodes, each of the network's top-M candidates is
played out to the end of the episode by the agent (greedy, next ore hidden), **all on the same
future ore stream** (the env's generator is copied), so the differences of the final PDs
between the candidates of a state carry no stream noise. The value head (only it) is then
fitted to those differences (each candidate's return minus the state's mean, ``x10``) plus a
small weight on the absolute target, which is what search compares.
"""

from __future__ import annotations

import copy
import time

import numpy as np
import torch

from ..candidates import OreBank
from ..generate import train_seed
from ..ores import load_instances, load_library
from ..vector import PackEngine
from .net import AfterStateNet, build_inputs

__all__ = ["paired_targets", "fit_value"]


def _greedy(net, eng, bank, top_k):
    inp = build_inputs(
        eng.bins,
        bank,
        eng.cur.clamp(min=0),
        torch.full_like(eng.nxt, -1),
        eng.landing(),
        eng.action_masks(),
        top_k,
    )
    c = inp.cand
    acts = torch.zeros(eng.B, dtype=torch.long)
    if len(c):
        logits, _ = net(inp.maps, inp.feats, c.env, eng.B)
        mx = torch.full((eng.B,), -1e30).scatter_reduce(0, c.env, logits, reduce="amax")
        hit = (logits >= mx[c.env]).nonzero()[:, 0]
        first = torch.full((eng.B,), -1, dtype=torch.long).scatter_reduce(
            0, c.env[hit], hit, reduce="amin", include_self=False
        )
        ok = first >= 0
        acts[ok] = c.action[first[ok]]
    return acts


def paired_targets(
    net: AfterStateNet,
    library: str = "library1",
    snapshots_per_instance: int = 24,
    top_m: int = 4,
    seed: int = 0,
    log=print,
):
    """Snapshots of the agent's own states and the paired returns of their top-M candidates.

    Returns a list of ``(maps, feats, targets)`` per snapshot: the candidates' inputs (next ore
    hidden) and ``(final PD - after-state PD) x 10`` of each.
    """
    lib = load_library(library)
    insts = [i.id for i in load_instances().values() if i.library == lib.name]
    rng = np.random.default_rng(seed)
    out = []
    t0 = time.time()
    for j, iid in enumerate(insts):
        eng = PackEngine(lib, iid, None, "op2s", num_envs=4)
        eng.reset(seeds=[train_seed(seed, 100 + j, b) for b in range(4)])
        bank = OreBank([o.matrix for o in eng.pool])
        snaps = []
        while len(snaps) < snapshots_per_instance:
            for b in range(eng.B):
                if not eng.done[b] and eng.cur[b] >= 0 and rng.random() < 0.12:
                    snaps.append(
                        (
                            eng.bins[b].clone(),
                            int(eng.cur[b]),
                            int(eng.nxt[b]),
                            copy.deepcopy(eng._rngs[b]),
                            list(eng._buf[b]),
                        )
                    )
            with torch.no_grad():
                eng.step(_greedy(net, eng, bank, net.cfg.top_k))
            eng.reset_done()
        snaps = snaps[:snapshots_per_instance]
        # the candidates of each snapshot, next ore hidden (as search's leaves see them)
        S = len(snaps)
        bins = torch.stack([s[0] for s in snaps])
        cur = torch.tensor([s[1] for s in snaps])
        probe = PackEngine(lib, iid, None, "op1s", num_envs=S)
        probe.bins[:] = bins
        probe.cur[:] = cur
        probe._refresh(torch.arange(S))
        with torch.no_grad():
            inp = build_inputs(
                bins,
                bank,
                cur,
                torch.full((S,), -1),
                probe.landing(),
                probe.action_masks(),
                net.cfg.top_k,
            )
            logits, _ = net(inp.maps, inp.feats, inp.cand.env, S)
        c = inp.cand
        branches = []  # (snapshot, candidate index)
        for s in range(S):
            idx = (c.env == s).nonzero()[:, 0]
            if len(idx) < 2:
                continue
            top = idx[torch.topk(logits[idx], min(top_m, len(idx))).indices]
            branches += [(s, int(t)) for t in top]
        R = len(branches)
        if R == 0:
            continue
        roll = PackEngine(lib, iid, None, "op1s", num_envs=R)
        for r, (s, t) in enumerate(branches):
            roll.reset_env(r)
            roll._rngs[r] = copy.deepcopy(snaps[s][3])  # the snapshot's own future stream
            roll._buf[r] = list(snaps[s][4])
            roll.bins[r] = c.after[t]
            roll.cur[r] = snaps[s][2]
            roll.nxt[r] = roll._draw(r)
            roll.history[r] = []
        roll._refresh(torch.arange(R))
        # a next ore that fits nowhere on the after-state is set aside, as the env does
        fits = (roll._counts < 0.5).reshape(R, roll.N, -1).any(dim=2)
        for r in range(R):
            if not fits[r].any():  # nothing of the pool fits: the episode is over
                roll.done[r] = True
                continue
            while roll.cur[r] >= 0 and not fits[r, roll.cur[r]]:
                roll.cur[r], roll.nxt[r] = roll.nxt[r], roll._draw(r)
            if roll.cur[r] < 0 or not fits[r].any():
                roll.done[r] = True
        final = roll.pd().clone()
        while not roll.done.all():
            with torch.no_grad():
                res = roll.step(_greedy(net, roll, bank, net.cfg.top_k))
            ended = res.terminated | res.truncated
            final[ended] = res.final_pd[ended]
        by: dict[int, list[tuple[int, float]]] = {}
        for r, (s, t) in enumerate(branches):
            by.setdefault(s, []).append((t, float(final[r])))
        for _s, lst in by.items():
            ts = torch.tensor([t for t, _ in lst])
            pd_after = c.after[ts].sum(dim=(1, 2)) / (eng.L * eng.W)
            tgt = (torch.tensor([v for _, v in lst]) - pd_after) * 10
            out.append((inp.maps[ts], inp.feats[ts], tgt))
        log(f"{iid}: {len(by)} snapshots, {R} rollouts, {time.time() - t0:.0f} s")
    return out


def fit_value(
    net: AfterStateNet, data, epochs: int = 30, lr: float = 1e-3, abs_weight: float = 0.1, log=print
):
    """Fit the value head (only) to paired targets: the within-state differences, and
    ``abs_weight`` x the absolute targets."""
    params = list(net.value_head.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    maps = torch.cat([d[0] for d in data])
    feats = torch.cat([d[1] for d in data])
    tgt = torch.cat([d[2] for d in data])
    seg = torch.cat([torch.full((len(d[2]),), i) for i, d in enumerate(data)])
    n = len(data)
    with torch.no_grad():
        emb = net.embed(maps, feats)
    cnt = torch.zeros(n).index_add_(0, seg, torch.ones(len(seg)))
    tmean = torch.zeros(n).index_add_(0, seg, tgt) / cnt
    for ep in range(epochs):
        v = net.value_head(emb)[:, 0]
        vmean = torch.zeros(n).index_add_(0, seg, v) / cnt
        rel = ((v - vmean[seg]) - (tgt - tmean[seg])) ** 2
        loss = rel.mean() + abs_weight * ((v - tgt) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if ep % 10 == 0 or ep == epochs - 1:
            log(f"value fit epoch {ep}: loss {loss.item():.4f} (relative {rel.mean().item():.4f})")
    return net


def main(argv: list[str] | None = None) -> int:
    """``python -m orepack.agent.value --init CKPT --out OUT [--snapshots 20] [--seed 0]``:
    paired-rollout targets from CKPT's own states, the value head refitted, saved to OUT."""
    import argparse

    from .checkpoint import load_agent, save_agent

    ap = argparse.ArgumentParser(description="refit the agent's value head on paired rollouts")
    ap.add_argument("--init", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--snapshots", type=int, default=20, help="states per instance")
    ap.add_argument("--top-m", type=int, default=4)
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    net, meta = load_agent(a.init)
    data = paired_targets(net, snapshots_per_instance=a.snapshots, top_m=a.top_m, seed=a.seed)
    net.train()
    fit_value(net, data, epochs=a.epochs, lr=3e-3)
    net.eval()
    keep = {
        k: v
        for k, v in meta.items()
        if k not in ("format", "version", "algo", "network", "tensors")
    }
    keep["value"] = {
        "paired_snapshots": len(data),
        "top_m": a.top_m,
        "epochs": a.epochs,
        "init": a.init,
    }
    print(f"wrote {save_agent(a.out, net, keep)[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
