"""The cached harness of one ``reproduce`` run: resolves the methods, trains (or reuses) the
learners, computes every cell once (cached by its key under ``OUT/cache/PROFILE/cells/``) and
assembles ``results.json``.

Why this file is long: one class holds the run's whole cell logic (every kind of column, the
planners, the ablation, decision times, the paired differences and the ``cached_only``
mode), which share its cache, policies and bookkeeping; splitting it would pass that state
around instead."""

from __future__ import annotations

import copy
import hashlib
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from .._jsonio import write_atomic
from ..errors import OrepackError
from ..ores import load_instances
from .costs import CellCosts, PlannedCell
from .profiles import (
    ABLATIONS,
    METHODS,
    PAIRS,
    PAPER,
    SEQUENCE_SETTINGS,
    TRAIN_LIBRARY,
    Method,
    Profile,
)
from .provenance import code_hash, tensor_hash
from .rollouts import play_network, play_policies
from .statistics import ci95, plan_cell, summarize

__all__ = ["Harness", "checkpoint_name", "Missing"]


class Missing(Exception):
    """A cell (or learner) that is not cached, in a run that computes nothing
    (``cached_only``)."""


def checkpoint_name(algo: str, mode: str, library: str, net: dict | None = None) -> str:
    """The name of a learner trained by the harness (``OUT/models/PROFILE/NAME.json``):
    ``ALGO-LIBRARY-MODE`` plus ``-noX`` for each network switch turned off (ablations)."""
    tag = "".join(f"-{k.replace('use_', 'no')}" for k, v in sorted((net or {}).items()) if not v)
    return f"{algo}-{library}-{mode}{tag}"


