"""The after-state agent: input shapes, size-agnostic weights, masking, decision-time search
(against a brute-force expectimax with the same network), checkpoints, a training smoke run."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from orepack.agent.checkpoint import load_agent, save_agent
from orepack.agent.net import (
    INPUTS,
    N_FEATS,
    N_MAPS,
    AfterStateNet,
    AgentConfig,
    build_inputs,
    widen,
)
from orepack.agent.policy import AgentPolicy, search_values
from orepack.candidates import OreBank
from orepack.env import OrePackEnv
from orepack.errors import OrepackError
from orepack.nfm import action_mask, landing_rows, place
from orepack.vector import PackEngine


def engine_state(library="library1", instance="S-10-1", bin=None, steps=8, B=3):
    e = PackEngine(library, instance, bin, "op2s", num_envs=B)
    e.reset(seeds=list(range(B)))
    g = torch.Generator().manual_seed(0)
    for _ in range(steps):
        m = e.action_masks().float()
        e.step(torch.multinomial(m + 1e-9, 1, generator=g)[:, 0])
    return e, OreBank([o.matrix for o in e.pool])


def test_inputs_shapes_and_candidates_are_feasible():
    e, bank = engine_state()
    mask = e.action_masks()
    inp = build_inputs(e.bins, bank, e.cur.clamp(min=0), e.nxt, e.landing(), mask, top_k=12)
    c = inp.cand
    assert inp.maps.shape == (len(c), N_MAPS, e.L, e.W) and inp.feats.shape == (len(c), N_FEATS)
    assert (c.count <= 12).all() and int(c.count.sum()) == len(c)
    assert mask[c.env, c.action].all()
    assert torch.isfinite(inp.feats).all()
    # the after-state is the bin plus the placed cells, nothing overlaps
    np.testing.assert_array_equal((inp.maps[:, 0] - inp.maps[:, 1]).numpy(), e.bins[c.env].numpy())
    # op2s inputs carry the known next ore; hiding it zeroes those inputs
    hidden = build_inputs(
        e.bins, bank, e.cur.clamp(min=0), torch.full_like(e.nxt, -1), e.landing(), mask
    )
    assert hidden.feats[:, 7].sum() == 0 and hidden.maps[:, 3].sum() == 0
    assert inp.feats[:, 7].min() == 1


def test_v2_inputs_add_the_pools_coverage_and_dead_cells():
    """v2 = v1's maps and features + the covered and dead maps and three dead-cell features,
    which agree with a brute-force count of the dead cells (no fitting position of any pool
    rotation covers them) before and after each placement."""
    from orepack.nfm import overlap_counts_np

    e, bank = engine_state(steps=14)
    args = (e.bins, bank, e.cur.clamp(min=0), e.nxt, e.landing(), e.action_masks(), 12)
    v1, v2 = build_inputs(*args), build_inputs(*args, inputs="v2")
    assert v2.maps.shape[1:2] == (INPUTS["v2"][0],) and v2.feats.shape[1] == INPUTS["v2"][1]
    torch.testing.assert_close(v2.maps[:, :N_MAPS], v1.maps)
    torch.testing.assert_close(v2.feats[:, :N_FEATS], v1.feats)
    mats = [bank._mats[j] for j in bank.pool]

    def dead(b):
        cov = np.zeros_like(b, dtype=bool)
        for m in mats:
            c = overlap_counts_np(b, m)
            for k in range(4):
                r = np.rot90(m, k)
                for x, y in zip(*np.nonzero(c[k] == 0), strict=True):
                    cov[x : x + r.shape[0], y : y + r.shape[1]] |= r.astype(bool)
        return (b == 0) & ~cov

    c = v2.cand
    for i in range(0, len(c), 5):
        after = c.after[i].numpy().astype(np.uint8)
        d = dead(after)
        np.testing.assert_array_equal(v2.maps[i, 5].numpy().astype(bool), d)
        before = dead(e.bins[c.env[i]].numpy().astype(np.uint8)).sum()
        assert float(v2.feats[i, N_FEATS]) * 8 == pytest.approx(d.sum() - before)
        L, W = after.shape
        assert float(v2.feats[i, N_FEATS + 2]) == pytest.approx(d.sum() / (L * W) * 4)


def test_v3_counts_the_cells_killed_in_the_pools_mean_ore_area():
    """v3 = v2 with the two cells-killed features in ores' worth of cells (the pool's mean ore
    area) instead of eighths; a v2 network widened to v3 keeps every weight."""
    e, bank = engine_state(steps=14)
    args = (e.bins, bank, e.cur.clamp(min=0), e.nxt, e.landing(), e.action_masks(), 12)
    v2, v3 = build_inputs(*args, inputs="v2"), build_inputs(*args, inputs="v3")
    area = float(np.mean([bank._mats[j].sum() for j in bank.pool]))
    torch.testing.assert_close(v3.maps, v2.maps)
    torch.testing.assert_close(v3.feats[:, :N_FEATS], v2.feats[:, :N_FEATS])
    torch.testing.assert_close(v3.feats[:, N_FEATS + 2], v2.feats[:, N_FEATS + 2])
    torch.testing.assert_close(
        v3.feats[:, N_FEATS : N_FEATS + 2] * area, v2.feats[:, N_FEATS : N_FEATS + 2] * 8
    )
    assert (v2.feats[:, N_FEATS] != 0).any()  # the check above compares something
    torch.manual_seed(1)
    net = AfterStateNet(AgentConfig(channels=4, hidden=16, inputs="v2"))
    w3 = widen(net, "v3")
    assert w3.cfg.inputs == "v3"
    for k, v in net.state_dict().items():
        torch.testing.assert_close(w3.state_dict()[k], v)


def test_a_widened_network_scores_as_the_narrow_one():
    torch.manual_seed(3)
    net = AfterStateNet(AgentConfig(channels=4, hidden=16, top_k=6)).eval()
    wide = widen(net).eval()
    assert wide.cfg.inputs == "v2" and net.cfg.inputs == "v1"
    e, bank = engine_state(steps=5)
    args = (e.bins, bank, e.cur.clamp(min=0), e.nxt, e.landing(), e.action_masks(), 6)
    i1, i2 = build_inputs(*args), build_inputs(*args, inputs="v2")
    with torch.no_grad():
        a, b = net(i1.maps, i1.feats, i1.cand.env, e.B), wide(i2.maps, i2.feats, i2.cand.env, e.B)
    torch.testing.assert_close(a, b)
    # a checkpoint written before the input sets existed reads as v1
    assert AgentConfig.from_json({"channels": 4, "hidden": 16, "top_k": 6}).inputs == "v1"
    with pytest.raises(ValueError, match="inputs"):
        AgentConfig(inputs="v9")


@pytest.mark.parametrize(
    "library,instance,bin",
    [("library1", "S-10-1", None), ("library1", "S-10-1", "30x50"), ("library2", "E2", None)],
)
def test_one_set_of_weights_plays_any_bin_size(library, instance, bin):
    torch.manual_seed(0)
    net = AfterStateNet(AgentConfig(channels=4, hidden=16, top_k=6)).eval()
    e, bank = engine_state(library, instance, bin, steps=3, B=2)
    inp = build_inputs(e.bins, bank, e.cur.clamp(min=0), e.nxt, e.landing(), e.action_masks(), 6)
    logits, value = net(inp.maps, inp.feats, inp.cand.env, e.B)
    assert logits.shape == value.shape == (len(inp.cand),) and torch.isfinite(logits).all()


def _policy(mode="op1s", search=0, instance="S-5-3", **kw):
    torch.manual_seed(1)
    net = AfterStateNet(AgentConfig(channels=4, hidden=16, top_k=8)).eval()
    from orepack.candidates import pool_bank

    return AgentPolicy(net, pool_bank("library1", instance), mode=mode, search=search, **kw)


@pytest.mark.parametrize(
    "mode,search,kind",
    [("op1s", 0, "rollout"), ("op2s", 0, "rollout"), ("op1s", 3, "value"), ("op2s", 2, "value")]
    + [("op1s", 3, "rollout"), ("op2s", 2, "rollout")],
)
def test_never_picks_an_infeasible_action(mode, search, kind):
    pol = _policy(mode, search, search_kind=kind, rollouts=2, horizon=6)
    env = OrePackEnv("library1", "S-5-3", mode=mode)
    obs, info = env.reset(seed=11)
    for _ in range(12):
        d = pol.decide(obs, info)
        mask = obs["action_mask"].astype(bool)
        assert mask[d.action]
        assert d.probabilities[~mask].sum() == 0 and d.probabilities.sum() == pytest.approx(1.0)
        assert d.placement is not None and d.placement.column == d.action % env.bin_size[1]
        obs, _, term, trunc, info = env.step(d.action)
        assert info["valid"]
        if term or trunc:
            break


def test_value_search_matches_brute_force_expectimax_and_never_lowers_q():
    pol = _policy("op1s", search=4, instance="S-5-1", search_kind="value")
    env = OrePackEnv("library1", "S-5-1", mode="op1s")
    obs, info = env.reset(seed=4)
    for _ in range(6):
        obs, *_, info = env.step(pol.decide(obs, info).action)
    d = pol.decide(obs, info)
    q = d.extra["search_q"]
    assert len(q) == 4 and d.action == max(q, key=q.get)
    greedy = _policy("op1s", search=0, instance="S-5-1").decide(obs, info)
    assert greedy.action in q and q[d.action] >= q[greedy.action]
    # brute force: for one candidate, every pool ore, its top-4 placements by edges, value head
    net, bank = pol.net, pol.bank
    L, W = env.bin_size
    a = greedy.action
    k, y = divmod(a, W)
    land = landing_rows(obs["bin"].astype(np.uint8), info["ore_matrix"])
    after = place(obs["bin"].astype(np.uint8), info["ore_matrix"], k, int(land[k, y]), y)
    area = info["ore_matrix"].sum() / (L * W)
    # the value of the candidate's own after-state (used when an ore fits nowhere)
    ore_i = torch.tensor([bank.index(info["ore_matrix"])])
    inp0 = build_inputs(
        torch.from_numpy(obs["bin"])[None],
        bank,
        ore_i,
        torch.tensor([-1]),
        torch.from_numpy(land)[None],
        torch.from_numpy(obs["action_mask"].astype(bool))[None],
        net.cfg.top_k,
    )
    with torch.no_grad():
        _, v0 = net(inp0.maps, inp0.feats, inp0.cand.env, 1)
    v_after = float(v0[int((inp0.cand.action == a).nonzero()[0, 0])]) / 10
    leaves = []
    for j in bank.pool:
        m = bank._mats[j]
        mk = action_mask(after, m)
        if not mk.any():
            leaves.append(v_after)
            continue
        inp = build_inputs(
            torch.from_numpy(after.astype(np.float32))[None],
            bank,
            torch.tensor([j]),
            torch.tensor([-1]),
            torch.from_numpy(landing_rows(after, m))[None],
            torch.from_numpy(mk)[None],
            4,
        )
        with torch.no_grad():
            _, v = net(inp.maps, inp.feats, inp.cand.env, 1)
        leaves.append(float((inp.area + v / 10).max()))
    assert q[a] == pytest.approx(area + np.mean(leaves), abs=1e-5)
    # the batched function agrees on the same input
    with torch.no_grad():
        got = search_values(
            net,
            bank,
            torch.from_numpy(after.astype(np.float32))[None],
            torch.tensor([area], dtype=torch.float32),
            torch.tensor([v_after]),
            -1,
        )
    assert float(got[0]) == pytest.approx(q[a], abs=1e-5)


def test_checkpoint_round_trip_and_refusals(tmp_path):
    torch.manual_seed(2)
    net = AfterStateNet(AgentConfig(channels=4, hidden=16, top_k=8))
    jpath, wpath = save_agent(
        tmp_path / "a", net, {"env": {"library": "library1", "bin": [20, 20]}}
    )
    back, meta = load_agent(jpath)
    assert meta["algo"] == "agent" and meta["network"]["top_k"] == 8
    for k, v in net.state_dict().items():
        assert torch.equal(v, back.state_dict()[k])
    doc = json.loads(jpath.read_text())
    doc["network"]["hidden"] = 32
    jpath.write_text(json.dumps(doc))
    with pytest.raises(OrepackError, match="do not match"):
        load_agent(jpath)
    jpath.write_text("{not json")
    with pytest.raises(OrepackError, match="not valid JSON"):
        load_agent(jpath)
    wpath.unlink()
    with pytest.raises(OrepackError, match="not found"):
        load_agent(jpath)


@pytest.mark.slow
def test_training_smoke_run_writes_a_playable_checkpoint(tmp_path):
    from orepack.agent.policy import make_agent
    from orepack.agent.train import AgentTrainConfig, train_agent
    from orepack.evaluate import evaluate

    cfg = AgentTrainConfig(
        instances=("S-5-1",),
        envs_per_instance=2,
        rounds=2,
        steps_per_round=4,
        epochs=1,
        net=AgentConfig(channels=4, hidden=16, top_k=8),
    )
    r = train_agent(cfg, out=tmp_path / "agent", log=lambda s: None)
    assert r["paths"][0].exists() and len(r["log"]) == 2
    pol = make_agent("library1", "S-5-1", mode="op2s", checkpoint=r["paths"][0])
    res = evaluate(pol, "library1", "S-5-1", mode="op2s", episodes=1)
    assert res["dangerous_rate"] == 0.0


def test_search_horizon_auto_follows_the_bin_size():
    from orepack.agent.policy import AUTO_CELLS, AUTO_HORIZON
    from orepack.errors import OrepackError

    pol = _policy("op1s", search=2)
    assert pol.horizon_for(20, 20) is None and pol.horizon_for(60, 60) is None
    assert 64 * 64 <= AUTO_CELLS < 80 * 60  # to the end up to 4 096 cells (compiled playouts)
    assert pol.horizon_for(80, 60) == AUTO_HORIZON == pol.horizon_for(128, 128)
    assert _policy("op1s", search=2, horizon=3).horizon_for(20, 20) == 3
    assert _policy("op1s", search=2, horizon=None).horizon_for(60, 60) is None
    for bad in (0, "x", True):
        with pytest.raises(OrepackError):
            _policy("op1s", search=2, horizon=bad)
