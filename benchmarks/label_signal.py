"""Label signal: how much of a search's labels is signal, and how much of it a scorer (a
network, a heuristic) or a picker captures, measured on independent futures.

States come from OP-1s episodes played by ``--driver`` (default the embedded agent, no
search) on the tasks of ``--sets``; every ``--every``-th decision is kept, at most
``--states`` a task. At each state every candidate (the top 12 placements by edges in
contact, the agent's candidates) is played out by greedy-contact to the end of the episode on
the **same** ``--futures`` sampled ore futures (``orepack.playouts.Rollouts``,
``sample_streams``), and each future's final PD is kept. The futures are split into two
independent halves A and B. Values are **centred within their state** (a candidate's value
minus the state's mean over the candidates considered), so only differences between
candidates count. Reported, with 95 % CIs from a bootstrap over episodes (states of one
episode are not independent):

* **split-half reliability**: the correlation of the half-A and half-B values of the same
  candidates (over the top ``--top`` candidates by the ``--versus`` scorer, and over all), and
  the Spearman-Brown reliability of the full-futures labels, ``2r / (1 + r)``;
* **correlation with an independent half**: each scorer's centred scores against the half-B
  values (a scorer never sees futures, so half B is independent of it);
* **per-decision gain**: each picker's pick against the ``--versus`` scorer's pick, valued on
  half B (PD points a decision). Pickers are the scorers' argmaxes and the half-A searches
  (``search-A``: the best half-A mean of all candidates; ``search-A top N``: of the
  ``--versus`` scorer's top N), which half B judges on futures they did not see.

Scorers (``--scorers``): ``edges`` (greedy-contact), ``expectimax-contact`` (edges + the pool
mean of the next ore's best edges), ``dead-share`` (minus the after-state's dead share),
``dead-contact`` / ``expectimax-dead`` (the heuristics' scores, their default weights),
``agent`` (the embedded network's logits) or ``agent:PATH`` (another checkpoint's); and
inputs a network could be given: ``landing-dead-share`` (minus the share of empty cells no
*landing-row* placement of a pool ore covers now: the coverage's second channel),
``pool-fit`` (the share of the pool's distinct rotations that still fit somewhere: which of
the pool's shapes the after-state leaves room for) and ``fit-positions`` (log 1 + the
fitting corners over all pool rotations).

``--probe``: does a scorer add to ``--versus``? A least-squares probe of the half-B values
(centred, all candidates) on the versus scorer alone and on it plus each other scorer (and
on all of them), fitted leave one task out; the correlation of its held-out predictions
with half B, and the gain of each addition over the versus scorer alone (CIs: the same
bootstrap over episodes, the predictions fixed). Screen features on the ``screen`` set.

    .venv/bin/python benchmarks/label_signal.py --sets library1 --instances S-5-3 S-10-2 \\
        --states 30 --futures 64
    .venv/bin/python benchmarks/label_signal.py --sets generated --tasks 5 --max-cells 700
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from heldout_table import set_tasks  # noqa: E402

from orepack.candidates import (  # noqa: E402
    after_coverage,
    after_terms,
    expand,
    fit_maps,
    observed,
    pool_bank,
)
from orepack.env import OrePackEnv  # noqa: E402
from orepack.generate import TaskSpace, heldout_tasks, seed_range_of  # noqa: E402
from orepack.ores import load_instances  # noqa: E402
from orepack.playouts import Rollouts, sample_streams  # noqa: E402
from orepack.policies import make_policy  # noqa: E402
from orepack.policies.search import DeadContact, ExpectimaxDead  # noqa: E402

TOP_K = 12  # the candidates of a state: the agent's and expectimax-contact's
#: candidate inputs scored from scratch (``--scorers``; see the module docstring)
EXTRA = ("landing-dead-share", "pool-fit", "fit-positions")
SETS = ("library1", "generated", "screen", "library2", "esicup", "generalization")


def tasks_of(a) -> list[tuple[str, object, str | None, tuple | None]]:
    out = []
    for name in a.sets:
        if name == "library1":
            insts = [i.id for i in load_instances().values() if i.library == "library1"]
            out += [(i, "library1", i, None) for i in (a.instances or insts)]
        elif name == "generated":
            sp = TaskSpace(max_cells=a.max_cells) if a.max_cells else None
            out += [(t.describe(), t.library, None, t.bin) for t in heldout_tasks(a.tasks, 0, sp)]
        elif name in SETS:
            out += set_tasks(name, a.tasks, a.max_cells)
        else:
            raise SystemExit(f"label_signal: unknown set {name!r}; known: {', '.join(SETS)}")
    return out


class Scorers:
    """The scores of a state's candidates by each named scorer."""

    def __init__(self, names, library, instance, bin_, bank):
        self.names, self.bank, self.pool = names, bank, tuple(bank.pool)
        self.agents = {}
        for n in names:
            if n == "agent" or n.startswith("agent:"):
                from orepack.agent.policy import make_agent

                ckpt = n.split(":", 1)[1] if ":" in n else None
                self.agents[n] = make_agent(
                    library=library, instance=instance, bin=bin_, mode="op1s", checkpoint=ckpt
                )
            elif n not in (
                "edges",
                "expectimax-contact",
                "dead-share",
                "dead-contact",
                "expectimax-dead",
                *EXTRA,
            ):
                raise SystemExit(f"label_signal: unknown scorer {n!r}")

    def __call__(self, obs, info, bins, c) -> dict[str, np.ndarray]:
        edges = c.edges.double()
        nxt = after_terms(bins, c, self.bank, self.pool, maps=False).best.mean(dim=1).double()
        extra = any(n in EXTRA for n in self.names)  # (the landing-row map in the same pass)
        cov = after_coverage(bins, c, self.bank, self.pool, landing=extra)
        dead = cov.dead_count.double()
        L, W = bins.shape[-2:]
        base = {
            "edges": edges,
            "expectimax-contact": edges + nxt,
            "dead-share": -dead / (L * W),
            "dead-contact": edges - DeadContact.weight * dead,
            "expectimax-dead": edges + nxt - ExpectimaxDead.weight * dead,
        }
        if extra:
            base["landing-dead-share"] = -(
                ((c.after < 0.5) & ~cov.landing).flatten(1).sum(dim=1).double() / (L * W)
            )
            fit = fit_maps(c.after, self.bank, self.pool)  # (C, K, L, W)
            base["pool-fit"] = fit.flatten(2).any(dim=2).double().mean(dim=1)
            base["fit-positions"] = torch.log1p(fit.flatten(1).sum(dim=1).double())
        # the bottom-left tie-break of the policies, so an argmax is the policy's pick
        tie = 1e-6 * c.bl.double() / float(4 * W * L + 1)
        out = {}
        for n in self.names:
            if n in self.agents:
                s = self.agents[n].decide(obs, info).scores[c.action.numpy()]
                out[n] = np.asarray(s, dtype=np.float64)
            else:
                out[n] = (base[n] + tie).numpy()
        return out


