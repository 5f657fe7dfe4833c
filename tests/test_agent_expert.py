"""Expert iteration (orepack/agent/expert.py): labels from the agent's own rollout search,
distillation, resume."""

from dataclasses import asdict

import numpy as np
import pytest
import torch

from orepack.agent.checkpoint import load_agent
from orepack.agent.expert import (
    LABEL_FIELDS,
    ExpertConfig,
    _soft_targets,
    distil,
    label_task,
    train_expert,
)
from orepack.agent.net import AgentConfig
from orepack.agent.policy import DEFAULT_AGENT
from orepack.errors import OrepackError
from orepack.generate import train_seed

TINY = ExpertConfig(
    rounds=1, tasks_per_round=1, library1_per_round=0, envs=1, search=3, rollouts=2, max_cells=150
)


@pytest.fixture(scope="module")
def net():
    torch.set_num_threads(1)
    n, _ = load_agent(DEFAULT_AGENT)
    return n


@pytest.fixture(scope="module")
def labels(net):
    cfg = asdict(ExpertConfig(search=3, rollouts=2, margin=0.0, explore=0.0, max_cells=150))
    ref = TINY.tasks(1)[0]
    return label_task(net.state_dict(), net.cfg.to_json(), ref, [train_seed(0, 1, 0, 0)], cfg)


def test_labels_are_the_search_over_the_top_candidates(net, labels):
    S = len(labels["count"])
    assert S == labels["decisions"] > 5 and len(labels["pd"]) == 1
    L, W = labels["shape"]
    assert labels["maps"].shape == (S, 12, net.cfg.n_maps, L, W)
    assert labels["maps"].dtype == np.uint8 and labels["feats"].shape[-1] == net.cfg.n_feats
    # each future's final PD is kept: q is their mean
    qf = labels["qf"].astype(np.float64)
    assert qf.shape == (S, 12, 2)
    np.testing.assert_allclose(qf.mean(axis=2), labels["q"], atol=2e-3)  # NaN: not searched
    for q, vt, n, ch in zip(
        labels["q"], labels["vt"], labels["count"], labels["choice"], strict=True
    ):
        searched = np.isfinite(q)
        assert searched.sum() == min(3, n) and not searched[n:].any()
        assert np.all((q[searched] > 0) & (q[searched] <= 1))
        assert np.array_equal(np.isfinite(vt), searched)
        assert np.all(vt[searched] >= -1e-4)  # the density still to come is >= 0
        # margin 0: the label is the best searched candidate
        assert searched[ch] and q[ch] == np.nanmax(q)
    # the playouts tell candidates apart somewhere
    assert any(np.nanmax(q) - np.nanmin(q) > 0 for q in labels["q"])


def test_labels_are_deterministic(net, labels):
    cfg = asdict(ExpertConfig(search=3, rollouts=2, margin=0.0, explore=0.0, max_cells=150))
    again = label_task(
        net.state_dict(), net.cfg.to_json(), TINY.tasks(1)[0], [train_seed(0, 1, 0, 0)], cfg
    )
    for f in LABEL_FIELDS:
        np.testing.assert_array_equal(again[f], labels[f])


def test_distil_fits_the_search_labels(labels):
    from orepack.agent.net import AfterStateNet

    torch.manual_seed(0)
    fresh = AfterStateNet(AgentConfig(inputs="v2"))
    cfg = ExpertConfig(epochs=1, batch=16)
    opt = torch.optim.Adam(fresh.parameters(), lr=3e-3)
    rng = np.random.default_rng(0)
    first = distil(fresh, opt, [labels], cfg, rng)
    for _ in range(60):
        last = distil(fresh, opt, [labels], cfg, rng)
    # cross-entropy = the targets' entropy (a floor) + KL to them: the KL part shrinks
    t = _soft_targets(labels["q"], labels["choice"], cfg)
    h = float(-(t * np.log(np.where(t > 0, t, 1))).sum(axis=1).mean())
    assert last["loss_pi"] - h < 0.6 * (first["loss_pi"] - h)
    assert last["loss_v"] < first["loss_v"]


@pytest.mark.parametrize("targets", ["regression", "choice"])
def test_distil_fits_value_regression_and_choice_targets(labels, targets):
    """``regression``: the centred logits approach the centred mean PDs (points); ``choice``:
    the earlier target (the search's choice with the soft mix) still trains."""
    from orepack.agent.net import AfterStateNet

    torch.manual_seed(0)
    fresh = AfterStateNet(AgentConfig(inputs="v2"))
    cfg = ExpertConfig(epochs=1, batch=16, targets=targets)
    opt = torch.optim.Adam(fresh.parameters(), lr=3e-3)
    rng = np.random.default_rng(0)
    first = distil(fresh, opt, [labels], cfg, rng)
    for _ in range(40):
        last = distil(fresh, opt, [labels], cfg, rng)
    assert last["loss_pi"] < 0.8 * first["loss_pi"]


