"""``--ray``: evaluate, train and reproduce on a real local Ray cluster give the local numbers.

The cluster (``ray.init(num_cpus=2)``) is started once for the module and stopped after it;
the tests that need it are marked ``ray`` and ``slow``. Without Ray installed they skip, and
the missing-Ray message is tested with the module hidden.
"""

from __future__ import annotations

import csv
import json
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from orepack import cli
from orepack.distributed import split_seeds
from orepack.errors import OrepackError

TINY_PPO = dict(num_envs=4, num_steps=8, eval_episodes=2)
TINY_MWRL = dict(num_envs=4, collect_steps=4, batch_size=16, pool_size=24, eval_episodes=2)


# ---------------------------------------------------------------------------- no cluster


@pytest.mark.parametrize("first,count,parts", [(0, 10, 3), (5, 2, 8), (3, 7, 1), (0, 16, 16)])
def test_split_seeds_covers_in_order(first, count, parts):
    chunks = split_seeds(first, count, parts)
    assert [s for c in chunks for s in c] == list(range(first, first + count))
    assert len(chunks) == min(parts, count) and all(len(c) > 0 for c in chunks)
    assert max(map(len, chunks)) - min(map(len, chunks)) <= 1


def test_without_ray_one_line_and_exit_2(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    for argv in (
        ["evaluate", "--policy", "random", "--library", "library1", "--episodes", "2", "--ray"],
        ["train", "--algo", "ppo", "--mode", "op1s", "--library", "library1", "--instance",
         "S-5-1", "--steps", "10", "--out", "unused", "--ray"],
    ):  # fmt: skip
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "pip install" in err and "[ray]" in err, err


def test_bad_address_and_workers_without_ray(tmp_path, capsys):
    pytest.importorskip("ray")
    base = ["evaluate", "--policy", "random", "--library", "library1", "--episodes", "2"]
    assert cli.main([*base, "--ray", "not an address"]) == 2
    assert "not a Ray address" in capsys.readouterr().err
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path), "--ray", "x y"]) == 2
    assert "not a Ray address" in capsys.readouterr().err
    argv = ["train", "--algo", "ppo", "--mode", "op1s", "--library", "library1", "--steps", "8"]
    assert cli.main([*argv, "--out", "unused", "--workers", "2"]) == 2
    assert "add --ray" in capsys.readouterr().err
    argv[2] = "ddqn"
    assert cli.main([*argv, "--out", "unused", "--ray"]) == 2
    assert "--ray trains ppo and mwrl" in capsys.readouterr().err


# ---------------------------------------------------------------------------- on a cluster


@pytest.fixture(scope="module")
def cluster():
    ray = pytest.importorskip("ray")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as `orepack train` and the workers: the curves are compared
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()
    torch.set_num_threads(threads)


def _curve(path: Path) -> list[dict]:
    """The CSV log without the wall-clock columns."""
    rows = list(csv.DictReader(path.open()))
    return [{k: v for k, v in r.items() if k not in ("time_s", "steps_per_s")} for r in rows]


def _weights(res: dict) -> list[torch.Tensor]:
    return [v.detach().cpu() for v in res["net"].state_dict().values()]


@pytest.mark.ray
@pytest.mark.slow
def test_evaluate_ray_same_json(cluster, capsys):
    argv = ["evaluate", "--policy", "greedy-contact", "--library", "library1", "--instance",
            "S-5-1", "--episodes", "5", "--seed", "3", "--json"]  # fmt: skip
    assert cli.main(argv) == 0
    local = json.loads(capsys.readouterr().out)
    assert cli.main([*argv, "--ray"]) == 0
    on_ray = json.loads(capsys.readouterr().out)
    timing = ("decision_ms_median", "decision_ms_p95")
    assert {k: v for k, v in on_ray.items() if k not in timing} == {
        k: v for k, v in local.items() if k not in timing
    }
    assert len(set(local["pd"])) > 1  # the seeds differ, so a mis-ordered merge would show