def collect(a, task, t_index: int, log) -> list[dict]:
    """The labelled states of one task: candidates' per-future PDs and scores."""
    label, library, instance, bin_ = task
    env = OrePackEnv(library, instance, bin=bin_, mode="op1s")
    bank = pool_bank(library, instance)
    driver = make_policy(a.driver, library=library, mode="op1s", bin=bin_, instance=instance)
    scorers = Scorers(a.scorers, library, instance, bin_, bank)
    roll = Rollouts(bank)
    areas = bank.bank.areas[bank.pool]
    L, W = env.engine.L, env.engine.W
    T = 2 * int(np.ceil(L * W / float(areas.min()))) + 64
    out: list[dict] = []
    ep = 0
    while len(out) < a.states and ep < a.max_episodes:
        seed = a.seed + ep
        obs, info = env.reset(seed=seed)
        driver.reset(seed)
        step, done = 0, False
        while not done and len(out) < a.states:
            d = driver.decide(obs, info)
            if step % a.every == 0:
                with torch.inference_mode():
                    bins, landing, ore, m = observed(obs, info, bank)
                    c = expand(bins, bank, ore, landing, m, TOP_K)
                    if len(c) > 1:
                        rng = np.random.default_rng([t_index, seed, step, 0x51])
                        st = sample_streams(rng, len(bank.pool), a.futures, T)
                        pd = roll.run(c.after.repeat_interleave(a.futures, 0), st.repeat(len(c), 1))
                        q = pd.reshape(len(c), a.futures).double().numpy()
                        out.append(
                            {
                                "task": label,
                                "episode": f"{label}#{seed}",
                                "q": q,
                                "scores": scorers(obs, info, bins, c),
                            }
                        )
            obs, _, term, trunc, info = env.step(d.action)
            done = term or trunc
            step += 1
        ep += 1
    log(f"  {label}: {len(out)} states from {ep} episodes")
    return out


