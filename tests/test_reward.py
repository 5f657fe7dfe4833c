"""One unit test per term of Eq. 7 on tiny bins (readings documented in orepack/reward.py)."""

import numpy as np
import pytest
import torch

from orepack.nfm import KernelBank
from orepack.reward import RewardConfig, combine, placement_terms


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
