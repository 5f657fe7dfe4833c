"""The entry points: :func:`reproduce` (run a profile, write ``results.json``, the tables, the
figures and ``run.json``), :func:`rewrite` (tables and figures again from ``results.json``) and
``orepack reproduce`` (:func:`cli_reproduce`)."""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._jsonio import write_atomic
from ..errors import OrepackError
from .figures import board_figure, write_figures
from .harness import Harness
from .profiles import METHODS, PROFILES, Profile
from .tables import write_tables

__all__ = ["reproduce", "rewrite", "cli_reproduce"]


def reproduce(
    profile: Profile | str = "full",
    out: str | Path = "results",
    log: Callable[[str], None] | None = None,
    progress: Callable[[int, int, float | None], None] | None = None,
    ray: str | None = None,
    cached_only: bool = False,
) -> dict:
    """Run every experiment of a profile and write ``results.json``, the tables and figures.

    Args:
        profile: a :class:`Profile` or the name of one (``full``, ``quick``, ``tiny``).
        out: the output folder (its ``cache/`` makes a rerun resume).
        log: where the per-cell lines go (default: stderr).
        progress: called with (cells done, cells in all, predicted seconds left) after each
            cell; the prediction comes from measured cell costs
            (:mod:`orepack.experiments.costs`), None until something is measured.
        ray: compute the missing cells and learners as Ray tasks first
            (orepack/experiments/distributed.py): ``local`` (a Ray instance for this call),
            ``auto`` or ``ray://host:port``. The results are those of the local run.
        cached_only: compute no cell and train no learner: the tables hold the cells cached
            so far (the missing ones are listed in them and in ``results["missing"]``);
            the decision times of ``OUT/results.json`` are kept, the methods without one
            are measured.

    Returns:
        The results dictionary (also written to ``OUT/results.json``).
    """
    prof = PROFILES[profile] if isinstance(profile, str) else profile
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if ray is not None and not cached_only:
        from ..distributed import ray_session
        from .distributed import prefill

        with ray_session(None if ray in ("", "local") else ray):
            prefill(prof, outp, log)
    # torch threads: set once by ``orepack`` (cli.py)
    results = Harness(prof, outp, log, progress, cached_only=cached_only).run()
    write_atomic(outp / "results.json", json.dumps(_jsonable(results), indent=1) + "\n")
    write_tables(results, outp)
    write_figures(results, outp)
    board_figure(results, outp, prof.timing_instances[0])
    run = {
        "command": "orepack reproduce"
        + (" --quick" if prof.name == "quick" else "")
        + ("" if ray is None else " --ray" + (f" {ray}" if ray not in ("", "local") else ""))
        + (" --cached-only" if cached_only else "")
        + (" --methods " + " ".join(prof.methods) if prof.methods is not None else "")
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
    write_atomic(outp / "run.json", json.dumps(run, indent=1) + "\n")
    results["run"] = run
    return results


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


def _eta(seconds: float | None) -> str:
    """``ETA 12 min`` / ``ETA 40 s`` (``ETA ?`` before anything is measured)."""
    if seconds is None:
        return "ETA ?"
    return f"ETA {seconds / 60:.0f} min" if seconds >= 60 else f"ETA {seconds:.0f} s"


class _LogProgress:
    """Per-cell log lines prefixed with ``[done/all, ETA]`` (stderr is not a terminal)."""

    def __init__(self) -> None:
        self.done, self.total, self.left = 0, 0, None

    def update(self, done: int, total: int, left: float | None = None) -> None:
        self.done, self.total, self.left = done, total, left

    def log(self, message: str) -> None:
        left = f", {_eta(self.left)}" if self.done < self.total else ""
        print(f"[{self.done}/{self.total}{left}] {message}", file=sys.stderr, flush=True)


def cli_reproduce(args: argparse.Namespace) -> int:
    """``orepack reproduce [--quick] [--out results/] [--ray [ADDRESS]] [--methods KEY ...]``."""
    name = os.environ.get("OREPACK_REPRO_PROFILE") or ("quick" if args.quick else "full")
    if name not in PROFILES:
        raise OrepackError(f"OREPACK_REPRO_PROFILE={name!r}: use one of {', '.join(PROFILES)}")
    prof = PROFILES[name]
    methods = getattr(args, "methods", None)
    if methods:  # only these columns, no ablation variants
        known = [m.key for m in METHODS]
        bad = [m for m in methods if m not in known]
        if bad:
            raise OrepackError(f"--methods: unknown {', '.join(bad)}; known: {', '.join(known)}")
        prof = replace(prof, methods=tuple(dict.fromkeys(methods)), ablations=())
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise OrepackError(f"--out {out} exists and is not a folder")
    ray = getattr(args, "ray", None)
    ray = None if ray is None else (ray or "local")
    cached_only = bool(getattr(args, "cached_only", False))
    if cached_only and ray is not None:
        raise OrepackError("--cached-only computes nothing: it does not go with --ray")
    if sys.stderr.isatty():  # a live display for people: cells done of all, elapsed, ETA
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        with Progress(
            TextColumn(f"reproduce ({name})"),
            BarColumn(bar_width=20),
            MofNCompleteColumn(),
            TextColumn("cells"),
            TimeElapsedColumn(),
            TextColumn("{task.fields[eta]}"),
        ) as bar:
            task = bar.add_task("cells", total=None, eta=_eta(None))
            res = reproduce(
                prof,
                out,
                log=lambda m: bar.console.print(m, markup=False, highlight=False),
                progress=lambda i, n, s: bar.update(task, completed=i, total=n, eta=_eta(s)),
                ray=ray,
                cached_only=cached_only,
            )
    else:  # a log: each line says how far the run is
        state = _LogProgress()
        res = reproduce(
            prof, out, log=state.log, progress=state.update, ray=ray, cached_only=cached_only
        )
    print(
        f"wrote {out}/results.json, tables and figures ({name} profile, "
        f"{res['run']['wall_time_s']:.0f} s)"
    )
    return 0
