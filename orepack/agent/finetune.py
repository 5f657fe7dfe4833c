"""PPO fine-tuning of the cloned after-state agent on the packing density (docs/agent.md).

Recipe (:class:`FinetuneConfig`):

* rollouts as in :mod:`orepack.agent.train`: one :class:`~orepack.vector.PackEngine` per
  instance of the library, a few bins each, the "next ore known" inputs shown with probability
  ``p_known`` per state (OP-2s) or hidden (OP-1s), so one set of weights stays good at both;
* the action is **sampled** from the network's softmax over its candidates (the top-K by
  edges in contact, :func:`~orepack.agent.net.build_inputs`);
* reward: the placed area as a share of the bin (``x10``, the value head's scale), γ = 1, so
  the return from a state is the episode's final PD minus the PD now, and the return of a
  whole episode is its final PD (a terminal PD reward gives the same returns; per-step area
  lets GAE credit each placement);
* the state value is the policy's expectation over its candidates of the after-state value,
  ``V(s) = Σ_c π(c|s) (r_c + v_c)`` (``v_c``: the value head, density still to come after
  candidate c, ``x10``); advantages by GAE(λ), normalised per update; the value head is fitted
  on the executed candidate to the λ-return minus the step's reward;
* loss: the clipped PPO objective − ``ent_coef`` x the entropy + ``kl_coef`` x
  KL(π ‖ π_clone) (exact over the candidates, against the frozen starting network;
  the coefficient decays by ``kl_decay`` per iteration) + ``value_coef`` x the value error.

No Eq. 7 shaping is used (the reward is the placed area only).
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..candidates import OreBank
from ..errors import OrepackError
from ..ores import load_library
from ..vector import PackEngine
from .checkpoint import load_agent, save_agent
from .net import AfterStateNet, segment_log_softmax
from .recipe import add_config_args, config_kwargs, fit_step, instance_engines, observe

__all__ = ["FinetuneConfig", "finetune_agent", "collect", "make_engines", "ppo_loss", "segment_kl"]


@dataclass
class FinetuneConfig:
    library: str = "library1"
    instances: tuple[str, ...] | None = None
    """instances (default: every instance of the library)"""
    envs_per_instance: int = 4
    """bins stepped together per instance"""
    iterations: int = 40
    """rollout + update cycles"""
    steps_per_iter: int = 64
    """engine steps per rollout (each steps every bin of every instance)"""
    p_known: float = 0.5
    """probability that a state shows the next ore (OP-2s) instead of hiding it (OP-1s)"""
    epochs: int = 3
    """passes over each rollout"""
    batch: int = 128
    """states per minibatch"""
    lr: float = 3e-4
    clip: float = 0.2
    lam: float = 0.95
    """GAE λ (γ is 1)"""
    ent_coef: float = 0.003
    kl_coef: float = 1.0
    """initial weight of KL(π ‖ π_clone)"""
    kl_decay: float = 0.97
    """the KL weight is multiplied by this after every iteration"""
    value_coef: float = 0.5
    value_warmup: int = 1
    """first iterations without the policy-gradient and entropy terms (the value fit and the
    KL term, which holds the shared trunk at the clone, stay on)"""
    save_every: int = 10
    """write the checkpoint every N iterations too (0: only at the end)"""
    seed: int = 0

    def to_json(self) -> dict:
        return asdict(self)


def segment_kl(logp: torch.Tensor, ref_logp: torch.Tensor, env: torch.Tensor, n: int):
    """KL(π ‖ π_ref) per segment from candidate log-probabilities."""
    return torch.zeros(n, dtype=logp.dtype).index_add_(0, env, logp.exp() * (logp - ref_logp))


def ppo_loss(
    net: AfterStateNet, mb: dict, cfg: FinetuneConfig, kl_coef: float, policy_on: bool = True
) -> tuple[torch.Tensor, dict]:
    """The fine-tuning loss of a minibatch (see the module docstring) and its parts."""
    n = mb["n"]
    logits, value = net(mb["maps"], mb["feats"], mb["env"], n)
    logp = segment_log_softmax(logits, mb["env"], n)
    lp = logp[mb["chosen"]]
    ratio = (lp - mb["old_lp"]).exp()
    adv = mb["adv"]
    pg = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv).mean()
    ent = -torch.zeros(n).index_add_(0, mb["env"], logp.exp() * logp).mean()
    kl = segment_kl(logp, mb["ref_lp"], mb["env"], n).mean()
    v_loss = ((value[mb["chosen"]] - mb["vt"]) ** 2).mean()
    loss = cfg.value_coef * v_loss + kl_coef * kl
    if policy_on:
        loss = loss + pg - cfg.ent_coef * ent
    parts = {
        "pg": pg.item(),
        "entropy": ent.item(),
        "kl": kl.item(),
        "v_loss": v_loss.item(),
        "clipfrac": ((ratio - 1).abs() > cfg.clip).float().mean().item(),
    }
    return loss, parts


class _Rollout:
    """The states of one rollout (float inputs, so the stored log-probabilities are exact)."""

    def __init__(self):
        self.maps, self.feats, self.count = [], [], []
        self.chosen, self.old_lp, self.ref_lp = [], [], []
        self.reward, self.value, self.done_after = [], [], []

    def __len__(self):
        return len(self.count)

    def minibatch(self, idx: np.ndarray, adv: torch.Tensor, vt: torch.Tensor) -> dict:
        cnt = [self.count[i] for i in idx]
        off = np.concatenate([[0], np.cumsum(cnt)[:-1]]).astype(np.int64)
        return {
            "n": len(idx),
            "maps": torch.cat([self.maps[i] for i in idx]),
            "feats": torch.cat([self.feats[i] for i in idx]),
            "env": torch.from_numpy(np.repeat(np.arange(len(idx)), cnt)),
            "chosen": torch.from_numpy(off + np.array([self.chosen[i] for i in idx])),
            "old_lp": torch.tensor([self.old_lp[i] for i in idx]),
            "ref_lp": torch.cat([self.ref_lp[i] for i in idx]),
            "adv": adv[idx],
            "vt": vt[idx],
        }


def _state_values(logits, value, area, env, n):
    """``V(s) = Σ_c π(c|s) (10 area_c + v_c)`` per bin (0 for a bin without candidates)."""
    p = segment_log_softmax(logits, env, n).exp()
    return torch.zeros(n).index_add_(0, env, p * (10 * area + value))


def _gae(rewards, values, next_values, dones, lam):
    """GAE(λ) with γ = 1 over one env's consecutive steps."""
    T = len(rewards)
    adv = np.zeros(T, np.float32)
    last = 0.0
    for t in reversed(range(T)):
        nv = 0.0 if dones[t] else next_values[t]
        delta = rewards[t] + nv - values[t]
        last = delta + (0.0 if dones[t] else lam * last)
        adv[t] = last
    return adv


