"""The paper's tables and figures, and ours: ``orepack reproduce [--quick] [--out results/]``.

One command regenerates §4 of the paper on our libraries (docs/experiments.md explains every
choice; results/README.md discusses the full run):

* Table 1: library 1, S-5-1 ... S-20-1; Table 2: library 2, E1-E3 (bins 40x60, 60x60,
  80x60); Table 3: the generalization ores, E-1 and E-2; Table 4 (ours): ESICUP shapes
  rasterized into libraries (``sample_libraries/esicup_*``). Every table has the same columns:
  Toledo (exact, offline), Albano (search, offline), Q-learning, DDQN, Dueling DQN, PPO
  (OP-2s), MWRL (OP-1s), then our extra columns: PPO on OP-1s, the embedded default models
  (when shipped), greedy-reward, greedy-contact, lookahead (OP-2s), bottom-left, random.
* Fig. 6 learning curves, Fig. 7 ablation (full network, without NFM, without attention,
  without both), Fig. 8 average PD per method, Fig. 9 share of dangerous actions per method,
  Fig. 10 decision time per method.

Honesty rules built in: every online cell is the mean over the same seeded episodes (episode
``i`` uses seed ``seed + i`` for every method, so a row compares methods on identical ore
sequences) with a 95% t confidence interval; the offline planners (Toledo, Albano) solve each
instance once (they choose their own ores, so they do not play the sequences) and report one
deterministic value (Toledo with its proven bound and gap). Nothing is tuned per table: the
learners are trained with one fixed, recorded budget per library and reused for every table.

Learners: every learner column is trained here with the profile's budget (cached under
``OUT/models/PROFILE/``, so a second run only evaluates); the embedded default checkpoints,
trained by the learning issue with their own budget, get columns of their own when present.

Profiles: ``full`` (the default: 100 episodes, the results in ``results/``), ``quick``
(``--quick``: a smoke test of every table and figure in a few minutes; its learners are
barely trained, its numbers are not results) and ``tiny`` (the test suite; chosen with the
environment variable ``OREPACK_REPRO_PROFILE=tiny``).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .errors import OrepackError
from .ores import load_instances
from .types import engine_info, engine_observation
from .vector import PackEngine

__all__ = [
    "Profile",
    "PROFILES",
    "METHODS",
    "Method",
    "ci95",
    "rollout",
    "reproduce",
    "rewrite",
    "cli_reproduce",
]

#: Numbers of the paper known here. Its tables could not be consulted in this environment;
#: the two decision times below are quoted in issue 7 (the experiments issue). Nothing else
#: is filled in: an unknown number is left out, never guessed.
PAPER: dict[str, Any] = {
    "decision_ms": {"mwrl": 530.0, "toledo": 16270.0},
    "note": "The paper's table values are not available here; only the decision times quoted "
    "in issue 7 (MWRL 0.53 s, Toledo 16.27 s) are known. The paper's libraries differ "
    "from ours (its figures of them are not available), so only orderings and ratios "
    "could compare anyway.",
}


# ---------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class Profile:
    """How much work a run does (one per ``--quick`` / full / tests)."""

    name: str
    """profile name (cache folders are per profile)"""
    episodes: int
    """seeded episodes per online cell (seeds seed .. seed + episodes - 1)"""
    seed: int = 10_000
    """first evaluation seed (distinct from the training seeds 0..)"""
    toledo_time: float = 20.0
    """CP-SAT deterministic time per instance (one worker: reproducible)"""
    albano_beam: int = 8
    """Albano beam width (run with width 1 as well, the better plan kept)"""
    albano_nodes: int = 400
    """Albano node budget per width (deterministic), then width 1"""
    train_steps: dict[str, int] = field(
        default_factory=lambda: {"library1": 20_000, "library2": 5_000}
    )
    """env steps per learner, per training library (the same for every learner)"""
    train_eval_episodes: int = 10
    """episodes of the trainers' own end-of-run evaluation (not used in the tables)"""
    timing_episodes: int = 3
    """episodes played one decision at a time to measure decision time (batch 1)"""
    tables: dict[str, list[str]] = field(
        default_factory=lambda: {
            "table1": ["S-5-1", "S-5-2", "S-5-3", "S-5-4", "S-10-1", "S-10-2", "S-15-1", "S-20-1"],
            "table2": ["E1", "E2", "E3"],
            "table3": ["E-1", "E-2"],
            "table4": [
                "ESICUP-jakobs2",
                "ESICUP-fu",
                "ESICUP-shapes0",
                "ESICUP-swim",
                "ESICUP-blaz1",
            ],
        }
    )
    """instances of each table"""
    timing_instances: tuple[str, str] = ("S-10-1", "E2")
    """a 20x20 and a 60x60 instance for the decision-time table"""
    smoke: bool = False
    """numbers are a smoke test, not results (said in every table)"""
    methods: tuple[str, ...] | None = None
    """the columns to run (None: every method of METHODS)"""
    ablations: tuple[str, ...] | None = None
    """the ablation variants to run (None: all four)"""
    episode_caps: dict[str, tuple[int, int]] = field(default_factory=lambda: {"lookahead": (20, 5)})
    """method -> (episodes on bins of at most 1000 cells, on larger bins) for methods too slow
    per decision to play every episode (the first N seeds, so the same sequences as the
    other methods' first N; 0: not run)"""
    toledo_terms: int = 1_500_000
    """coverage terms above which Toledo's position grid is coarsened"""


