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
            "unknown instance 'S-99' in library 'library1'; its instances: S-5-1, S-5-2, "
            "S-5-3, S-5-4, S-10-1, S-10-2, S-15-1, S-20-1\n",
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


def test_unknown_instance_of_a_library_without_instances(tmp_path, capsys):
    from orepack.ores import load_library

    doc = {**load_library("generalization").to_json(), "name": "mine"}
    p = tmp_path / "mine.json"
    p.write_text(json.dumps(doc))
    rc = main(["evaluate", "--policy", "random", "--library", str(p), "--instance", "S-1"])
    err = capsys.readouterr().err
    assert rc == 2 and "library 'mine' has no instances" in err and "E1" not in err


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


# ---------------------------------------------------------------------------- the CLI explains itself


def _option_actions(parser):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sp in action.choices.items():
                for a in sp._actions:
                    if a.option_strings and not isinstance(a, argparse._HelpAction):
                        yield name, sp, a


def test_every_option_has_help_and_shows_its_default():
    from orepack.cli import build_parser

    missing, no_default = [], []
    for verb, sp, a in _option_actions(build_parser()):
        if not a.help:
            missing.append(f"{verb} {a.option_strings[0]}")
        if a.default is not None and a.default is not False and a.nargs != 0:
            text = " ".join(sp.format_help().split())
            if f"(default: {a.default})" not in text:
                no_default.append(f"{verb} {a.option_strings[0]}")
    assert not missing, f"options without help: {missing}"
    assert not no_default, f"options whose default is not shown: {no_default}"


def test_help_texts(capsys):
    from orepack.cli import build_parser

    p = build_parser()
    sub = {a.dest: a for a in p._actions if a.dest == "command"}["command"].choices
    ev = sub["evaluate"].format_help()
    assert "(default: 100)" in " ".join(ev.split())  # --episodes
    tr = " ".join(sub["train"].format_help().split())
    assert "--no-eval" in tr and "JSON block" in tr and "all eight" in tr
    # (argparse's wrapping may break a line after a word's hyphen: "smoke-" / "test")
    rp = " ".join(sub["reproduce"].format_help().split()).replace("- ", "-")
    assert "--quick" in rp and "smoke-test numbers" in rp and "4 episodes per cell" in rp
    pc = " ".join(sub["perceive"].format_help().split())
    assert "docs/figures/ore_photo.jpg" in pc and "stderr" in pc