@pytest.mark.ray
@pytest.mark.slow
@pytest.mark.parametrize("algo,mode,over", [("ppo", "op2s", TINY_PPO), ("mwrl", "op1s", TINY_MWRL)])
def test_train_one_worker_reproduces_the_local_curve(cluster, tmp_path, algo, mode, over):
    from orepack.train import train

    kw = dict(steps=160, seed=5, device="cpu", name=algo, **over)
    local = train(algo, mode, "library1", "S-5-1", out=tmp_path / "local", **kw)
    dist = train(algo, mode, "library1", "S-5-1", out=tmp_path / "ray", ray="local", **kw)
    # bit for bit: the same draws on the same states (see orepack/train/distributed.py)
    assert _curve(tmp_path / "ray" / f"{algo}.csv") == _curve(tmp_path / "local" / f"{algo}.csv")
    for a, b in zip(_weights(dist), _weights(local), strict=True):
        assert torch.equal(a, b)
    assert dist["meta"]["evaluation"] == local["meta"]["evaluation"]


@pytest.mark.ray
@pytest.mark.slow
def test_train_two_workers_cli(cluster, tmp_path, capsys):
    argv = ["train", "--algo", "mwrl", "--mode", "op1s", "--library", "library1", "--instance",
            "S-5-1", "--steps", "96", "--seed", "1", "--device", "cpu"]  # fmt: skip
    assert cli.main([*argv, "--out", str(tmp_path), "--ray", "--workers", "2"]) == 0
    rows = list(csv.DictReader((tmp_path / "mwrl-library1-op1s.csv").open()))
    # 16 bins split 8 + 8 (256 env steps per iteration, as locally), trimmed to exactly --steps
    assert int(rows[-1]["step"]) == 96 and (tmp_path / "mwrl-library1-op1s.json").exists()
    assert cli.main([*argv, "--out", str(tmp_path), "--ray", "--workers", "3"]) == 2
    assert "must divide" in capsys.readouterr().err


@pytest.mark.ray
@pytest.mark.slow
def test_killed_worker_stops_cleanly_and_keeps_the_checkpoint(cluster, tmp_path):
    from orepack.train import train

    kw = dict(steps=40, seed=0, device="cpu", out=tmp_path, name="m", **TINY_MWRL)
    train("mwrl", "op1s", "library1", "S-5-1", **kw)  # an existing checkpoint
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    killed: list[str] = []

    def kill_one() -> None:
        for _ in range(600):
            names = [n for n in cluster.util.list_named_actors() if "orepack-rollout" in n]
            if names:
                time.sleep(1.0)  # let it run a few iterations
                cluster.kill(cluster.get_actor(names[0]))
                killed.append(names[0])
                return
            time.sleep(0.1)

    t = threading.Thread(target=kill_one)
    t.start()
    with pytest.raises(OrepackError, match="rollout worker stopped mid-run"):
        train("mwrl", "op1s", "library1", "S-5-1", ray="local", workers=2, **{**kw, "steps": 10**7})
    t.join()
    assert killed
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.suffix != ".part"}
    assert after == before  # checkpoint, log and curve of the earlier run as they were
    assert not (tmp_path / "m.csv.part").exists()  # the failed run leaves no half log


# ---------------------------------------------------------------------------- reproduce


def _tiny_profile():
    from dataclasses import replace

    import orepack.experiments as ex

    return replace(
        ex.PROFILES["tiny"],
        name="ray-test",
        tables={"table1": ["S-5-1"]},
        methods=("albano", "mwrl", "mwrl-default", "greedy-reward"),
        ablations=("full",),
    )


_TIMING = ("solve_s", "search_s", "wall_time_s", "decision_ms", "decision_ms_large", "seconds")


def _untimed(o):
    """A results object without its measured times (they differ between any two runs)."""
    if isinstance(o, dict):
        return {k: _untimed(v) for k, v in o.items() if k not in _TIMING}
    if isinstance(o, list):
        return [_untimed(v) for v in o]
    return o


