"""Starting a real ``orepack lab`` from the tests and the load benchmark: a free loopback
port and the command line (one copy; ``benchmarks/bench_lab_load.py`` imports it too)."""

from __future__ import annotations

import socket
import sys
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lab_cmd(port: int, viser_port: int, data: str | Path, *extra: str) -> list[str]:
    """``python -m orepack.cli lab`` on these ports and data folder, then ``extra`` flags."""
    return [
        sys.executable,
        "-m",
        "orepack.cli",
        "lab",
        "--port",
        str(port),
        "--viser-port",
        str(viser_port),
        "--data-dir",
        str(data),
        *extra,
    ]
