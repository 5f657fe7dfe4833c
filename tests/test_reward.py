"""One unit test per term of Eq. 7 on tiny bins (readings documented in orepack/reward.py)."""

import numpy as np
import pytest
import torch

from orepack.nfm import KernelBank
from orepack.reward import PAPER_TERMS, TERMS, RewardConfig, combine, placement_terms


def terms_at(M, ore, k, x, y):
    bank = KernelBank.build([np.array(ore, np.uint8)])
    t = placement_terms(
        torch.tensor(np.array(M, np.float32))[None],
        bank,
        torch.tensor([0]),
        torch.tensor([[k]]),
        torch.tensor([[x]]),
        torch.tensor([[y]]),
    )
    return {n: float(v[0, 0]) for n, v in t.items()}


def test_contact_counts_walls_and_ores():
    M = np.zeros((3, 3))
    t = terms_at(M, [[1]], 0, 2, 0)  # bottom-left corner: 2 of 4 edges on walls
    assert t["contact"] == pytest.approx(0.5)
    M[2, 1] = 1
    t = terms_at(M, [[1]], 0, 1, 1)  # on top of an ore, walls away
    assert t["contact"] == pytest.approx(0.25)
    t = terms_at(np.zeros((3, 3)), [[1, 1]], 0, 2, 0)  # 1x2 in the corner: 3 of 6 edges
    assert t["contact"] == pytest.approx(3 / 6)


def test_gap_counts_enclosed_cells():
    M = np.zeros((3, 3))
    M[2, 0] = M[2, 2] = 1  # (2,1) is free with 3 closed sides
    t = terms_at(M, [[1]], 0, 1, 1)  # closes the fourth
    assert t["gap"] == pytest.approx(1.0)
    t = terms_at(M, [[1]], 0, 0, 0)  # far away: no hole
    assert t["gap"] == 0.0
    t = terms_at(M, [[1, 1, 1]], 0, 1, 0)  # a 1x3 bar closes the same hole; area 3
    assert t["gap"] == pytest.approx(1 / 3)


def test_height_is_depth_of_the_box():
    M = np.zeros((4, 3))
    assert terms_at(M, [[1, 1]], 0, 3, 0)["height"] == pytest.approx(1.0)
    assert terms_at(M, [[1, 1]], 0, 0, 0)["height"] == pytest.approx(0.25)
    assert terms_at(M, [[1, 1]], 1, 2, 0)["height"] == pytest.approx(1.0)  # 2x1 at rows 2-3


def test_orientation_prefers_the_flat_side_down():
    L_ = [[1, 0], [1, 0], [1, 1]]  # flat side at the bottom
    M = np.zeros((5, 5))
    assert terms_at(M, L_, 0, 2, 0)["orient"] == pytest.approx(1.0)
    assert terms_at(M, L_, 2, 2, 0)["orient"] == pytest.approx(0.5)  # upside down: 1 of 2


def test_combine_weights_and_area_only():
    t = {
        "contact": torch.tensor([[0.5]]),
        "gap": torch.tensor([[1.0]]),
        "height": torch.tensor([[1.0]]),
        "orient": torch.tensor([[1.0]]),
    }
    cfg = RewardConfig(w_fit=1, w_contact=2, w_gap=1, w_height=0.5, w_orient=0.1, scale=1)
    r = combine(t, cfg, torch.tensor([[4.0]]), 16)
    assert float(r) == pytest.approx(0.25 * (1 + 1 - 1 + 0.5 + 0.1))
    r = combine(t, RewardConfig.area_only(), torch.tensor([[4.0]]), 16)
    assert float(r) == pytest.approx(10 * 0.25)
    assert RewardConfig.from_json(cfg.to_json()) == cfg


# ---------------------------------------------------------------- Eq. 7 as written ("paper")


def test_paper_proximity_counts_the_ring_and_walls():
    # a 1x1 ore: l + w + 1 - sum m_outer + sum m_i = 1 + 1 + 1 - outer + 1 = 4 - outer
    M = np.zeros((4, 4))
    assert terms_at(M, [[1]], 0, 1, 1)["paper_prox"] == pytest.approx(4.0)  # nothing around
    # bottom-left corner: the 3x3 window has 5 wall cells (left column, bottom row)
    assert terms_at(M, [[1]], 0, 3, 0)["paper_prox"] == pytest.approx(4.0 - 5.0)
    M[2, 2] = M[3, 3] = 1  # a diagonal neighbour and an ore outside the window
    assert terms_at(M, [[1]], 0, 1, 1)["paper_prox"] == pytest.approx(4.0 - 1.0)
    # a 1x2 bar on the bottom row against the left wall: window 3x4, walls 3 + 4 - 1 = 6
    t = terms_at(np.zeros((3, 3)), [[1, 1]], 0, 2, 0)
    assert t["paper_prox"] == pytest.approx(1 + 2 + 1 - 6 + 2)


def test_paper_fit_counts_taken_cells_of_the_box():
    L_ = [[1, 0], [1, 1]]  # area 3, its box has one free cell (upper right)
    M = np.zeros((3, 3))
    assert terms_at(M, L_, 0, 1, 0)["paper_fit"] == pytest.approx(0 - 3)
    M[1, 1] = 1  # that cell is taken: the L wraps around it
    assert terms_at(M, L_, 0, 1, 0)["paper_fit"] == pytest.approx(1 - 3)


