"""Load on the lab: N concurrent clients, each stepping its own session over the REST API.

Measures the step latency (p50/p95/p99/max) seen by the clients, the 5xx count and the
throughput, and the time from ``orepack lab`` to serving (both the API and the Viser port).
Runs against a lab it starts on free loopback ports (default) or against ``--url``.

    .venv/bin/python benchmarks/bench_lab_load.py                      # 20 clients, 40 steps each
    .venv/bin/python benchmarks/bench_lab_load.py --policy mwrl --clients 20 --steps 40
    .venv/bin/python benchmarks/bench_lab_load.py --url http://127.0.0.1:8000 --json
    .venv/bin/python benchmarks/bench_lab_load.py --mixed             # + 2 clients on 512x512
    .venv/bin/python benchmarks/bench_lab_load.py --mixed --no-large-limiter   # as before
    .venv/bin/python benchmarks/bench_lab_load.py --analyses 10 --policy agent --clients 4
    .venv/bin/python benchmarks/bench_lab_load.py --analyses 10 --policy agent --clients 4 \
        --analysis-modes background,in-process,none --rounds 3   # paired, a fresh lab each

``--mixed`` runs the small clients twice on the same lab: alone, then while ``--big-clients``
clients step ``--big-bin`` sessions as fast as they can; it reports the small clients'
latency both times and their ratio (head-of-line blocking shows as a ratio well over 1).
``--no-large-limiter`` starts the lab with big bins on the shared workers (the old
scheduling), for the comparison.

``--analyses N`` plays N games to their end (``--analysis-instance``, first allowed move),
then runs the clients twice on the same lab: alone, then right after asking for the N games'
analyses (one runs, the others queue); it reports the clients' latency both times, their
ratio and how many moves were analysed meanwhile. ``--analysis-modes`` starts one lab per
mode (``background``: a process of its own at nice 19, the default with policy workers;
``in-process``: on the lab's stepping threads; ``none``: the same two runs with no analysis
asked for, the pair's own noise), ``--rounds`` times, so every pair of numbers
comes from one lab minutes apart and the modes alternate on a machine whose load changes.

Every loop is bounded (``--steps`` per client, a request timeout); nothing here asserts.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.labproc import free_port, lab_cmd  # noqa: E402


def start_lab(
    data: str, env: dict[str, str] | None = None
) -> tuple[subprocess.Popen, str, dict[str, float]]:
    """Start ``orepack lab`` and time it until the API and the Viser port answer."""
    port, vport = free_port(), free_port()
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        lab_cmd(port, vport, data),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        # every client of the benchmark comes from 127.0.0.1: lift the per-address quota
        env=os.environ
        | {"OREPACK_LAB_SIMULATOR": "false", "OREPACK_LAB_MAX_SESSIONS_PER_ADDRESS": "256"}
        | (env or {}),
    )
    base = f"http://127.0.0.1:{port}"
    marks: dict[str, float] = {}
    deadline = t0 + 180
    while time.perf_counter() < deadline and len(marks) < 2:
        if proc.poll() is not None:
            raise SystemExit(f"the lab exited with {proc.returncode}")
        for key, url in (
            ("api_s", base + "/api/health"),
            ("viser_s", f"http://127.0.0.1:{vport}/"),
        ):
            if key in marks:
                continue
            try:
                if httpx.get(url, timeout=2).status_code == 200:
                    marks[key] = time.perf_counter() - t0
            except httpx.HTTPError:
                pass
        time.sleep(0.05)
    return proc, base, marks


def client_loop(base: str, idx: int, policy: str, steps: int, out: dict, barrier) -> None:
    lat: list[float] = []
    work: list[float] = []
    queue: list[float] = []
    codes: dict[int, int] = {}
    headers = {"X-Orepack-Client": f"bench-client-{idx:04d}"}
    with httpx.Client(base_url=base, headers=headers, timeout=30) as c:
        r = c.post(
            "/api/sessions",
            json={"library": "library1", "instance": "S-20-1", "policy": policy, "seed": idx},
        )
        codes[r.status_code] = codes.get(r.status_code, 0) + 1
        if r.status_code != 201:
            out[idx] = {"lat": lat, "codes": codes, "error": r.text[:200], "work": [], "queue": []}
            barrier.wait()
            return
        sid = r.json()["id"]
        barrier.wait()  # every client steps at the same time
        for _ in range(steps):
            t = time.perf_counter()
            try:
                r = c.post(f"/api/sessions/{sid}/step", json={})
                code = r.status_code
            except httpx.HTTPError:
                code = -1
            lat.append(time.perf_counter() - t)
            codes[code] = codes.get(code, 0) + 1
            if code == 200:
                timing = dict(
                    p.strip().split(";dur=")
                    for p in r.headers.get("server-timing", "").split(",")
                    if ";dur=" in p
                )
                if "work" in timing:
                    work.append(float(timing["work"]))
                    queue.append(float(timing["queue"]))
            if code == 200 and r.json()["state"]["done"]:
                c.post(f"/api/sessions/{sid}/reset")  # keep stepping a fresh episode
    out[idx] = {"lat": lat, "codes": codes, "work": work, "queue": queue}


def big_loop(base: str, idx: int, bin: str, policy: str, stop: threading.Event, out: dict) -> None:
    """Step one big-bin session until ``stop`` (bounded by a request timeout each)."""
    headers = {"X-Orepack-Client": f"bench-big-{idx:04d}"}
    n, codes = 0, {}
    with httpx.Client(base_url=base, headers=headers, timeout=120) as c:
        r = c.post(
            "/api/sessions",
            json={"library": "library1", "instance": None, "bin": bin, "policy": policy},
        )
        if r.status_code != 201:
            out[idx] = {"steps": 0, "error": r.text[:200]}
            return
        sid = r.json()["id"]
        while not stop.is_set():
            try:
                r = c.post(f"/api/sessions/{sid}/step?nfm=false", json={})
                code = r.status_code
            except httpx.HTTPError:
                code = -1
            codes[code] = codes.get(code, 0) + 1
            n += 1
            if code != 200 or r.json()["state"]["done"]:
                c.post(f"/api/sessions/{sid}/reset")
    out[idx] = {"steps": n, "codes": codes}


def paired(alone: dict, busy: dict, names: tuple[str, str]) -> dict:
    """The clients' latency alone and beside other work (``names``), and their ratios."""
    keys = ("step_ms_p50", "step_ms_p95", "step_ms_p99", "http_5xx", "steps_per_s")
    return {
        names[0]: {k: alone[k] for k in keys},
        names[1]: {k: busy[k] for k in keys},
        "p50_ratio": round(busy["step_ms_p50"] / alone["step_ms_p50"], 2),
        "p99_ratio": round(busy["step_ms_p99"] / alone["step_ms_p99"], 2),
    }