PROFILES: dict[str, Profile] = {
    "full": Profile(
        "full", episodes=100, toledo_time=10.0, train_steps={"library1": 15_000, "library2": 4_000}
    ),
    "quick": Profile(
        "quick",
        episodes=4,
        toledo_time=0.5,
        albano_beam=1,
        albano_nodes=40,
        train_steps={"library1": 512, "library2": 128},
        train_eval_episodes=1,
        timing_episodes=1,
        smoke=True,
        episode_caps={"lookahead": (2, 0)},
        toledo_terms=300_000,
        tables={
            "table1": ["S-5-1", "S-5-2", "S-5-3", "S-5-4", "S-10-1", "S-10-2", "S-15-1", "S-20-1"],
            "table2": ["E1", "E2", "E3"],
            "table3": ["E-1", "E-2"],
            "table4": [
                "ESICUP-jakobs2",
                "ESICUP-fu",
                "ESICUP-shapes0",
                "ESICUP-swim",
                "ESICUP-blaz1",
            ],
        },
    ),
    "tiny": Profile(
        "tiny",
        episodes=2,
        toledo_time=0.2,
        albano_beam=1,
        albano_nodes=5,
        train_steps={"library1": 128, "library2": 64},
        train_eval_episodes=1,
        timing_episodes=1,
        smoke=True,
        tables={"table1": ["S-5-1"], "table3": ["E-1"], "table4": ["ESICUP-shapes0"]},
        timing_instances=("S-5-1", "E-1"),
        methods=(
            "toledo",
            "albano",
            "ddqn",
            "ppo",
            "mwrl",
            "mwrl-default",
            "greedy-reward",
            "bottom-left",
        ),
        ablations=("full", "no-both"),
        episode_caps={},
    ),
}


@dataclass(frozen=True)
class Method:
    """One column of the tables."""

    key: str
    """key in results.json"""
    label: str
    """column header"""
    kind: str
    """'planner', 'heuristic', 'learned' (trained here) or 'default' (embedded checkpoint)"""
    mode: str = "op1s"
    """the mode it plays"""
    algo: str | None = None
    """training algorithm (learned)"""
    net: dict[str, Any] = field(default_factory=dict)
    """network overrides (ablations)"""
    in_paper: bool = False
    """a column of the paper's tables"""


METHODS: list[Method] = [
    Method("toledo", "Toledo", "planner", in_paper=True),
    Method("albano", "Albano", "planner", in_paper=True),
    Method("qlearning", "Q-learning", "learned", algo="qlearning", in_paper=True),
    Method("ddqn", "DDQN", "learned", algo="ddqn", in_paper=True),
    Method("dueling", "Dueling DQN", "learned", algo="dueling", in_paper=True),
    Method("ppo", "PPO (OP-2s)", "learned", "op2s", algo="ppo", in_paper=True),
    Method("mwrl", "MWRL (OP-1s)", "learned", algo="mwrl", in_paper=True),
    Method("ppo-op1s", "PPO (OP-1s)", "learned", algo="ppo"),
    Method("mwrl-default", "MWRL default", "default"),
    Method("ppo-default", "PPO default (OP-2s)", "default", "op2s"),
    Method("ppo-op1s-default", "PPO default (OP-1s)", "default", "op1s"),
    Method("greedy-reward", "greedy-reward", "heuristic"),
    Method("greedy-contact", "greedy-contact", "heuristic"),
    Method("lookahead", "lookahead (OP-2s)", "heuristic", "op2s"),
    Method("bottom-left", "bottom-left", "heuristic"),
    Method("random", "random", "heuristic"),
]

#: The ablation variants of Fig. 7: MWRL (OP-1s) with the switches of the network.
ABLATIONS: dict[str, dict[str, bool]] = {
    "full": {},
    "no-nfm": {"use_nfm": False},
    "no-attention": {"use_attention": False},
    "no-both": {"use_nfm": False, "use_attention": False},
}

#: The library a table's learners were trained on (generalization and ESICUP use library 1:
#: their ores are at library-1 scale and were never seen in training).
TRAIN_LIBRARY = {
    "table1": "library1",
    "table2": "library2",
    "table3": "library1",
    "table4": "library1",
}

#: Paired comparisons reported in paired.md (same seeds, so the difference of each episode).
PAIRS = [
    ("mwrl", "greedy-reward"),
    ("mwrl", "bottom-left"),
    ("ppo", "lookahead"),
    ("ppo", "mwrl"),
    ("ppo-op1s", "mwrl"),
    ("mwrl-default", "greedy-reward"),
    ("ppo-default", "lookahead"),
    ("ppo-op1s-default", "mwrl-default"),
]


# ---------------------------------------------------------------------------- statistics


def t_quantile(df: int, p: float = 0.975) -> float:
    """Student-t quantile (Cornish-Fisher expansion around the normal; exact enough for a CI,
    within 1e-3 for df >= 3; a short table below)."""
    table = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571}
    if p == 0.975 and df in table:
        return table[df]
    z = 1.959963984540054 if p == 0.975 else _norm_ppf(p)
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    return z + g1 / df + g2 / df**2 + g3 / df**3


