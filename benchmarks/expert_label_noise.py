"""How reproducible an expert-iteration run's labels are: the OP-1s states of some rounds are
searched again on fresh sampled futures (the same candidates' after-states, the same number
of futures, greedy-contact playouts to the end), and the search's best candidate is compared
with the stored one (docs/agent.md, "Expert iteration")::

    .venv/bin/python benchmarks/expert_label_noise.py --run runs/exit-r16 --rounds 11 12

``same best``: the share of states whose fresh best is the stored best; ``gap of the stored
best``: the fresh q of the stored best below the fresh best, in PD points (0 when the labels
reproduce); with ``--net CKPT`` the same two for that network's pick among the searched
candidates (``--net default``: the embedded agent, the run's round 0). Generated tasks are
rebuilt from the run's settings.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orepack.agent.expert import ExpertConfig, _load_labels, task_of  # noqa: E402
from orepack.candidates import OreBank  # noqa: E402
from orepack.playouts import Rollouts, sample_streams  # noqa: E402
from orepack.vector import PackEngine  # noqa: E402

KNOWN = 7  # the feature "next ore shown" (orepack.agent.net.build_inputs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--rounds", type=int, nargs="+", required=True)
    ap.add_argument("--futures", type=int, default=None, help="default: the run's")
    ap.add_argument("--net", default=None, help="also judge this network's picks")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    run = Path(a.run)
    c = json.loads((run / "state.json").read_text())["config"]
    cfg = ExpertConfig(**c)
    M = a.futures or cfg.rollouts
    same, gap, n_states = [], [], 0
    net_same, net_gap = [], []
    net = None
    if a.net:
        from orepack.agent.checkpoint import load_agent
        from orepack.agent.policy import DEFAULT_AGENT

        net, _ = load_agent(DEFAULT_AGENT if a.net == "default" else a.net)
        net.eval()
    for rnd in a.rounds:
        for ref, g in zip(cfg.tasks(rnd), _load_labels(run / f"labels-{rnd}.npz"), strict=True):
            if not len(g["count"]):
                continue
            lib, inst, size = task_of(ref, cfg.task_space())
            eng = PackEngine(lib, inst, size, "op1s", num_envs=1)
            bank = OreBank([o.matrix for o in eng.pool])
            roll = Rollouts(bank)
            L, W = g["shape"]
            areas = bank.bank.areas[bank.pool]
            T = 2 * int(np.ceil(L * W / float(areas.min()))) + 64
            rng = np.random.default_rng([rnd, 0x5EED])
            for i in range(len(g["count"])):
                q = g["q"][i]
                idx = np.flatnonzero(np.isfinite(q))
                if len(idx) < 2 or g["feats"][i, 0, KNOWN] > 0.5:
                    continue  # one candidate, or an OP-2s state (its next ore is not stored)
                after = torch.from_numpy(g["maps"][i, idx, 0] > 127).float()
                st = sample_streams(rng, len(bank.pool), M, T)
                pd = roll.run(after.repeat_interleave(M, dim=0), st.repeat(len(idx), 1), None)
                q2 = pd.reshape(len(idx), M).double().mean(dim=1).numpy()
                stored = int(np.argmax(q[idx]))
                same.append(int(np.argmax(q2)) == stored)
                gap.append(100 * (q2.max() - q2[stored]))
                if net is not None:
                    n = int(g["count"][i])
                    with torch.inference_mode():
                        maps = torch.from_numpy(g["maps"][i, :n]).float() / 255
                        feats = torch.from_numpy(g["feats"][i, :n])
                        logits, _ = net(maps, feats, torch.zeros(n, dtype=torch.long), 1)
                    pick = int(np.argmax(logits.numpy()[idx]))
                    net_same.append(int(np.argmax(q2)) == pick)
                    net_gap.append(100 * (q2.max() - q2[pick]))
                n_states += 1
        print(f"round {rnd}: {n_states} OP-1s states so far", flush=True)
    print(
        f"{n_states} states, {M} futures: same best {np.mean(same):.3f}, gap of the stored "
        f"best {np.mean(gap):.3f} points (median {np.median(gap):.3f})"
    )
    if net is not None:
        print(
            f"the network's pick: same best {np.mean(net_same):.3f}, gap {np.mean(net_gap):.3f} "
            f"points (median {np.median(net_gap):.3f})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