def centred(v: np.ndarray, sel: np.ndarray) -> np.ndarray:
    return v[sel] - v[sel].mean()


def corr(x: list[np.ndarray], y: list[np.ndarray]) -> float:
    a, b = np.concatenate(x), np.concatenate(y)
    if len(a) < 3 or a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def analyse(states: list[dict], a) -> dict:
    M = a.futures
    h = M // 2
    versus = a.versus
    pickers = list(a.scorers) + ["search-A", f"search-A top {a.top}"]
    per_state = []
    for s in states:
        q = s["q"]
        qa, qb = q[:, :h].mean(axis=1), q[:, h:].mean(axis=1)
        ref = s["scores"][versus]
        top = np.zeros(len(q), bool)
        top[np.argsort(-ref, kind="stable")[: a.top]] = True
        alls = np.ones(len(q), bool)
        picks = {n: int(np.argmax(s["scores"][n])) for n in a.scorers}
        picks["search-A"] = int(np.argmax(qa))
        ti = np.flatnonzero(top)
        picks[f"search-A top {a.top}"] = int(ti[np.argmax(qa[ti])])
        per_state.append(
            {
                "episode": s["episode"],
                "rel_top": (centred(qa, top), centred(qb, top)),
                "rel_all": (centred(qa, alls), centred(qb, alls)),
                "sc_top": {n: (centred(s["scores"][n], top), centred(qb, top)) for n in a.scorers},
                "sc_all": {
                    n: (centred(s["scores"][n], alls), centred(qb, alls)) for n in a.scorers
                },
                "gain": {n: 100 * (qb[picks[n]] - qb[picks[versus]]) for n in pickers},
                "changed": {n: picks[n] != picks[versus] for n in pickers},
            }
        )
    episodes = sorted({p["episode"] for p in per_state})
    by_ep = {e: [p for p in per_state if p["episode"] == e] for e in episodes}

    def stats(ps) -> dict:
        r = {
            "rel_top": corr([p["rel_top"][0] for p in ps], [p["rel_top"][1] for p in ps]),
            "rel_all": corr([p["rel_all"][0] for p in ps], [p["rel_all"][1] for p in ps]),
        }
        for n in a.scorers:
            r[f"top:{n}"] = corr([p["sc_top"][n][0] for p in ps], [p["sc_top"][n][1] for p in ps])
            r[f"all:{n}"] = corr([p["sc_all"][n][0] for p in ps], [p["sc_all"][n][1] for p in ps])
        for n in pickers:
            r[f"gain:{n}"] = float(np.mean([p["gain"][n] for p in ps]))
            r[f"changed:{n}"] = float(np.mean([p["changed"][n] for p in ps]))
        return r

    point = stats(per_state)
    rng = np.random.default_rng(0xB007)
    boots = []
    for _ in range(a.bootstrap):
        pick = rng.integers(len(episodes), size=len(episodes))
        boots.append(stats([p for i in pick for p in by_ep[episodes[i]]]))

    def interval(vals: list[float]) -> tuple[float, float]:
        v = np.array(vals, dtype=float)
        v = v[np.isfinite(v)]
        return tuple(np.percentile(v, [2.5, 97.5])) if len(v) else (np.nan, np.nan)

    ci = {k: interval([b[k] for b in boots]) for k in point}
    return {"point": point, "ci": ci, "states": len(per_state), "episodes": len(episodes)}