def test_a_v1_init_is_widened_to_the_runs_inputs(tmp_path):
    """Expert iteration from a v1 checkpoint plays, distils and saves a v2 network of the
    same size (``widen``; that it scores as the narrow one is tests/test_agent.py's)."""
    from orepack.agent.checkpoint import save_agent
    from orepack.agent.net import AfterStateNet

    torch.manual_seed(2)
    v1 = AfterStateNet(AgentConfig(channels=4, hidden=16))
    save_agent(tmp_path / "v1", v1, {"modes": ["op1s", "op2s"]})
    tiny = ExpertConfig(**{**asdict(TINY), "search": 2, "rollouts": 1, "max_cells": 120})
    r = train_expert(tiny, tmp_path / "run", init=tmp_path / "v1", log=lambda m: None)
    net, _ = load_agent(r["path"])
    assert net.cfg.inputs == "v2" and net.cfg.channels == 4


def test_a_v2_runs_labels_read_as_v3_count_the_cells_killed_in_ore_areas(tmp_path):
    """run_labels re-expresses a v2 run's cells-killed features in v3's unit, from each task's
    pool (the run's state.json names its tasks): the same as labelling with a v3 network."""
    from orepack.agent.expert import pool_mean_area, run_labels

    tiny = ExpertConfig(**{**asdict(TINY), "search": 2, "rollouts": 1, "max_cells": 120})
    train_expert(tiny, tmp_path, log=lambda m: None)
    raw, v3 = run_labels(tmp_path), run_labels(tmp_path, "v3")
    refs = tiny.tasks(1)
    assert len(raw) == len(v3) == len(refs)
    for ref, a, b in zip(refs, raw, v3, strict=True):
        area = pool_mean_area(ref, tiny.task_space())
        np.testing.assert_allclose(
            b["feats"][..., -3:-1] * area, a["feats"][..., -3:-1] * 8, rtol=1e-5
        )
        np.testing.assert_array_equal(b["feats"][..., :-3], a["feats"][..., :-3])
        np.testing.assert_array_equal(b["q"], a["q"])
    assert any(np.abs(g["feats"][..., -3]).sum() > 0 for g in raw)
    with pytest.raises(ValueError, match="cannot be read"):
        run_labels(tmp_path, "v1")


def test_train_expert_resumes_and_refuses_another_config(tmp_path):
    logs = []
    tiny = ExpertConfig(**{**asdict(TINY), "search": 2, "rollouts": 1, "max_cells": 120})
    r1 = train_expert(tiny, tmp_path, log=logs.append)
    assert (tmp_path / "round-1.json").exists() and (tmp_path / "labels-1.npz").exists()
    assert len(r1["history"]) == 1
    n1 = sum("states" in m for m in logs)
    more = ExpertConfig(**{**asdict(tiny), "rounds": 2})
    r2 = train_expert(more, tmp_path, log=logs.append)
    assert [h["round"] for h in r2["history"]] == [1, 2]  # round 1 was not played again
    assert sum("states" in m for m in logs) > n1
    net, meta = load_agent(tmp_path / "round-2")
    assert meta["train"]["recipe"] == "expert-iteration" and meta["train"]["round"] == 2
    with pytest.raises(ValueError, match="another config"):
        train_expert(ExpertConfig(**{**asdict(more), "tau": 0.1}), tmp_path, log=logs.append)


def test_cli_expert_bad_seed_exits_2(tmp_path, capsys):
    from orepack import cli

    argv = ["train", "--algo", "agent", "--expert", "--mode", "op1s", "--library", "library1",
            "--out", str(tmp_path), "--seed", "5000"]  # fmt: skip
    assert cli.main(argv) == 2
    assert "--seed must be from 0 to 999" in capsys.readouterr().err
    assert cli.main([*argv[:2], "ppo", *argv[3:-2]]) == 2
    assert "--expert is for --algo agent only" in capsys.readouterr().err


def test_an_agent_checkpoint_file_is_a_policy_with_or_without_search(tmp_path):
    """``--policy PATH.json`` takes an agent checkpoint (an expert-iteration round's file) as it
    takes the paper learners' ones, ``--search`` included; the decisions are the agent's."""
    from orepack.agent.policy import DEFAULT_AGENT, make_agent
    from orepack.env import OrePackEnv
    from orepack.policies import make_policy

    path = str(DEFAULT_AGENT)
    env = OrePackEnv(library="library1", instance="S-10-1", mode="op1s")
    obs, info = env.reset(seed=3)
    by_file = make_policy(path, library="library1", instance="S-10-1", mode="op1s")
    by_name = make_agent("library1", "S-10-1", None, "op1s", checkpoint=str(DEFAULT_AGENT))
    for _ in range(5):
        a = by_file.decide(obs, info).action
        assert a == by_name.decide(obs, info).action
        obs, _, done, _, info = env.step(a)
    searched = make_policy(path, library="library1", instance="S-10-1", mode="op1s", search=2)
    assert searched.decide(obs, info).action in set(np.flatnonzero(obs["action_mask"]))
    bad = tmp_path / "x.json"
    bad.write_text("{}")
    with pytest.raises(OrepackError):
        make_policy(str(bad), library="library1", instance="S-10-1", mode="op1s", search=2)
