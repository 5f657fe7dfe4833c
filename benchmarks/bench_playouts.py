"""Playouts at the machine's limit: the compiled engine against the torch engine, one thread.

Three measures, each on 20x20 (library 1, S-10-2), 30x36 (library 1's S-10-2 pool on a 30x36
bin) and 60x60 (library 2, all seven big ores), both engines in the same run:

* **playout steps per CPU-second** (``time.thread_time``): playouts to the end of the episode
  from after-states of seeded greedy-contact episodes at every fill level, by the
  greedy-contact and the lookahead-contact bases (``Rollouts.placements`` counts the steps);
  both engines play the same moves (tests/test_agent_rollouts.py), so the same steps;
* **labelled states per CPU-second**: every candidate of a state (up to the agent's 12, the
  top ones by edges, ``orepack.candidates.expand``) played out on ``--futures`` common futures
  to the end, what the expert labels of all candidates cost in playouts;
* **expert labels** (``orepack.agent.expert.label_task``, the whole labelling of expert
  iteration: the embedded agent plays a library-1 S-10-2 episode with its search, every state
  labelled): labelled states per CPU-second with the network's top 4 and with all its 12
  candidates played out on 64 futures each;
* **the move analysis** of a finished 20x20 game (85 greedy-contact moves on S-5-1, seed 7:
  ``orepack.analysis.analyse_game``, 4 candidates + the player's x 16 futures a move): seconds;
* **training collection**: env steps per CPU-second of the batched env engine alone
  (``orepack.vector.PackEngine``, 16 library-1 S-10-1 bins, random legal moves, masks and
  observations included), to set beside the trainers' 216-293 env steps per second
  (docs/scaling.md): what a faster engine could save them;
* **the search's decision**: the median CPU milliseconds of the agent with its rollout search
  (4 candidates x 8 futures) against greedy-contact's on the same states, interleaved, with
  the playouts to the end (``horizon=end``) and with the default horizon (``auto``).

    .venv/bin/python benchmarks/bench_playouts.py [--states 12] [--futures 64] [--quick]

Timings go to docs/agent.md ("Playouts"), never into a test.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orepack.candidates import expand, observed, pool_bank  # noqa: E402
from orepack.env import OrePackEnv  # noqa: E402
from orepack.playouts import Rollouts, sample_streams  # noqa: E402
from orepack.policies import make_policy  # noqa: E402

CASES = [
    ("20x20", "library1", "S-10-2", None),
    ("30x36", "library1", "S-10-2", (30, 36)),
    ("60x60", "library2", None, None),
]


def episode_states(library, instance, bin_, n, seed=0):
    """``n`` (obs, info) pairs of seeded greedy-contact episodes, spread over every fill level
    (every state of as many episodes as it takes, then evenly thinned)."""
    env = OrePackEnv(library, instance, bin=bin_, mode="op1s")
    gc = make_policy("greedy-contact", library=library, mode="op1s", instance=instance)
    out = []
    s = seed
    while len(out) < 3 * n:
        obs, info = env.reset(seed=s)
        done = False
        while not done:
            out.append((obs, info))
            obs, _, term, trunc, info = env.step(gc.decide(obs, info).action)
            done = term or trunc
        s += 1
    return [out[i] for i in np.linspace(0, len(out) - 1, n).round().astype(int)]


def stream_len(bank, L, W) -> int:
    areas = bank.bank.areas[bank.pool]
    return 2 * int(np.ceil(L * W / float(areas.min()))) + 64


def cpu(fn):
    t = time.thread_time()
    out = fn()
    return time.thread_time() - t, out


def playout_rate(bank, sts, base, engine, futures, seed=1):
    """Steps per CPU-second of ``futures`` playouts from each state's bin."""
    roll = Rollouts(bank, base, engine=engine)
    L, W = sts[0][0]["bin"].shape
    rng = np.random.default_rng(seed)
    after = torch.stack([torch.as_tensor(o["bin"], dtype=torch.float32) for o, _ in sts])
    after = after.repeat_interleave(futures, dim=0)
    streams = sample_streams(rng, len(bank.pool), len(after), stream_len(bank, L, W))
    roll.run(after[:1], streams[:1])  # warm: compile or load the kernel, the FFT caches
    dt, _ = cpu(lambda: roll.run(after, streams))
    return roll.placements / dt, roll.placements


