"""A lab step against the same decision in-process (issue 20: 388 ms in the lab against
4.8 ms in ``orepack evaluate`` before the lab set torch's threads).

One process: a lab (FastAPI's TestClient, no network) with the default policy on S-20-1,
``--steps`` steps through the API, each followed by the session's policy deciding on the same
observation in-process (the same policy built in this process: the session's own steps in a
policy worker, ``app/policy_workers.py``); medians of both, in ms::

    .venv/bin/python benchmarks/bench_lab_step.py --steps 40 --policy agent
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--policy", default=None, help="default: the lab's default")
    ap.add_argument("--instance", default="S-20-1")
    a = ap.parse_args()
    from fastapi.testclient import TestClient

    from orepack_lab.main import create_app
    from orepack_lab.settings import LabSettings

    hdr = {"X-Orepack-Client": "bench-lab-step"}
    with tempfile.TemporaryDirectory() as d:
        app = create_app(LabSettings(data_dir=Path(d), viser=False, simulator=False))
        with TestClient(app) as c:
            body = {"instance": a.instance, "seed": 0} | ({"policy": a.policy} if a.policy else {})
            r = c.post("/api/sessions", json=body, headers=hdr)
            r.raise_for_status()
            sid = r.json()["id"]
            lab = app.state.lab
            s = lab.sessions.get(sid, hdr["X-Orepack-Client"])
            # the same policy in this process (the session's lives in a policy worker)
            own = s.policy or lab.catalog.make(
                s.policy_name, s.library, s.mode, s.bin, s.search, s.instance
            )
            own.reset(s.seed)
            lab_ms, own_ms = [], []
            for _ in range(a.steps):
                t = time.perf_counter()
                r = c.post(f"/api/sessions/{sid}/step", json={}, headers=hdr)
                lab_ms.append(1000 * (time.perf_counter() - t))
                if r.json()["state"]["done"]:
                    c.post(f"/api/sessions/{sid}/reset", headers=hdr)
                t = time.perf_counter()
                own.decide(s.obs, s.info)
                own_ms.append(1000 * (time.perf_counter() - t))
            import torch

            out = {
                "policy": s.label,
                "instance": a.instance,
                "steps": a.steps,
                "lab_step_ms_median": round(statistics.median(lab_ms), 2),
                "decision_ms_median": round(statistics.median(own_ms), 2),
                "torch_threads": torch.get_num_threads(),
                "policy_workers": len(lab.policy_pool) if lab.policy_pool else 0,
            }
            out["ratio"] = round(out["lab_step_ms_median"] / out["decision_ms_median"], 2)
            out["bound_ms"] = round(4 * out["decision_ms_median"] + 25, 2)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