def _norm_ppf(p: float) -> float:
    # bisection on erf: only used for p other than 0.975
    lo, hi = -10.0, 10.0
    for _ in range(100):
        mid = (lo + hi) / 2
        if 0.5 * (1 + math.erf(mid / math.sqrt(2))) < p:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def ci95(values: Sequence[float]) -> float:
    """Half-width of the 95% t confidence interval of the mean (0 for fewer than 2 values)."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) < 2:
        return 0.0
    return float(t_quantile(len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


# ---------------------------------------------------------------------------- rollouts


def policy_actor(policies: Sequence[Any]) -> Callable[[PackEngine], torch.Tensor]:
    """Batched actions from one Policy object per env (``policies[i]`` plays env ``i``)."""

    def act(eng: PackEngine) -> torch.Tensor:
        obs = eng.observe()
        a = torch.zeros(eng.B, dtype=torch.long)
        for i in (~eng.done).nonzero()[:, 0].tolist():
            o = engine_observation(eng, i, obs)
            a[i] = int(policies[i].decide(o, engine_info(eng, i, o["action_mask"])).action)
        return a

    return act


def net_actor(policy: Any) -> Callable[[PackEngine], torch.Tensor]:
    """Batched greedy actions of a :class:`~orepack.policies.learned.LearnedPolicy`'s network:
    the masked argmax of the actor's logits, or (Q-networks, unmasked like the paper's DQN
    baselines) the argmax of Q over all 4W actions - what ``LearnedPolicy.decide`` does."""
    from .train.common import engine_obs

    net, cfg, is_q = policy.net, policy.cfg, policy.is_q

    def act(eng: PackEngine) -> torch.Tensor:
        x = engine_obs(eng, use_nfm=cfg.use_nfm)
        if not cfg.next_ore:
            x.pop("next_nfm", None)
        with torch.inference_mode():
            if is_q:
                return net(x).argmax(dim=1)
            mask = x["action_mask"].bool()
            logits = net(x, mask, value=False).logits
            return torch.where(mask, logits, torch.full_like(logits, -torch.inf)).argmax(dim=1)

    return act


def rollout(
    act: Callable[[PackEngine], torch.Tensor],
    library: str,
    instance: str | None,
    mode: str,
    episodes: int,
    seed: int,
    bin: tuple[int, int] | None = None,
) -> dict[str, Any]:
    """Play ``episodes`` seeded episodes at once on a batched engine (episode ``i``: seed
    ``seed + i``, the streams of :func:`orepack.evaluate.evaluate`).

    Returns:
        ``pd`` (list), ``placed``, ``misfits``, ``dangerous``, ``steps`` (lists per episode).
    """
    eng = PackEngine(library, instance, bin, mode, num_envs=episodes)
    eng.reset([seed + i for i in range(episodes)])
    final = eng.pd().clone()
    while not bool(eng.done.all()):
        res = eng.step(act(eng))
        ended = res.terminated | res.truncated
        final = torch.where(ended, res.final_pd, final)
    return {
        "pd": [round(float(p), 6) for p in final],
        "placed": eng.placed.tolist(),
        "misfits": eng.misfits.tolist(),
        "dangerous": eng.dangerous.tolist(),
        "steps": eng.steps.tolist(),
    }


def summarize(run: dict[str, Any]) -> dict[str, Any]:
    """A cell: mean, std, 95% CI and counts from a rollout."""
    pd = np.asarray(run["pd"])
    steps = int(np.sum(run["steps"]))
    return {
        "mean": float(pd.mean()),
        "std": float(pd.std(ddof=1)) if len(pd) > 1 else 0.0,
        "ci95": ci95(pd),
        "n": int(len(pd)),
        "pd": run["pd"],
        "placed_mean": float(np.mean(run["placed"])),
        "misfits_mean": float(np.mean(run["misfits"])),
        "dangerous": int(np.sum(run["dangerous"])),
        "steps": steps,
        "dangerous_rate": float(np.sum(run["dangerous"]) / max(1, steps)),
    }


# ---------------------------------------------------------------------------- the harness


class Harness:
    """One ``reproduce`` run: resolves methods, caches cells and models, writes the outputs."""

    def __init__(self, profile: Profile, out: Path, log: Callable[[str], None] | None = None):
        self.p = profile
        self.out = Path(out)
        self.cache = self.out / "cache" / profile.name
        self.models = self.out / "models" / profile.name
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.instances = load_instances()
        self.train_log: list[dict] = []
        self._policies: dict[tuple[str, str], Any] = {}
        self.unavailable: dict[str, str] = {}
        self.skipped: dict[str, list[str]] = {}
        self.methods = [m for m in METHODS if profile.methods is None or m.key in profile.methods]

    # ------------------------------------------------------------------ cache
    def _cached(self, key: dict, compute: Callable[[], dict]) -> dict:
        h = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
        path = self.cache / "cells" / f"{key.get('what', 'cell')}-{h}.json"
        if path.exists():
            try:
                return json.loads(path.read_text())["value"]
            except (json.JSONDecodeError, KeyError):
                pass
        value = compute()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"key": key, "value": value}) + "\n")
        return value

    # ------------------------------------------------------------------ learners
    def checkpoint(self, algo: str, mode: str, library: str, net: dict | None = None) -> Path:
        """The learner trained here (cached): ``OUT/models/PROFILE/NAME.json``."""
        from .nn import NetConfig
        from .train import train

        steps = self.p.train_steps[library]
        tag = "".join(
            f"-{k.replace('use_', 'no')}" for k, v in sorted((net or {}).items()) if not v
        )
        name = f"{algo}-{library}-{mode}{tag}"
        path = self.models / f"{name}.json"
        if not path.exists():
            self.log(f"training {name} for {steps} steps (seed 0) ...")
            t0 = time.perf_counter()
            overrides: dict[str, Any] = {"eval_episodes": self.p.train_eval_episodes}
            if net:
                overrides["net"] = NetConfig(**net)
            train(
                algo,
                mode,
                library,
                steps=steps,
                seed=0,
                device="cpu",
                out=self.models,
                name=name,
                progress=False,
                **overrides,
            )
            png = self.models / f"{name}.png"
            if png.exists():
                png.unlink()  # the combined Fig. 6 replaces the per-run curve
            self.log(f"  trained {name} in {time.perf_counter() - t0:.0f} s")
        meta = json.loads(path.read_text())
        self.train_log.append(
            {
                "name": name,
                "algo": algo,
                "mode": mode,
                "library": library,
                "net": net or {},
                "steps": meta.get("steps"),
                "wall_time_s": meta.get("wall_time_s"),
                "csv": str((self.models / f"{name}.csv").relative_to(self.out)),
            }
        )
        return path

    def learned_policy(self, m: Method, library: str, net: dict | None = None) -> Any:
        from .policies.learned import LearnedPolicy

        key = (m.key + json.dumps(net or {}), library)
        if key not in self._policies:
            path = self.checkpoint(m.algo or m.key, m.mode, library, net)
            self._policies[key] = LearnedPolicy.load(path)
        return self._policies[key]

    def default_policy(self, m: Method, library: str, bin: tuple[int, int]) -> tuple[Any, str]:
        from .policies.learned import LearnedPolicy, default_checkpoint

        algo = m.key.split("-")[0]
        path, note = default_checkpoint(algo, library, bin, m.mode)
        return LearnedPolicy.load(path), f"{path.stem}: {note}"

    # ------------------------------------------------------------------ cells
    def episodes_for(self, m: Method, iid: str, episodes: int | None = None) -> int:
        """Episodes ``m`` plays on ``iid`` (its cap, if any; 0: not run)."""
        L, W = self.instances[iid].bin
        n = self.p.episodes if episodes is None else episodes
        caps = self.p.episode_caps.get(m.key)
        return n if caps is None else min(n, caps[1] if L * W > 1000 else caps[0])

    def online_cell(self, m: Method, table: str, iid: str) -> dict | None:
        inst = self.instances[iid]
        lib = inst.library
        p = replace(self.p, episodes=self.episodes_for(m, iid))
        if p.episodes == 0:
            self.skipped.setdefault(m.key, []).append(iid)
            return None
        base = {
            "what": "online",
            "method": m.key,
            "instance": iid,
            "episodes": p.episodes,
            "seed": p.seed,
            "mode": m.mode,
        }
        if m.kind == "heuristic":
            from .policies import make_policy

            def compute() -> dict:
                pols = [
                    make_policy(m.key, library=lib, mode=m.mode, bin=inst.bin)
                    for _ in range(p.episodes)
                ]
                for i, pol in enumerate(pols):
                    pol.reset(p.seed + i)
                return summarize(rollout(policy_actor(pols), lib, iid, m.mode, p.episodes, p.seed))

            return self._cached(base, compute)
        if m.kind == "learned":
            tlib = TRAIN_LIBRARY[table]
            pol = self.learned_policy(m, tlib)
            key = {**base, "checkpoint": str(pol.ckpt.path.name), "hash": _file_hash(pol.ckpt.path)}
            return self._cached(
                key,
                lambda: summarize(rollout(net_actor(pol), lib, iid, m.mode, p.episodes, p.seed)),
            )
        if m.kind == "default":
            try:
                pol, note = self.default_policy(m, lib, inst.bin)
            except OrepackError as e:
                self.unavailable[m.key] = str(e)
                return None
            key = {**base, "checkpoint": note, "hash": _file_hash(pol.ckpt.path)}
            cell = self._cached(
                key,
                lambda: summarize(rollout(net_actor(pol), lib, iid, m.mode, p.episodes, p.seed)),
            )
            return {**cell, "note": note}
        raise ValueError(m.kind)

    def planner_cell(self, m: Method, iid: str) -> dict:
        from .policies.albano import solve_albano
        from .policies.exact import solve_toledo

        inst = self.instances[iid]
        p = self.p
        if m.key == "albano":
            key = {
                "what": "albano",
                "instance": iid,
                "beam": p.albano_beam,
                "nodes": p.albano_nodes,
            }

            def compute() -> dict:
                plan = solve_albano(
                    inst.library, iid, beam=p.albano_beam, time_limit=None, max_nodes=p.albano_nodes
                )
                return _plan_cell(plan)

            return self._cached(key, compute)
        key = {
            "what": "toledo",
            "instance": iid,
            "time": p.toledo_time,
            "hint": "albano-greedy",
            "terms": p.toledo_terms,
        }

        def compute_t() -> dict:
            hint = solve_albano(inst.library, iid, beam=1, widths=(1,), time_limit=None)
            plan = solve_toledo(
                inst.library,
                iid,
                time_limit=p.toledo_time,
                seed=0,
                workers=1,
                hint=hint,
                term_budget=p.toledo_terms,
            )
            return _plan_cell(plan)

        return self._cached(key, compute_t)

    def decision_ms(self, m: Method, iid: str) -> float | None:
        """Median ms per decision at batch 1 (one env, the ``evaluate`` path)."""
        from .evaluate import evaluate

        inst = self.instances[iid]
        tlib = "library2" if inst.library == "library2" else "library1"
        if m.kind == "heuristic":
            pol: Any = m.key
        elif m.kind == "learned":
            pol = self.learned_policy(m, tlib)
        elif m.kind == "default":
            try:
                pol = self.default_policy(m, inst.library, inst.bin)[0]
            except OrepackError:
                return None
        else:
            return None
        n = self.episodes_for(m, iid, self.p.timing_episodes)
        if n == 0:
            return None
        res = evaluate(pol, inst.library, iid, mode=m.mode, episodes=n, seed=self.p.seed)
        return float(res["decision_ms_median"])

    # ------------------------------------------------------------------ the run
    def run(self) -> dict:
        t_start = time.perf_counter()
        p = self.p
        results: dict[str, Any] = {
            "profile": asdict(p),
            "paper": PAPER,
            "methods": {m.key: asdict(m) for m in METHODS},
        }
        for table, iids in p.tables.items():
            results[table] = {}
            results[table + "_std"] = {}
            results[table + "_n"] = {}
            cells: dict[str, dict[str, dict]] = {}
            for iid in iids:
                cells[iid] = {}
                for m in self.methods:
                    t0 = time.perf_counter()
                    cell = (
                        self.planner_cell(m, iid)
                        if m.kind == "planner"
                        else self.online_cell(m, table, iid)
                    )
                    if cell is None:
                        continue
                    cells[iid][m.key] = cell
                    self.log(
                        f"{table} {iid:>16} {m.key:>15}: {cell['mean']:.4f} "
                        f"± {cell['ci95']:.4f} (n={cell['n']}, {time.perf_counter() - t0:.1f} s)"
                    )
            results[table] = {i: {k: c["mean"] for k, c in row.items()} for i, row in cells.items()}
            results[table + "_std"] = {
                i: {k: c["std"] for k, c in row.items()} for i, row in cells.items()
            }
            results[table + "_n"] = {
                i: {k: c["n"] for k, c in row.items()} for i, row in cells.items()
            }
            results[table + "_cells"] = cells
        # ablation (Fig. 7): MWRL variants trained with the same budget, on table 1's instances
        results["ablation"], results["ablation_cells"] = self.ablation()
        # dangerous actions (Fig. 9) and the overall average (Fig. 8), over tables 1-3
        results["dangerous"], results["overall"] = self.aggregate(results)
        results["decision_ms"], results["decision_ms_large"] = {}, {}
        for m in self.methods:
            small = self.decision_ms(m, p.timing_instances[0])
            large = self.decision_ms(m, p.timing_instances[1])
            if m.kind == "planner":
                # a planner decides a whole instance at once: its time per instance
                small = _mean_solve_ms(results, m.key, "table1")
                large = _mean_solve_ms(results, m.key, "table2")
            if small is not None:
                results["decision_ms"][m.key] = small
            if large is not None:
                results["decision_ms_large"][m.key] = large
        results["paired"] = self.paired(results)
        results["training"] = self.train_log_unique()
        results["unavailable"] = self.unavailable
        results["skipped"] = self.skipped
        results["wall_time_s"] = round(time.perf_counter() - t_start, 1)
        return results

    def ablation(self) -> tuple[dict, dict]:
        mw = next(m for m in METHODS if m.key == "mwrl")
        iids = self.p.tables["table1"]
        values, cells = {}, {}
        for variant, net in ABLATIONS.items():
            if self.p.ablations is not None and variant not in self.p.ablations:
                continue
            pol = self.learned_policy(mw, "library1", net or None)
            act = net_actor(pol)
            per = {}
            for iid in iids:
                key = {
                    "what": "online",
                    "method": f"mwrl-{variant}",
                    "instance": iid,
                    "episodes": self.p.episodes,
                    "seed": self.p.seed,
                    "mode": "op1s",
                    "hash": _file_hash(pol.ckpt.path),
                }
                per[iid] = self._cached(
                    key,
                    lambda iid=iid, act=act: summarize(
                        rollout(act, "library1", iid, "op1s", self.p.episodes, self.p.seed)
                    ),
                )
            means = [c["mean"] for c in per.values()]
            # the CI of an average of independent cell means: sqrt(sum ci_i^2) / n
            ci = math.sqrt(sum(c["ci95"] ** 2 for c in per.values())) / len(per)
            values[variant] = float(np.mean(means))
            cells[variant] = {
                "mean": float(np.mean(means)),
                "ci95": ci,
                "per_instance": {
                    i: {"mean": c["mean"], "ci95": c["ci95"], "n": c["n"]} for i, c in per.items()
                },
            }
            self.log(f"ablation {variant:>12}: {values[variant]:.4f} ± {ci:.4f}")
        return values, cells

    def aggregate(self, results: dict) -> tuple[dict, dict]:
        dangerous, overall = {}, {}
        for m in METHODS:
            cells = [
                results[t + "_cells"][i][m.key]
                for t in ("table1", "table2", "table3")
                for i in results.get(t + "_cells", {})
                if m.key in results[t + "_cells"][i]
            ]
            if not cells:
                continue
            means = [c["mean"] for c in cells]
            ci = math.sqrt(sum(c["ci95"] ** 2 for c in cells)) / len(cells)
            overall[m.key] = {"mean": float(np.mean(means)), "ci95": ci, "instances": len(cells)}
            if m.kind != "planner":
                d = sum(c["dangerous"] for c in cells)
                s = sum(c["steps"] for c in cells)
                dangerous[m.key] = d / max(1, s)
        return dangerous, overall

    def paired(self, results: dict) -> dict:
        out: dict[str, dict] = {}
        for t in ("table1", "table2", "table3", "table4"):
            for iid, row in results.get(t + "_cells", {}).items():
                for a, b in PAIRS:
                    # episode i has seed seed + i for every method: the first n are shared
                    n = min(row[a]["n"], row[b]["n"]) if a in row and b in row else 0
                    if n > 1 and row[a]["n"] > 1 and row[b]["n"] > 1:
                        d = np.asarray(row[a]["pd"][:n]) - np.asarray(row[b]["pd"][:n])
                        out.setdefault(f"{a} - {b}", {})[iid] = {
                            "mean": float(d.mean()),
                            "ci95": ci95(d),
                            "n": int(len(d)),
                        }
        return out

    def train_log_unique(self) -> list[dict]:
        seen, out = set(), []
        for r in self.train_log:
            if r["name"] not in seen:
                seen.add(r["name"])
                out.append(r)
        return out


def _file_hash(path: Path) -> str:
    w = Path(path).with_suffix(".safetensors")
    return hashlib.sha256(w.read_bytes()).hexdigest()[:16] if w.exists() else "none"


def _plan_cell(plan: Any) -> dict:
    return {
        "mean": plan.pd,
        "std": 0.0,
        "ci95": 0.0,
        "n": 1,
        "pd": [round(plan.pd, 6)],
        "placed_mean": float(len(plan.placements)),
        "misfits_mean": 0.0,
        "dangerous": 0,
        "steps": len(plan.placements),
        "dangerous_rate": 0.0,
        "bound": plan.bound,
        "gap": plan.gap,
        "restricted_bound": plan.restricted_bound,
        "status": plan.status,
        "solve_s": plan.solve_s,
        "extra": plan.extra,
        "placements": [[q.ore, q.rotation, q.x, q.y] for q in plan.placements],
    }


def _mean_solve_ms(results: dict, key: str, table: str) -> float | None:
    cells = [row[key] for row in results.get(table + "_cells", {}).values() if key in row]
    return float(np.mean([c["solve_s"] for c in cells]) * 1e3) if cells else None


# ---------------------------------------------------------------------------- outputs


def _fmt(cell: dict | None, best: bool = False, episodes: int | None = None) -> str:
    if cell is None:
        return "–"
    if cell["n"] == 1:
        s = f"{cell['mean']:.3f}"
        if cell.get("bound") is not None:
            s += f" (≤{cell['bound']:.3f}, gap {100 * cell['gap']:.1f}%)"
        elif cell.get("restricted_bound") is not None:
            s += f" (grid {cell['extra'].get('grid')}, no valid bound)"
    else:
        s = f"{cell['mean']:.3f} ± {cell['ci95']:.3f}"
        if episodes is not None and cell["n"] != episodes:
            s += f" (n={cell['n']})"
    return f"**{s}**" if best else s


TITLES = {
    "table1": "Table 1 — library 1 (20×20), instances S-5-1 … S-20-1",
    "table2": "Table 2 — library 2, E1–E3 (bins 40×60, 60×60, 80×60)",
    "table3": "Table 3 — generalization ores (never seen in training), E-1 and E-2",
    "table4": "Table 4 (ours) — ESICUP shapes rasterized into libraries (never seen in training)",
}


def write_tables(results: dict, out: Path) -> list[Path]:
    """One Markdown file per table (plus ablation, dangerous, decision time, paired)."""
    p = results["profile"]
    smoke = (
        (
            f"\n> **Smoke-test profile (`{p['name']}`): the learners are barely trained and "
            "the episodes few; these numbers are not results.**\n"
        )
        if p["smoke"]
        else ""
    )
    head = (
        f"Mean packing density over {p['episodes']} seeded episodes (seeds {p['seed']}…"
        f"{p['seed'] + p['episodes'] - 1}, the same for every method of a row) ± the 95% "
        "t confidence interval. Toledo and Albano are offline planners with full "
        "information: one deterministic solve per instance (Toledo: solution, proven bound "
        "and gap). **Bold**: the best online method of the row.\n"
    )
    paper = f"\n*Paper's numbers:* {PAPER['note']}\n"
    written = []
    for t in ("table1", "table2", "table3", "table4"):
        cells = results.get(t + "_cells")
        if not cells:
            continue
        keys = [m.key for m in METHODS if any(m.key in row for row in cells.values())]
        labels = {m.key: m.label for m in METHODS}
        lines = [f"# {TITLES[t]}", smoke, head]
        lines.append("| instance | " + " | ".join(labels[k] for k in keys) + " |")
        lines.append("|---|" + "---|" * len(keys))
        for iid, row in cells.items():
            # bold among the cells that played every episode (a capped cell saw fewer seeds)
            online = [k for k in keys if k in row and row[k]["n"] == p["episodes"] > 1]
            best = max(online, key=lambda k: row[k]["mean"]) if online else None
            lines.append(
                f"| {iid} | "
                + " | ".join(_fmt(row.get(k), k == best, p["episodes"]) for k in keys)
                + " |"
            )
        means = {k: np.mean([row[k]["mean"] for row in cells.values() if k in row]) for k in keys}
        lines.append("| *average* | " + " | ".join(f"{means[k]:.3f}" for k in keys) + " |")
        lines.append("")
        lines.append(
            "Columns of the paper: "
            + ", ".join(labels[m.key] for m in METHODS if m.in_paper)
            + "; the others are ours. Learners trained on "
            f"`{TRAIN_LIBRARY[t]}` ({results['profile']['train_steps'][TRAIN_LIBRARY[t]]} "
            "env steps each, seed 0)."
        )
        notes: dict[str, list[str]] = {}
        for row in cells.values():
            for k, c in row.items():
                if c.get("note") and c["note"] not in notes.setdefault(k, []):
                    notes[k].append(c["note"])
        for k, ns in notes.items():
            stems = sorted({n.split(":")[0] for n in ns})
            lines.append(f"- {labels[k]}: embedded model {', '.join(stems)} (e.g. {ns[0]})")
        caps = results["profile"].get("episode_caps", {})
        for k, (small, large) in caps.items():
            if k in keys or k in results.get("skipped", {}):
                lines.append(
                    f"- {labels[k]}: too slow per decision to play every episode: the "
                    f"first {small} seeds on bins of up to 1000 cells, {large} on larger "
                    "bins (0: not run; `–`), the same sequences as the others' first ones."
                )
        for k, why in results.get("unavailable", {}).items():
            lines.append(f"- {labels[k]}: not available ({why}).")
        lines.append(paper)
        path = out / f"{t}.md"
        path.write_text("\n".join(lines) + "\n")
        written.append(path)
    # ablation
    ab = results["ablation_cells"]
    lines = [
        "# Fig. 7 — ablation (MWRL, OP-1s, library 1, same training budget)",
        smoke,
        "Mean PD over table 1's instances (each the mean of the seeded episodes) ± 95% CI.\n",
        "| variant | mean PD | " + " | ".join(next(iter(ab.values()))["per_instance"]) + " |",
        "|---|---|" + "---|" * len(next(iter(ab.values()))["per_instance"]),
    ]
    for v, c in ab.items():
        lines.append(
            f"| {v} | {c['mean']:.3f} ± {c['ci95']:.3f} | "
            + " | ".join(f"{x['mean']:.3f} ± {x['ci95']:.3f}" for x in c["per_instance"].values())
            + " |"
        )
    (out / "ablation.md").write_text("\n".join(lines) + "\n")
    written.append(out / "ablation.md")
    # dangerous, overall, decision time
    labels = {m.key: m.label for m in METHODS}
    lines = [
        "# Fig. 8 / Fig. 9 / decision time — per method",
        smoke,
        "Overall: mean of the cell means of tables 1–3 (± 95% CI of that average). "
        "Dangerous: share of decisions that chose a forbidden action (tables 1–3). "
        f"Decision: median ms per decision at batch 1 on {p['timing_instances'][0]} (20×20) "
        f"and {p['timing_instances'][1]} (60×60); for the planners, the solve time of a whole "
        "instance (mean over table 1 / table 2).\n",
        "| method | overall PD | dangerous share | decision ms (20×20) | decision ms (60×60) | paper decision ms |",
        "|---|---|---|---|---|---|",
    ]
    for m in METHODS:
        o = results["overall"].get(m.key)
        if o is None:
            continue
        d = results["dangerous"].get(m.key)
        s = results["decision_ms"].get(m.key)
        lg = results["decision_ms_large"].get(m.key)
        pp = PAPER["decision_ms"].get(m.key)
        lines.append(
            f"| {labels[m.key]} | {o['mean']:.3f} ± {o['ci95']:.3f} | "
            f"{'–' if d is None else f'{d:.4f}'} | {'–' if s is None else f'{s:.2f}'} | "
            f"{'–' if lg is None else f'{lg:.2f}'} | {'n/a' if pp is None else f'{pp:.0f}'} |"
        )
    (out / "methods.md").write_text("\n".join(lines) + "\n")
    written.append(out / "methods.md")
    # paired differences
    lines = [
        "# Paired differences (same seeds): mean of PD(a) − PD(b) per episode ± 95% CI",
        smoke,
        "| pair | "
        + " | ".join(
            i
            for t in ("table1", "table2", "table3", "table4")
            for i in results.get(t + "_cells", {})
        )
        + " |",
    ]
    iids = [
        i for t in ("table1", "table2", "table3", "table4") for i in results.get(t + "_cells", {})
    ]
    lines.append("|---|" + "---|" * len(iids))
    for pair, row in results["paired"].items():
        lines.append(
            f"| {pair} | "
            + " | ".join(
                f"{row[i]['mean']:+.3f} ± {row[i]['ci95']:.3f}" if i in row else "–" for i in iids
            )
            + " |"
        )
    (out / "paired.md").write_text("\n".join(lines) + "\n")
    written.append(out / "paired.md")
    return written


def write_figures(results: dict, out: Path) -> list[Path]:
    """Fig. 6-10 as PNG (matplotlib, headless)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {m.key: m.label for m in METHODS}
    written = []
    tag = " (smoke test)" if results["profile"]["smoke"] else ""
    # Fig. 6: learning curves of the learners trained here
    libs = sorted({r["library"] for r in results["training"]})
    fig, axes = plt.subplots(
        1, max(1, len(libs)), figsize=(6 * max(1, len(libs)), 4), squeeze=False
    )
    for ax, lib in zip(axes[0], libs, strict=False):
        for r in results["training"]:
            if r["library"] != lib:
                continue
            rows = (
                list(csv.DictReader((out / r["csv"]).open())) if (out / r["csv"]).exists() else []
            )
            xs = [int(x["step"]) for x in rows if x["mean_pd"] not in ("", "nan")]
            ys = [float(x["mean_pd"]) for x in rows if x["mean_pd"] not in ("", "nan")]
            if xs:
                ax.plot(xs, ys, marker=".", ms=3, label=r["name"].replace(f"-{lib}", ""))
        ax.set_title(f"{lib}: PD of the last 100 training episodes")
        ax.set_xlabel("env steps")
        ax.set_ylabel("packing density")
        ax.grid(alpha=0.3)
        if ax.get_lines():
            ax.legend(fontsize=7)
    fig.suptitle("Fig. 6 — learning curves" + tag)
    fig.tight_layout()
    written.append(_save(fig, out / "fig6_learning_curves.png", plt))
    # Fig. 7: ablation
    ab = results["ablation_cells"]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(
        list(ab),
        [c["mean"] for c in ab.values()],
        yerr=[c["ci95"] for c in ab.values()],
        color=["tab:blue", "tab:orange", "tab:green", "tab:red"][: len(ab)],
        capsize=4,
    )
    lo = min(c["mean"] for c in ab.values())
    ax.set_ylim(max(0.0, lo - 0.1), 1.0)
    ax.set_ylabel("mean PD, table 1 instances")
    ax.set_title("Fig. 7 — ablation (MWRL, OP-1s)" + tag)
    fig.tight_layout()
    written.append(_save(fig, out / "fig7_ablation.png", plt))
    # Fig. 8: overall average PD per method
    ov = results["overall"]
    keys = list(ov)
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.bar(
        [labels[k] for k in keys],
        [ov[k]["mean"] for k in keys],
        yerr=[ov[k]["ci95"] for k in keys],
        capsize=3,
        color=[
            "tab:gray" if next(m for m in METHODS if m.key == k).kind == "planner" else "tab:blue"
            for k in keys
        ],
    )
    ax.set_ylim(max(0.0, min(ov[k]["mean"] for k in keys) - 0.1), 1.0)
    ax.set_ylabel("average PD, tables 1–3")
    ax.set_title("Fig. 8 — overall average packing density (grey: offline planners)" + tag)
    plt.setp(ax.get_xticklabels(), rotation=35, ha="right", fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out / "fig8_overall_pd.png", plt))
    # Fig. 9: dangerous share
    dg = results["dangerous"]
    keys = list(dg)
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.bar([labels[k] for k in keys], [dg[k] for k in keys], color="tab:red")
    ax.set_ylabel("share of decisions that were forbidden")
    ax.set_title("Fig. 9 — dangerous actions per method (tables 1–3)" + tag)
    plt.setp(ax.get_xticklabels(), rotation=35, ha="right", fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out / "fig9_dangerous.png", plt))
    # Fig. 10: decision time
    dm, dl = results["decision_ms"], results["decision_ms_large"]
    keys = list(dm)
    fig, ax = plt.subplots(figsize=(10, 4))
    x = np.arange(len(keys))
    ax.bar(x - 0.2, [dm[k] for k in keys], 0.4, label="20×20")
    ax.bar(x + 0.2, [dl.get(k, np.nan) for k in keys], 0.4, label="60×60")
    for k, v in PAPER["decision_ms"].items():
        if k in keys:
            ax.scatter(
                [keys.index(k)],
                [v],
                marker="*",
                s=120,
                color="k",
                zorder=3,
                label="paper" if k == "mwrl" else None,
            )
    ax.set_yscale("log")
    ax.set_xticks(x, [labels[k] for k in keys], rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("ms per decision (planners: per instance)")
    ax.set_title("Fig. 10 — decision time" + tag)
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out / "fig10_decision_time.png", plt))
    return written


