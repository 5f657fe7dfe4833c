"""What an expert-iteration run's labels hold: the search's gaps, and how much of the search's
choice a network picks up (docs/agent.md, "Expert iteration").

A random ``--val`` share of every round's labelled states is held out; on it, for a network,
``agree`` is the share of states where the network's best searched candidate is the search's
choice and ``regret`` the mean of ``100 (max q - q[network's pick])`` in PD points (against a
noisy maximum, so part of it is noise). Then, with ``--epochs N``, the other states are
distilled offline into ``--init`` or a fresh network (``--fresh CHANNELS HIDDEN``) with the
recipe's loss (``orepack.agent.expert.distil``; ``--soft 0``: hard targets) and the two
numbers are reported every ``--every`` epochs, on the held-out states and on up to 2 000 of
the distilled ones (``--train-share``: distil only that share)::

    .venv/bin/python benchmarks/expert_labels.py --run runs/exit-r16 --epochs 10 --lr 1e-3
    .venv/bin/python benchmarks/expert_labels.py --run runs/exit64 runs/exit64-s2 --epochs 24 \
        --soft 0 --every 3 --fresh 32 128   # a fresh network of 4x the parameters
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orepack.agent.checkpoint import load_agent, save_agent  # noqa: E402
from orepack.agent.expert import LABEL_FIELDS, ExpertConfig, distil, run_labels  # noqa: E402
from orepack.agent.policy import DEFAULT_AGENT  # noqa: E402


def split(groups: list[dict], share: float, seed: int) -> tuple[list[dict], list[dict]]:
    """Each label group's states, a random ``share`` to the second list."""
    rng = np.random.default_rng(seed)
    train, val = [], []
    for g in groups:
        m = rng.random(len(g["count"])) < share
        for sel, dst in ((~m, train), (m, val)):
            dst.append({**{f: g[f][sel] for f in LABEL_FIELDS}, "shape": g["shape"]})
    return train, val


def gaps(groups: list[dict]) -> np.ndarray:
    """Best minus second-best ``q`` (PD points) of the states with two or more searched."""
    q = np.concatenate([g["q"] for g in groups if len(g["count"])])
    q = q[np.isfinite(q).sum(axis=1) >= 2]
    s = np.sort(np.where(np.isfinite(q), q, -np.inf), axis=1)[:, ::-1]
    return 100 * (s[:, 0] - s[:, 1])


def agreement(net, val: list[dict]) -> tuple[float, float]:
    """``(agree, regret)`` of ``net`` on the held-out states (module docstring)."""
    net.eval()
    agree, regret = [], []
    with torch.inference_mode():
        for g in val:
            for i in range(len(g["count"])):
                n = int(g["count"][i])
                q = g["q"][i, :n]
                ok = np.isfinite(q)
                if ok.sum() < 2:
                    continue
                maps = torch.from_numpy(g["maps"][i, :n]).float() / 255
                feats = torch.from_numpy(g["feats"][i, :n])
                logits, _ = net(maps, feats, torch.zeros(n, dtype=torch.long), 1)
                a = int(np.argmax(np.where(ok, logits.numpy(), -np.inf)))
                agree.append(a == int(g["choice"][i]))
                regret.append(100 * (np.nanmax(q) - q[a]))
    return float(np.mean(agree)), float(np.mean(regret))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--run", required=True, nargs="+", help="expert-iteration run folders (labels pooled)"
    )
    start = ap.add_mutually_exclusive_group()
    start.add_argument("--init", default=None, help="the network (default: the embedded agent)")
    start.add_argument(
        "--fresh",
        type=int,
        nargs=2,
        metavar=("CHANNELS", "HIDDEN"),
        default=None,
        help="start from a freshly initialised network of this size instead",
    )
    ap.add_argument("--val", type=float, default=0.1)
    ap.add_argument("--epochs", type=int, default=0, help="offline distillation epochs")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument(
        "--soft", type=float, default=ExpertConfig.soft, help="share of the soft target (0: hard)"
    )
    ap.add_argument(
        "--targets",
        default=ExpertConfig.targets,
        choices=("values", "regression", "choice"),
        help="the policy target (orepack.agent.expert.ExpertConfig.targets)",
    )
    ap.add_argument("--tau-points", type=float, default=ExpertConfig.tau_points)
    ap.add_argument(
        "--inputs",
        default=None,
        help="widen the network to this input set first (v2, v3); the labels are read in it",
    )
    ap.add_argument("--seed", type=int, default=1, help="the minibatches' shuffle")
    ap.add_argument("--every", type=int, default=2, help="report every N epochs")
    ap.add_argument(
        "--train-share", type=float, default=1.0, help="distil only this share of the states"
    )
    ap.add_argument("--out", default=None, help="save the distilled network here")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    if a.fresh:
        from orepack.agent.net import AfterStateNet, AgentConfig

        torch.manual_seed(0)
        net = AfterStateNet(AgentConfig(channels=a.fresh[0], hidden=a.fresh[1]))
        meta = {"modes": ["op1s", "op2s"], "env": {"library": "generated+library1"}}
    else:
        net, meta = load_agent(a.init or DEFAULT_AGENT)
    if a.inputs and net.cfg.inputs != a.inputs:
        from orepack.agent.net import widen

        net = widen(net, a.inputs)
    files = [p for run in map(Path, a.run) for p in run.glob("labels-*.npz")]
    # the labels in the network's input set (a v2 run's cells killed re-expressed for v3)
    groups = [g for run in a.run for g in run_labels(run, net.cfg.inputs)]
    groups = [g for g in groups if len(g["count"])]
    gp = gaps(groups)
    print(
        f"{len(files)} rounds, {int(sum(len(g['count']) for g in groups))} states; best - "
        f"second q: median {np.median(gp):.2f} points, over 0.5 at {np.mean(gp > 0.5):.0%}"
    )
    train, val = split(groups, a.val, 0) if a.val > 0 else (groups, [])
    if a.train_share < 1:
        train = split(train, a.train_share, 2)[1]
    n_train = sum(len(g["count"]) for g in train)
    seen = split(train, min(1.0, 2000 / max(n_train, 1)), 1)[1]  # <= ~2000 of them, to report

    def report(prefix: str) -> None:
        if not val:
            print(f"{prefix}(no states held out)", flush=True)
            return
        ag, rg = agreement(net, val)
        tag, trg = agreement(net, seen)
        print(
            f"{prefix}held out {sum(len(g['count']) for g in val)} states: agree {ag:.3f}, "
            f"regret {rg:.3f}; distilled ({n_train}) agree {tag:.3f}, regret {trg:.3f}",
            flush=True,
        )

    report("")
    if a.epochs:
        cfg = ExpertConfig(
            epochs=1, lr=a.lr, soft=a.soft, targets=a.targets, tau_points=a.tau_points
        )
        opt = torch.optim.Adam(net.parameters(), lr=a.lr)
        for e in range(a.epochs):
            t = time.time()
            loss = distil(net, opt, train, cfg, np.random.default_rng([a.seed, e]))
            if (e + 1) % a.every == 0 or e == a.epochs - 1:
                report(f"epoch {e + 1} ({time.time() - t:.0f} s): loss_pi {loss['loss_pi']:.3f}, ")
        if a.out:
            meta = {
                **meta,
                "train": {
                    "recipe": "offline-distil",
                    "run": a.run,
                    "lr": a.lr,
                    "epochs": a.epochs,
                    "targets": a.targets,
                    "tau_points": a.tau_points,
                    "inputs": net.cfg.inputs,
                    "val": a.val,
                    "seed": a.seed,
                },
            }
            save_agent(a.out, net, meta)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
