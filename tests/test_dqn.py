"""The DQN family: runs unmasked, counts dangerous actions, writes loadable checkpoints."""

from __future__ import annotations

import json

import pytest
import torch

from orepack.checkpoints import load_checkpoint
from orepack.env import OrePackEnv
from orepack.policies.learned import LearnedPolicy
from orepack.train import train


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


TINY = dict(
    num_envs=4,
    buffer_size=256,
    batch_size=16,
    learning_starts=32,
    train_every=1,
    target_update=5,
    eval_episodes=0,
)


@pytest.mark.parametrize("algo,head", [("qlearning", "q"), ("ddqn", "q"), ("dueling", "dueling-q")])
def test_dqn_variants_run_unmasked(tmp_path, algo, head):
    res = train(
        algo,
        "op1s",
        "library1",
        "S-5-1",
        steps=96,
        seed=0,
        device="cpu",
        out=tmp_path,
        name="q",
        **TINY,
    )
    meta = json.loads((tmp_path / "q.json").read_text())
    assert meta["head"] == head
    assert (
        meta["train"]["variant"]
        == {"qlearning": "qlearning", "ddqn": "double", "dueling": "dueling"}[algo]
    )
    # epsilon starts at 1 over all 4W actions: a random unmasked learner takes dangerous actions
    rows = (tmp_path / "q.csv").read_text().splitlines()[1:]
    assert rows
    assert load_checkpoint(tmp_path / "q").meta["head"] == head
    assert res["net"].dueling == (algo == "dueling")


def test_random_unmasked_actions_are_dangerous_and_counted(tmp_path):
    # eps stays 1: every action uniform over 4W, many of them forbidden
    train(
        "qlearning",
        "op1s",
        "library1",
        "S-5-1",
        steps=200,
        seed=0,
        device="cpu",
        out=tmp_path,
        name="q",
        eps_start=1.0,
        eps_end=1.0,
        **{k: v for k, v in TINY.items()},
    )
    import csv

    rows = list(csv.DictReader((tmp_path / "q.csv").open()))
    assert max(float(r["dangerous_rate"]) for r in rows) > 0.0


def test_q_policy_plays_unmasked(tmp_path):
    train(
        "ddqn",
        "op1s",
        "library1",
        "S-5-1",
        steps=64,
        seed=0,
        device="cpu",
        out=tmp_path,
        name="q",
        **TINY,
    )
    pol = LearnedPolicy.load(tmp_path / "q")
    env = OrePackEnv("library1", "S-5-1")
    obs, info = env.reset(seed=0)
    d = pol.decide(obs, info)
    assert 0 <= d.action < 80 and d.scores.shape == (80,) and d.extra["unmasked"]
