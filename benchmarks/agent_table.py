"""Paired table: policies against a baseline on the same seeded ore streams.

Every policy plays the same episodes (seed ``seed + i`` gives the same ore stream whatever the
mode or the player), so the difference of two policies is taken per episode and its 95 % CI
(normal approximation, 1.96 * sd / sqrt(n)) is much tighter than the CIs of the two means.

A policy is ``NAME@MODE`` with optional ``:search=N`` (the agent's decision-time search),
for example ``greedy-contact@op1s``, ``lookahead-contact@op2s``, ``agent@op1s:search=4``.
Results of each (policy, instance, bin, episodes, seed) are cached in ``--cache`` (JSON; keys
carry the code version and the agent's tensor hash, ``ident``), so
adding a policy later does not replay the others, and asking for more episodes plays only
the seeds that no cached run holds (runs of consecutive seeds are pieced together).

    .venv/bin/python benchmarks/agent_table.py --episodes 100 \\
        --policies greedy-contact@op1s lookahead-contact@op2s expectimax-contact@op1s \\
                   agent@op1s agent@op2s

``--suite NAME`` plays a predefined set of tables instead of ``--library/--instances/--bin``:
``library1``, ``library2`` (E1-E3), ``generalization`` (E-1, E-2), ``esicup`` (the five
ESICUP libraries, one row each) and ``bins`` (library 1 at 24x24 and at 30x50, bins the agent
never trained on). ``--md FILE`` appends each table, with the command, to a Markdown file.

``--results DIR`` (a folder written by ``orepack reproduce``, e.g. ``results``): a policy
that is a column of ``orepack reproduce`` (greedy-*, the search baselines, ``agent@op1s`` /
``agent@op2s`` with the embedded model), played at the instance's own bin with the full
profile's episodes and seeds (``--episodes 100 --seed 10000``), is read from and written to
that run's cell cache (``DIR/cache/full/cells``, the same keys), so the table and the
``orepack reproduce`` tables share their episodes and neither plays them twice.
``--cached-only`` plays nothing: the tables hold the rows whose every policy is cached (from
either cache); the others are listed under the table.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from functools import cache
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orepack.errors import OrepackError  # noqa: E402
from orepack.evaluate import evaluate  # noqa: E402
from orepack.experiments.provenance import code_hash, tensor_hash  # noqa: E402
from orepack.ores import load_instances  # noqa: E402
from orepack.policies import make_policy  # noqa: E402

#: suite -> tables, each (title, bin or None, [(library, instance), ...])
SUITE_NAMES = ("library1", "library2", "generalization", "esicup", "bins")


def suite_tables(name: str) -> list[tuple[str, str | None, list[tuple[str, str]]]]:
    """The tables of a suite: ``(title, bin "LxW" or None, [(library, instance), ...])``."""
    insts = load_instances().values()

    def of(pred) -> list[tuple[str, str]]:
        return [(i.library, i.id) for i in insts if pred(i)]

    lib1 = of(lambda i: i.library == "library1")
    if name == "library1":
        return [("library 1 (20x20)", None, lib1)]
    if name == "library2":
        return [
            (
                "library 2 (E1 40x60, E2 60x60, E3 80x60)",
                None,
                of(lambda i: i.library == "library2"),
            )
        ]
    if name == "generalization":
        return [
            (
                "generalization ores (E-1, E-2, 20x20)",
                None,
                of(lambda i: i.library == "generalization"),
            )
        ]
    if name == "esicup":
        return [("ESICUP libraries", None, of(lambda i: i.library.startswith("esicup_")))]
    if name == "bins":
        return [
            ("library 1 at 24x24 (never trained on)", "24x24", lib1),
            ("library 1 at 30x50 (never trained on)", "30x50", lib1),
        ]
    raise OrepackError(f"--suite {name!r}: use one of {', '.join(SUITE_NAMES)}")


def parse_spec(spec: str) -> tuple[str, str, dict[str, str]]:
    """``NAME@MODE[:key=value,...]`` -> (name, mode, options), the options that are not given
    taking the defaults of ``orepack.agent.policy.make_agent``: ``search=N``,
    ``kind=rollout|value`` (the search kind), ``m=M`` (rollouts per candidate), ``h=H``
    (rollout horizon: placements, ``end`` or ``auto``, the default: see
    ``orepack.agent.policy.AUTO_CELLS``), ``base=greedy-contact|lookahead-contact`` (the
    rollouts' base policy), ``margin=X`` (rollout search leaves the network's choice only
    for a mean-PD gain above X), ``ckpt=PATH`` (an agent checkpoint instead of
    the embedded one)."""
    name, _, rest = spec.partition("@")
    mode, _, opt = (rest or "op1s").partition(":")
    opts = dict(kv.split("=", 1) for kv in opt.split(",") if "=" in kv)
    return name, mode, opts


@cache
def ident(spec: str) -> str:
    """A spec as its cache keys name it: with the code version and, for the agent, the hash
    of its checkpoint's tensors (``orepack.experiments.provenance``), so a result computed
    by other code or other weights is never read back."""
    name, _, opts = parse_spec(spec)
    tag = f"{spec}#{code_hash(__file__)}"
    if name == "agent":
        from orepack.agent.policy import DEFAULT_AGENT

        tag += "#" + tensor_hash(opts.get("ckpt") or DEFAULT_AGENT)
    return tag


def run_one(spec: str, library: str, instance: str, bin_: str | None, episodes: int, seed: int):
    name, mode, opts = parse_spec(spec)
    env_bin = tuple(int(v) for v in bin_.split("x")) if bin_ else None
    if name == "agent":
        from orepack.agent.policy import make_agent, parse_horizon

        # only the options the spec gives: the others are make_agent's defaults
        conv = {
            "search": ("search", int),
            "ckpt": ("checkpoint", str),
            "kind": ("search_kind", str),
            "m": ("rollouts", int),
            "h": ("horizon", parse_horizon),
            "base": ("base", str),
            "margin": ("margin", float),
        }
        bad = sorted(set(opts) - set(conv))
        if bad:
            raise OrepackError(f"policy {spec!r}: unknown option {bad[0]!r}")
        kw = {conv[k][0]: conv[k][1](v) for k, v in opts.items()}
        pol = make_agent(library=library, instance=instance, bin=env_bin, mode=mode, **kw)
    else:
        pol = make_policy(name, library=library, mode=mode, bin=env_bin, instance=instance)
    return evaluate(pol, library, instance, bin_, mode, episodes, seed)


class Shared:
    """The cell cache of an ``orepack reproduce`` folder (full profile), for the specs that are
    its columns (see the module doc)."""

    def __init__(self, folder: str, cached_only: bool = False):
        from orepack.experiments import METHODS, PROFILES, Harness

        self.prof = PROFILES["full"]
        self.h = Harness(self.prof, Path(folder), log=lambda m: None, cached_only=cached_only)
        # the agent with its decision-time search is its own column (``agent@op1s:search=4``),
        # not the agent's: the spec carries the search
        self.methods = {
            f"{m.policy or m.key}@{m.mode}" + (f":search={m.search}" if m.search else ""): m
            for m in METHODS
            if m.kind in ("heuristic", "search", "agent")
        }

    def cell(self, spec: str, inst: str, bin_: str | None, episodes: int, seed: int):
        m = self.methods.get(spec)
        if (
            m is None
            or bin_ is not None
            or (episodes, seed) != (self.prof.episodes, self.prof.seed)
        ):
            return None
        if self.h.episodes_for(m, inst) != episodes:
            return None
        from orepack.experiments.harness import Missing

        try:
            return self.h.online_cell(m, "table1", inst)
        except Missing:
            return None


def paired_table(
    res: dict, rows: list[tuple[str, str]], base: str, specs: list[str]
) -> tuple[list[str], dict]:
    """Markdown lines of one table (a row per instance, a mean row weighing instances
    equally, decision ms) and its JSON form."""
    head = ["instance", base] + [f"{p} (diff ± CI)" for p in specs]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    table = {}
    means: dict[str, list[float]] = {s: [] for s in [base, *specs]}
    diffs: dict[str, list[np.ndarray]] = {s: [] for s in specs}
    for lib, inst in rows:
        b = np.array(res[(base, lib, inst)]["pd"])
        row = [inst, f"{b.mean():.4f}"]
        means[base].append(b.mean())
        for s in specs:
            p = np.array(res[(s, lib, inst)]["pd"])
            d = (p - b) * 100
            ci = 1.96 * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else 0.0
            row.append(f"{p.mean():.4f} ({d.mean():+.2f} ± {ci:.2f})")
            means[s].append(p.mean())
            diffs[s].append(d)
            table[f"{s}|{inst}"] = {"pd": p.mean(), "diff": d.mean(), "ci": ci, "n": len(d)}
        lines.append("| " + " | ".join(row) + " |")
    if len(rows) > 1:
        row = ["mean", f"{np.mean(means[base]):.4f}"]
        for s in specs:
            # instances weigh equally: the CI of the mean of per-instance means
            per = np.array([x.mean() for x in diffs[s]])
            var = np.mean([x.var(ddof=1) / len(x) for x in diffs[s] if len(x) > 1]) / len(per)
            row.append(f"{np.mean(means[s]):.4f} ({per.mean():+.2f} ± {1.96 * np.sqrt(var):.2f})")
            table[f"{s}|mean"] = {"pd": np.mean(means[s]), "diff": per.mean()}
        lines.append("| " + " | ".join(row) + " |")

    def ms(s: str) -> str:
        v = [res[(s, lib, i)].get("ms") for lib, i in rows]
        v = [x for x in v if x is not None]
        return f"{np.median(v):.2f}" if v else "–"

    times = [ms(s) for s in [base, *specs]]
    if any(t != "–" for t in times):  # cells shared with reproduce have no decision times
        lines.append("| decision ms (median) | " + " | ".join(times) + " |")
    return lines, table


def load_cache(folder: Path) -> dict:
    """Every cache entry of the ``*.json`` files in ``folder`` (other JSON files are skipped)."""
    cache: dict = {}
    for f in sorted(folder.glob("*.json")) if folder.exists() else []:
        try:
            data = json.loads(f.read_text())
        except (json.JSONDecodeError, OSError, UnicodeDecodeError):
            continue
        if isinstance(data, dict):  # only cache entries: another JSON file there is skipped
            cache.update(
                (k, v)
                for k, v in data.items()
                if k.count("|") >= 5 and isinstance(v, dict) and isinstance(v.get("pd"), list)
            )
    return cache


def prefix(
    cache: dict, spec: str, lib: str, inst: str, bin_: str | None, seed: int, n: int
) -> list:
    """The PDs of the longest run of episodes ``seed, seed+1, ...`` (at most ``n``) that
    ``cache`` holds, pieced together from cached runs of consecutive seeds (the episode of
    seed ``s`` is the same whatever run played it)."""
    runs: dict[int, list] = {}
    for k, v in cache.items():
        sp, lb, ins, b, _, sd = k.rsplit("|", 5)
        if (sp, lb, ins, b) == (ident(spec), lib, inst, str(bin_)):
            got = runs.get(int(sd), [])
            if len(v["pd"]) > len(got):
                runs[int(sd)] = v["pd"]
    out: list = []
    while len(out) < n:
        # the cached run that covers the next seed and reaches furthest
        nxt = seed + len(out)
        best: list = []
        for sd, pd in runs.items():
            if sd <= nxt < sd + len(pd) and len(pd) - (nxt - sd) > len(best):
                best = pd[nxt - sd :]
        if not best:
            break
        out += best[: n - len(out)]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--library", default="library1")
    ap.add_argument("--instances", nargs="*", default=None, help="default: all of the library")
    ap.add_argument("--bin", default=None, help="LxW (default: each instance's)")
    ap.add_argument("--suite", default=None, help=f"one of {', '.join(SUITE_NAMES)}")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baseline", default="greedy-contact@op1s")
    ap.add_argument(
        "--policies",
        nargs="+",
        default=["lookahead-contact@op2s", "expectimax-contact@op1s", "agent@op1s", "agent@op2s"],
    )
    ap.add_argument(
        "--cache",
        default=str(ROOT / "runs" / "agent_table" / "cache.json"),
        help="results are written here and read from every *.json beside it",
    )
    ap.add_argument("--results", default=None, help="share the cells of this reproduce folder")
    ap.add_argument("--json", default=None, help="also write the table as JSON here")
    ap.add_argument("--md", default=None, help="append the tables (Markdown) to this file")
    ap.add_argument("--no-table", action="store_true", help="only run (and cache) the episodes")
    ap.add_argument(
        "--cached-only",
        action="store_true",
        help="play nothing: a row with a policy not cached yet is left out (and listed)",
    )
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        if a.suite:
            groups = suite_tables(a.suite)
        else:
            known = load_instances()
            insts = a.instances or [i.id for i in known.values() if i.library == a.library]
            bad = [i for i in insts if i not in known]
            if bad:
                raise OrepackError(f"unknown instance {bad[0]!r}")
            groups = [(f"{a.library}", a.bin, [(a.library, i) for i in insts])]
        for sp in [a.baseline, *a.policies]:
            if "@" in sp and parse_spec(sp)[1] not in ("op1s", "op2s"):
                raise OrepackError(f"policy {sp!r}: the mode after @ is op1s or op2s")
        shared = Shared(a.results, a.cached_only) if a.results else None
    except OrepackError as e:
        print(f"agent_table: {e}", file=sys.stderr)
        return 2
    cache_p = Path(a.cache)
    cache = load_cache(cache_p.parent)
    mine = json.loads(cache_p.read_text()) if cache_p.exists() else {}
    specs = [a.baseline] + [p for p in a.policies if p != a.baseline]
    if a.no_table:  # run only what was asked (the baseline may be run by another process)
        specs = list(a.policies)

    def cached(spec: str, lib: str, inst: str, bin_: str | None) -> dict | None:
        """The result for these episodes from cached runs of the same seeds (a longer run's
        first episodes, or consecutive shorter runs), or None."""
        key = f"{ident(spec)}|{lib}|{inst}|{bin_}|{a.episodes}|{a.seed}"
        if key in cache:
            return cache[key]
        pd = prefix(cache, spec, lib, inst, bin_, a.seed, a.episodes)
        return {"pd": pd} if len(pd) == a.episodes else None

    md: list[str] = []
    tables: dict[str, dict] = {}
    if a.md:
        cmd = "python benchmarks/agent_table.py " + " ".join(
            shlex.quote(x) for x in (argv if argv is not None else sys.argv[1:])
        )
        md += ["", f"`{cmd}`", ""]
    for title, bin_, rows in groups:
        res: dict[tuple[str, str, str], dict] = {}
        left_out: list[str] = []
        for lib, inst in list(rows):
            for spec in specs:
                key = f"{ident(spec)}|{lib}|{inst}|{bin_}|{a.episodes}|{a.seed}"
                t, c = time.time(), time.process_time()
                cell = shared.cell(spec, inst, bin_, a.episodes, a.seed) if shared else None
                if cell is not None:
                    res[(spec, lib, inst)] = {"pd": cell["pd"]}
                    continue
                hit = cached(spec, lib, inst, bin_)
                if hit is not None:
                    cache[key] = hit
                elif a.cached_only:
                    left_out.append(inst)
                    break
                else:
                    # play only the episodes that no cached run holds
                    have = prefix(cache, spec, lib, inst, bin_, a.seed, a.episodes)
                    s0, n = a.seed + len(have), a.episodes - len(have)
                    try:
                        r = run_one(spec, lib, inst, bin_, n, s0)
                    except OrepackError as e:
                        print(f"agent_table: {spec} on {inst}: {e}", file=sys.stderr)
                        return 2
                    part = f"{ident(spec)}|{lib}|{inst}|{bin_}|{n}|{s0}"
                    cache[part] = mine[part] = {
                        "pd": r["pd"],
                        "ms": r["decision_ms_median"],
                        "dangerous_rate": r["dangerous_rate"],
                    }
                    cache[key] = {**cache[part], "pd": have + r["pd"]}
                    cache_p.parent.mkdir(parents=True, exist_ok=True)
                    cache_p.write_text(json.dumps(mine))
                    print(
                        f"  {spec} {inst} {bin_ or ''}: {np.mean(r['pd']):.4f} "
                        f"({time.time() - t:.0f} s wall, {time.process_time() - c:.0f} s CPU)",
                        file=sys.stderr,
                    )
                res[(spec, lib, inst)] = cache[key]
        rows = [(lib, i) for lib, i in rows if i not in left_out]
        if a.no_table:
            continue
        if not rows:
            md += [f"### {title}", "", f"Not played yet: {', '.join(left_out)}.", ""]
            continue
        head = (
            f"{title}: bin {bin_ or 'instance default'}, {a.episodes} paired episodes "
            f"(seeds {a.seed}-{a.seed + a.episodes - 1}); diff = policy - {a.baseline}, "
            "in PD points"
        )
        lines, table = paired_table(res, rows, a.baseline, specs[1:])
        print(head)
        print("\n".join(lines))
        if left_out:
            lines.append("")
            lines.append(f"Not played yet (left out): {', '.join(left_out)}.")
        md += [f"### {title}", "", head, "", *lines, ""]
        tables.update({f"{bin_ or 'default'}|{k}": v for k, v in table.items()})
    if a.json and not a.no_table:
        Path(a.json).write_text(json.dumps(tables, indent=1, default=float))
    if a.md and not a.no_table:
        with open(a.md, "a") as f:
            f.write("\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