def test_version(capsys):
    import orepack

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"orepack {orepack.__version__}"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["evaluate", "--library", "library1", "--seed", "-1"], "--seed: '-1' must be"),
        (["sim", "--seed", "-1"], "--seed: '-1' must be"),
        (
            [
                "train",
                "--algo",
                "mwrl",
                "--mode",
                "op1s",
                "--library",
                "library1",
                "--out",
                "x",
                "--seed",
                "-1",
            ],
            "--seed: '-1' must be",
        ),  # fmt: skip
        (["lab", "--port", "99999"], "--port: '99999' is not a port"),
        (["lab", "--viser-port", "-5"], "--viser-port: '-5' is not a port"),
        (["evaluate", "--library", "library1", "--episodes", "x"], "'x' is not an integer"),
        (["evaluate"], "the following arguments are required: --library"),
    ],
)
def test_bad_values_one_line_exit_2(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_lab_bad_setting_is_one_line_exit_2(tmp_path):
    """A bad OREPACK_LAB_* variable (pydantic refuses it) is one line and exit 2."""
    import os

    env = {**os.environ, "OREPACK_LAB_SESSION_IDLE_S": "soon"}
    r = subprocess.run(
        [sys.executable, "-m", "orepack.cli", "lab", "--port", "0", "--viser-port", "0",
         "--data-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "session_idle_s" in r.stderr


def test_evaluate_default_policy_is_the_embedded_mwrl(capsys):
    rc = main(["evaluate", "--library", "library1", "--instance", "S-5-1", "--episodes", "1",
               "--json"])  # fmt: skip
    cap = capsys.readouterr()
    assert rc == 0 and json.loads(cap.out)["policy"] == "mwrl"


@pytest.mark.parametrize(
    "algo, mode, steps",
    [("ppo", "op2s", 520), ("mwrl", "op1s", 301), ("ddqn", "op1s", 77)],
)
def test_train_stops_at_the_requested_steps_and_no_eval(tmp_path, capsys, algo, mode, steps):
    rc = main(["train", "--algo", algo, "--mode", mode, "--library", "library1", "--instance",
               "S-5-1", "--steps", str(steps), "--device", "cpu", "--out", str(tmp_path),
               "--no-eval"])  # fmt: skip
    out = capsys.readouterr().out
    assert rc == 0 and f"for {steps} steps" in out and "{" not in out  # no evaluation JSON
    meta = json.loads(next(tmp_path.glob("*.json")).read_text())
    assert meta["steps"] == steps and meta["evaluation"]["instances"] == {}
    last = (tmp_path / f"{algo}-library1-{mode}.csv").read_text().strip().splitlines()[-1]
    assert int(last.split(",")[0]) == steps


def test_train_bar_fits_80_columns(tmp_path):
    import io
    import re

    from rich.console import Console

    from orepack.train.common import RunLog

    log = RunLog(tmp_path, "mwrl-a-very-long-library-name-op1s", 20000, progress=True)
    log._bar.stop()
    log.log(12000, mean_reward=0.123, mean_pd=0.456, dangerous_rate=0.0)
    log.log(20000, mean_reward=-1.5, mean_pd=0.8, dangerous_rate=0.0)
    c = Console(file=io.StringIO(), width=80, force_terminal=True, color_system=None, record=True)
    c.print(log._bar.make_tasks_table(log._bar.tasks))
    lines = [ln.rstrip() for ln in c.export_text().splitlines() if ln.strip()]
    log.close()
    assert len(lines) == 1 and len(lines[0]) <= 80
    assert "20000/20000" in lines[0] and re.search(r"\d:\d\d:\d\d$", lines[0])
    assert "…" in lines[0]  # the long name is cut, not the counter


def test_perceive_stdout_is_the_matrix_alone(tmp_path):
    from pathlib import Path

    photo = Path(__file__).resolve().parents[1] / "docs" / "figures" / "ore_photo.jpg"
    r = subprocess.run(
        [sys.executable, "-m", "orepack.cli", "perceive", str(photo), "--kind", "ore",
         "--unit-mm", "40", "--marker-mm", "50"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0
    assert r.stdout == ".##..\n####.\n#####\n####.\n.#...\n"  # README's example, nothing else
    assert "ore 5x5 cells" in r.stderr


def test_importing_the_sim_prints_no_pybullet_banner():
    pytest.importorskip("pybullet")
    r = subprocess.run(
        [sys.executable, "-c", "import orepack.sim, pybullet; print('ok')"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0 and r.stdout == "ok\n" and "pybullet build time" not in r.stderr


def test_reproduce_log_lines_say_how_far_the_run_is(capsys):
    from orepack.experiments.cli import _LogProgress

    p = _LogProgress()
    p.update(0, 40, None)  # nothing measured yet
    p.log("training mwrl-library1-op1s ...")
    p.update(10, 40, 42.4)  # the harness's prediction from measured cell costs
    p.log("table1 S-5-1 bottom-left: 0.8")
    p.update(12, 40, 610.0)
    p.log("table1 S-5-1 random: 0.7")
    p.update(40, 40, 0.0)
    p.log("ablation full: 0.8")
    lines = capsys.readouterr().err.splitlines()
    assert lines == [
        "[0/40, ETA ?] training mwrl-library1-op1s ...",
        "[10/40, ETA 42 s] table1 S-5-1 bottom-left: 0.8",
        "[12/40, ETA 10 min] table1 S-5-1 random: 0.7",
        "[40/40] ablation full: 0.8",
    ]


def test_sim_expected_steps_is_the_bin_over_the_mean_ore_capped():
    pytest.importorskip("pybullet")
    from orepack.sim.cli import expected_steps
    from orepack.vector import PackEngine

    eng = PackEngine("library1", "S-5-1", None, "op1s", None, 1)
    mean = sum(o.area for o in eng.pool) / len(eng.pool)
    assert expected_steps(eng) == round(eng.L * eng.W / mean) <= eng.max_steps
    eng.max_steps = 7
    assert expected_steps(eng) == 7


def test_evaluate_agent_search_settings(capsys):
    """--rollouts / --horizon reach the agent's search: a 2-placement horizon on one future
    plays differently from the search to the end, and bad settings exit 2."""
    base = ["evaluate", "--policy", "agent", "--library", "library1", "--instance", "S-5-3"]
    base += ["--episodes", "2", "--json", "--search", "3", "--rollouts", "1"]
    outs = {}
    for h in ("1", "end"):
        assert main([*base, "--horizon", h]) == 0
        outs[h] = json.loads(capsys.readouterr().out)
    assert outs["1"]["pd"] != outs["end"]["pd"]
    for bad in (["--horizon", "0"], ["--horizon", "soon"], ["--rollouts", "0"]):
        with pytest.raises(SystemExit) as e:
            main([*base, *bad])
        assert e.value.code == 2
    capsys.readouterr()
    no_search = [a for a in base if a not in ("--search", "3")]
    assert main(no_search) == 2
    assert "give --search N too" in capsys.readouterr().err
