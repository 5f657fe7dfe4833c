"""Ctrl-C stops every command at once (exit 130), CP-SAT's solves included, and leaves no half
file in a cache.

The commands run as subprocesses that print a marker line when a CP-SAT solve starts (and
give that solve a minute of deterministic time, so only a working interrupt ends it within
the limit); SIGINT goes to them right after the marker."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from orepack._jsonio import atomic_path, write_atomic
from orepack.cli import _by_interrupt

MARK = "cp-sat solve started"

# from the STOP_AT-th solve on (default: the first), a solve announces itself and is given
# 60 s of deterministic time; the ones before run as the command set them
_PRELUDE = f"""
import os, sys
from orepack.policies import exact

_real = exact._solve
_count = [0]

def _announced(solver, model):
    _count[0] += 1
    if _count[0] >= int(os.environ.get("STOP_AT", "1")):
        solver.parameters.max_deterministic_time = 60.0
        solver.parameters.max_time_in_seconds = 60.0
        print({MARK!r}, file=sys.stderr, flush=True)
    return _real(solver, model)

exact._solve = _announced
"""


def _interrupt_at_solve(script: str, tmp_path: Path, env: dict | None = None):
    """Run ``script`` (after the prelude), SIGINT it once a solve has begun; returns
    ``(exit status, seconds from the signal to the exit, stderr)``."""
    path = tmp_path / "run.py"
    path.write_text(_PRELUDE + textwrap.dedent(script))
    p = subprocess.Popen(
        [sys.executable, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
        cwd=tmp_path,
    )
    err = []
    try:
        deadline = time.monotonic() + 90
        for line in p.stderr:  # wait for the marker (imports and set-up under load)
            err.append(line)
            if MARK in line or time.monotonic() > deadline:
                break
        assert MARK in "".join(err), "".join(err)[-2000:]
        time.sleep(0.3)  # well inside the C++ solve
        assert p.poll() is None, "the command ended before the signal"
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        try:
            rest = p.communicate(timeout=10)[1]
        except subprocess.TimeoutExpired:
            pytest.fail("still running 10 s after Ctrl-C")
        return p.returncode, time.monotonic() - t0, "".join(err) + rest
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()


def test_ctrl_c_stops_evaluate_toledo_seq_within_2_s(tmp_path):
    rc, dt, err = _interrupt_at_solve(
        """
        from orepack.cli import main
        sys.argv = ["orepack", "evaluate", "--policy", "toledo-seq", "--library", "library1",
                    "--instance", "S-5-1", "--episodes", "3"]
        sys.exit(main())
        """,
        tmp_path,
    )
    assert rc == 130, err[-2000:]
    assert dt < 2.0, f"{dt:.2f} s from Ctrl-C to the exit"
    assert err.rstrip().endswith("orepack evaluate: interrupted")
    assert "Traceback" not in err


def test_ctrl_c_stops_reproduce_in_a_solver_cell_and_caches_nothing_half(tmp_path):
    out = tmp_path / "results"
    rc, dt, err = _interrupt_at_solve(
        f"""
        from orepack.cli import main
        from orepack.experiments.profiles import PROFILES, Profile

        PROFILES["stop"] = Profile(
            "stop", episodes=1, toledo_time=0.05, albano_beam=1, albano_nodes=5,
            tables={{"table1": ["S-5-1", "S-5-2"]}}, methods=("toledo", "albano"),
            ablations=(), timing_instances=("S-5-1", "S-5-1"), smoke=True,
        )
        sys.argv = ["orepack", "reproduce", "--out", {str(out)!r}]
        sys.exit(main())
        """,
        tmp_path,
        env={"OREPACK_REPRO_PROFILE": "stop", "STOP_AT": "2"},
    )
    assert rc == 130, err[-2000:]
    assert dt < 2.0, f"{dt:.2f} s from Ctrl-C to the exit"
    files = sorted(p for p in out.rglob("*") if p.is_file())
    # S-5-1's two cells were finished and are cached whole; S-5-2's solver cell, stopped, is
    # not cached at all; nothing else (no part file, no results.json) is left
    assert sorted(p.name.split("-")[0] for p in files) == ["albano", "toledo"], files
    for p in files:
        cell = json.loads(p.read_text())
        assert cell["key"]["instance"] == "S-5-1" and 0 < cell["value"]["mean"] <= 1


def test_atomic_write_keeps_the_old_file_when_stopped(tmp_path):
    path = tmp_path / "cell.json"
    write_atomic(path, '{"old": 1}\n')
    with pytest.raises(KeyboardInterrupt), atomic_path(path) as tmp:
        tmp.write_text('{"new": ')  # half written when the interrupt comes
        raise KeyboardInterrupt
    assert json.loads(path.read_text()) == {"old": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["cell.json"]  # the part file is gone
    write_atomic(path, '{"new": 2}\n')
    assert json.loads(path.read_text()) == {"new": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["cell.json"]


def test_an_interrupt_inside_compiled_code_counts_as_ctrl_c():
    # numba's dispatcher turns a KeyboardInterrupt raised in its call into a SystemError
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise SystemError("returned a result with an exception set") from ki
    except SystemError as e:
        assert _by_interrupt(e)
    assert not _by_interrupt(ValueError("bad"))