def probe(states: list[dict], a) -> dict:
    """Leave-one-task-out least squares of the centred half-B values on the centred,
    standardised scores of ``a.versus`` alone, with each other scorer, and with all; the
    correlations of the held-out predictions with half B and their gains over the versus
    scorer alone, with bootstrap CIs over episodes (the predictions fixed)."""
    h = a.futures // 2
    others = [n for n in a.scorers if n != a.versus]
    sets = {a.versus: [a.versus], **{f"+ {n}": [a.versus, n] for n in others}}
    if len(others) > 1:
        sets["+ all"] = list(a.scorers)
    y, task, ep, st, X = [], [], [], [], {n: [] for n in a.scorers}
    for i, s in enumerate(states):
        qb = s["q"][:, h:].mean(axis=1)
        y.append(qb - qb.mean())
        task += [s["task"]] * len(qb)
        ep += [s["episode"]] * len(qb)
        st += [i] * len(qb)
        for n in a.scorers:
            v = np.asarray(s["scores"][n], dtype=np.float64)
            X[n].append(v - v.mean())
    y = np.concatenate(y)
    task, ep, st = np.array(task), np.array(ep), np.array(st)
    starts = np.flatnonzero(np.r_[True, st[1:] != st[:-1]])  # each state's first candidate
    Z = {}
    for n in a.scorers:
        v = np.concatenate(X[n])
        Z[n] = (v - v.mean()) / (v.std() or 1.0)
    preds = {}
    for key, names in sets.items():
        F = np.stack([Z[n] for n in names], axis=1)
        p = np.zeros_like(y)
        for t in np.unique(task):
            tr = task != t
            w = np.linalg.lstsq(F[tr], y[tr], rcond=None)[0]
            p[~tr] = F[~tr] @ w
        preds[key] = p

    # each state's pick by each probe (its prediction's argmax), valued on half B against the
    # versus scorer's own pick, PD points a decision
    vs = np.array([int(np.argmax(s["scores"][a.versus])) for s in states])
    value = {}
    for k, p in preds.items():
        pk = np.array([int(np.argmax(v)) for v in np.split(p, starts[1:])])
        value[k] = 100 * np.array(
            [y[starts[i] + pk[i]] - y[starts[i] + vs[i]] for i in range(len(vs))]
        )

    def measures(idx) -> dict:
        r = {k: float(np.corrcoef(p[idx], y[idx])[0, 1]) for k, p in preds.items()}
        r.update({f"gain {k}": r[k] - r[a.versus] for k in sets if k != a.versus})
        si = np.flatnonzero(np.isin(np.arange(len(vs)), st[idx]))
        w = np.bincount(st[idx], minlength=len(vs))[si] // np.maximum(
            np.bincount(st, minlength=len(vs))[si], 1
        )  # how often each state was drawn
        r.update({f"pick {k}": float(np.average(v[si], weights=w)) for k, v in value.items()})
        return r

    episodes = np.unique(ep)
    rows = {e: np.flatnonzero(ep == e) for e in episodes}
    point = measures(np.arange(len(y)))
    rng = np.random.default_rng(0x9E0B)
    boots = []
    for _ in range(a.bootstrap):
        pick = rng.integers(len(episodes), size=len(episodes))
        boots.append(measures(np.concatenate([rows[episodes[i]] for i in pick])))
    ci = {k: tuple(np.percentile([b[k] for b in boots], [2.5, 97.5])) for k in point}
    return {"point": point, "ci": ci, "sets": sets, "tasks": len(np.unique(task))}


def probe_report(pr, a) -> list[str]:
    lines = [
        "",
        f"Probe (least squares, leave one of {pr['tasks']} tasks out; all candidates):",
        "",
        "| probe inputs | correlation with half B | gain over the versus scorer alone | its pick"
        f" over {a.versus}'s, PD points a decision |",
        "|---|---|---|---|",
    ]
    for k in pr["sets"]:
        g = "" if k == a.versus else fmt(pr, f"gain {k}", signed=True)
        pick = "" if k == a.versus else fmt(pr, f"pick {k}", signed=True)
        lines.append(f"| {k} | {fmt(pr, k)} | {g} | {pick} |")
    return lines


