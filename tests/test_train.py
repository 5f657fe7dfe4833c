"""Trainers: GAE against hand-computed values, smoke runs, determinism, the CLI, learning."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from orepack.cli import main
from orepack.errors import OrepackError
from orepack.rollout import greedy_actor, greedy_eval
from orepack.train import train
from orepack.train.common import gae


@pytest.fixture(autouse=True)
def _one_thread():
    """Training loops are many small ops: on 2 busy cores one thread is several times faster
    than two (OpenMP spin-waits under contention)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


R = torch.tensor([[1.0], [2.0], [3.0]])
V = torch.tensor([[0.5], [1.0], [1.5]])
NV = torch.tensor([[1.0], [1.5], [2.0]])
F_ = torch.zeros(3, 1, dtype=torch.bool)


def _flags(*t):
    f = torch.zeros(3, 1, dtype=torch.bool)
    for i in t:
        f[i] = True
    return f


def test_gae_no_episode_end():
    adv, ret = gae(R, V, NV, F_, F_, gamma=0.9, lam=0.8)
    # delta = [1.4, 2.35, 3.3]; A2 = 3.3; A1 = 2.35 + 0.72 * 3.3; A0 = 1.4 + 0.72 * A1
    assert adv[:, 0].tolist() == pytest.approx([4.80272, 4.726, 3.3])
    assert ret[:, 0].tolist() == pytest.approx([5.30272, 5.726, 4.8])


def test_gae_termination_cuts_value_and_recursion():
    nv = NV.clone()
    nv[1] = 99.0  # the value after a terminal step is ignored
    adv, _ = gae(R, V, nv, _flags(1), F_, gamma=0.9, lam=0.8)
    assert adv[:, 0].tolist() == pytest.approx([1.4 + 0.72 * 1.0, 1.0, 3.3])


def test_gae_truncation_bootstraps_final_value():
    nv = NV.clone()
    nv[1] = 5.0  # V(final state) of the truncated episode
    adv, _ = gae(R, V, nv, F_, _flags(1), gamma=0.9, lam=0.8)
    # delta1 = 2 + 0.9 * 5 - 1 = 5.5; the recursion still stops at the episode end
    assert adv[:, 0].tolist() == pytest.approx([1.4 + 0.72 * 5.5, 5.5, 3.3])


def test_gae_monte_carlo_limit():
    adv, ret = gae(R, V, NV, _flags(2), F_, gamma=1.0, lam=1.0)
    assert ret[:, 0].tolist() == pytest.approx([6.0, 5.0, 3.0])


def test_gae_batched_envs_are_independent():
    r = torch.cat([R, 2 * R], 1)
    v = torch.cat([V, V], 1)
    nv = torch.cat([NV, NV], 1)
    term = torch.cat([F_, _flags(0)], 1)
    adv, _ = gae(r, v, nv, term, torch.zeros_like(term), 0.9, 0.8)
    a0, _ = gae(R, V, NV, F_, F_, 0.9, 0.8)
    assert torch.allclose(adv[:, :1], a0)
    assert adv[0, 1] == pytest.approx(2.0 - 0.5)


TINY = dict(num_envs=4, eval_episodes=2)


@pytest.mark.parametrize(
    "algo,mode,extra",
    [
        ("mwrl", "op1s", dict(collect_steps=4, batch_size=16, pool_size=64, updates_per_iter=1)),
        ("ppo", "op2s", dict(num_steps=8, num_minibatches=2, update_epochs=1)),
        ("ppo", "op1s", dict(num_steps=8, num_minibatches=2, update_epochs=1)),
    ],
)
def test_smoke_run_writes_checkpoint_log_and_curve(tmp_path, algo, mode, extra):
    res = train(
        algo,
        mode,
        "library1",
        "S-5-1",
        steps=64,
        seed=1,
        device="cpu",
        out=tmp_path,
        name="run",
        **TINY,
        **extra,
    )
    for suffix in ("safetensors", "json", "csv", "png"):
        assert (tmp_path / f"run.{suffix}").exists(), suffix
    meta = json.loads((tmp_path / "run.json").read_text())
    assert meta["algo"] == algo and meta["env"]["mode"] == mode and meta["env"]["bin"] == [20, 20]
    assert meta["env"]["library"] == "library1" and len(meta["env"]["library_hash"]) == 16
    assert meta["steps"] == 64  # stops at exactly --steps
    ev = meta["evaluation"]["instances"]
    assert set(ev) >= {"S-5-1", "S-20-1"}  # every library-1 instance
    assert all(v["dangerous_rate"] == 0.0 for v in ev.values())  # masked learners
    rows = list(csv.DictReader((tmp_path / "run.csv").open()))
    assert rows and {"steps_per_s", "mean_reward", "mean_pd", "dangerous_rate"} <= set(rows[0])
    assert json.loads(json.dumps(res["meta"])) == {
        k: v for k, v in meta.items() if k in res["meta"]
    }