def _as_written(results: dict) -> dict:
    """The results as ``results.json`` holds them (tuples become lists), without times."""
    return json.loads(json.dumps(_untimed(results)))


def _cells(folder: Path) -> list:
    """The cached cells, keys and values, without times and without the checkpoint file's
    sha: safetensors writes its metadata map in a per-process order, so two processes that
    train the same weights (two local runs, too) write files whose bytes differ."""
    out = []
    for p in (folder / "cache" / "ray-test" / "cells").glob("*.json"):
        c = _untimed(json.loads(p.read_text()))
        c["key"].pop("hash", None)
        out.append(c)
    return sorted(out, key=lambda c: json.dumps(c, sort_keys=True))


def _weights_of(folder: Path) -> dict:
    from safetensors.torch import load_file

    return {
        p.name: load_file(p) for p in sorted((folder / "models" / "ray-test").glob("*.safetensors"))
    }


@pytest.mark.ray
@pytest.mark.slow
def test_reproduce_on_ray_same_cells_and_resumes_after_a_dead_worker(
    cluster, tmp_path, monkeypatch
):
    """Local vs Ray: the same cells and cache; a worker that dies mid-task is retried by
    Ray, or, with no retries left, the run stops with one line and a rerun resumes."""
    import os

    import orepack.experiments as ex
    import orepack.experiments.distributed as exr

    prof = _tiny_profile()
    local = _as_written(ex.Harness(prof, tmp_path / "local").run())

    def dies_once(compute, marker=str(tmp_path / "died-once")):
        try:  # the first attempt of all kills its worker process, mid-task
            os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
            os._exit(1)
        except FileExistsError:
            return compute()

    cluster.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    monkeypatch.setattr(exr, "_cell_task", dies_once)
    monkeypatch.setattr(exr, "TASK_RETRIES", 0)
    out = tmp_path / "ray"
    with pytest.raises(OrepackError, match="1 task\\(s\\) failed .* rerun the command to resume"):
        exr.prefill(prof, out)
    first = _cells(out)  # every file there is whole
    assert first and all(c in _cells(tmp_path / "local") for c in first)
    assert len(first) < len(_cells(tmp_path / "local"))

    monkeypatch.setattr(exr, "TASK_RETRIES", 2)
    (tmp_path / "died-once").unlink()  # dies again once: now Ray retries it
    assert exr.prefill(prof, out) >= 1
    assert _cells(out) == _cells(tmp_path / "local")
    ours, theirs = _weights_of(out), _weights_of(tmp_path / "local")
    assert ours.keys() == theirs.keys() and ours
    for name, tensors in ours.items():  # the learners trained on Ray: the same weights
        assert all(torch.equal(v, theirs[name][k]) for k, v in tensors.items())
    assert not list(out.rglob("*.part"))
    assert _as_written(ex.Harness(prof, out).run()) == local


@pytest.mark.ray
@pytest.mark.slow
def test_expert_labels_on_ray_equal_the_local_ones(cluster):
    import numpy as np

    from orepack.agent.expert import LABEL_FIELDS, ExpertConfig, _run_tasks
    from orepack.agent.net import AfterStateNet

    torch.manual_seed(0)
    net = AfterStateNet()
    cfg = ExpertConfig(
        tasks_per_round=2, library1_per_round=0, envs=1, search=2, rollouts=2, max_cells=150
    )
    local = _run_tasks(net, cfg, 1, None, log=lambda s: None)
    remote = _run_tasks(net, cfg, 1, "local", log=lambda s: None)
    assert len(local) == len(remote) == 2
    for a, b in zip(local, remote, strict=True):
        assert a["shape"] == b["shape"] and a["decisions"] == b["decisions"] > 0
        for f in LABEL_FIELDS:
            np.testing.assert_array_equal(a[f], b[f])
