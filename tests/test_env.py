import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from orepack.env import ENV_ID, OrePackEnv
from orepack.reward import RewardConfig
from orepack.vector import PackEngine


def test_registered_and_check_env():
    env = gym.make(ENV_ID)
    assert env.unwrapped.bin_size == (20, 20)
    check_env(env.unwrapped, skip_render_check=True)
    check_env(OrePackEnv(mode="op2s"), skip_render_check=True)


def play(env, seed, rng_seed=0, options=None):
    rng = np.random.default_rng(rng_seed)
    obs, info = env.reset(seed=seed, options=options)
    ores = [info["ore"]]
    done = False
    total = 0.0
    while not done:
        a = rng.choice(np.flatnonzero(info["action_mask"]))
        obs, r, term, trunc, info = env.step(a)
        total += r
        done = term or trunc
        ores.append(info["ore"])
    return ores, info, total, term


def test_same_seed_same_stream_and_episode_rules():
    env = OrePackEnv()
    a, info_a, _, term = play(env, seed=5)
    b, info_b, _, _ = play(env, seed=5)
    assert a == b and info_a["pd"] == info_b["pd"]
    assert term and info_a["dangerous"] == 0
    # terminated: no ore of the pool fits anywhere any more
    pool = env.pool
    from orepack.nfm import action_mask

    assert not any(action_mask(env.bin, o.matrix).any() for o in pool)
    assert info_a["placed"] == info_a["steps"]
    assert info_a["pd"] == pytest.approx(env.bin.sum() / 400)
    c, _, _, _ = play(env, seed=6)
    assert a != c


def test_same_stream_whatever_the_player_does():
    """The human and the agent with the same seed see the same stream of ores."""
    env = OrePackEnv()
    obs, info = env.reset(seed=3)
    assert info["next_ore"] is None  # OP-1s: the next ore is not shown
    env2 = OrePackEnv(mode="op2s")
    obs2, info2 = env2.reset(seed=3)
    assert info2["ore"] == info["ore"] and info2["next_ore"] is not None
    assert "next_nfm" in obs2 and obs2["next_nfm"].shape == (4, 20, 20)
    a = int(np.flatnonzero(info["action_mask"])[0])
    _, _, _, _, info = env.step(a)
    assert info["ore"] == info2["next_ore"]  # the same stream in both modes


def test_sequence_replay_and_exhaustion():
    env = OrePackEnv()
    seq = ["L1-01", "L1-03", "L1-02"]
    obs, info = env.reset(seed=0, options={"sequence": seq})
    seen = [info["ore"]]
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(int(np.flatnonzero(info["action_mask"])[0]))
        done = term or trunc
        seen.append(info["ore"])
    assert seen[:3] == seq and term and info["placed"] == 3
    with pytest.raises(ValueError, match="not in the pool"):
        env.reset(options={"sequence": ["nope"]})


def test_forbidden_action_places_nothing_and_is_penalised():
    env = OrePackEnv(reward=RewardConfig(dangerous_penalty=2.0))
    obs, info = env.reset(seed=0)
    bad = int(np.flatnonzero(~info["action_mask"])[0])
    before = env.bin.copy()
    obs, r, term, trunc, info2 = env.step(bad)
    assert r == -2.0 and info2["dangerous"] == 1 and not info2["valid"]
    assert np.array_equal(env.bin, before) and info2["ore"] == info["ore"]
    assert info2["placed"] == 0


def test_truncation_at_step_cap():
    env = OrePackEnv(max_steps=3)
    obs, info = env.reset(seed=0)
    bad = int(np.flatnonzero(~info["action_mask"])[0])
    for _ in range(3):
        obs, r, term, trunc, info = env.step(bad)
    assert trunc and not term


def test_reward_sum_is_density_with_area_only():
    env = OrePackEnv(reward=RewardConfig.area_only())
    _, info, total, _ = play(env, seed=1)
    assert total == pytest.approx(10 * info["pd"], rel=1e-4)


def test_vector_engine_matches_single_env():
    eng = PackEngine(num_envs=3)
    eng.reset(seeds=[0, 1, 2])
    env = OrePackEnv()
    _, info = env.reset(seed=1)
    assert eng.pool[int(eng.cur[1])].id == info["ore"]
    rng = np.random.default_rng(0)
    import torch

    for _ in range(200):
        masks = eng.action_masks().numpy()
        acts = [rng.choice(np.flatnonzero(m)) if m.any() else 0 for m in masks]
        eng.step(torch.tensor(acts))
        eng.reset_done()
    assert (eng.pd() > 0).all()
    obs = eng.observe()
    assert obs["nfm"].shape == (3, 4, 20, 20) and obs["action_mask"].dtype == torch.bool


def test_other_bins_and_libraries():
    env = OrePackEnv(library="library2", instance="E1")
    assert env.bin_size == (40, 60) and env.action_space.n == 240
    env = OrePackEnv(library="library1", instance=None, bin="12x9")
    obs, info = env.reset(seed=0)
    assert obs["bin"].shape == (12, 9)