def fmt(res, key, scale="{:.2f}", signed=False) -> str:
    v, (lo, hi) = res["point"][key], res["ci"][key]
    f = ("{:+.3f}" if signed else scale).format
    return f"{f(v)} [{f(lo)}, {f(hi)}]"


def report(res, a) -> list[str]:
    h = a.futures // 2
    p = res["point"]
    lines = [
        f"{res['states']} states from {res['episodes']} episodes; {a.futures} common futures "
        f"a state, halves of {h}; 95 % bootstrap CIs over episodes in brackets.",
        "",
        f"| measure | top {a.top} by {a.versus} | all candidates (up to {TOP_K}) |",
        "|---|---|---|",
        f"| split-half reliability, {h} vs {h} futures | {fmt(res, 'rel_top')} | "
        f"{fmt(res, 'rel_all')} |",
        f"| Spearman-Brown, {a.futures}-future labels | {2 * p['rel_top'] / (1 + p['rel_top']):.2f} "
        f"| {2 * p['rel_all'] / (1 + p['rel_all']):.2f} |",
    ]
    for n in a.scorers:
        lines.append(
            f"| correlation with half B: {n} | {fmt(res, 'top:' + n)} | {fmt(res, 'all:' + n)} |"
        )
    lines += [
        "",
        f"| picker | gain over {a.versus}'s pick, PD points a decision (half B) | picks changed |",
        "|---|---|---|",
    ]
    for n in list(a.scorers) + ["search-A", f"search-A top {a.top}"]:
        if n == a.versus:
            continue
        lines.append(
            f"| {n} | {fmt(res, 'gain:' + n, signed=True)} | {100 * p['changed:' + n]:.0f} % |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", nargs="+", default=["library1"], help=f"of {', '.join(SETS)}")
    ap.add_argument("--instances", nargs="*", default=None, help="library1's (default all)")
    ap.add_argument("--tasks", type=int, default=5, help="tasks of a generated set")
    ap.add_argument("--max-cells", type=int, default=700, help="generated tasks' largest bin")
    ap.add_argument("--driver", default="agent", help="the policy that plays the episodes")
    ap.add_argument(
        "--scorers",
        nargs="+",
        default=["agent", "edges", "expectimax-contact", "dead-share", "dead-contact"],
    )
    ap.add_argument("--versus", default=None, help="the reference scorer (default: the first)")
    ap.add_argument("--top", type=int, default=4)
    ap.add_argument("--futures", type=int, default=64)
    ap.add_argument("--states", type=int, default=30, help="per task")
    ap.add_argument("--every", type=int, default=3, help="keep every N-th decision")
    ap.add_argument("--max-episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=10_000, help="first episode seed")
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--json", default=None, help="write the measures here")
    ap.add_argument(
        "--probe", action="store_true", help="does each scorer add to --versus? (see above)"
    )
    a = ap.parse_args(argv)
    a.versus = a.versus or a.scorers[0]
    if a.versus not in a.scorers:
        raise SystemExit("label_signal: --versus must be one of --scorers")
    if a.futures < 4 or a.futures % 2:
        raise SystemExit("label_signal: --futures must be even, at least 4")
    if "screen" in a.sets and seed_range_of(a.seed) != "screen":
        print("label_signal: note: the screen set with evaluation seeds", file=sys.stderr)
    torch.set_num_threads(1)
    t, c = time.time(), time.process_time()
    states: list[dict] = []
    for i, task in enumerate(tasks_of(a)):
        states += collect(a, task, i, lambda m: print(m, file=sys.stderr, flush=True))
    if not states:
        raise SystemExit("label_signal: no state with two candidates or more")
    res = analyse(states, a)
    lines = report(res, a)
    if a.probe:
        res["probe"] = probe(states, a)
        lines += probe_report(res["probe"], a)
    print("\n".join(lines))
    print(f"\n({time.time() - t:.0f} s wall, {time.process_time() - c:.0f} s CPU)", file=sys.stderr)
    if a.json:
        Path(a.json).write_text(json.dumps({"args": vars(a), **res}, default=float, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