def label_rate(bank, sts, engine, futures, top_k=12, seed=2):
    """Labelled states per CPU-second: all (up to ``top_k``) candidates of each state played
    out on ``futures`` common futures to the end."""
    roll = Rollouts(bank, engine=engine)
    rng = np.random.default_rng(seed)
    warm = True
    total = 0.0
    for obs, info in sts:
        bins, landing, ore, m = observed(obs, info, bank)
        L, W = bins.shape[-2:]
        t = time.thread_time()
        c = expand(bins, bank, ore, landing, m, top_k=top_k)
        st = sample_streams(rng, len(bank.pool), futures, stream_len(bank, L, W))
        if warm:
            roll.run(c.after[:1], st[:1])
            warm = False
            t = time.thread_time()
        roll.run(c.after.repeat_interleave(futures, dim=0), st.repeat(len(c), 1))
        total += time.thread_time() - t
    return len(sts) / total


def decision_ms(library, instance, sts, horizon, engine):
    """Median CPU ms of greedy-contact's decision and of the agent + search 4's, same states
    interleaved."""
    from orepack.agent.policy import make_agent

    gc = make_policy("greedy-contact", library=library, mode="op1s", instance=instance)
    ag = make_agent(library, instance, mode="op1s", search=4, horizon=horizon)
    ag._roll.engine = engine
    ag.reset(0)
    gc.decide(*sts[0])
    ag.decide(*sts[0])
    t_gc, t_ag = [], []
    for obs, info in sts:
        t_gc.append(cpu(lambda: gc.decide(obs, info))[0])  # noqa: B023
        t_ag.append(cpu(lambda: ag.decide(obs, info))[0])  # noqa: B023
    return 1e3 * np.median(t_gc), 1e3 * np.median(t_ag)


def with_engine(module, engine):
    """``module.Rollouts`` made with ``engine`` (the labeller and the analysis build their
    own); returns the original to put back."""
    orig = module.Rollouts

    def make(bank, base="greedy-contact", **kw):
        return orig(bank, base, engine=engine, **kw)

    module.Rollouts = make
    return orig


def label_states_rate(engine, search, futures, episodes):
    """Labelled states per CPU-second of ``label_task`` on library 1 S-10-2."""
    import orepack.agent.expert as ex
    from orepack.agent.checkpoint import load_agent
    from orepack.agent.policy import DEFAULT_AGENT

    net, _ = load_agent(DEFAULT_AGENT)
    cfg = {"search": search, "rollouts": futures}
    orig = with_engine(ex, engine)
    try:
        seeds = [int(ex.TRAIN_SEEDS.start) + i for i in range(episodes)]
        lab = ex.label_task(net.state_dict(), net.cfg.to_json(), ("lib1", "S-10-2"), seeds, cfg)
    finally:
        ex.Rollouts = orig
    return lab["decisions"] / lab["seconds"], lab["decisions"]


def analysis_seconds(engine):
    import orepack.analysis as an

    env = OrePackEnv("library1", "S-5-1", mode="op1s")
    gc = make_policy("greedy-contact", library="library1", mode="op1s", instance="S-5-1")
    obs, info = env.reset(seed=7)
    acts, done = [], False
    while not done:
        acts.append(gc.decide(obs, info).action)
        obs, _, term, trunc, info = env.step(acts[-1])
        done = term or trunc
    orig = with_engine(an, engine)
    try:
        an.analyse_game("library1", "S-5-1", None, "op1s", 7, acts[:2])  # warm
        t, c = time.perf_counter(), time.process_time()
        an.analyse_game("library1", "S-5-1", None, "op1s", 7, acts)
        return time.perf_counter() - t, time.process_time() - c, len(acts)
    finally:
        an.Rollouts = orig