def run_mixed(base: str, a: argparse.Namespace, pid: int | None) -> dict:
    """The small clients alone, then beside ``a.big_clients`` big-bin steppers."""
    alone = run(base, a.clients, a.steps, a.policy, pid)
    stop, out = threading.Event(), {}
    big = [
        threading.Thread(target=big_loop, args=(base, i, a.big_bin, a.big_policy, stop, out))
        for i in range(a.big_clients)
    ]
    for t in big:
        t.start()
    time.sleep(a.big_warmup)  # the big sessions are built and stepping
    mixed = run(base, a.clients, a.steps, a.policy, pid)
    stop.set()
    for t in big:
        t.join(timeout=600)
    return paired(alone, mixed, ("small_alone", "small_with_big")) | {
        "big": {"clients": a.big_clients, "bin": a.big_bin, "policy": a.big_policy}
        | {"steps": sum(o.get("steps", 0) for o in out.values())}
        | {"errors": [o["error"] for o in out.values() if "error" in o][:2]},
    }


def finished_game(base: str, idx: int, instance: str) -> str:
    """Play one game to its end (the first allowed move each time); its id."""
    headers = {"X-Orepack-Client": f"bench-analysed-{idx:04d}"}
    with httpx.Client(base_url=base, headers=headers, timeout=60) as c:
        r = c.post(
            "/api/games",
            json={"library": "library1", "instance": instance, "seed": 100 + idx},
        )
        r.raise_for_status()
        g = r.json()
        for _ in range(5000):
            if g["done"]:
                return g["id"]
            h = g["human"]
            a, W = h["mask"].index(True), h["bin_size"][1]
            r = c.post(f"/api/games/{g['id']}/move", json={"rotation": a // W, "column": a % W})
            r.raise_for_status()
            g = r.json()
    raise SystemExit(f"game {g['id']} did not end")


def analysed_moves(base: str, ids: list[str]) -> int:
    """Moves analysed so far over these games (asking starts an analysis not yet asked for)."""
    n = 0
    with httpx.Client(base_url=base, timeout=60) as c:
        for gid in ids:
            body = c.get(f"/api/games/{gid}/analysis").json()
            n += body.get("progress", {}).get("done", 0)
    return n


def run_analyses(base: str, a: argparse.Namespace, pid: int | None, ask: bool = True) -> dict:
    """The clients alone, then while ``a.analyses`` finished games are analysed (``ask``
    False: the same runs with no analysis asked for, the pair's noise on this machine)."""
    ids = [finished_game(base, i, a.analysis_instance) for i in range(a.analyses)]
    alone = run(base, a.clients, a.steps, a.policy, pid)
    # asking starts them all: one runs, the rest queue
    analysed0 = analysed_moves(base, ids) if ask else 0
    time.sleep(a.analysis_warmup)
    with_ = run(base, a.clients, a.steps, a.policy, pid)
    return paired(alone, with_, ("alone", "with_analyses")) | {
        "analyses": a.analyses,
        "analysis_instance": a.analysis_instance,
        "moves_analysed_while_measured": analysed_moves(base, ids) - analysed0 if ask else 0,
    }


def _stat(pid: int) -> list[str]:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def cpu_seconds(pid: int | None, tree: bool = True) -> float | None:
    """User + system CPU seconds of a process and (``tree``) of its live descendants (the
    lab and its policy worker processes; Linux /proc), or None."""
    if pid is None:
        return None
    if not tree:
        try:
            f = _stat(pid)
            return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            return None
    try:
        kids: dict[int, list[int]] = {}
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    kids.setdefault(int(_stat(int(d.name))[1]), []).append(int(d.name))
                except (OSError, IndexError, ValueError):
                    pass
        total, todo = 0, [pid]
        while todo:
            p = todo.pop()
            f = _stat(p)
            total += int(f[11]) + int(f[12])
            todo += kids.get(p, [])
        return total / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    if not s:
        return float("nan")
    k = min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))
    return s[k]


