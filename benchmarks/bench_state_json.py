"""The cost of a lab state's JSON: ``Session.state`` + ``app.deps.fast_json`` (orjson), against
the same state written by ``json.dumps`` after turning its arrays into lists (the encoder the
lab used before 2026-12-24).

    .venv/bin/python benchmarks/bench_state_json.py            # agent on S-20-1, 400 repeats

Prints one JSON line: CPU ms per state for each; nothing here asserts.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.boards import Board  # noqa: E402
from app.deps import fast_json  # noqa: E402
from app.sessions import Session  # noqa: E402
from orepack.ores import load_library  # noqa: E402
from orepack.policies import make_policy  # noqa: E402


def _lists(o):
    if isinstance(o, np.ndarray):
        return (
            [None if isinstance(v, float) and not np.isfinite(v) else v for v in o.tolist()]
            if o.ndim == 1
            else o.tolist()
        )
    if isinstance(o, dict):
        return {k: _lists(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_lists(v) for v in o]
    return o


def cpu_ms(fn, n: int) -> float:
    t = time.process_time()
    for _ in range(n):
        fn()
    return 1000 * (time.process_time() - t) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="agent")
    ap.add_argument("--instance", default="S-20-1")
    ap.add_argument("--repeats", type=int, default=400)
    a = ap.parse_args()
    lib = load_library("library1")
    pol = make_policy(a.policy, library=lib, mode="op1s", instance=a.instance)
    s = Session(
        lib, a.instance, "op1s", Board(lib, a.instance, None, "op1s", pol), a.policy, 0, "b"
    )
    for _ in range(5):
        s.step()
    content = {"id": s.id, "state": s.state()}
    as_lists = _lists(content)
    out = {
        "policy": a.policy,
        "instance": a.instance,
        "state_and_orjson_ms": round(
            cpu_ms(lambda: fast_json({"id": s.id, "state": s.state()}), a.repeats), 4
        ),
        "orjson_ms": round(cpu_ms(lambda: fast_json(content), a.repeats), 4),
        "json_dumps_ms": round(
            cpu_ms(lambda: json.dumps(as_lists, separators=(",", ":")), a.repeats), 4
        ),
        "bytes": len(fast_json(content).body),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
