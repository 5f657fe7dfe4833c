"""Training the after-state agent: behaviour cloning of the search baselines with DAgger.

Recipe (:class:`AgentTrainConfig`; docs/agent.md):

* one :class:`~orepack.vector.PackEngine` per instance of the library (its pool and bin), a few
  bins each, stepped together;
* at every state the "next ore known" inputs are on with probability ``p_known`` (an OP-2s
  state, labelled by **lookahead-contact**'s rule) or off (OP-1s, labelled by
  **expectimax-contact**'s rule: the pool's mean next-ore term), so one set of weights plays
  both modes; the label is the expert's argmax over the agent's candidates;
* DAgger: round 0 follows the expert; later rounds follow the learner (greedy) except with
  probability ``beta`` per step, every visited state labelled by the expert, all states kept
  (a FIFO of ``buffer`` states);
* after each round, ``epochs`` passes of cross-entropy on the labels plus ``value_coef`` times
  the squared error of the value head on the executed candidate's after-state (target: the
  episode's final PD minus the after-state's PD, Monte Carlo under the behaviour policy, x10).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..ores import load_instances, load_library
from .checkpoint import save_agent
from .net import N_FEATS, N_MAPS, AfterStateNet, AgentConfig, segment_log_softmax
from .recipe import (
    add_config_args,
    config_kwargs,
    fit_step,
    instance_engines,
    masked_mse,
    mean_losses,
    observe,
)

__all__ = ["AgentTrainConfig", "train_agent"]


@dataclass
class AgentTrainConfig:
    library: str = "library1"
    """library whose instances are trained on (each with its own pool and bin)"""
    instances: tuple[str, ...] | None = None
    """instances (default: every instance of the library)"""
    bin: tuple[int, int] | None = None
    """bin size for every instance (default: each instance's)"""
    envs_per_instance: int = 4
    """bins stepped together per instance"""
    rounds: int = 6
    """DAgger rounds (round 0 follows the expert)"""
    steps_per_round: int = 50
    """engine steps per round (each steps every bin of every instance)"""
    beta: float = 0.3
    """per-step probability of executing the expert's action in rounds > 0"""
    p_known: float = 0.5
    """probability that a state shows the next ore (OP-2s) instead of hiding it (OP-1s)"""
    epochs: int = 2
    """passes over the buffer after each round"""
    batch: int = 64
    """states per minibatch"""
    lr: float = 2e-3
    value_coef: float = 0.5
    buffer: int = 16000
    """states kept (FIFO)"""
    seed: int = 0
    net: AgentConfig = AgentConfig()

    def to_json(self) -> dict:
        d = asdict(self)
        d["net"] = self.net.to_json()
        return d


class _Buffer:
    def __init__(self, cap: int, K: int, L: int, W: int):
        self.cap, self.n, self.pos = cap, 0, 0
        self.maps = np.zeros((cap, K, N_MAPS, L, W), np.uint8)
        self.feats = np.zeros((cap, K, N_FEATS), np.float32)
        self.count = np.zeros(cap, np.int64)
        self.label = np.zeros(cap, np.int64)
        self.chosen = np.zeros(cap, np.int64)
        self.vtarget = np.full(cap, np.nan, np.float32)

    def add(self, maps, feats, label, chosen) -> int:
        i = self.pos
        c = maps.shape[0]
        self.maps[i, :c] = (maps * 255).round().astype(np.uint8)
        self.feats[i, :c] = feats
        self.count[i], self.label[i], self.chosen[i] = c, label, chosen
        self.vtarget[i] = np.nan
        self.pos = (self.pos + 1) % self.cap
        self.n = min(self.n + 1, self.cap)
        return i

    def batch(self, idx: np.ndarray):
        cnt = self.count[idx]
        env = np.repeat(np.arange(len(idx)), cnt)
        slot = np.concatenate([np.arange(c) for c in cnt])
        maps = torch.from_numpy(self.maps[idx[env], slot]).float() / 255
        feats = torch.from_numpy(self.feats[idx[env], slot])
        off = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        return (
            maps,
            feats,
            torch.from_numpy(env),
            torch.from_numpy(off + self.label[idx]),
            torch.from_numpy(off + self.chosen[idx]),
            torch.from_numpy(self.vtarget[idx]),
        )


def _first_argmax(score: torch.Tensor, env: torch.Tensor, n: int) -> torch.Tensor:
    """Index (into the flat candidates) of each segment's maximum."""
    mx = torch.full((n,), -1e30).scatter_reduce(0, env, score, reduce="amax", include_self=True)
    hit = (score >= mx[env]).nonzero()[:, 0]
    out = torch.full((n,), -1, dtype=torch.long)
    return out.scatter_reduce(0, env[hit], hit, reduce="amin", include_self=False)


def train_agent(
    cfg: AgentTrainConfig, out: str | Path | None = None, init: str | Path | None = None, log=print
) -> dict:
    """Train an agent; returns ``{"net", "meta", "paths", "log"}``."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    lib, insts, engines = instance_engines(
        cfg.library, cfg.instances, cfg.bin, cfg.envs_per_instance, cfg.seed
    )
    L, W = engines[0][0].L, engines[0][0].W
    net = AfterStateNet(cfg.net)
    if init is not None:
        from .checkpoint import load_agent

        net, _ = load_agent(init)
        net.train()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    buf = _Buffer(cfg.buffer, cfg.net.top_k, L, W)
    pending: dict[tuple[int, int], list[tuple[int, float]]] = {}
    t0 = time.time()
    history = []
    total_steps = 0
    for rnd in range(cfg.rounds):
        net.eval()
        agree, n_dec, pds = 0, 0, []
        for _ in range(cfg.steps_per_round):
            for ei, (eng, bank) in enumerate(engines):
                active = ~eng.done
                with torch.no_grad():
                    inp, _ = observe(eng, bank, cfg.p_known, rng, cfg.net.top_k)
                    c = inp.cand
                    lab = _first_argmax(inp.expert, c.env, eng.B)
                    if rnd == 0:
                        pick = lab.clone()
                    else:
                        logits, _ = net(inp.maps, inp.feats, c.env, eng.B)
                        pick = _first_argmax(logits, c.env, eng.B)
                        use_exp = torch.from_numpy(rng.random(eng.B) < cfg.beta)
                        pick = torch.where(use_exp, lab, pick)
                actions = torch.zeros(eng.B, dtype=torch.long)
                starts = torch.cumsum(c.count, 0) - c.count
                for b in range(eng.B):
                    if not active[b] or c.count[b] == 0 or pick[b] < 0:
                        continue
                    s, n = int(starts[b]), int(c.count[b])
                    i = buf.add(
                        inp.maps[s : s + n].numpy(),
                        inp.feats[s : s + n].numpy(),
                        int(lab[b]) - s,
                        int(pick[b]) - s,
                    )
                    pd_after = float(c.after[pick[b]].sum()) / (L * W)
                    pending.setdefault((ei, b), []).append((i, pd_after))
                    agree += int(pick[b] == lab[b])
                    n_dec += 1
                    actions[b] = c.action[pick[b]]
                res = eng.step(actions)
                total_steps += int(active.sum())
                for b in (res.terminated | res.truncated).nonzero()[:, 0].tolist():
                    final = float(res.final_pd[b])
                    pds.append(final)
                    for i, pa in pending.pop((ei, b), []):
                        buf.vtarget[i] = (final - pa) * 10
                eng.reset_done()
        net.train()
        n = buf.n
        losses = []
        for _ in range(cfg.epochs):
            perm = rng.permutation(n)
            for s in range(0, n, cfg.batch):
                idx = perm[s : s + cfg.batch]
                maps, feats, env, label, chosen, vt = buf.batch(idx)
                logits, value = net(maps, feats, env, len(idx))
                logp = segment_log_softmax(logits, env, len(idx))
                loss_pi = -logp[label].mean()
                loss_v = masked_mse(value[chosen], vt)
                fit_step(net, opt, loss_pi + cfg.value_coef * loss_v)
                losses.append((loss_pi.item(), loss_v.item()))
        lp = mean_losses(losses)
        row = {
            "round": rnd,
            "states": n,
            "steps": total_steps,
            "agree_with_expert": agree / max(1, n_dec),
            "episode_pd": float(np.mean(pds)) if pds else float("nan"),
            "loss_pi": lp[0],
            "loss_v": lp[1],
            "wall_s": time.time() - t0,
        }
        history.append(row)
        log(
            f"round {rnd}: states {n}, agree {row['agree_with_expert']:.3f}, "
            f"pd {row['episode_pd']:.4f}, loss_pi {lp[0]:.3f}, loss_v {lp[1]:.3f}, {row['wall_s']:.0f} s"
        )
    net.eval()
    meta = {
        "modes": ["op1s", "op2s"],
        "env": {
            "library": lib.name,
            "library_hash": lib.content_hash(),
            "instances": insts,
            "bin": [L, W],
        },
        "train": cfg.to_json(),
        "steps": total_steps,
        "wall_time_s": time.time() - t0,
        "history": history,
        "init": str(init) if init else None,
    }
    paths = save_agent(out, net, meta) if out else None
    return {"net": net, "meta": meta, "paths": paths, "log": history}


def cli_train_agent(args) -> int:
    """``orepack train --algo agent --library L [--instance I] [--bin LxW] --steps N --seed S
    --out DIR [--init CKPT] [--finetune]``: the default recipe (:class:`AgentTrainConfig`) with the env
    steps spread over its rounds (``--mode`` is ignored: one agent plays both modes);
    writes ``DIR/agent-LIBRARY.json`` + ``.safetensors``. ``--finetune``: PPO fine-tuning of
    ``--init`` instead (:func:`orepack.agent.finetune.cli_finetune_agent`)."""
    torch.set_num_threads(1)
    if getattr(args, "expert", False):
        from .expert import cli_expert

        return cli_expert(args)
    if getattr(args, "finetune", False):
        from .finetune import cli_finetune_agent

        return cli_finetune_agent(args)
    insts = (args.instance,) if args.instance else None
    base = AgentTrainConfig()
    n_inst = (
        len(insts)
        if insts
        else len(
            [i for i in load_instances().values() if i.library == load_library(args.library).name]
        )
    )
    per_round = max(1, args.steps // (base.rounds * n_inst * base.envs_per_instance))
    kw = {"library": args.library, "instances": insts, "seed": args.seed}
    kw["steps_per_round"] = per_round
    if args.bin:
        kw["bin"] = tuple(int(v) for v in str(args.bin).lower().split("x"))
    cfg = AgentTrainConfig(**kw)
    out = Path(args.out) / f"agent-{load_library(args.library).name}"
    r = train_agent(cfg, out=out, init=args.init, log=lambda s: print(s, flush=True))
    print(f"trained agent for {r['meta']['steps']} steps in {r['meta']['wall_time_s']:.0f} s")
    for p in r["paths"]:
        print(f"  wrote {p}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m orepack.agent.train --out runs/agent/NAME [--seed S] [--rounds R] ...``"""
    import argparse

    ap = argparse.ArgumentParser(description="train the after-state agent (BC + DAgger)")
    ap.add_argument("--out", required=True, help="OUT/NAME of the checkpoint")
    ap.add_argument("--init", default=None, help="start from this agent checkpoint")
    ap.add_argument("--bin", default=None, help="LxW for every instance")
    add_config_args(ap, AgentTrainConfig)
    ap.add_argument("--library", default="library1")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    kw = config_kwargs(a, AgentTrainConfig, skip=("bin",))
    if a.bin:
        kw["bin"] = tuple(int(v) for v in a.bin.lower().split("x"))
    cfg = AgentTrainConfig(**kw)
    r = train_agent(cfg, out=a.out, init=a.init, log=lambda s: print(s, flush=True))
    print(f"wrote {r['paths'][0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