def test_paper_height_is_free_rows_under_the_box():
    M = np.zeros((5, 3))
    assert terms_at(M, [[1, 1]], 0, 4, 0)["paper_height"] == 0.0
    assert terms_at(M, [[1, 1]], 0, 1, 0)["paper_height"] == 3.0
    assert terms_at(M, [[1, 1]], 1, 1, 0)["paper_height"] == 2.0  # 2x1 standing at rows 1-2


def test_paper_gap_and_orientation_are_binary():
    M = np.zeros((3, 3))
    M[2, 0] = M[2, 2] = 1
    assert terms_at(M, [[1]], 0, 1, 1)["paper_gap"] == 1.0  # closes the hole at (2, 1)
    assert terms_at(M, [[1, 1, 1]], 0, 1, 0)["paper_gap"] == 1.0
    assert terms_at(M, [[1]], 0, 0, 0)["paper_gap"] == 0.0
    L_ = [[1, 0], [1, 0], [1, 1]]  # flattest with the foot down (rotation 0)
    M = np.zeros((5, 5))
    assert terms_at(M, L_, 0, 2, 0)["paper_ori"] == 0.0
    assert terms_at(M, L_, 2, 2, 0)["paper_ori"] == 1.0  # upside down
    assert terms_at(M, [[1]], 0, 0, 0)["paper_ori"] == 0.0  # every rotation alike


def test_paper_scheme_combines_as_written():
    t = {"paper_gap": 1.0, "paper_prox": 3.0, "paper_ori": 1.0, "paper_height": 2.0}
    t = {k: torch.tensor([[v]]) for k, v in {**t, "paper_fit": -2.0}.items()}
    cfg = RewardConfig(
        scheme="paper",
        w_fit=0.0,
        paper_gap=1.0,
        paper_prox=2.0,
        paper_ori=3.0,
        paper_height=0.5,
        paper_fit=4.0,
        scale=1.0,
    )
    r = float(combine(t, cfg, torch.tensor([[4.0]]), 16))
    assert r == pytest.approx((-1 * 1 - 2 * 3 - 3 * 1 - 0.5 * 2 + 4 * -2) / 16)
    cfg2 = RewardConfig(**{**cfg.to_json(), "w_fit": 1.0})
    assert float(combine(t, cfg2, torch.tensor([[4.0]]), 16)) == pytest.approx(r + 4 / 16)
    assert RewardConfig.from_json(cfg.to_json()) == cfg


def test_named_configurations():
    assert RewardConfig.named("ours") == RewardConfig()
    assert RewardConfig.named("area") == RewardConfig.area_only()
    assert RewardConfig.named("paper").scheme == "paper"
    with pytest.raises(ValueError, match="unknown reward configuration"):
        RewardConfig.named("nope")
    with pytest.raises(ValueError, match="reward scheme"):
        RewardConfig(scheme="nope")


def test_paper_reward_ranks_like_its_terms_in_the_env():
    """The env's reward under the paper scheme equals the terms' combination of the action."""
    from orepack.env import OrePackEnv

    cfg = RewardConfig.named("paper")
    env = OrePackEnv(library="library1", instance="S-5-1", reward=cfg)
    obs, info = env.reset(seed=3)
    for _ in range(5):
        a = int(np.flatnonzero(obs["action_mask"])[-1])
        bank = KernelBank.build([info["ore_matrix"]])
        W = env.bin_size[1]
        from orepack.nfm import landing_np

        x = int(landing_np(obs["nfm"])[a // W, a % W])
        t = placement_terms(
            torch.tensor(obs["bin"])[None],
            bank,
            torch.tensor([0]),
            torch.tensor([[a // W]]),
            torch.tensor([[x]]),
            torch.tensor([[a % W]]),
        )
        want = float(combine(t, cfg, bank.areas[:1][:, None], obs["bin"].size))
        obs, r, term, trunc, info = env.step(a)
        assert r == pytest.approx(want, abs=1e-5)
        if term or trunc:
            break


def test_paper_false_gives_the_ours_terms_alone_and_the_same_values():
    rng = np.random.default_rng(0)
    M = (rng.random((6, 5)) < 0.3).astype(np.float32)
    bank = KernelBank.build([np.array([[1, 1], [1, 0]], np.uint8)])
    args = (
        torch.tensor(M)[None],
        bank,
        torch.tensor([0]),
        torch.tensor([[0, 1, 2]]),
        torch.tensor([[4, 3, 2]]),
        torch.tensor([[0, 2, 3]]),
    )
    full, ours = placement_terms(*args), placement_terms(*args, paper=False)
    assert set(ours) == set(TERMS) and set(full) == set(TERMS) | set(PAPER_TERMS)
    for n in TERMS:
        assert torch.equal(ours[n], full[n])
    area = bank.areas[0].reshape(1, 1)
    assert torch.equal(
        combine(ours, RewardConfig(), area, 30), combine(full, RewardConfig(), area, 30)
    )
