"""Check a ``reproduce`` cell cache against the current code, then carry it over to today's keys.

Cell keys carry the code version (``orepack.experiments.provenance.code_hash``) and each
checkpoint's tensor hash; cells written under other keys (older code, or keys from before
they carried the code: file-byte hashes of the checkpoints) are not read. When the code that
changed cannot change a result (a speed-up, a refactor), this script shows it and re-keys the
cache instead of recomputing it:

1. **check**: for every method, the first ``--episodes`` episodes of one cell per table
   (``--per-table``) are played again with the current code through the harness (the
   same code path as ``orepack reproduce``) and compared with the cached per-episode PDs;
   the offline planners are solved again where they are deterministic (Albano; Toledo runs
   against a time limit and is only re-keyed);
2. **re-key** (``--write``, only when every check matched exactly): every cell is written
   under its current key (the checkpoints' file hashes mapped to tensor hashes, the code
   hash added) and the old file removed.

Cells of a checkpoint that has since been replaced (its key's hash is no longer the tensor hash
of any checkpoint the cells can name: the agent retrained, say) are neither checked nor
re-keyed: they stay under their old keys, unread, and ``orepack reproduce`` computes the new
checkpoint's cells.

    .venv/bin/python benchmarks/rekey_cache.py --results results              # check only
    .venv/bin/python benchmarks/rekey_cache.py --results results --write      # and re-key

Exit status 1 when a check differs (nothing is written), 0 otherwise.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orepack.experiments import METHODS, PROFILES, Harness  # noqa: E402
from orepack.experiments.profiles import TRAIN_LIBRARY  # noqa: E402
from orepack.experiments.provenance import code_hash, tensor_hash  # noqa: E402


def file_hash(path: Path) -> str:
    """The old key's checkpoint hash: the ``.safetensors`` file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def checkpoint_hashes(results: Path, profile: str) -> dict[str, str]:
    """Old file hash -> tensor hash of every checkpoint the cells can name."""
    out = {}
    for folder in (results / "models" / profile, ROOT / "orepack" / "models"):
        for w in sorted(folder.glob("*.safetensors")):
            out[file_hash(w)] = tensor_hash(w)
    return out


def table_of(h: Harness, iid: str) -> str:
    lib = h.instances[iid].library
    return next((t for t, tl in TRAIN_LIBRARY.items() if tl == lib), "table1")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--results", default="results", help="a folder written by orepack reproduce")
    ap.add_argument("--profile", default="full")
    ap.add_argument("--episodes", type=int, default=3, help="episodes replayed per checked cell")
    ap.add_argument(
        "--instances", nargs="+", default=["S-10-1", "E1"], help="the cells checked per method"
    )
    ap.add_argument("--write", action="store_true", help="re-key when every check matched")
    a = ap.parse_args(argv)
    results = Path(a.results)
    cells_dir = results / "cache" / a.profile / "cells"
    cells = {f: json.loads(f.read_text()) for f in sorted(cells_dir.glob("*.json"))}
    code = code_hash()
    stale = {f: c for f, c in cells.items() if c["key"].get("code") != code}
    print(f"{len(cells)} cells, {len(stale)} not under the current code ({code})")
    if not stale:
        return 0
    hashes = checkpoint_hashes(results, a.profile)

    def new_key(key: dict) -> dict:
        k = {kk: v for kk, v in key.items() if kk != "code"}
        if "hash" in k and k["hash"] in hashes:
            k["hash"] = hashes[k["hash"]]
        return {**k, "code": code}

    current = set(hashes.values())
    replaced = {
        f
        for f, c in stale.items()
        if "hash" in c["key"] and new_key(c["key"])["hash"] not in current
    }
    if replaced:
        methods = sorted({stale[f]["key"].get("method", stale[f]["key"]["what"]) for f in replaced})
        print(
            f"{len(replaced)} cells of replaced checkpoints ({', '.join(methods)}): left under "
            "their old keys (orepack reproduce computes the current checkpoints' cells)"
        )
        stale = {f: c for f, c in stale.items() if f not in replaced}

    # 1. check: replay the first episodes of some cells with the current code
    prof = replace(PROFILES[a.profile], episodes=a.episodes)
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        h = Harness(prof, results, log=lambda m: None)
        h.models = results / "models" / a.profile  # the trained learners, never retrained
        h.cache = Path(tmp)  # the replayed cells go nowhere
        by_method: dict[tuple[str, str], dict] = {}
        for c in stale.values():
            k = c["key"]
            if k.get("what") == "online" and k.get("instance") in a.instances:
                by_method.setdefault((k["method"], k["instance"]), c)
        for m in METHODS:
            if m.kind == "planner" or (m.kind == "sequence" and m.key.startswith("toledo")):
                continue
            for iid in a.instances:
                c = by_method.get((m.key, iid))
                if c is None:
                    continue
                t = time.time()
                got = h.online_cell(m, table_of(h, iid), iid)
                n = len(got["pd"]) if got else 0
                want = c["value"]["pd"][:n]
                same = got is not None and got["pd"] == want
                ok &= same
                print(
                    f"  {m.key:>18} {iid:>7}: {n} episodes "
                    f"{'equal' if same else 'DIFFER'} ({time.time() - t:.0f} s)"
                    + ("" if same else f"\n      cached {want}\n      now    {got and got['pd']}")
                )
        for c in stale.values():
            k = c["key"]
            if k.get("what") == "albano" and k.get("instance") in a.instances:
                got = h.planner_cell(next(m for m in METHODS if m.key == "albano"), k["instance"])
                same = got["pd"] == c["value"]["pd"]
                ok &= same
                print(f"  {'albano':>18} {k['instance']:>7}: {'equal' if same else 'DIFFER'}")
    if not ok:
        print("a replayed cell differs from the cache: not re-keyed (recompute instead)")
        return 1
    if not a.write:
        print("every check matched; --write re-keys the cache")
        return 0
    # 2. re-key
    w = Harness(PROFILES[a.profile], results, log=lambda m: None)
    moved = 0
    for f, c in stale.items():
        key = new_key(c["key"])
        dst = w.cell_path(key)
        w.write_cell(key, c["value"])
        if dst != f:
            f.unlink()
        moved += 1
    print(f"re-keyed {moved} cells to code {code}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