def run(base: str, clients: int, steps: int, policy: str, pid: int | None = None) -> dict:
    out: dict[int, dict] = {}
    barrier = threading.Barrier(clients + 1)
    threads = [
        threading.Thread(target=client_loop, args=(base, i, policy, steps, out, barrier))
        for i in range(clients)
    ]
    for t in threads:
        t.start()
    barrier.wait()
    t0 = time.perf_counter()
    cpu0, main0, own0 = cpu_seconds(pid), cpu_seconds(pid, tree=False), time.process_time()
    for t in threads:
        t.join(timeout=600)
    wall = time.perf_counter() - t0
    cpu1, main1 = cpu_seconds(pid), cpu_seconds(pid, tree=False)
    own = time.process_time() - own0
    lat = [v for o in out.values() for v in o["lat"]]
    codes: dict[int, int] = {}
    for o in out.values():
        for k, v in o["codes"].items():
            codes[k] = codes.get(k, 0) + v
    ms = [1000 * v for v in lat]
    work = [v for o in out.values() for v in o["work"]]
    queue = [v for o in out.values() for v in o["queue"]]
    return {
        "clients": clients,
        "steps_per_client": steps,
        "policy": policy,
        "requests": len(lat),
        "wall_s": round(wall, 2),
        "steps_per_s": round(len(lat) / wall, 1) if wall else None,
        "step_ms_p50": round(percentile(ms, 50), 1),
        "step_ms_p95": round(percentile(ms, 95), 1),
        "step_ms_p99": round(percentile(ms, 99), 1),
        "step_ms_max": round(max(ms), 1) if ms else None,
        "step_ms_mean": round(statistics.fmean(ms), 1) if ms else None,
        # from the Server-Timing header: the step's own work, and its wait for a worker
        "server_work_ms_p50": round(percentile(work, 50), 2) if work else None,
        "server_work_ms_p99": round(percentile(work, 99), 2) if work else None,
        "server_queue_ms_p50": round(percentile(queue, 50), 1) if queue else None,
        # the lab's CPU per step (its process and its policy workers): independent of how
        # busy the machine is
        "server_cpu_ms_per_step": (
            round(1000 * (cpu1 - cpu0) / len(lat), 2)
            if cpu0 is not None and cpu1 is not None and lat
            else None
        ),
        # of which the lab's own process (the HTTP stack, the env, the JSON)
        "server_main_cpu_ms_per_step": (
            round(1000 * (main1 - main0) / len(lat), 2)
            if main0 is not None and main1 is not None and lat
            else None
        ),
        # the clients' own CPU (this process: HTTP and JSON parsing), on the same cores
        "client_cpu_ms_per_step": round(1000 * own / len(lat), 2) if lat else None,
        # steps/s against what the cores allow at that CPU per step (the "0.8x")
        "core_share": (
            round(len(lat) / wall * (cpu1 - cpu0) / len(lat) / (os.cpu_count() or 1), 2)
            if cpu0 is not None and cpu1 is not None and lat and wall
            else None
        ),
        # the same against the cores the clients leave (they run on this machine; a lab's
        # real clients do not)
        "core_share_of_free": (
            round((cpu1 - cpu0) / wall / ((os.cpu_count() or 1) - own / wall), 2)
            if cpu0 is not None and cpu1 is not None and lat and wall
            else None
        ),
        "status_codes": {str(k): v for k, v in sorted(codes.items())},
        "http_5xx": sum(v for k, v in codes.items() if k >= 500),
        "errors": [o["error"] for o in out.values() if "error" in o][:3],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--url", default=None, help="a running lab (default: start one)")
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--steps", type=int, default=40, help="steps per client")
    ap.add_argument("--policy", default="greedy-reward")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--mixed", action="store_true", help="add the big-bin scenario")
    ap.add_argument("--big-clients", type=int, default=2)
    ap.add_argument("--big-bin", default="512x512")
    ap.add_argument("--big-policy", default="bottom-left")
    ap.add_argument("--big-warmup", type=float, default=5.0, help="seconds before measuring")
    ap.add_argument("--analyses", type=int, default=0, help="finished games analysed meanwhile")
    ap.add_argument("--analysis-instance", default="S-20-1")
    ap.add_argument("--analysis-warmup", type=float, default=2.0, help="seconds before measuring")
    ap.add_argument(
        "--analysis-modes",
        default=None,
        help="comma list of background, in-process: one lab each (default: the lab's own)",
    )
    ap.add_argument("--rounds", type=int, default=1, help="labs per analysis mode, alternating")
    ap.add_argument(
        "--no-large-limiter",
        action="store_true",
        help="start the lab with big bins on the shared workers (the old scheduling)",
    )
    a = ap.parse_args()
    if a.analyses and (a.analysis_modes or a.rounds > 1):
        return paired_analyses(a)
    proc = None
    startup: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as data:
        if a.url:
            base = a.url.rstrip("/")
        else:
            env = {"OREPACK_LAB_LARGE_BIN_CELLS": str(10**9)} if a.no_large_limiter else {}
            proc, base, startup = start_lab(data, env)
        try:
            pid = proc.pid if proc else None
            if a.analyses:
                res = run_analyses(base, a, pid)
            elif a.mixed:
                res = run_mixed(base, a, pid)
            else:
                res = run(base, a.clients, a.steps, a.policy, pid)
            res["large_limiter"] = not a.no_large_limiter
        finally:
            if proc is not None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
    res["startup"] = {k: round(v, 2) for k, v in startup.items()}
    res["cpus"] = os.cpu_count()
    res["load_avg_1min"] = round(os.getloadavg()[0], 2)
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:18s} {v}")
    return 0