def _observe(net, eng, bank, cfg, rng):
    """The candidates of every bin of ``eng`` (the next ore shown with probability
    ``p_known``), their logits and after-state values."""
    inp, _ = observe(eng, bank, cfg.p_known, rng, net.cfg.top_k)
    logits, value = net(inp.maps, inp.feats, inp.cand.env, eng.B)
    return inp, logits, value


def collect(net: AfterStateNet, ref: AfterStateNet, engines, cfg: FinetuneConfig, rng):
    """One rollout of ``cfg.steps_per_iter`` engine steps, actions sampled from ``net``.

    Returns ``(rollout, advantages, value targets, final PDs of the episodes that ended,
    env steps)``: GAE(λ) advantages (γ = 1, not normalised) and the after-state value
    targets (λ-return minus the step's reward), both ``x10``."""
    total_steps = 0
    ro = _Rollout()
    traj: dict[tuple[int, int], list[int]] = {}  # (engine, bin) -> rollout indices
    next_v: dict[int, float] = {}
    pds = []
    with torch.no_grad():
        for _ in range(cfg.steps_per_iter):
            for ei, (eng, bank) in enumerate(engines):
                active = ~eng.done
                inp, logits, value = _observe(net, eng, bank, cfg, rng)
                c = inp.cand
                ref_logits, _ = ref(inp.maps, inp.feats, c.env, eng.B)
                logp = segment_log_softmax(logits, c.env, eng.B)
                ref_lp = segment_log_softmax(ref_logits, c.env, eng.B)
                sv = _state_values(logits, value, inp.area, c.env, eng.B)
                starts = (torch.cumsum(c.count, 0) - c.count).tolist()
                counts = c.count.tolist()
                actions = torch.zeros(eng.B, dtype=torch.long)
                rows = {}
                for b in range(eng.B):
                    if not active[b] or counts[b] == 0:
                        continue
                    s, n = starts[b], counts[b]
                    pick = int(torch.multinomial(logp[s : s + n].exp(), 1))
                    actions[b] = c.action[s + pick]
                    i = len(ro)
                    ro.maps.append(inp.maps[s : s + n].clone())
                    ro.feats.append(inp.feats[s : s + n].clone())
                    ro.count.append(n)
                    ro.chosen.append(pick)
                    ro.old_lp.append(float(logp[s + pick]))
                    ro.ref_lp.append(ref_lp[s : s + n].clone())
                    ro.value.append(float(sv[b]))
                    ro.reward.append(10 * float(inp.area[s + pick]))
                    ro.done_after.append(False)
                    prev = traj.setdefault((ei, b), [])
                    if prev and not ro.done_after[prev[-1]]:
                        next_v[prev[-1]] = float(sv[b])
                    prev.append(i)
                    rows[b] = i
                res = eng.step(actions)
                total_steps += int(active.sum())
                for b in (res.terminated | res.truncated).nonzero()[:, 0].tolist():
                    pds.append(float(res.final_pd[b]))
                    if b in rows:
                        ro.done_after[rows[b]] = True
                eng.reset_done()
        # bootstrap the unfinished trajectories from the state they reached
        for ei, (eng, bank) in enumerate(engines):
            inp, logits, value = _observe(net, eng, bank, cfg, rng)
            sv = _state_values(logits, value, inp.area, inp.cand.env, eng.B)
            for b in range(eng.B):
                idx = traj.get((ei, b), [])
                if idx and not ro.done_after[idx[-1]]:
                    next_v[idx[-1]] = float(sv[b])
    N = len(ro)
    adv = np.zeros(N, np.float32)
    for seq in traj.values():  # each bin's steps in order; GAE restarts at episode ends
        adv[seq] = _gae(
            [ro.reward[i] for i in seq],
            [ro.value[i] for i in seq],
            [next_v.get(i, 0.0) for i in seq],
            [ro.done_after[i] for i in seq],
            cfg.lam,
        )
    ret = adv + np.array(ro.value, np.float32)
    vt = torch.from_numpy(ret - np.array(ro.reward, np.float32))  # after-state target
    return ro, adv, vt, pds, total_steps


