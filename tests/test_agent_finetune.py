"""PPO fine-tuning of the after-state agent (orepack/agent/finetune.py) on a tiny config."""

import copy

import numpy as np
import pytest
import torch

from orepack.agent.checkpoint import load_agent
from orepack.agent.finetune import (
    FinetuneConfig,
    _gae,
    collect,
    finetune_agent,
    main,
    make_engines,
    ppo_loss,
)
from orepack.agent.net import AfterStateNet, AgentConfig


def _tiny():
    torch.manual_seed(0)
    net = AfterStateNet(AgentConfig(channels=4, hidden=16, top_k=4))
    cfg = FinetuneConfig(
        instances=("S-5-1",),
        envs_per_instance=2,
        iterations=2,
        steps_per_iter=5,
        epochs=1,
        batch=4,
        lr=3e-3,
        value_warmup=0,
    )
    return net, cfg


def test_gae_gamma_one():
    r, v = [1.0, 2.0, 3.0], [0.5, 1.0, 0.2]
    # λ = 1: the advantage is the Monte-Carlo return minus the value
    assert np.allclose(_gae(r, v, [1.0, 0.2, 9.0], [False, False, True], 1.0), [5.5, 4.0, 2.8])
    # an episode end cuts the bootstrap: the next episode's values do not leak back
    adv = _gae(r, v, [7.0, 0.2, 4.0], [True, False, False], 0.5)
    assert adv[0] == pytest.approx(0.5)
    assert adv[2] == pytest.approx(3 + 4 - 0.2)
    assert adv[1] == pytest.approx((2 + 0.2 - 1.0) + 0.5 * adv[2])


def test_kl_is_zero_at_init_and_loss_finite():
    net, cfg = _tiny()
    ref = copy.deepcopy(net)
    ro, adv, vt, _, steps = collect(net, ref, make_engines(cfg), cfg, np.random.default_rng(0))
    assert len(ro) == steps == 10 and np.isfinite(adv).all() and torch.isfinite(vt).all()
    a = torch.from_numpy((adv - adv.mean()) / (adv.std() + 1e-8))
    mb = ro.minibatch(np.arange(len(ro)), a, vt)
    loss, parts = ppo_loss(net, mb, cfg, kl_coef=1.0)
    assert torch.isfinite(loss)
    assert abs(parts["kl"]) < 1e-6 and parts["clipfrac"] == 0.0
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.v.parameters())
    # against another reference the KL term is positive
    with torch.no_grad():
        net.v.weight.add_(5 * torch.randn_like(net.v.weight))
    _, parts2 = ppo_loss(net, mb, cfg, kl_coef=1.0)
    assert parts2["kl"] > 1e-4


def test_finetune_changes_weights_and_round_trips(tmp_path):
    net, cfg = _tiny()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    r = finetune_agent(cfg, net, out=tmp_path / "ft", log=lambda s: None)
    after = r["net"].state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    # the frozen reference is the starting point
    assert all(torch.equal(before[k], v) for k, v in r["ref"].state_dict().items())
    for row in r["log"]:
        assert np.isfinite([row["pg"], row["kl"], row["v_loss"], row["entropy"]]).all()
    loaded, meta = load_agent(r["paths"][0])
    assert all(torch.equal(after[k], v) for k, v in loaded.state_dict().items())
    assert meta["finetune"]["steps"] == 20 and meta["finetune"]["config"]["lam"] == cfg.lam


def test_cli_bad_init(tmp_path, capsys):
    assert main(["--init", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and len(err.strip().splitlines()) == 1


def test_train_cli_finetune_is_agent_only(tmp_path, capsys):
    from orepack.cli import main as cli_main

    argv = ["train", "--algo", "ppo", "--mode", "op1s", "--library", "library1", "--finetune"]
    assert cli_main(argv + ["--steps", "10", "--out", str(tmp_path)]) == 2
    assert "--finetune is for --algo agent only" in capsys.readouterr().err
