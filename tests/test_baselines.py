"""The offline baselines: Toledo's dotted board (CP-SAT) and the Albano-Sapuppo beam search."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from orepack.env import OrePackEnv
from orepack.errors import OrepackError
from orepack.evaluate import evaluate
from orepack.ores import Library, Ore, resolve_instance
from orepack.policies.albano import AlbanoPolicy, solve_albano
from orepack.policies.exact import ToledoPolicy, plan_report, solve_toledo
from orepack.policies.plans import board_of


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread: these are many small convolutions on a shared 2-core machine, where a
    second thread only adds contention."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def lib(name: str, ores: dict[str, list[str]], bin: tuple[int, int]) -> Library:
    return Library(
        name=name, ores=tuple(Ore.from_rows(k, v) for k, v in ores.items()), bins={"default": bin}
    )


SQUARES = lib("squares", {"sq": ["11", "11"]}, (3, 3))  # at most one 2x2 in a 3x3 bin
MIXED = lib("mixed", {"sq": ["11", "11"], "dom": ["11"], "L": ["10", "11"]}, (4, 5))


def test_toledo_proves_a_bound_below_one():
    plan = solve_toledo(SQUARES, time_limit=5)
    assert plan.status == "OPTIMAL"
    assert plan.pd == pytest.approx(4 / 9)
    assert plan.bound == pytest.approx(4 / 9)
    assert plan.gap == pytest.approx(0.0)
    assert len(plan.placements) == 1


def test_toledo_fills_a_bin_that_can_be_filled_and_solution_is_feasible():
    plan = solve_toledo(MIXED, time_limit=5)
    assert plan.pd == pytest.approx(1.0)
    assert plan.bound == pytest.approx(1.0)
    board = board_of(plan, MIXED.ores)  # raises on any overlap or a cell outside the bin
    assert (board > 0).sum() == 20
    rep = plan_report(plan)
    assert rep["pd_mean"] == plan.pd and rep["episodes"] == 1 and rep["bound"] == plan.bound


def test_toledo_bound_is_an_upper_bound_for_online_methods():
    plan = solve_toledo("library1", "S-5-3", time_limit=1)
    assert plan.bound is not None and plan.bound_valid
    assert plan.pd <= plan.bound + 1e-9
    board_of(plan, resolve_instance("library1", "S-5-3")[1])
    res = evaluate("greedy-reward", "library1", "S-5-3", episodes=3, seed=0)
    assert max(res["pd"]) <= plan.bound + 1e-9


def test_toledo_warm_start_is_kept_when_time_is_too_short():
    mid = lib("mid", {"sq": ["11", "11"], "L": ["100", "111"], "T": ["111", "010"]}, (10, 10))
    hint = solve_albano(mid, beam=1, widths=(1,))
    plan = solve_toledo(mid, time_limit=0.001, hint=hint)
    assert plan.pd >= hint.pd - 1e-9


def test_toledo_coarse_grid_keeps_feasibility_and_drops_the_bound():
    big = lib("big", {"sq": ["11", "11"], "L": ["100", "111"]}, (12, 12))
    plan = solve_toledo(big, time_limit=2, term_budget=200)
    assert plan.extra["grid"] > 1
    assert plan.bound is None and not plan.bound_valid and plan.restricted_bound is not None
    board_of(plan, big.ores)
    assert 0 < plan.pd <= 1


def test_toledo_refuses_bad_input():
    with pytest.raises(OrepackError, match="time limit"):
        solve_toledo(SQUARES, time_limit=0)
    with pytest.raises(OrepackError, match="needs the library"):
        ToledoPolicy()


def test_albano_plan_replays_exactly_in_the_environment():
    plan = solve_albano("library1", "S-5-2", beam=1)
    env = OrePackEnv(library="library1", instance="S-5-2")
    obs, info = env.reset(seed=0, options={"sequence": plan.sequence})
    term = False
    for a in plan.actions:
        obs, _, term, trunc, info = env.step(a)
        assert info["valid"]
    assert term  # nothing of the pool fits any more: the plan is complete
    assert info["pd"] == pytest.approx(plan.pd)
    assert info["placed"] == len(plan.placements)


def test_albano_wider_beam_is_never_worse_and_small_cases_are_exact():
    g = solve_albano("library1", "S-5-4", beam=1)
    b = solve_albano("library1", "S-5-4", beam=2)
    assert b.pd >= g.pd
    assert set(b.extra["runs"]) == {1, 2}
    assert solve_albano(SQUARES).pd == pytest.approx(4 / 9)
    assert solve_albano(MIXED, beam=4).pd == pytest.approx(1.0)


def test_albano_node_budget_cuts_to_greedy():
    plan = solve_albano("library1", "S-5-1", beam=4, max_nodes=8, widths=(4,))
    assert plan.status == "cut"
    assert plan.pd > 0


def test_albano_refuses_bad_input():
    with pytest.raises(OrepackError, match="beam"):
        solve_albano(SQUARES, beam=0)
    with pytest.raises(OrepackError, match="needs the library"):
        AlbanoPolicy()


@pytest.mark.parametrize("cls", [AlbanoPolicy, ToledoPolicy])
def test_online_planner_policies_play_only_allowed_actions(cls):
    kw = {"time_limit": 0.5} if cls is ToledoPolicy else {"beam": 2}
    pol = cls(library=MIXED, bin=(4, 5), **kw)
    env = OrePackEnv(library=MIXED, instance=None, bin=(4, 5))
    obs, info = env.reset(seed=3)
    pol.reset(3)
    done = False
    while not done:
        d = pol.decide(obs, info)
        assert bool(obs["action_mask"][d.action])
        obs, _, term, trunc, info = env.step(d.action)
        done = term or trunc
    assert info["dangerous"] == 0
    assert info["pd"] > 0.7
    # a bin of another size is refused with a message
    bad = dict(obs, bin=np.zeros((5, 5), np.float32))
    with pytest.raises(OrepackError, match="bin"):
        pol.decide(bad, info)
