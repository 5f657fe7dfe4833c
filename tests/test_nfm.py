import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from orepack.nfm import (
    KernelBank,
    action_mask,
    analyse,
    landing_rows,
    no_fit_matrices,
    no_fit_matrix,
    overlap_counts,
    place,
)
from orepack.ores import trim, unique_rotations


def brute_nfm(M, r):
    L, W = M.shape
    h, w = r.shape
    pad = np.ones((L + h, W + w), np.uint8)
    pad[:L, :W] = M
    out = np.zeros((L, W))
    for x in range(L):
        for y in range(W):
            out[x, y] = (pad[x : x + h, y : y + w] * r).sum() / r.sum()
    return out


bins = st.integers(2, 9).flatmap(
    lambda L: st.integers(2, 9).flatmap(
        lambda W: arrays(np.uint8, (L, W), elements=st.sampled_from([0, 0, 0, 1]))
    )
)
ores = (
    arrays(
        np.uint8,
        st.tuples(st.integers(1, 4), st.integers(1, 4)),
        elements=st.sampled_from([0, 1, 1]),
    )
    .filter(lambda m: m.sum() > 0)
    .map(trim)
)


@settings(max_examples=150, deadline=None)
@given(bins, ores)
def test_nfm_zero_exactly_where_the_ore_fits(M, m):
    nfm = no_fit_matrices(M, m)
    L, W = M.shape
    for k in range(4):
        r = np.rot90(m, k)
        assert np.allclose(nfm[k], brute_nfm(M, r))
        h, w = r.shape
        for x in range(L):
            for y in range(W):
                fits = x + h <= L and y + w <= W and not (M[x : x + h, y : y + w] & r).any()
                assert (nfm[k, x, y] == 0) == fits
    assert nfm.min() >= 0 and nfm.max() <= 1
    assert np.allclose(no_fit_matrix(M, np.rot90(m, 1)), nfm[1])


@settings(max_examples=150, deadline=None)
@given(bins, ores)
def test_mask_never_allows_an_overlap(M, m):
    mask = action_mask(M, m)
    land = landing_rows(M, m)
    L, W = M.shape
    uniq = unique_rotations(m)
    for a in range(4 * W):
        k, y = divmod(a, W)
        if mask[a]:
            x = land[k, y]
            assert x >= 0 and uniq[k]
            after = place(M, m, k, x, y)  # raises on overlap or outside
            assert after.sum() == M.sum() + m.sum()
            # the landing row is the deepest feasible one
            r = np.rot90(m, k)
            for x2 in range(x + 1, L):
                assert brute_nfm(M, r)[x2, y] > 0
        else:
            assert not uniq[k] or land[k, y] == -1


def test_landing_rows_on_a_known_bin():
    M = np.zeros((4, 3), np.uint8)
    M[3, 0] = 1
    m = np.ones((1, 2), np.uint8)
    land = landing_rows(M, m)
    assert land[0].tolist() == [2, 3, -1]  # rotation 0 (1x2): column 2 sticks out
    assert land[1].tolist() == [1, 2, 2]  # rotation 1 (2x1)
    mask = action_mask(M, m)
    assert mask.tolist() == [True, True, False, True, True, True] + [False] * 6


def test_batched_path_matches_numpy():
    rng = np.random.default_rng(0)
    ms = [
        trim((rng.random((4, 3)) < 0.7).astype(np.uint8) | np.eye(4, 3, dtype=np.uint8))
        for _ in range(5)
    ]
    bank = KernelBank.build(ms)
    B = 6
    bins = (rng.random((B, 10, 12)) < 0.25).astype(np.float32)
    which = rng.integers(0, 5, B)
    counts = overlap_counts(torch.from_numpy(bins), bank.kernels[torch.from_numpy(which)])
    for b in range(B):
        ref = no_fit_matrices(bins[b], ms[which[b]]) * ms[which[b]].sum()
        assert np.allclose(counts[b].numpy(), ref)
    shared = overlap_counts(
        torch.from_numpy(bins), bank.kernels.reshape(-1, bank.size, bank.size), shared=True
    )
    assert shared.shape == (B, 20, 10, 12)
    a = analyse(bins[0], ms[2])
    assert np.allclose(a.nfm, no_fit_matrices(bins[0], ms[2]))
    assert np.array_equal(a.mask, action_mask(bins[0], ms[2]))


def test_place_refuses_overlaps():
    import pytest

    M = np.zeros((3, 3), np.uint8)
    M[1, 1] = 1
    with pytest.raises(ValueError, match="overlaps"):
        place(M, np.ones((2, 2), np.uint8), 0, 0, 0)
    with pytest.raises(ValueError, match="leaves"):
        place(M, np.ones((2, 2), np.uint8), 0, 2, 2)