class Harness:
    """One ``reproduce`` run: resolves methods, caches cells and models, writes the outputs."""

    def __init__(
        self,
        profile: Profile,
        out: Path,
        log: Callable[[str], None] | None = None,
        progress: Callable[[int, int, float | None], None] | None = None,
        cached_only: bool = False,
    ):
        self.p = profile
        self.cached_only = cached_only  # build the tables from cached cells, compute none
        self.missing: dict[str, list[str]] = {}  # method -> instances not cached (cached_only)
        # (cells done, cells in all, predicted seconds left or None) after each cell
        self.progress = progress
        self._done = self._total = 0
        self.costs = CellCosts([])
        self._cost: float | None = None  # the seconds the cell in progress computed for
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
        self.code = code_hash()  # every cell's key carries the code it was computed with

    # ------------------------------------------------------------------ cache
    def _cached(self, key: dict, compute: Callable[[], dict]) -> dict:
        value = self.read_cell(key)
        if value is None and self.cached_only:
            raise Missing(key.get("method", key.get("what", "cell")))
        if value is None:
            t0 = time.perf_counter()
            value = compute()
            self._cost = time.perf_counter() - t0
            self.write_cell(key, value, self._cost)
        return value

    def keyed(self, key: dict) -> dict:
        """A cell's whole key: what it says plus the code version (:func:`code_hash`)."""
        return key if "code" in key else {**key, "code": self.code}

    def cell_path(self, key: dict) -> Path:
        key = self.keyed(key)
        h = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
        return self.cache / "cells" / f"{key.get('what', 'cell')}-{h}.json"

    def read_cell(self, key: dict) -> dict | None:
        """The cached value of the cell ``key``, or None (not computed, or unreadable)."""
        path = self.cell_path(key)
        if path.exists():
            try:
                return json.loads(path.read_text())["value"]
            except (json.JSONDecodeError, KeyError):
                pass
        return None

    def write_cell(self, key: dict, value: dict, seconds: float | None = None) -> None:
        """Cache a cell (written beside and renamed: a killed run leaves no half file), with
        the seconds it took to compute (what later runs predict their time left from)."""
        path = self.cell_path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc: dict[str, Any] = {"key": self.keyed(key), "value": value}
        if seconds is not None:
            doc["seconds"] = round(seconds, 3)
        write_atomic(path, json.dumps(doc) + "\n")

    # ------------------------------------------------------------------ learners
    def train_learner(
        self, algo: str, mode: str, library: str, net: dict | None, models: Path
    ) -> None:
        """Train one learner of the profile into ``models/NAME.{json,safetensors,csv}``."""
        from ..nn import NetConfig
        from ..train import train

        name = checkpoint_name(algo, mode, library, net)
        overrides: dict[str, Any] = {"eval_episodes": self.p.train_eval_episodes}
        if net:
            overrides["net"] = NetConfig(**net)
        train(
            algo,
            mode,
            library,
            steps=self.p.train_steps[library],
            seed=0,
            device="cpu",
            out=models,
            name=name,
            progress=False,
            **overrides,
        )
        png = Path(models) / f"{name}.png"
        if png.exists():
            png.unlink()  # the combined Fig. 6 replaces the per-run curve

    def checkpoint(self, algo: str, mode: str, library: str, net: dict | None = None) -> Path:
        """The learner trained here (cached): ``OUT/models/PROFILE/NAME.json``."""
        name = checkpoint_name(algo, mode, library, net)
        path = self.models / f"{name}.json"
        if not path.exists() and self.cached_only:
            raise Missing(name)
        if not path.exists():
            self.log(f"training {name} for {self.p.train_steps[library]} steps (seed 0) ...")
            t0 = time.perf_counter()
            self.train_learner(algo, mode, library, net, self.models)
            dt = time.perf_counter() - t0
            self.costs.training(self.p.train_steps[library], dt, name)
            self.log(f"  trained {name} in {dt:.0f} s")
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
        from ..policies.learned import LearnedPolicy

        key = (m.key + json.dumps(net or {}), library)
        if key not in self._policies:
            path = self.checkpoint(m.algo or m.key, m.mode, library, net)
            self._policies[key] = LearnedPolicy.load(path)
        return self._policies[key]

    def default_policy(self, m: Method, library: str, bin: tuple[int, int]) -> tuple[Any, str]:
        from ..policies.learned import LearnedPolicy, default_checkpoint

        algo = m.key.split("-")[0]
        path, note = default_checkpoint(algo, library, bin, m.mode)
        return LearnedPolicy.load(path), f"{path.stem}: {note}"

    def shared_policy(
        self, m: Method, library: str, iid: str, bin: tuple[int, int]
    ) -> tuple[Any, dict, str | None]:
        """A search baseline or the agent for ``iid`` (their pool is the instance's), what its
        cells' cache keys add (the search settings, or the agent's checkpoint and hash) and
        the note of the tables (the agent's training)."""
        from ..policies import make_policy

        extra = {"search": m.search} if m.search else {}
        pol = make_policy(
            m.policy or m.key, library=library, mode=m.mode, bin=bin, instance=iid, **extra
        )
        if m.kind == "search":
            return pol, {"settings": {"top_k": pol.top_k}}, None
        from ..agent.policy import DEFAULT_AGENT

        note = f"{DEFAULT_AGENT.stem}: trained on library1 20x20 (BC + DAgger, docs/agent.md)"
        if self.instances[iid].library != "library1" or tuple(bin) != (20, 20):
            note += ", zero-shot here"
        key: dict[str, Any] = {"checkpoint": DEFAULT_AGENT.name, "hash": tensor_hash(DEFAULT_AGENT)}
        if m.search:
            # the search's other settings are make_agent's defaults, in the code hash
            key["search"] = m.search
            note += f"; search over its top {pol.search} ({pol.rollouts} sampled futures each)"
        return pol, key, note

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
            from ..policies import make_policy

            def compute() -> dict:
                def make() -> Any:
                    return make_policy(m.key, library=lib, mode=m.mode, bin=inst.bin)

                return summarize(play_policies(make, lib, iid, m.mode, p.episodes, p.seed))

            return self._cached(base, compute)
        if m.kind in ("search", "agent"):
            pol, key, note = self.shared_policy(m, lib, iid, inst.bin)

            # stateless (reset does nothing): one object plays every episode of the cell; the
            # search keeps its episode's random futures (seeded by reset): a shallow copy per
            # episode (the network and the pool's kernels shared), as a fresh policy plays
            make = (lambda: copy.copy(pol)) if m.search else (lambda: pol)

            def compute_shared() -> dict:
                return summarize(play_policies(make, lib, iid, m.mode, p.episodes, p.seed))

            cell = self._cached({**base, **key}, compute_shared)
            return {**cell, "note": note} if note else cell
        if m.kind == "sequence":
            from ..policies import make_policy

            def compute_seq() -> dict:
                def make() -> Any:
                    return make_policy(m.key, library=lib, mode=m.mode, bin=inst.bin, instance=iid)

                return summarize(play_policies(make, lib, iid, m.mode, p.episodes, p.seed))

            return self._cached({**base, "settings": SEQUENCE_SETTINGS[m.key]}, compute_seq)
        if m.kind == "learned":
            tlib = TRAIN_LIBRARY[table]
            pol = self.learned_policy(m, tlib)
            key = {
                **base,
                "checkpoint": str(pol.ckpt.path.name),
                "hash": tensor_hash(pol.ckpt.path),
            }
            return self._cached(
                key,
                lambda: summarize(play_network(pol, lib, iid, m.mode, p.episodes, p.seed)),
            )
        if m.kind == "default":
            try:
                pol, note = self.default_policy(m, lib, inst.bin)
            except OrepackError as e:
                self.unavailable[m.key] = str(e)
                return None
            key = {**base, "checkpoint": note, "hash": tensor_hash(pol.ckpt.path)}
            cell = self._cached(
                key,
                lambda: summarize(play_network(pol, lib, iid, m.mode, p.episodes, p.seed)),
            )
            return {**cell, "note": note}
        raise ValueError(m.kind)

    def planner_cell(self, m: Method, iid: str) -> dict:
        from ..policies.albano import solve_albano
        from ..policies.exact import solve_toledo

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
                return plan_cell(plan)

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
            return plan_cell(plan)

        return self._cached(key, compute_t)

    def decision_ms(self, m: Method, iid: str) -> float | None:
        """Median ms per decision at batch 1 (one env, the ``evaluate`` path)."""
        from ..evaluate import evaluate

        inst = self.instances[iid]
        tlib = "library2" if inst.library == "library2" else "library1"
        if m.search:  # the agent with its search (the name alone plays it without)
            pol: Any = self.shared_policy(m, inst.library, iid, inst.bin)[0]
        elif m.kind in ("heuristic", "sequence", "search", "agent"):
            pol = m.policy or m.key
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

    # ------------------------------------------------------------------ progress
    def planned_cells(self) -> int:
        """The cells of a run, for the progress display: every (table instance, method), every
        (ablation variant, table-1 instance) and one decision-time cell per method."""
        p = self.p
        tables = sum(len(iids) for iids in p.tables.values()) * len(self.methods)
        variants = sum(1 for v in ABLATIONS if p.ablations is None or v in p.ablations)
        return tables + variants * len(p.tables.get("table1", [])) + len(self.methods)

    def plan(self) -> list[PlannedCell]:
        """The run's cells in the order :meth:`run` computes them (as :meth:`planned_cells`
        counts them), each with its work, whether the cache holds it (a cell of this code,
        method, instance and episodes) and the learner it trains first; :attr:`costs` starts
        again from it and from the costs recorded in the cache."""
        p = self.p
        self.costs = CellCosts([])
        have = self._cache_index()
        units = self._cells_of
        out: list[PlannedCell] = []

        def learner(algo: str, mode: str, lib: str, net: dict | None) -> dict:
            name = checkpoint_name(algo, mode, lib, net)
            if self.cached_only or (self.models / f"{name}.json").exists():
                return {}
            return {"trains": name, "train_steps": p.train_steps[lib]}

        for table, iids in p.tables.items():
            for iid in iids:
                for m in self.methods:
                    if m.kind == "planner":
                        u, cached = 1.0, (m.key, iid, None) in have
                    else:
                        n = self.episodes_for(m, iid)
                        u, cached = n * units(iid), (m.key, iid, n) in have
                    extra = (
                        learner(m.algo or m.key, m.mode, TRAIN_LIBRARY[table], None)
                        if m.kind == "learned"
                        else {}
                    )
                    cached = (cached and not extra) or self.cached_only
                    out.append(PlannedCell(m.key, m.kind, u, cached, **extra))
        for variant, net in ABLATIONS.items():
            if p.ablations is not None and variant not in p.ablations:
                continue
            extra = learner("mwrl", "op1s", "library1", net or None)
            for iid in p.tables.get("table1", []):
                key = (f"mwrl-{variant}", iid, p.episodes)
                cached = (key in have and not extra) or self.cached_only
                out.append(PlannedCell(key[0], "learned", p.episodes * units(iid), cached, **extra))
                extra = {}
        for m in self.methods:
            n = sum(
                self.episodes_for(m, i, p.timing_episodes) * units(i) for i in p.timing_instances
            )
            out.append(
                PlannedCell(f"{m.key} (decision time)", "timing", 0 if m.kind == "planner" else n)
            )
        self.costs.plan = out
        return out

    def _cells_of(self, iid: str) -> int:
        L, W = self.instances[iid].bin
        return L * W

    def _cache_index(self) -> set[tuple[str, str, int | None]]:
        """``(method, instance, episodes)`` of the cells cached under this code (planners:
        episodes None); the seconds recorded with any cached cell go to :attr:`costs`."""
        kinds = {m.key: m.kind for m in METHODS}
        have: set[tuple[str, str, int | None]] = set()
        for path in sorted((self.cache / "cells").glob("*.json")):
            try:
                doc = json.loads(path.read_text())
                key = doc["key"]
                iid = key["instance"]
                method = key.get("method", key.get("what"))
            except (OSError, json.JSONDecodeError, KeyError, TypeError):
                continue
            planner = key.get("what") in ("toledo", "albano")
            episodes = None if planner else key.get("episodes")
            if key.get("code") == self.code:
                have.add((method, iid, episodes))
            if "seconds" in doc and iid in self.instances:
                u = 1.0 if planner else float(episodes or 0) * self._cells_of(iid)
                self.costs.cell(method, u, float(doc["seconds"]), kinds.get(method, "learned"))
        for path in sorted(self.models.glob("*.json")):
            try:
                meta = json.loads(path.read_text())
                self.costs.training(
                    int(meta.get("steps") or 0), float(meta.get("wall_time_s") or 0)
                )
            except (OSError, json.JSONDecodeError, TypeError, ValueError):
                continue
        return have

    def _tick(self) -> None:
        plan = self.costs.plan
        if self._cost is not None and self._done < len(plan):
            c = plan[self._done]
            self.costs.cell(c.method, c.units, self._cost)
        self._cost = None
        self._done += 1
        if self.progress is not None:
            self.progress(self._done, self._total, self.costs.seconds_left(self._done))

    # ------------------------------------------------------------------ the run
    def run(self) -> dict:
        t_start = time.perf_counter()
        p = self.p
        self._done, self._total = 0, self.planned_cells()
        self.plan()
        self._cost = None
        if self.progress is not None:
            self.progress(0, self._total, self.costs.seconds_left(0))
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
                    try:
                        cell = (
                            self.planner_cell(m, iid)
                            if m.kind == "planner"
                            else self.online_cell(m, table, iid)
                        )
                    except Missing:
                        self.missing.setdefault(m.key, []).append(iid)
                        cell = None
                    self._tick()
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
        earlier = self.earlier_times() if self.cached_only else ({}, {})
        for m in self.methods:
            t0 = time.perf_counter()
            try:
                small = earlier[0].get(m.key)
                if small is None:
                    small = self.decision_ms(m, p.timing_instances[0])
                large = earlier[1].get(m.key)
                if large is None:
                    large = self.decision_ms(m, p.timing_instances[1])
            except Missing:  # cached_only: a learner that was never trained
                small = large = None
            if m.kind != "planner" and not (m.key in earlier[0] and m.key in earlier[1]):
                self._cost = time.perf_counter() - t0
            self._tick()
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
        results["missing"] = self.missing
        results["wall_time_s"] = round(time.perf_counter() - t_start, 1)
        return results

    def earlier_times(self) -> tuple[dict, dict]:
        """The decision times of ``OUT/results.json`` (a ``cached_only`` run keeps them and
        measures only the methods that have none)."""
        try:
            old = json.loads((self.out / "results.json").read_text())
        except (OSError, json.JSONDecodeError):
            return {}, {}
        if old.get("profile", {}).get("name") != self.p.name:
            return {}, {}
        return old.get("decision_ms", {}), old.get("decision_ms_large", {})

    def ablation(self) -> tuple[dict, dict]:
        mw = next(m for m in METHODS if m.key == "mwrl")
        iids = self.p.tables["table1"]
        values, cells = {}, {}
        for variant, net in ABLATIONS.items():
            if self.p.ablations is not None and variant not in self.p.ablations:
                continue
            try:
                per = self._ablation_cells(mw, variant, net, iids)
            except Missing:  # cached_only: a variant is shown whole or not at all
                self.missing.setdefault(f"mwrl-{variant}", []).extend(iids)
                continue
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

    def _ablation_cells(
        self, mw: Method, variant: str, net: dict, iids: list[str]
    ) -> dict[str, dict]:
        """The cells of one ablation variant on table 1's instances."""
        pol = self.learned_policy(mw, "library1", net or None)
        per = {}
        for iid in iids:
            key = {
                "what": "online",
                "method": f"mwrl-{variant}",
                "instance": iid,
                "episodes": self.p.episodes,
                "seed": self.p.seed,
                "mode": "op1s",
                "hash": tensor_hash(pol.ckpt.path),
            }
            per[iid] = self._cached(
                key,
                lambda iid=iid, pol=pol: summarize(
                    play_network(pol, "library1", iid, "op1s", self.p.episodes, self.p.seed)
                ),
            )
            self._tick()
        return per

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


def _mean_solve_ms(results: dict, key: str, table: str) -> float | None:
    cells = [row[key] for row in results.get(table + "_cells", {}).values() if key in row]
    return float(np.mean([c["solve_s"] for c in cells]) * 1e3) if cells else None
