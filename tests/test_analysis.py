"""Move-by-move analysis of a game by the agent's rollout search (``orepack.analysis``)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from orepack.agent.policy import make_agent
from orepack.analysis import (
    GRADES,
    AnalysisConfig,
    GameAnalysis,
    analyse_game,
    game_accuracy,
    grade_of,
    move_accuracy,
    rollout_values,
)
from orepack.env import OrePackEnv
from orepack.errors import OrepackError
from orepack.playouts import Rollouts, sample_streams
from orepack.policies import make_policy
from orepack.types import placement_of

FAST = AnalysisConfig(candidates=3, rollouts=4, horizon=6)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One torch thread here (the machine's cores are shared: two threads contend)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def play(policy, instance, mode, seed, plant=None, bin=None, moves=None) -> list[int]:
    """The actions of ``policy`` over one episode (or its first ``moves``);
    ``plant(i, obs, info)`` may return an action to play instead at move ``i``."""
    env = OrePackEnv("library1", instance, bin, mode)
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    acts: list[int] = []
    while info["ore"] is not None and (moves is None or len(acts) < moves):
        a = plant(len(acts), obs, info) if plant else None
        a = int(policy.decide(obs, info).action) if a is None else a
        acts.append(a)
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    return acts


def test_grades_and_accuracy():
    assert [grade_of(v) for v in (0, 0.2499, 0.25, 0.6, 0.75, 1.49, 1.5, 40)] == [
        "best",
        "best",
        "good",
        "inaccuracy",
        "mistake",
        "mistake",
        "blunder",
        "blunder",
    ]
    assert [g for g, _ in GRADES] == ["best", "good", "inaccuracy", "mistake", "blunder"]
    assert move_accuracy(0) == pytest.approx(100, abs=1e-3)
    acc = [move_accuracy(v) for v in (0, 0.1, 0.25, 0.5, 1, 2, 10)]
    assert all(a > b for a, b in zip(acc, acc[1:-1], strict=False)) and acc[-1] == 0
    assert move_accuracy(1.0) == pytest.approx(103.1668 * np.exp(-0.04354 * 20) - 3.1669)
    assert game_accuracy([0, 1.0]) == pytest.approx((move_accuracy(0) + move_accuracy(1)) / 2)
    assert game_accuracy([]) is None


@pytest.mark.parametrize("mode", ["op1s", "op2s"])
def test_every_placement_is_analysed_on_common_futures(mode):
    seed = 4
    acts = play(make_policy("random", mode=mode), "S-10-1", mode, seed)
    res = analyse_game("library1", "S-10-1", None, mode, seed, acts, FAST)
    moves = res["moves"]
    assert [m["move"] for m in moves] == list(range(len(acts)))  # one entry per placement
    W = 20
    for m, a in zip(moves, acts, strict=True):
        h, b = m["human"], m["best"]
        assert h["rotation"] * W + h["column"] == a
        assert 0 <= h["q"] <= b["q"] <= 1
        assert m["loss"] == pytest.approx(100 * (b["q"] - h["q"]), abs=1e-3) and m["loss"] >= 0
        assert m["grade"] == grade_of(m["loss"])
        qs = [c["q"] for c in m["candidates"]]
        assert b["q"] == max(qs) and len(qs) <= FAST.candidates + 1
        if h["q"] == max(qs):
            assert m["loss"] == 0 and (b["rotation"], b["column"]) == (h["rotation"], h["column"])
    assert res["accuracy"] == pytest.approx(game_accuracy([m["loss"] for m in moves]), abs=0.01)
    assert sum(res["grades"].values()) == len(moves)
    losses = [m["loss"] for m in moves]
    assert [x["loss"] for x in res["largest"]] == sorted(losses, reverse=True)[
        : len(res["largest"])
    ]
    # the player's placement was played out on the same futures as the candidates: the same
    # q from one placement alone on the futures the move's seed gives
    agent = make_agent("library1", "S-10-1", (20, 20), mode)
    env = OrePackEnv("library1", "S-10-1", None, mode)
    obs, info = env.reset(seed=seed)
    for i in range(3):
        p = placement_of(obs, info, acts[i])
        after = torch.from_numpy(np.asarray(obs["bin"], np.float32))[None].clone()
        for x, y in p.cells:
            after[0, x, y] = 1
        first = agent.bank.index(info["next_ore_matrix"]) if mode == "op2s" else -1
        st = sample_streams(
            np.random.default_rng([seed, i, 0xA7A]),
            len(agent.bank.pool),
            FAST.rollouts,
            agent.stream_length(20, 20),
            first,
        )
        if mode == "op2s":
            assert bool((st[:, 0] == first).all())
        q = rollout_values(Rollouts(agent.bank), after, st, 6).double().mean().item()
        assert q == pytest.approx(moves[i]["human"]["q"], abs=1e-6)
        obs, _, _, _, info = env.step(acts[i])
    # deterministic: the same game gives the same analysis
    ga = GameAnalysis("library1", "S-10-1", None, mode, seed, acts, FAST)
    # and one move a batch gives what 8 moves a batch gave (analyse_game's default)
    assert [ga.step()[0] for _ in range(3)] == moves[:3]
    assert ga.step(100) == moves[3:]


def test_a_record_that_does_not_match_is_refused():
    acts = play(make_policy("greedy-contact"), "S-5-1", "op1s", 2)
    ga = GameAnalysis("library1", "S-5-1", None, "op1s", 3, acts, FAST)  # another seed
    with pytest.raises(OrepackError, match="not allowed"):
        for _ in acts:
            ga.step(2)
    with pytest.raises(OrepackError, match="candidates"):
        AnalysisConfig(candidates=0).check()


def _worst_placement(agent, rollouts, obs, info) -> tuple[int, float]:
    """The allowed placement of lowest q on independent futures, and its gap to the best."""
    L, W = np.asarray(obs["bin"]).shape
    allowed = np.flatnonzero(info["action_mask"])
    after = np.repeat(np.asarray(obs["bin"], np.float32)[None], len(allowed), 0)
    for n, a in enumerate(allowed):
        for x, y in placement_of(obs, info, int(a)).cells:
            after[n, x, y] = 1
    rng = np.random.default_rng(12345)  # not the analysis' futures
    st = sample_streams(rng, len(agent.bank.pool), 32, agent.stream_length(L, W))
    q = rollout_values(rollouts, torch.from_numpy(after), st, None).double().mean(dim=1)
    return int(allowed[int(q.argmin())]), float(q.max() - q.min())


def test_a_planted_bad_move_is_a_mistake_or_blunder():
    # a 10x10 bin, where one placement is a larger share of the bin
    inst, mode, seed, size = "S-10-1", "op1s", 7, (10, 10)
    agent = make_agent("library1", inst, size, mode)
    roll = Rollouts(agent.bank)
    # the worst placement (by rollouts on other futures) of the move among 2..4 where it is
    # worst, the agent's own moves before it
    gaps = {}

    def probe(i, obs, info):
        if 2 <= i <= 4:
            gaps[i] = _worst_placement(agent, roll, obs, info)
        return None

    acts = play(make_agent("library1", inst, size, mode), inst, mode, seed, probe, size, 5)
    j = max(gaps, key=lambda i: gaps[i][1])
    acts = acts[:j] + [gaps[j][0]]
    ga = GameAnalysis("library1", inst, size, mode, seed, acts)
    moves = ga.step(len(acts))
    bad = moves[j]
    assert bad["grade"] in ("mistake", "blunder"), (bad["loss"], bad["se"], gaps[j])
    assert bad["loss"] == max(m["loss"] for m in moves)
    assert ga.result()["largest"][0]["move"] == j


@pytest.mark.slow
def test_the_agents_own_moves_grade_mostly_best_and_a_20x20_game_takes_under_30_s():
    inst, mode, seed = "S-20-1", "op1s", 3
    acts = play(make_agent("library1", inst, None, mode), inst, mode, seed)
    t = time.perf_counter()
    res = analyse_game("library1", inst, None, mode, seed, acts)  # the lab's settings
    took = time.perf_counter() - t
    n = len(res["moves"])
    assert n == len(acts) > 30
    assert res["grades"]["best"] > n / 2, res["grades"]
    # the rest is mostly the search's noise (about 0.4 PD points a move at 16 futures)
    assert res["grades"]["blunder"] == 0 and res["grades"]["mistake"] <= n // 10, res["grades"]
    assert res["accuracy"] > 80
    print(f"20x20 {inst} game, {n} moves: analysed in {took:.1f} s, grades {res['grades']}")
    assert took < 30, took
