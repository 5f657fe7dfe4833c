"""The entry points: :func:`reproduce` (run a profile, write ``results.json``, the tables, the
figures and ``run.json``), :func:`rewrite` (tables and figures again from ``results.json``) and
``orepack reproduce`` (:func:`cli_reproduce`)."""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import OrepackError
from .figures import board_figure, write_figures
from .harness import Harness
from .profiles import PROFILES, Profile
from .tables import write_tables

__all__ = ["reproduce", "rewrite", "cli_reproduce"]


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
    t0 = time.perf_counter()
    results = Harness(prof, outp, log).run()  # torch threads: set once by ``orepack`` (cli.py)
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