def engine_rate(steps=200):
    from orepack.vector import PackEngine

    eng = PackEngine("library1", "S-10-1", None, "op2s", num_envs=16)
    eng.reset(seeds=list(range(16)))
    rng = np.random.default_rng(0)
    t = time.thread_time()
    for _ in range(steps):
        m = eng.action_masks()
        eng.observe()
        a = [int(rng.choice(np.flatnonzero(r.numpy()))) if bool(r.any()) else 0 for r in m]
        eng.step(torch.tensor(a))
        eng.reset_done()
    return steps * 16 / (time.thread_time() - t)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=12, help="states per bin")
    ap.add_argument("--futures", type=int, default=64, help="futures per labelled candidate")
    ap.add_argument("--quick", action="store_true", help="4 states, 16 futures (a smoke run)")
    ap.add_argument("--cases", nargs="*", default=None, help="20x20 30x36 60x60 (default: all)")
    a = ap.parse_args(argv)
    if a.quick:
        a.states, a.futures = 4, 16
    torch.set_num_threads(1)
    from orepack.fastplay import warm_up

    print(f"compiled kernel ready in {warm_up():.2f} s (first process on a machine: compiles)")
    cases = [c for c in CASES if a.cases is None or c[0] in a.cases]
    print("\n| bin | base | torch steps/CPU-s | compiled steps/CPU-s | ratio |")
    print("|---|---|---|---|---|")
    data = {}
    for name, lib, inst, b in cases:
        bank = pool_bank(lib, inst)
        sts = episode_states(lib, inst, b, a.states)
        data[name] = (lib, inst, bank, sts)
        for base in ("greedy-contact", "lookahead-contact"):
            # the torch engine on fewer states where it takes long (the rate is per step)
            n_t = len(sts) if base == "greedy-contact" else max(2, len(sts) // 4)
            rt, _ = playout_rate(bank, sts[:n_t], base, "torch", 8)
            rn, _ = playout_rate(bank, sts, base, "numba", 8)
            print(f"| {name} | {base} | {rt:,.0f} | {rn:,.0f} | {rn / rt:.1f}x |", flush=True)
    print(
        f"\n| bin | labelled states/CPU-s, torch | compiled | ratio | (all <=12 candidates "
        f"x {a.futures} futures, to the end) |"
    )
    print("|---|---|---|---|---|")
    for name, (_, _, bank, sts) in data.items():
        lt = label_rate(bank, sts[: max(2, len(sts) // 4)], "torch", a.futures)
        ln = label_rate(bank, sts, "numba", a.futures)
        print(f"| {name} | {lt:.2f} | {ln:.2f} | {ln / lt:.1f}x | |", flush=True)
    if a.cases is None or "20x20" in a.cases:
        print("\n| expert labels (label_task, S-10-2, 64 futures) | torch | compiled | ratio |")
        print("|---|---|---|---|")
        for search in (4, 12):
            lt, _ = label_states_rate("torch", search, 64, 1)
            ln, _ = label_states_rate("numba", search, 64, 1 if a.quick else 3)
            print(
                f"| top {search} candidates: labelled states / CPU-s | {lt:.1f} | {ln:.1f} | "
                f"{ln / lt:.1f}x |",
                flush=True,
            )
        for eng in ("torch", "numba"):
            w, c, n = analysis_seconds(eng)
            print(
                f"\nanalysis of a {n}-move 20x20 game, {eng} engine: {w:.2f} s wall, {c:.2f} s CPU",
                flush=True,
            )
    print(
        f"\ntraining collection: the env engine alone, {engine_rate():,.0f} env steps/CPU-s",
        flush=True,
    )
    print("\n| bin | horizon | engine | greedy-contact CPU ms | agent + search 4 CPU ms | ratio |")
    print("|---|---|---|---|---|---|")
    for name, (lib, inst, _, sts) in data.items():
        for horizon, engine in (("auto", "torch"), ("end", "numba"), ("auto", "numba")):
            g, s = decision_ms(lib, inst, sts, horizon, engine)
            print(
                f"| {name} | {horizon} | {engine} | {g:.1f} | {s:.1f} | {s / g:.1f}x |", flush=True
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