@pytest.mark.parametrize(
    "algo,mode,extra",
    [
        ("mwrl", "op1s", dict(collect_steps=4, batch_size=16, pool_size=64, updates_per_iter=1)),
        ("ppo", "op2s", dict(num_steps=8, num_minibatches=2, update_epochs=1)),
    ],
)
def test_last_batch_trimmed_to_exactly_steps(tmp_path, algo, mode, extra):
    # 50 is no multiple of the 16 (MWRL) or 32 (PPO) env steps of one iteration
    kw = dict(steps=50, seed=0, device="cpu", out=tmp_path, name="run", eval_episodes=0)
    res = train(algo, mode, "library1", "S-5-1", num_envs=4, **kw, **extra)
    rows = list(csv.DictReader((tmp_path / "run.csv").open()))
    assert res["meta"]["steps"] == 50 and int(rows[-1]["step"]) == 50


def test_same_seed_same_weights(tmp_path):
    kw = dict(
        steps=48,
        seed=3,
        device="cpu",
        collect_steps=4,
        batch_size=16,
        pool_size=64,
        updates_per_iter=2,
        num_envs=4,
        eval_episodes=0,
    )
    a = train("mwrl", "op1s", "library1", "S-5-2", **kw)["net"].state_dict()
    b = train("mwrl", "op1s", "library1", "S-5-2", **kw)["net"].state_dict()
    c = train("mwrl", "op1s", "library1", "S-5-2", **{**kw, "seed": 4})["net"].state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_bad_options_are_orepack_errors():
    with pytest.raises(OrepackError, match="unknown algorithm"):
        train("a2c", "op1s", "library1")
    with pytest.raises(OrepackError, match="bad training option"):
        train("mwrl", "op1s", "library1", steps=8, no_such_field=1)
    with pytest.raises(OrepackError, match="instance"):
        train("mwrl", "op1s", "library1", instance="nope", steps=8)


def test_cli_train(tmp_path, capsys):
    rc = main(
        [
            "train",
            "--algo",
            "ppo",
            "--mode",
            "op2s",
            "--library",
            "library1",
            "--instance",
            "S-5-1",
            "--steps",
            "40",
            "--seed",
            "0",
            "--device",
            "cpu",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    assert (tmp_path / "ppo-library1-op2s.safetensors").exists()
    assert "ppo-library1-op2s.json" in capsys.readouterr().out


def test_cli_train_bad_library_exits_2(tmp_path, capsys):
    rc = main(
        [
            "train",
            "--algo",
            "mwrl",
            "--mode",
            "op1s",
            "--library",
            str(tmp_path / "x.json"),
            "--steps",
            "10",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 2
    assert "x.json" in capsys.readouterr().err


def test_tiny_mwrl_beats_random():
    torch.manual_seed(0)
    res = train(
        "mwrl",
        "op1s",
        "library1",
        "S-5-1",
        steps=2500,
        seed=0,
        device="cpu",
        num_envs=8,
        eval_episodes=0,
    )
    net = res["net"].eval()
    learned = greedy_eval(greedy_actor(net), "library1", ["S-5-1"], "op1s", episodes=10, seed=100)

    g = torch.Generator().manual_seed(0)

    def random_act(eng):
        m = eng.action_masks().float()
        m[m.sum(dim=1) == 0] = 1.0  # finished episodes have no allowed action; ignored
        return torch.multinomial(m, 1, generator=g)[:, 0]

    rand = greedy_eval(random_act, "library1", ["S-5-1"], "op1s", episodes=10, seed=100)
    assert learned["S-5-1"]["pd_mean"] > rand["S-5-1"]["pd_mean"] + 0.03
    assert learned["S-5-1"]["dangerous_rate"] == 0.0


def test_maskable_ppo_smoke():
    """The package's Gymnasium env works unchanged with sb3-contrib's MaskablePPO."""
    sb3 = pytest.importorskip("sb3_contrib")
    import gymnasium as gym

    import orepack.env  # noqa: F401  (registers the id)

    env = gym.make("orepack/OrePack-v0", library="library1", instance="S-5-1")
    model = sb3.MaskablePPO(
        "MultiInputPolicy",
        env,
        n_steps=64,
        batch_size=32,
        n_epochs=1,
        seed=0,
        verbose=0,
        device="cpu",
    )
    model.learn(128)
    obs, info = env.reset(seed=0)
    for _ in range(5):
        mask = env.unwrapped.action_masks()
        a, _ = model.predict(obs, action_masks=mask, deterministic=True)
        assert mask[int(a)]
        obs, r, term, trunc, info = env.step(int(a))
        if term or trunc:
            break
    assert np.isfinite(r)


def test_init_from_checkpoint_and_refusal(tmp_path):
    kw = dict(steps=16, seed=0, device="cpu", num_envs=4, eval_episodes=0)
    a = train(
        "mwrl",
        "op1s",
        "library1",
        "S-5-1",
        out=tmp_path,
        name="a",
        collect_steps=4,
        batch_size=16,
        pool_size=64,
        updates_per_iter=0,
        **kw,
    )
    # no update: the fine-tuned network equals the one it started from
    b = train(
        "mwrl",
        "op1s",
        "library2",
        "E2",
        init=str(tmp_path / "a.json"),
        collect_steps=1,
        batch_size=16,
        pool_size=64,
        updates_per_iter=0,
        **kw,
    )
    sa, sb = a["net"].state_dict(), b["net"].state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    with pytest.raises(OrepackError, match="network config"):
        train("ppo", "op2s", "library1", "S-5-1", init=str(tmp_path / "a.json"), num_steps=4, **kw)
