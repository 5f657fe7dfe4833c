"""The observation contract (orepack/types.py): one observation from matrices and from the
engine, the info promised by the env, and decoded placements."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from orepack.env import OrePackEnv
from orepack.policies import make_policy
from orepack.types import (
    decode_action,
    engine_info,
    engine_observation,
    make_observation,
    make_placement,
    placement_of,
)
from orepack.vector import PackEngine


@pytest.mark.parametrize("mode", ["op1s", "op2s"])
@pytest.mark.parametrize("instance", ["S-10-1", "S-20-1"])
def test_make_observation_equals_the_env_and_info_tells_the_landing(mode, instance):
    env = OrePackEnv("library1", instance, mode=mode)
    obs, info = env.reset(seed=5)
    pol = make_policy("bottom-left", mode=mode)
    assert "landing" not in info and "valid" not in info
    done = False
    while not done:
        mine = make_observation(env.bin, info["ore_matrix"], info["next_ore_matrix"], mode)
        assert set(mine) == set(obs)
        for k in obs:
            assert mine[k].dtype == obs[k].dtype and mine[k].shape == obs[k].shape
            np.testing.assert_array_equal(mine[k], obs[k], err_msg=k)
        d = pol.decide(obs, info)
        before = env.bin.copy()
        obs, _, term, trunc, info = env.step(d.action)
        new = {tuple(c) for c in np.argwhere((env.bin > 0) & (before == 0)).tolist()}
        assert info["valid"] and d.placement is not None and d.placement.allowed
        assert info["placement"] == d.placement
        assert set(d.placement.cells) == new
        assert info["landing"] == (d.placement.row, d.placement.column)
        assert min(x for x, _ in new) == d.placement.row
        done = term or trunc


def test_forbidden_step_has_no_landing():
    env = OrePackEnv("library1", "S-5-1")
    obs, info = env.reset(seed=0)
    a = int(np.flatnonzero(~info["action_mask"])[0])
    _, r, *_, info = env.step(a)
    assert info["valid"] is False and info["landing"] is None and info["placement"] is None
    assert info["dangerous"] == 1 and r < 0


def test_engine_observation_of_a_batched_engine_equals_the_env():
    eng = PackEngine("library1", "S-10-1", mode="op2s", num_envs=3)
    eng.reset([11, 12, 13])
    for _ in range(4):
        eng.step(torch.as_tensor([int(np.flatnonzero(m)[0]) for m in eng.action_masks()]))
    obs_t = eng.observe()
    for i in range(3):
        o, info = engine_observation(eng, i, obs_t), engine_info(eng, i)
        mine = make_observation(
            eng.bins[i].numpy(), info["ore_matrix"], info["next_ore_matrix"], "op2s"
        )
        for k in o:
            np.testing.assert_array_equal(mine[k], o[k], err_msg=k)
        assert info["pd"] == pytest.approx(float(eng.bins[i].mean()))
        assert info["placed"] == 4


def test_placement_rotations_and_the_duplicate_rule():
    bar = np.ones((1, 3), np.uint8)  # rotation 2 equals 0, rotation 3 equals 1
    M = np.zeros((5, 4), np.uint8)
    obs = make_observation(M, bar, None, "op1s")
    info = {"ore_matrix": bar}
    W = 4
    p = placement_of(obs, info, 2 * W + 1)  # rotation 2 of a bar: a duplicate of rotation 0
    assert (p.rotation, p.column, p.canonical, p.allowed) == (2, 1, 0, False)
    assert p.row == 4 and p.cells == ((4, 1), (4, 2), (4, 3))
    q = placement_of(obs, info, 1 * W + 0)  # vertical bar, deepest row 2
    assert (q.rotation, q.canonical, q.row, q.allowed) == (1, 1, 2, True)
    assert q.cells == ((2, 0), (3, 0), (4, 0))
    assert q.to_json()["cells"] == [[2, 0], [3, 0], [4, 0]]
    assert placement_of(obs, info, 4 * W) is None
    assert decode_action(2 * W + 3, W) == (2, 3)
    with pytest.raises(ValueError, match="out of range"):
        make_placement(bar, -1, np.zeros((4, W), int))
    square = np.ones((2, 2), np.uint8)
    nfm_obs = make_observation(M, square, None, "op2s")
    assert nfm_obs["next_nfm"].min() == 1.0  # no next ore known
    assert nfm_obs["action_mask"].reshape(4, W)[1:].sum() == 0  # only rotation 0 of a square


def test_no_fit_cell_has_no_landing():
    M = np.ones((3, 3), np.uint8)
    M[2, 0] = 0
    bar = np.ones((1, 2), np.uint8)
    obs = make_observation(M, bar, None, "op1s")
    assert not obs["action_mask"].any()
    p = placement_of(obs, {"ore_matrix": bar}, 0)
    assert p.row == -1 and not p.feasible and p.cells == () and not p.allowed
