"""Coverage and dead cells (orepack/candidates.py) against a brute-force loop, the incremental
form against the from-scratch one, the pruned penalty against the full one, and the dead-cell
heuristics (dead-contact, expectimax-dead) against the policies they extend."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from numpy.lib.stride_tricks import sliding_window_view

from orepack.candidates import (
    after_coverage,
    coverage,
    dead_penalised,
    expand,
    observed,
    pool_bank,
)
from orepack.env import OrePackEnv
from orepack.policies import POLICY_NAMES, make_policy
from orepack.policies.search import DeadContact, ExpectimaxDead


def brute(after: np.ndarray, mats: list[np.ndarray]):
    """Covered, dead and landing-covered cells by a loop over every rotation and corner."""
    L, W = after.shape
    cov = np.zeros((L, W), bool)
    lan = np.zeros((L, W), bool)
    for m in mats:
        seen: list[np.ndarray] = []
        for k in range(4):
            r = np.rot90(m, k)
            if any(r.shape == q.shape and (r == q).all() for q in seen):
                continue
            seen.append(r)
            h, w = r.shape
            if h > L or w > W:
                continue
            win = sliding_window_view(after, (h, w))
            fit = ~((win & r) > 0).any(axis=(2, 3))
            for x, y in zip(*np.nonzero(fit), strict=True):
                cov[x : x + h, y : y + w] |= r > 0
            for y in range(fit.shape[1]):
                xs = np.nonzero(fit[:, y])[0]
                if len(xs):  # the deepest fitting row: where the env would land it now
                    lan[xs[-1] : xs[-1] + h, y : y + w] |= r > 0
    return cov, (after == 0) & ~cov, lan


def state(lib: str, inst: str, seed: int, steps: int):
    env = OrePackEnv(lib, inst, mode="op1s")
    gc = make_policy("greedy-contact", library=lib, instance=inst)
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        obs, _, done, _, info = env.step(gc.decide(obs, info).action)
        assert not done
    return obs, info


@pytest.mark.parametrize(
    "lib,inst,steps",
    [("library1", "S-10-2", 0), ("library1", "S-10-2", 14), ("library2", "E2", 5)],
)
def test_coverage_equals_a_brute_force_loop(lib, inst, steps):
    torch.set_num_threads(1)
    obs, info = state(lib, inst, 3, steps)
    bank = pool_bank(lib, inst)
    pool = tuple(bank.pool)
    bins, landing, ore, m = observed(obs, info, bank)
    c = expand(bins, bank, ore, landing, m, None)
    full = coverage(c.after, bank, pool, landing=True)
    inc = after_coverage(bins, c, bank, pool, landing=True)
    # the incremental form (bin's counts minus the placement's window) is the same map
    assert torch.equal(full.covered, inc.covered)
    assert torch.equal(full.dead, inc.dead) and torch.equal(full.landing, inc.landing)
    mats = [bank._mats[j] for j in pool]
    picks = sorted(set(np.linspace(0, len(c) - 1, 3 if lib == "library2" else 6).astype(int)))
    for i in picks:
        cov, dead, lan = brute(c.after[i].numpy().astype(np.uint8), mats)
        np.testing.assert_array_equal(full.covered[i].numpy(), cov)
        np.testing.assert_array_equal(full.dead[i].numpy(), dead)
        np.testing.assert_array_equal(full.landing[i].numpy(), lan)
    # a placement never revives a dead cell: the after-states' dead cells hold the bin's
    d0 = coverage(bins, bank, pool).dead[0]
    assert bool((inc.dead | ~d0[None]).all())
    assert torch.allclose(inc.dead_share, inc.dead_count / bins[0].numel())
    if steps == 0:
        # an empty bin: only landing rows would leave most of it "dead", any position none
        assert int(full.dead_count.max()) < int((~full.landing[0] & (c.after[0] == 0)).sum())


def test_dead_cells_of_a_hand_made_bin():
    """A one-cell pocket no pool ore can enter is dead; an open region is not."""
    bank = pool_bank("library1", "S-5-3")  # every ore at least 3x4
    b = torch.ones(1, 6, 8)
    b[0, 1:5, 1:6] = 0  # a 4x5 room: every S-5-3 ore fits in it
    b[0, 2, 7] = 0  # a walled pocket of one cell
    cov = coverage(b, bank, tuple(bank.pool))
    assert cov.dead[0, 2, 7] and not cov.covered[0, 2, 7]
    assert bool(cov.covered[0, 1:5, 1:6].all())  # the 4x5 ore fills the room exactly
    assert int(cov.dead_count[0]) == 1 and float(cov.dead_share[0]) == pytest.approx(1 / 48)


@pytest.mark.parametrize("lib,inst,steps", [("library1", "S-5-3", 10), ("library2", "E2", 4)])
@pytest.mark.parametrize("weight", [0.5, 3.0])
def test_the_pruned_penalty_picks_what_the_full_one_picks(lib, inst, steps, weight):
    torch.set_num_threads(1)
    obs, info = state(lib, inst, 5, steps)
    bank = pool_bank(lib, inst)
    pool = tuple(bank.pool)
    bins, landing, ore, m = observed(obs, info, bank)
    c = expand(bins, bank, ore, landing, m, None)
    W = bins.shape[-1]
    s = c.edges.double() + 1e-6 * c.bl.double() / float(4 * W * bins.shape[1] + 1)
    got, dead = dead_penalised(bins, c, bank, pool, s, weight, batch=4)
    ref = s - weight * coverage(c.after, bank, pool).dead_count.double()
    assert int(got.argmax()) == int(ref.argmax())
    scored = torch.isfinite(got)
    assert torch.equal(got[scored], ref[scored]) and bool(torch.isnan(dead[~scored]).all())
    if lib == "library2":
        assert int(scored.sum()) < len(c)  # the bound left some candidates unscored


def play(pol, lib, inst, seed, steps):
    env = OrePackEnv(lib, inst, mode="op1s")
    obs, info = env.reset(seed=seed)
    acts = []
    for _ in range(steps):
        d = pol.decide(obs, info)
        acts.append(d.action)
        obs, _, done, _, info = env.step(d.action)
        if done:
            break
    return acts


def test_weight_zero_is_the_policy_it_extends():
    for seed in (0, 1):
        g = make_policy("greedy-contact", library="library1", instance="S-10-2")
        d = DeadContact(library="library1", instance="S-10-2", weight=0.0)
        assert play(d, "library1", "S-10-2", seed, 40) == play(g, "library1", "S-10-2", seed, 40)
        e = make_policy("expectimax-contact", library="library1", instance="S-10-2")
        ed = ExpectimaxDead(library="library1", instance="S-10-2", weight=0.0)
        assert play(ed, "library1", "S-10-2", seed, 40) == play(e, "library1", "S-10-2", seed, 40)


def test_dead_cell_policies_are_registered_and_avoid_dead_cells():
    assert "dead-contact" in POLICY_NAMES and "expectimax-dead" in POLICY_NAMES
    obs, info = state("library1", "S-5-3", 2, 8)
    bank = pool_bank("library1", "S-5-3")
    bins, landing, ore, m = observed(obs, info, bank)
    c = expand(bins, bank, ore, landing, m, None)
    dead = coverage(c.after, bank, tuple(bank.pool)).dead_count
    for name, mode in (("dead-contact", "op1s"), ("expectimax-dead", "op2s")):
        pol = make_policy(name, library="library1", mode=mode, instance="S-5-3")
        d = pol.decide(obs, info)
        assert np.asarray(obs["action_mask"])[d.action]
        assert d.placement is not None and np.isfinite(d.scores[d.action])
    # dead-contact's choice: the most edges less its weight per dead cell, over all of them
    pol = make_policy("dead-contact", library="library1", instance="S-5-3")
    a = pol.decide(obs, info).action
    j = int((c.action == a).nonzero()[0, 0])
    best = (c.edges - pol.weight * dead).max()
    assert float(c.edges[j] - pol.weight * dead[j]) == float(best)


def test_label_signal_measures_on_synthetic_labels():
    """benchmarks/label_signal.py's measures: labels of pure signal have reliability 1; a scorer
    equal to the true values correlates 1 with a half and gains the true difference over a
    scorer that picks the worst candidate; a noise-only half gives reliability near 0."""
    import argparse
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "label_signal.py"
    spec = importlib.util.spec_from_file_location("label_signal", path)
    ls = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ls)
    rng = np.random.default_rng(0)
    a = argparse.Namespace(
        futures=8, versus="worst", top=2, scorers=["worst", "true"], bootstrap=50
    )

    def states(noise: float, signal: float = 1.0):
        out = []
        for e in range(20):
            mu = rng.normal(size=5) * signal
            q = mu[:, None] + noise * rng.normal(size=(5, 8))
            out.append({"episode": str(e), "q": q, "scores": {"true": mu, "worst": -mu}})
        return out

    res = ls.analyse(states(0.0), a)["point"]
    assert res["rel_all"] == pytest.approx(1.0) and res["all:true"] == pytest.approx(1.0)
    assert res["all:worst"] == pytest.approx(-1.0)
    assert res["gain:true"] > 0 and res["changed:true"] == 1.0
    assert res["gain:search-A"] == pytest.approx(res["gain:true"])
    noisy = ls.analyse(states(1.0, signal=0.0), a)
    assert abs(noisy["point"]["rel_all"]) < 0.2
    lo, hi = noisy["ci"]["gain:search-A"]
    assert lo < 0 < hi  # picking on one half of noise gains nothing on the other


def test_the_cli_and_the_lab_offer_the_dead_cell_policies(tmp_path, capsys):
    import json

    from app.catalog import Catalog
    from app.store import UserLibrary
    from orepack.cli import main

    args = ["evaluate", "--library", "library1", "--instance", "S-5-3", "--episodes", "1"]
    assert main([*args, "--policy", "dead-contact", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["policy"] == "dead-contact" and 0 < out["pd_mean"] <= 1
    cat = Catalog(UserLibrary(tmp_path / "user.json"), tmp_path / "checkpoints")
    cat.probe_policies()
    for name in ("dead-contact", "expectimax-dead"):
        info = cat.policies[name]
        assert info.available and info.modes == ["op1s", "op2s"] and info.kind == "heuristic"
        assert cat.resolve_policy(name) == name
