"""How long ``orepack lab`` takes to answer, and to stop on Ctrl-C (the numbers in README.md).

Starts the lab of this checkout's venv on free loopback ports with a fresh data folder, times
until ``GET /api/health`` answers 200, sends SIGINT and times until the process has ended.
``--cold`` points numba's cache at an empty folder, so the policy workers compile the playout
kernel as the first start on a machine does; without it the cached kernel is loaded.

    .venv/bin/python benchmarks/bench_lab_start.py [--cold] [--runs 2]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def once(cold: bool) -> tuple[float, float]:
    exe = Path(sys.executable).with_name("orepack")
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ)
        if cold:
            env["NUMBA_CACHE_DIR"] = str(Path(d) / "numba")
        port, vport = free_port(), free_port()
        cmd = [str(exe), "lab", "--port", str(port), "--viser-port", str(vport), "--data-dir", d]
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while True:
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=1):
                        break
                except OSError:
                    if p.poll() is not None or time.perf_counter() - t0 > 120:
                        raise SystemExit("the lab did not start") from None
                    time.sleep(0.1)
            up = time.perf_counter() - t0
            t1 = time.perf_counter()
            p.send_signal(signal.SIGINT)
            p.wait(timeout=30)
            return up, time.perf_counter() - t1
        finally:
            if p.poll() is None:
                p.kill()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cold", action="store_true", help="an empty numba cache (first start)")
    ap.add_argument("--runs", type=int, default=2)
    a = ap.parse_args(argv)
    for i in range(a.runs):
        up, down = once(a.cold)
        print(f"run {i + 1}: /api/health after {up:.1f} s, stopped {down:.1f} s after SIGINT")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
