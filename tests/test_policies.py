import numpy as np
import pytest

from orepack.env import OrePackEnv
from orepack.errors import OrepackError
from orepack.evaluate import evaluate
from orepack.policies import HEURISTICS, make_policy


@pytest.mark.parametrize("name", sorted(HEURISTICS))
def test_heuristics_play_only_allowed_moves(name):
    mode = "op2s" if name == "lookahead" else "op1s"
    env = OrePackEnv(mode=mode)
    pol = make_policy(name, mode=mode)
    obs, info = env.reset(seed=0)
    pol.reset(0)
    done = False
    while not done:
        d = pol.decide(obs, info)
        assert info["action_mask"][d.action]
        if d.scores is not None:
            assert np.isneginf(d.scores[~info["action_mask"]]).all()
        if d.probabilities is not None:
            assert d.probabilities.sum() == pytest.approx(1)
        obs, r, term, trunc, info = env.step(d.action)
        done = term or trunc
    assert info["dangerous"] == 0 and info["pd"] > 0.5


def test_bottom_left_picks_the_deepest_leftmost():
    env = OrePackEnv()
    obs, info = env.reset(seed=0)
    d = make_policy("bottom-left").decide(obs, info)
    k, y = divmod(d.action, 20)
    assert y == 0
    h = np.rot90(info["ore_matrix"], k).shape[0]
    assert env.engine.landing()[0, k, y] == 20 - h


def test_heuristic_ordering_on_s51():
    """Smarter heuristics pack denser (same seeds for every policy)."""
    pd = {
        p: evaluate(p, "library1", "S-5-1", episodes=6, seed=100)["pd_mean"]
        for p in ("random", "bottom-left", "greedy-reward")
    }
    assert pd["random"] < pd["bottom-left"] < pd["greedy-reward"]


def test_make_policy_refusals():
    with pytest.raises(OrepackError, match="unknown policy"):
        make_policy("nonsense")
    with pytest.raises(OrepackError, match="plays op2s"):
        make_policy("lookahead", mode="op1s")