def _save(fig: Any, path: Path, plt: Any) -> Path:
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------- entry points


def reproduce(
    profile: Profile | str = "full",
    out: str | Path = "results",
    log: Callable[[str], None] | None = None,
) -> dict:
    """Run every experiment of a profile and write ``results.json``, the tables and figures.

    Returns:
        The results dictionary (also written to ``OUT/results.json``).
    """
    prof = PROFILES[profile] if isinstance(profile, str) else profile
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the machine is shared: one core for the harness
    t0 = time.perf_counter()
    try:
        results = Harness(prof, outp, log).run()
    finally:
        torch.set_num_threads(threads)
    (outp / "results.json").write_text(json.dumps(_jsonable(results), indent=1) + "\n")
    write_tables(results, outp)
    write_figures(results, outp)
    board_figure(results, outp, prof.timing_instances[0])
    run = {
        "command": "orepack reproduce"
        + (" --quick" if prof.name == "quick" else "")
        + f" --out {out}",
        "profile": prof.name,
        "wall_time_s": round(time.perf_counter() - t0, 1),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
        "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    # keep the earlier runs into the same folder: a rerun reuses their cached cells
    prev = outp / "run.json"
    if prev.exists():
        try:
            old = json.loads(prev.read_text())
            run["history"] = old.pop("history", []) + [old]
        except json.JSONDecodeError:
            pass
    (outp / "run.json").write_text(json.dumps(run, indent=1) + "\n")
    results["run"] = run
    return results


def board_figure(
    results: dict,
    out: Path,
    instance: str = "S-10-1",
    methods: Sequence[str] = (
        "toledo",
        "albano",
        "mwrl-default",
        "ppo-default",
        "mwrl",
        "greedy-reward",
        "lookahead",
        "bottom-left",
    ),
) -> Path | None:
    """Fig. 11 (ours): the packed bins of several methods on one instance (the online methods
    on the first seed), each ore in its own colour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .env import OrePackEnv
    from .policies import make_policy
    from .policies.learned import LearnedPolicy

    table = next(
        (
            t
            for t in ("table1", "table2", "table3", "table4")
            if instance in results.get(t + "_cells", {})
        ),
        None,
    )
    if table is None:
        return None
    row = results[table + "_cells"][instance]
    inst = load_instances()[instance]
    lib, seed = inst.library, results["profile"]["seed"]
    by_id = {}
    boards: list[tuple[str, np.ndarray, float]] = []
    labels = {m.key: m.label for m in METHODS}
    models = Path(out) / "models" / results["profile"]["name"]
    for key in methods:
        if key not in row:
            continue
        m = next(mm for mm in METHODS if mm.key == key)
        L, W = inst.bin
        board = np.zeros((L, W), np.int32)
        if m.kind == "planner":
            from .ores import resolve_instance

            if not by_id:
                by_id = {o.id: o for o in resolve_instance(lib, instance)[1]}
            for i, (oid, k, x, y) in enumerate(row[key]["placements"]):
                r = by_id[oid].rotation(k)
                board[x : x + r.shape[0], y : y + r.shape[1]][r > 0] = i + 1
        else:
            if m.kind == "heuristic":
                pol: Any = make_policy(key, library=lib, mode=m.mode, bin=inst.bin)
            elif m.kind == "learned":
                tlib = TRAIN_LIBRARY[table]
                pol = LearnedPolicy.load(models / f"{m.algo}-{tlib}-{m.mode}.json")
            else:
                from .policies.learned import default_checkpoint

                pol = LearnedPolicy.load(
                    default_checkpoint(key.split("-")[0], lib, inst.bin, m.mode)[0]
                )
            env = OrePackEnv(library=lib, instance=instance, mode=m.mode)
            obs, info = env.reset(seed=seed)
            pol.reset(seed)
            done, i = False, 0
            while not done:
                before = env.bin.copy()
                obs, _, term, trunc, info = env.step(pol.decide(obs, info).action)
                new = (env.bin > 0) & (before == 0)
                if new.any():
                    i += 1
                    board[new] = i
                done = term or trunc
        boards.append((labels[key], board, float((board > 0).mean())))
    if not boards:
        return None
    cols = min(4, len(boards))
    rows_n = (len(boards) + cols - 1) // cols
    fig, axes = plt.subplots(rows_n, cols, figsize=(3.2 * cols, 3.4 * rows_n), squeeze=False)
    rng = np.random.default_rng(0)
    cmap = matplotlib.colors.ListedColormap(
        np.vstack([[1, 1, 1], 0.25 + 0.7 * rng.random((400, 3))])
    )
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (label, board, pd) in zip(axes.ravel(), boards, strict=False):
        ax.imshow(
            np.where(board > 0, 1 + (board - 1) % 400, 0),
            cmap=cmap,
            vmin=0,
            vmax=400,
            interpolation="nearest",
        )
        ax.set_title(f"{label}\nPD {pd:.3f}", fontsize=9)
    fig.suptitle(
        f"Packed bins on {instance} (online methods: seed {seed}; x = 0 at the top, "
        "the bottom of the bin is the last row)",
        fontsize=9,
    )
    fig.tight_layout()
    return _save(fig, Path(out) / "fig11_boards.png", plt)


def rewrite(out: str | Path = "results") -> None:
    """Rewrite the tables and figures of a finished run from its ``results.json``."""
    outp = Path(out)
    try:
        results = json.loads((outp / "results.json").read_text())
    except FileNotFoundError:
        raise OrepackError(
            f"{outp}/results.json: no such file (run orepack reproduce first)"
        ) from None
    write_tables(results, outp)
    write_figures(results, outp)
    board_figure(results, outp, results["profile"]["timing_instances"][0])


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def cli_reproduce(args: argparse.Namespace) -> int:
    """``orepack reproduce [--quick] [--out results/]``."""
    name = os.environ.get("OREPACK_REPRO_PROFILE") or ("quick" if args.quick else "full")
    if name not in PROFILES:
        raise OrepackError(f"OREPACK_REPRO_PROFILE={name!r}: use one of {', '.join(PROFILES)}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise OrepackError(f"--out {out} exists and is not a folder")
    res = reproduce(name, out)
    print(
        f"wrote {out}/results.json, tables and figures ({name} profile, "
        f"{res['run']['wall_time_s']:.0f} s)"
    )
    return 0