def make_engines(cfg: FinetuneConfig) -> list[tuple[PackEngine, OreBank]]:
    """One engine per instance (``envs_per_instance`` bins, seeds apart from the evaluation
    seeds) with the kernel bank of its pool."""
    return instance_engines(
        cfg.library, cfg.instances, None, cfg.envs_per_instance, cfg.seed, stream=200
    )[2]


def _meta(cfg, init, meta0, history, total_steps, t0, c0) -> dict:
    keep = {
        k: v
        for k, v in meta0.items()
        if k not in ("format", "version", "algo", "network", "tensors")
    }
    return {
        **keep,
        "finetune": {
            "config": cfg.to_json(),
            "init": str(init) if not isinstance(init, AfterStateNet) else None,
            "iterations_done": len(history),
            "steps": total_steps,
            "wall_time_s": time.time() - t0,
            "cpu_time_s": time.thread_time() - c0,
            "history": history,
        },
    }


def finetune_agent(
    cfg: FinetuneConfig,
    init: str | Path | AfterStateNet,
    out: str | Path | None = None,
    log=print,
    init_meta: dict | None = None,
) -> dict:
    """Fine-tune ``init`` (a checkpoint path or a network) with PPO; returns
    ``{"net", "ref", "meta", "paths", "log"}``."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    if isinstance(init, AfterStateNet):
        net, meta0 = init, dict(init_meta or {})
    else:
        net, meta0 = load_agent(init)
    ref = copy.deepcopy(net).eval()
    for p in ref.parameters():
        p.requires_grad_(False)
    engines = make_engines(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    t0, c0 = time.time(), time.thread_time()
    history, total_steps = [], 0

    for it in range(cfg.iterations):
        net.eval()
        ro, adv, vt, pds, n_steps = collect(net, ref, engines, cfg, rng)
        total_steps += n_steps
        N = len(ro)
        a = torch.from_numpy(adv)
        a = (a - a.mean()) / (a.std() + 1e-8)
        kl_coef = cfg.kl_coef * cfg.kl_decay**it
        policy_on = it >= cfg.value_warmup
        net.train()
        parts = []
        for _ in range(cfg.epochs):
            perm = rng.permutation(N)
            for s in range(0, N, cfg.batch):
                mb = ro.minibatch(perm[s : s + cfg.batch], a, vt)
                loss, p = ppo_loss(net, mb, cfg, kl_coef, policy_on)
                fit_step(net, opt, loss)
                parts.append(p)
        mean = {k: float(np.mean([p[k] for p in parts])) for k in parts[0]} if parts else {}
        row = {
            "iteration": it,
            "states": N,
            "steps": total_steps,
            "episodes": len(pds),
            "episode_pd": float(np.mean(pds)) if pds else float("nan"),
            "kl_coef": kl_coef,
            "policy_on": policy_on,
            **mean,
            "vt_std": float(vt.std()),
            "wall_s": time.time() - t0,
            "cpu_s": time.thread_time() - c0,
        }
        history.append(row)
        log(
            f"iter {it}: {N} states, {len(pds)} episodes, pd {row['episode_pd']:.4f} (sampled), "
            f"entropy {mean.get('entropy', 0):.3f}, kl {mean.get('kl', 0):.4f}, "
            f"v_loss {mean.get('v_loss', 0):.3f}, clip {mean.get('clipfrac', 0):.3f}, "
            f"{row['cpu_s']:.0f} cpu s"
        )
        if out and cfg.save_every and (it + 1) % cfg.save_every == 0 and it + 1 < cfg.iterations:
            net.eval()  # a run stopped early leaves its latest weights
            save_agent(out, net, _meta(cfg, init, meta0, history, total_steps, t0, c0))
    net.eval()
    meta = _meta(cfg, init, meta0, history, total_steps, t0, c0)
    paths = save_agent(out, net, meta) if out else None
    return {"net": net, "ref": ref, "meta": meta, "paths": paths, "log": history}


def cli_finetune_agent(args) -> int:
    """``orepack train --algo agent --finetune [--init CKPT] --library L [--instance I] --steps N
    --seed S --out DIR``: the default recipe (:class:`FinetuneConfig`) for about N env steps
    (whole iterations) from CKPT (default: the embedded agent); writes
    ``DIR/agent-LIBRARY-ft.json`` + ``.safetensors``."""
    from .policy import DEFAULT_AGENT

    if args.bin:
        raise OrepackError("--finetune plays each instance's own bin; drop --bin")
    lib = load_library(args.library)
    insts = (args.instance,) if args.instance else None
    base = FinetuneConfig(library=args.library, instances=insts, seed=args.seed)
    n_bins = len(make_engines(base)) * base.envs_per_instance
    iters = max(1, round(args.steps / (base.steps_per_iter * n_bins)))
    cfg = FinetuneConfig(library=args.library, instances=insts, seed=args.seed, iterations=iters)
    out = Path(args.out) / f"agent-{lib.name}-ft"
    r = finetune_agent(cfg, args.init or DEFAULT_AGENT, out=out, log=lambda s: print(s, flush=True))
    ft = r["meta"]["finetune"]
    print(f"fine-tuned agent for {ft['steps']} steps in {ft['wall_time_s']:.0f} s")
    for p in r["paths"]:
        print(f"  wrote {p}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m orepack.agent.finetune --init CKPT --out runs/agent/NAME [--seed S]
    [--iterations N] ...``: fine-tune CKPT with PPO, write ``NAME.json`` + ``.safetensors``."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(description="PPO fine-tune of the after-state agent on PD")
    ap.add_argument("--init", required=True, help="agent checkpoint to start from")
    ap.add_argument("--out", required=True, help="OUT/NAME of the fine-tuned checkpoint")
    add_config_args(ap, FinetuneConfig)
    ap.add_argument("--library", default="library1")
    ap.add_argument("--instances", nargs="*", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    kw = config_kwargs(a, FinetuneConfig)
    kw["instances"] = tuple(a.instances) if a.instances else None
    cfg = FinetuneConfig(**kw)
    try:
        r = finetune_agent(cfg, a.init, out=a.out, log=lambda s: print(s, flush=True))
    except OrepackError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {r['paths'][0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
