"""lookahead-contact and expectimax-contact: scores against a brute-force loop, masking,
registry, and the batched next-ore terms against the explicit edge count."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from orepack.candidates import OreBank, after_terms, expand, next_ore_terms, observed
from orepack.env import OrePackEnv
from orepack.errors import OrepackError
from orepack.nfm import landing_rows, place
from orepack.policies import POLICY_NAMES, make_policy
from orepack.policies.search import ExpectimaxContact, LookaheadContact


def contact_edges(bin_: np.ndarray, ore: np.ndarray, k: int, x: int, y: int) -> int:
    """Ore edges touching a wall or an occupied cell, counted one by one."""
    r = np.rot90(ore, k)
    L, W = bin_.shape
    n = 0
    for i, j in zip(*np.nonzero(r), strict=True):
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = i + di, j + dj
            if 0 <= a < r.shape[0] and 0 <= b < r.shape[1] and r[a, b]:
                continue
            X, Y = x + a, y + b
            if not (0 <= X < L and 0 <= Y < W) or bin_[X, Y]:
                n += 1
    return n


def best_next(bin_: np.ndarray, ore: np.ndarray) -> int:
    land = landing_rows(bin_, ore)
    from orepack.nfm import action_mask

    mask = action_mask(bin_, ore).reshape(4, -1)
    best = 0
    for k in range(4):
        for y in range(bin_.shape[1]):
            if mask[k, y]:
                best = max(best, contact_edges(bin_, ore, k, int(land[k, y]), y))
    return best


def played_state(
    instance: str, steps: int, mode: str = "op2s", seed: int = 3, library: str = "library1"
):
    env = OrePackEnv(library, instance, mode=mode)
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        allowed = np.flatnonzero(obs["action_mask"])
        obs, _, term, trunc, info = env.step(int(rng.choice(allowed)))
        assert not (term or trunc)
    return env, obs, info


def test_lookahead_contact_matches_brute_force():
    env, obs, info = played_state("S-5-3", 12)
    pol = LookaheadContact(library="library1", instance="S-5-3")
    d = pol.decide(obs, info)
    mask = obs["action_mask"].astype(bool)
    W = env.bin_size[1]
    land = landing_rows(obs["bin"].astype(np.uint8), info["ore_matrix"])
    want = np.full(4 * W, -np.inf)
    for a in np.flatnonzero(mask):
        k, y = divmod(int(a), W)
        x = int(land[k, y])
        after = place(obs["bin"].astype(np.uint8), info["ore_matrix"], k, x, y)
        want[a] = contact_edges(obs["bin"], info["ore_matrix"], k, x, y) + best_next(
            after, info["next_ore_matrix"]
        )
    got = d.scores
    assert np.isinf(got[~mask]).all()
    np.testing.assert_allclose(got[mask], want[mask], atol=1e-3)
    assert mask[d.action] and want[d.action] == want[mask].max()


def test_expectimax_contact_averages_pool_over_top12():
    env, obs, info = played_state("S-5-1", 8, mode="op1s")
    pol = ExpectimaxContact(library="library1", instance="S-5-1")
    d = pol.decide(obs, info)
    mask = obs["action_mask"].astype(bool)
    considered = np.isfinite(d.scores)
    assert considered.sum() == min(12, mask.sum()) and not (considered & ~mask).any()
    W = env.bin_size[1]
    land = landing_rows(obs["bin"].astype(np.uint8), info["ore_matrix"])
    now = {}
    for a in np.flatnonzero(mask):
        k, y = divmod(int(a), W)
        now[int(a)] = contact_edges(obs["bin"], info["ore_matrix"], k, int(land[k, y]), y)
    # the considered ones are the 12 with the most edges now
    assert min(now[a] for a in np.flatnonzero(considered)) >= max(
        [now[a] for a in np.flatnonzero(mask & ~considered)] or [0]
    )
    pool = [o.matrix for o in env.pool]
    for a in np.flatnonzero(considered)[:4]:
        k, y = divmod(int(a), W)
        after = place(obs["bin"].astype(np.uint8), info["ore_matrix"], k, int(land[k, y]), y)
        want = now[int(a)] + np.mean([best_next(after, m) for m in pool])
        assert d.scores[a] == pytest.approx(want, abs=1e-3)


def test_next_ore_terms_zero_when_nothing_fits():
    bank = OreBank([np.ones((3, 3), np.uint8)])
    full = torch.ones(2, 6, 6)
    full[1, :3, :3] = 0  # exactly one 3x3 hole
    kern, owner = bank.rotations([0])
    best, fits, fitmap = next_ore_terms(full, kern, owner, 1)
    assert not fits[0, 0] and best[0, 0] == 0 and fitmap[0].sum() == 0
    assert fits[1, 0] and best[1, 0] == 12  # walls on two sides, ores on two sides


@pytest.mark.parametrize(
    "library, instance, steps, top_k",
    [("library1", "S-20-1", 9, None), ("library1", "S-5-3", 14, 12), ("library2", "E1", 6, 12)],
)
def test_after_terms_equal_the_from_scratch_terms(library, instance, steps, top_k):
    """The incremental terms (bin correlated once + pair maps in a window per candidate) are
    the from-scratch correlation of every after-state, for the pool and for a single ore, on
    the direct-convolution path (library 1) and the FFT path (library 2's big ores)."""
    env, obs, info = played_state(instance, steps, library=library)
    bank = OreBank([o.matrix for o in env.pool])
    bins, land, ore, mask = observed(obs, info, bank)
    c = expand(bins, bank, ore, land, mask, top_k)
    assert len(c) > 1
    pool = tuple(bank.pool)
    t = after_terms(bins, c, bank, pool, map_ores=(0, len(pool) - 1))
    best, fits, fitmap = next_ore_terms(c.after, bank.pool_kernels, bank.pool_owner, len(pool))
    assert torch.equal(t.best, best) and torch.equal(t.fits, fits)
    torch.testing.assert_close(t.fitmap(), fitmap)
    for j in (0, len(pool) - 1):  # one ore alone: the same as its column of the pool's
        kern, owner = bank.rotations([j])
        kb, kf, km = next_ore_terms(c.after, kern, owner, 1)
        one = after_terms(bins, c, bank, (j,))
        assert torch.equal(one.best[:, 0], kb[:, 0]) and torch.equal(t.best[:, j], kb[:, 0])
        torch.testing.assert_close(t.fitmap(j), km)
        torch.testing.assert_close(one.fitmap(), km)
        assert torch.equal(after_terms(bins, c, bank, (j,), maps=False).fits, one.fits)


def test_expand_top_k_and_after_states():
    env, obs, info = played_state("S-10-1", 10, mode="op1s")
    bank = OreBank([o.matrix for o in env.pool])
    bins = torch.from_numpy(obs["bin"])[None]
    land = torch.from_numpy(landing_rows(obs["bin"].astype(np.uint8), info["ore_matrix"]))[None]
    mask = torch.from_numpy(obs["action_mask"].astype(bool))[None]
    ore = torch.tensor([bank.index(info["ore_matrix"])])
    c = expand(bins, bank, ore, land, mask, top_k=5)
    assert len(c) == 5 and mask[0, c.action].all()
    for i in range(len(c)):
        ref = place(
            obs["bin"].astype(np.uint8), info["ore_matrix"], int(c.k[i]), int(c.x[i]), int(c.y[i])
        )
        np.testing.assert_array_equal(c.after[i].numpy(), ref)


def test_registry_and_modes():
    assert "lookahead-contact" in POLICY_NAMES and "expectimax-contact" in POLICY_NAMES
    p = make_policy("expectimax-contact", library="library1", mode="op1s", instance="S-5-1")
    assert p.name == "expectimax-contact"
    make_policy("lookahead-contact", library="library1", mode="op2s")
    with pytest.raises(OrepackError, match="op1s"):
        make_policy("lookahead-contact", library="library1", mode="op1s")


@pytest.mark.slow
def test_search_policies_play_an_episode_without_dangerous_actions():
    from orepack.evaluate import evaluate

    for name, mode in (("lookahead-contact", "op2s"), ("expectimax-contact", "op1s")):
        r = evaluate(name, "library1", "S-5-1", mode=mode, episodes=1, seed=5)
        assert r["dangerous_rate"] == 0.0 and r["pd_mean"] > 0.8
