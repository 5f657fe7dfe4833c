import json
import subprocess
import sys

import pytest

from orepack.cli import main

KEYS = {
    "policy",
    "library",
    "instance",
    "bin",
    "mode",
    "episodes",
    "seed",
    "pd_mean",
    "pd_std",
    "pd",
    "placed_mean",
    "misfits_mean",
    "dangerous_rate",
    "decision_ms_median",
    "decision_ms_p95",
}


def test_evaluate_json_contract(capsys):
    rc = main(
        [
            "evaluate",
            "--policy",
            "greedy-contact",
            "--library",
            "library1",
            "--instance",
            "S-5-1",
            "--episodes",
            "3",
            "--json",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == KEYS
    assert out["episodes"] == 3 and len(out["pd"]) == 3 and out["bin"] == [20, 20]
    assert 0 < out["pd_mean"] <= 1 and out["dangerous_rate"] == 0


def test_evaluate_library_file_and_bin(tmp_path, capsys):
    from orepack.ores import load_library

    p = tmp_path / "mine.json"
    load_library("generalization").save(p)
    rc = main(
        [
            "evaluate",
            "--policy",
            "bottom-left",
            "--library",
            str(p),
            "--bin",
            "10x12",
            "--episodes",
            "2",
            "--json",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["bin"] == [10, 12] and out["instance"] is None


@pytest.mark.parametrize(
    "args, message",
    [
        (["--policy", "nope", "--library", "library1"], "unknown policy 'nope'"),
        (["--policy", "random", "--library", "missing.json"], "missing.json: no such file"),
        (
            ["--policy", "random", "--library", "library1", "--instance", "S-99"],
            "unknown instance 'S-99'",
        ),
        (["--policy", "random", "--library", "library1", "--bin", "2x2"], "larger than the bin"),
        (["--policy", "random", "--library", "library1", "--bin", "abc"], "not of the form LxW"),
        (["--policy", "lookahead", "--library", "library1"], "plays op2s"),
    ],
)
def test_bad_input_exit_2(args, message, capsys):
    rc = main(["evaluate", *args, "--episodes", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_malformed_library_file(tmp_path, capsys):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({"name": "bad", "ores": [{"id": "a", "rows": ["10", "1"]}]}))
    rc = main(["evaluate", "--policy", "random", "--library", str(p), "--episodes", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "ragged rows" in err and str(p) in err


def test_console_script_exit_status():
    r = subprocess.run(
        [sys.executable, "-m", "orepack.cli", "evaluate", "--policy", "x", "--library", "library1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "orepack.cli",
            "evaluate",
            "--episodes",
            "0",
            "--policy",
            "random",
            "--library",
            "library1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "must be positive" in r.stderr