MODES = {"background": "true", "in-process": "false", "none": "true"}
"""``--analysis-modes``: OREPACK_LAB_ANALYSIS_BACKGROUND of each (``none``: no analysis
asked for, a control)."""


def paired_analyses(a: argparse.Namespace) -> int:
    """``--analyses`` on a fresh lab per mode and round (modes alternating), one JSON line
    each, then the p99 ratios by mode."""
    modes = (a.analysis_modes or "background").split(",")
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise SystemExit(f"--analysis-modes: unknown {bad}; choose from {sorted(MODES)}")
    ratios: dict[str, list[float]] = {m: [] for m in modes}
    for r in range(a.rounds):
        for m in modes:
            with tempfile.TemporaryDirectory() as data:
                proc, base, _ = start_lab(data, {"OREPACK_LAB_ANALYSIS_BACKGROUND": MODES[m]})
                try:
                    res = run_analyses(base, a, proc.pid, ask=m != "none")
                finally:
                    proc.send_signal(signal.SIGINT)
                    try:
                        proc.wait(timeout=30)
                    except subprocess.TimeoutExpired:
                        proc.kill()
            res |= {"mode": m, "round": r, "load_avg_1min": round(os.getloadavg()[0], 2)}
            print(json.dumps(res), flush=True)
            ratios[m].append(res["p99_ratio"])
    print(json.dumps({"p99_ratio": ratios, "cpus": os.cpu_count()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
