"""The paper's protocol for Toledo and Albano: the episode's sequence, in arrival order, with a
rolling horizon (orepack/policies/sequence.py)."""

import numpy as np
import pytest

from orepack.env import OrePackEnv
from orepack.errors import OrepackError
from orepack.evaluate import evaluate
from orepack.ores import load_library
from orepack.policies import make_policy
from orepack.policies.albano import AlbanoSequencePolicy
from orepack.policies.exact import solve_window
from orepack.policies.heuristics import BottomLeft
from orepack.policies.sequence import StreamOracle


def test_oracle_follows_the_stream_through_misfits():
    env = OrePackEnv(library="library1", instance="S-5-2", mode="op2s")
    oracle = StreamOracle([o.id for o in env.pool])
    bl = BottomLeft()
    misfits = checked = 0
    for seed in (10000,):
        obs, info = env.reset(seed=seed)
        oracle.reset(seed)
        done = False
        while not done:
            # raises if the current or the next ore differ from the episode's (op2s info)
            win = oracle.window(info, 3)
            before = info["misfits"]
            obs, _, term, trunc, info = env.step(bl.decide(obs, info).action)
            done = term or trunc
            if not done and info["misfits"] == before:
                assert info["ore"] == oracle.ids[win[1]]
                checked += 1
        misfits += info["misfits"]
    assert misfits > 0 and checked > 20  # misfits happened: the position counts them


def test_oracle_refuses_another_seed_and_knows_fixed_sequences():
    env = OrePackEnv(library="library1", instance="S-10-1")
    oracle = StreamOracle([o.id for o in env.pool])
    _, info = env.reset(seed=1)
    oracle.reset(1)
    assert oracle.ids[oracle.window(info, 2)[0]] == info["ore"]
    with pytest.raises(OrepackError, match="lost the ore stream"):
        for other in range(2, 12):  # two seeds can agree on the first ore by chance
            oracle.reset(other)
            oracle.window(info, 2)
    seq = [env.pool[i % len(env.pool)].id for i in range(6)]
    _, info = env.reset(seed=1, options={"sequence": seq})
    oracle.set_sequence(seq)
    assert [oracle.ids[j] for j in oracle.window(info, 10)] == seq
    oracle.reset(None)
    with pytest.raises(OrepackError, match="episode seed"):
        oracle.window(info, 2)


def test_make_policy_knows_the_sequence_policies():
    for name in ("albano-seq", "toledo-seq"):
        assert make_policy(name, library="library1", instance="S-5-1").name == name
    with pytest.raises(OrepackError, match="needs the library"):
        make_policy("albano-seq")


def test_albano_seq_plans_the_window_in_order():
    pol = AlbanoSequencePolicy("library1", "S-5-1", horizon=3, beam=2, branch=4)
    env = OrePackEnv(library="library1", instance="S-5-1")
    obs, info = env.reset(seed=7)
    pol.reset(7)
    win = pol.oracle.window(info, 3)
    plan, waste = pol.plan(obs["bin"], win)
    assert [p[0] for p in plan] == win  # an empty bin: every ore of the window fits
    assert waste >= 0
    board = np.zeros(env.bin_size, np.int32)
    for t, k, x, y in plan:  # the plan is feasible
        r = np.rot90(env.pool[t].matrix, k)
        h, w = r.shape
        assert ((board[x : x + h, y : y + w] > 0) & (r > 0)).sum() == 0
        board[x : x + h, y : y + w] += r
    d = pol.decide(obs, info)
    assert obs["action_mask"][d.action]
    # no feasible action: action 0, and the plan of the last decision is kept
    last = pol.last_plan
    none = dict(obs, action_mask=np.zeros_like(obs["action_mask"]))
    assert pol.decide(none, info).action == 0 and pol.last_plan is last


def test_sequence_policy_plays_a_fixed_sequence():
    env = OrePackEnv(library="library1", instance="S-5-1")
    pol = AlbanoSequencePolicy("library1", "S-5-1", horizon=2, beam=1, branch=2)
    seq = [o.id for o in env.pool][:2] * 3
    obs, info = env.reset(seed=5, options={"sequence": seq})
    pol.reset(5)
    pol.set_sequence(seq)  # a replayed sequence is told to the policy
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(pol.decide(obs, info).action)
        done = term or trunc
    assert info["placed"] == 6 and info["dangerous"] == 0


@pytest.mark.slow
def test_albano_seq_through_evaluate_beats_bottom_left():
    res = evaluate("albano-seq", "library1", "S-5-3", episodes=2, seed=10000)
    assert res["dangerous_rate"] == 0.0 and len(res["pd"]) == 2
    bl = evaluate("bottom-left", "library1", "S-5-3", episodes=2, seed=10000)
    assert res["pd_mean"] > bl["pd_mean"]  # knowing the sequence beats the plain rule


def test_toledo_window_is_lexicographic_area_then_low():
    lib = load_library("library1")
    pool = [o for o in lib.ores if o.matrix.shape == (1, 1) or o.area <= 4][:2]
    if len(pool) < 1:
        pytest.skip("no small ore in library 1")
    o = pool[0]
    L, W = 6, 6
    board = np.zeros((L, W), np.uint8)
    h, w = o.matrix.shape
    force = [(0, L - h, 0), (0, 0, 0)]  # on the floor, or at the top
    chosen, status = solve_window([o], board, [0, 0, 0], force, time_limit=1.0)
    assert status in ("OPTIMAL", "FEASIBLE")
    assert (0, 0, L - h, 0) in chosen  # the lower of the two forced positions
    assert len(chosen) == 3  # every ore of the window placed (room for all)


@pytest.mark.slow
def test_toledo_seq_plays_an_episode():
    res = evaluate("toledo-seq", "library1", "S-5-1", episodes=1, seed=10000)
    assert res["dangerous_rate"] == 0.0 and res["pd_mean"] > 0.5
