"""Rollout search of the agent: the batched playouts (greedy-contact, lookahead-contact and
dead-contact bases, ores set aside, end of episode) against a one-by-one loop over the same ore streams,
and the search's Q values against those loops on the same sampled futures."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from orepack.agent.net import AfterStateNet, AgentConfig
from orepack.agent.policy import AgentPolicy
from orepack.candidates import pool_bank
from orepack.env import OrePackEnv
from orepack.errors import OrepackError
from orepack.nfm import action_mask, landing_rows, no_fit_matrices, place
from orepack.playouts import Rollouts, sample_streams
from orepack.policies.heuristics import GreedyContact
from orepack.policies.search import DeadContact, LookaheadContact


def loop_playout(after, stream, mats, base, horizon=None):
    """The episode rules one ore at a time: an ore that fits nowhere is set aside, the
    episode ends when no pool ore fits (or the stream runs out, or after ``horizon``)."""
    b = after.astype(np.uint8).copy()
    L, W = b.shape
    pos = placed = 0
    while pos < len(stream) and (horizon is None or placed < horizon):
        m = mats[stream[pos]]
        mk = action_mask(b, m)
        if not mk.any():
            if not any(action_mask(b, o).any() for o in mats):
                break  # nothing of the pool fits: the episode is over
            pos += 1  # set aside
            continue
        obs = {"bin": b, "nfm": no_fit_matrices(b, m), "action_mask": mk}
        info = {"ore_matrix": m}
        if pos + 1 < len(stream):
            info["next_ore_matrix"] = mats[stream[pos + 1]]
        a = base.decide(obs, info).action
        k, y = divmod(a, W)
        b = place(b, m, k, int(landing_rows(b, m)[k, y]), y)
        pos += 1
        placed += 1
    return b.sum() / (L * W)


def start_state(instance, seed, steps):
    env = OrePackEnv("library1", instance, mode="op2s")
    obs, info = env.reset(seed=seed)
    gc = GreedyContact()
    for _ in range(steps):
        obs, *_, info = env.step(gc.decide(obs, info).action)
    return env, obs, info


@pytest.mark.parametrize("engine", ["numba", "torch"])
@pytest.mark.parametrize(
    "instance,base,horizon",
    [("S-5-1", "greedy-contact", None), ("S-5-3", "lookahead-contact", 8)]
    + [("S-10-1", "greedy-contact", 5), ("S-10-2", "lookahead-contact", 10)]
    + [("S-10-2", "dead-contact", None)],  # (the torch engine for both: no compiled coverage)
)
def test_batched_playouts_match_a_one_by_one_loop(instance, base, horizon, engine):
    _, obs, _ = start_state(instance, seed=3, steps=12)
    bank = pool_bank("library1", instance)
    mats = [bank._mats[j] for j in bank.pool]
    W = obs["bin"].shape[1]
    refs = {"greedy-contact": GreedyContact, "lookahead-contact": LookaheadContact}
    refs["dead-contact"] = DeadContact
    ref = GreedyContact() if base == "greedy-contact" else refs[base]("library1", instance)
    # all placements: lookahead-contact's own rule
    roll = Rollouts(bank, base, top_k=4 * W, engine=engine)
    streams = sample_streams(np.random.default_rng(5), len(mats), 3, 16)
    after = torch.from_numpy(obs["bin"]).float()[None].expand(3, -1, -1)
    got = roll.run(after, streams, horizon)
    want = [loop_playout(obs["bin"], streams[i].tolist(), mats, ref, horizon) for i in range(3)]
    np.testing.assert_allclose(got.numpy(), want, atol=1e-6)
    # a bin where nothing fits ends at once; an ore that fits nowhere is set aside
    full = torch.ones(1, *obs["bin"].shape)
    assert float(roll.run(full, streams[:1])[0]) == 1.0


def _random_bins(rng, n, L, W, fill):
    """Bins with random rectangles of occupied cells (holes, overhangs: where landing rows
    are not a skyline)."""
    b = np.zeros((n, L, W), np.float32)
    for i in range(n):
        for _ in range(int(fill * L * W / 6)):
            x, y = rng.integers(L), rng.integers(W)
            b[i, x : x + rng.integers(1, 4), y : y + rng.integers(1, 4)] = 1
    return torch.from_numpy(b)


@pytest.mark.parametrize(
    "library,instance,bin_,horizon",
    [
        ("library1", "S-10-2", (20, 20), None),
        ("library1", "S-5-3", (30, 36), 9),
        ("library2", None, (60, 60), None),  # big ores (16-20 cells a side)
        ("esicup_jakobs2", None, (12, 66), 12),  # a bin wider than one 64-bit word
    ],
)
@pytest.mark.parametrize("base", ["greedy-contact", "lookahead-contact"])
def test_compiled_playouts_play_the_torch_engines_moves(library, instance, bin_, horizon, base):
    """The compiled engine's final PDs equal the batched torch engine's, playout by playout,
    from empty, half-full and holed bins (one stream of ores fixes every move, so equal PDs
    on many streams and bins means equal moves)."""
    rng = np.random.default_rng(11)
    bank = pool_bank(library, instance)
    L, W = bin_
    n = 6
    after = torch.cat(
        [torch.zeros(2, L, W), _random_bins(rng, 2, L, W, 0.3), _random_bins(rng, 2, L, W, 0.6)]
    )
    streams = sample_streams(rng, len(bank.pool), n, 2 * L * W // 4 + 16)
    fast = Rollouts(bank, base, engine="numba").run(after, streams, horizon)
    ref = Rollouts(bank, base, engine="torch").run(after, streams, horizon)
    assert torch.equal(fast, ref)
    assert bool((fast > after.mean(dim=(1, 2))).any())  # something was placed


def test_rollout_search_q_is_the_mean_playout_on_shared_futures():
    torch.manual_seed(1)
    net = AfterStateNet(AgentConfig(channels=4, hidden=16, top_k=8)).eval()
    inst = "S-5-1"
    bank = pool_bank("library1", inst)
    pol = AgentPolicy(
        net, bank, mode="op2s", search=2, rollouts=2, search_kind="rollout", horizon=10
    )
    env, obs, info = start_state(inst, seed=7, steps=30)
    pol.reset(7)
    d = pol.decide(obs, info)
    q = d.extra["search_q"]
    assert len(q) == 2 and d.action == max(q, key=q.get)
    L, W = obs["bin"].shape
    mats = [bank._mats[j] for j in bank.pool]
    nxt = bank.index(info["next_ore_matrix"])
    streams = sample_streams(
        np.random.default_rng([7, 0x5EA]), len(mats), 2, pol.stream_length(L, W), nxt
    )
    assert (streams[:, 0] == nxt).all()  # OP-2s: every future starts with the known ore
    m = info["ore_matrix"]
    for a, v in q.items():
        k, y = divmod(a, W)
        after = place(obs["bin"].astype(np.uint8), m, k, int(landing_rows(obs["bin"], m)[k, y]), y)
        want = np.mean(
            [loop_playout(after, s.tolist(), mats, GreedyContact(), 10) for s in streams]
        )
        assert v == pytest.approx(want, abs=1e-6)


def test_unknown_engine_is_refused():
    with pytest.raises(ValueError, match="engine"):
        Rollouts(pool_bank("library1", "S-5-1"), engine="cuda")


def test_bad_search_options_are_refused():
    net = AfterStateNet(AgentConfig(channels=4, hidden=16, top_k=8)).eval()
    bank = pool_bank("library1", "S-5-1")
    for kw in ({"search_kind": "mcts"}, {"rollouts": 0}, {"horizon": 0}, {"base": "albano"}):
        with pytest.raises(OrepackError):
            AgentPolicy(net, bank, search=2, **kw)


def test_correlate_by_ore_matches_a_direct_convolution_for_large_ores():
    import torch.nn.functional as F

    from orepack.playouts import correlate_by_ore

    g = torch.Generator().manual_seed(0)
    for s in (3, 9):  # direct path, FFT path
        kernels = (torch.rand(3, 4, s, s, generator=g) < 0.6).float()
        planes = (torch.rand(5, 2, 12 + s - 1, 10 + s - 1, generator=g) < 0.4).float()
        ore = torch.tensor([2, 0, 2, 1, 0])
        got = correlate_by_ore(planes, ore, kernels)
        for c in range(5):
            want = F.conv2d(planes[c][:, None], kernels[ore[c]][:, None])
            np.testing.assert_allclose(got[c].numpy(), want.numpy(), atol=1e-3)
