"""``orepack reproduce``: statistics, batched rollouts equal to ``evaluate``, and a whole run of
the tiny profile (every table and figure written; a second run reuses the cache)."""

from __future__ import annotations

import argparse
import json
import math
import re

import pytest
import torch

from orepack import experiments as ex
from orepack.cli import main
from orepack.evaluate import evaluate
from orepack.policies import make_policy
from orepack.rollout import play, policy_actor


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread: these are many small convolutions on a shared 2-core machine, where a
    second thread only adds contention."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_t_quantiles_and_confidence_interval():
    assert ex.t_quantile(1) == pytest.approx(12.706, abs=1e-3)
    assert ex.t_quantile(10) == pytest.approx(2.228, abs=2e-3)
    assert ex.t_quantile(30) == pytest.approx(2.042, abs=1e-3)
    assert ex.t_quantile(99) == pytest.approx(1.984, abs=1e-3)
    assert ex.ci95([1.0, 2.0, 3.0]) == pytest.approx(4.303 / math.sqrt(3), abs=1e-3)
    assert ex.ci95([0.5]) == 0.0


@pytest.mark.parametrize(
    "name,mode",
    [
        ("bottom-left", "op1s"),
        ("random", "op1s"),
        ("lookahead", "op2s"),
        ("expectimax-contact", "op1s"),
        ("agent", "op2s"),
    ],
)
def test_batched_rollout_plays_the_same_episodes_as_evaluate(name, mode):
    ref = evaluate(name, "generalization", "E-1", mode=mode, episodes=2, seed=7)
    pols = [
        make_policy(name, library="generalization", mode=mode, instance="E-1") for _ in range(2)
    ]
    for i, p in enumerate(pols):
        p.reset(7 + i)
    run = play(policy_actor(pols), "generalization", "E-1", mode, 2, 7)
    assert run["pd"] == ref["pd"]
    assert ex.summarize(run)["dangerous_rate"] == ref["dangerous_rate"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    logs: list[str] = []
    # one thread here too (a module fixture is set up before the autouse one): two threads
    # on loaded cores made this run ten times slower
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        res = ex.reproduce(
            "tiny", out, log=logs.append, progress=lambda i, n, s: TICKS.append((i, n, s))
        )
    finally:
        torch.set_num_threads(n)
    return out, res, logs


# the tiny run's progress calls (cells done, cells in all, predicted seconds left)
TICKS: list[tuple[int, int, float | None]] = []


def test_progress_counts_every_cell_once(tiny_run):
    prof = ex.PROFILES["tiny"]
    n = (
        sum(len(i) for i in prof.tables.values()) * len(prof.methods)
        + len(prof.ablations) * len(prof.tables["table1"])
        + len(prof.methods)
    )
    assert [t[:2] for t in TICKS] == [(i, n) for i in range(n + 1)]
    # a fresh folder: no estimate until a cell is computed and a learner trained (the 4th
    # cell trains the first), then one after every cell, down to nothing left
    known = [t[2] is not None for t in TICKS]
    assert not known[0] and known == sorted(known) and known.index(True) <= 4
    assert TICKS[-1][2] == 0.0


def test_eta_comes_from_measured_cell_costs():
    from orepack.experiments.costs import CellCosts, PlannedCell

    plan = [
        PlannedCell("a", "heuristic", 100.0),
        PlannedCell("a", "heuristic", 300.0),
        PlannedCell("b", "heuristic", 200.0),
        PlannedCell("b", "heuristic", 200.0, cached=True),
        PlannedCell("c", "learned", 50.0, trains="c-net", train_steps=1000),
        PlannedCell("c", "learned", 50.0, trains="c-net", train_steps=1000),
    ]
    costs = CellCosts(plan)
    assert costs.seconds_left(0) is None  # nothing measured yet
    costs.cell("a", 100.0, 2.0)  # 0.02 s per unit
    assert costs.rate("a") == costs.rate("b") == pytest.approx(0.02)  # b: its kind's rate
    assert costs.seconds_left(1) is None  # the learner's steps are not measured yet
    costs.training(500, 5.0)  # 0.01 s per step
    # a: 300 units, b: 200 (the cached one free), c: 100 at every method's mean, trained once
    assert costs.seconds_left(1) == pytest.approx(6.0 + 4.0 + 2.0 + 10.0)
    costs.cell("b", 200.0, 8.0)  # b measured: 0.04 s per unit
    assert costs.seconds_left(2) == pytest.approx(8.0 + 100 * 10.0 / 300 + 10.0)
    costs.training(1000, 10.0, name="c-net")  # trained in this run: spent
    # c: no learned method measured, so the pooled rate of the others (10 s / 300 units)
    assert costs.seconds_left(4) == pytest.approx(100 * 10.0 / 300)
    costs.cell("t", 1.0, 30.0, kind="planner")  # a planner's unit is a solve: not pooled in
    assert costs.seconds_left(4) == pytest.approx(100 * 10.0 / 300)
    assert costs.seconds_left(len(plan)) == 0.0


def test_the_plan_knows_the_cached_cells_and_what_they_cost(tiny_run):
    out, _, _ = tiny_run
    h = ex.Harness(ex.PROFILES["tiny"], out, log=lambda m: None)
    plan = h.plan()
    assert len(plan) == h.planned_cells()
    cells = [c for c in plan if c.kind != "timing"]
    assert all(c.cached and not c.trains for c in cells)  # the run left them all in the cache
    docs = [json.loads(p.read_text()) for p in (out / "cache").rglob("*.json")]
    assert docs and all(d["seconds"] >= 0 for d in docs)
    toledo = [d for d in docs if d["key"]["what"] == "toledo"]
    assert h.costs.rate("toledo") == pytest.approx(
        sum(d["seconds"] for d in toledo) / len(toledo), rel=1e-6
    )
    # only the decision times are still to measure, at their own measured rate
    timing = [c for c in plan if c.kind == "timing"]
    left = h.costs.seconds_left(0)
    assert left == pytest.approx(sum(h.costs.rate(c.method) * c.units for c in timing))


def test_tiny_run_writes_every_output_with_the_contract_keys(tiny_run):
    out, res, logs = tiny_run
    data = json.loads((out / "results.json").read_text())
    for t in ex.PROFILES["tiny"].tables:
        assert (out / f"{t}.md").exists()
        for iid, row in data[t].items():
            assert set(row) >= {"toledo", "albano", "mwrl", "greedy-reward"}
            assert set(row) >= {"lookahead-contact", "agent-op1s"}  # ours, every table
            assert all(0.0 <= v <= 1.0 for v in row.values())
            assert data[t + "_n"][iid]["mwrl"] == 2 and data[t + "_n"][iid]["toledo"] == 1
            assert set(data[t + "_std"][iid]) == set(row)
            cells = data[t + "_cells"][iid]
            assert cells["toledo"]["bound"] >= cells["toledo"]["mean"]
            # the same seeds for every online method of a row: same number of episodes
            assert {c["n"] for k, c in cells.items() if k not in ("toledo", "albano")} == {2}
            assert cells["albano-seq"]["dangerous"] == 0
    assert set(data["ablation"]) == {"full", "no-both"}
    assert set(data["dangerous"]) >= {"ddqn", "mwrl", "bottom-left"}
    assert data["dangerous"]["bottom-left"] == 0.0 and data["dangerous"]["mwrl"] == 0.0
    assert set(data["decision_ms"]) >= {"toledo", "albano", "mwrl", "bottom-left"}
    assert data["paper"]["decision_ms"] == {"mwrl": 530.0, "toledo-seq": 16270.0}
    assert data["paper"]["tables"]["table1"]["S-5-1"]["MWRL"] == 0.7493
    t1 = (out / "table1.md").read_text()
    assert "The paper's values beside ours" in t1 and "| S-5-1 | 0.712 |" in t1
    assert "Albano (sequence)" in t1  # the paper's protocol, beside the offline planners
    assert "no such table" in (out / "table4.md").read_text()
    # the agent's column says which checkpoint played and where it is zero-shot
    assert "agent (OP-1s; ours, learned): embedded model agent-library1" in t1
    assert "zero-shot here" in (out / "table3.md").read_text()
    assert "zero-shot" not in t1
    assert set(data["paired"]["agent-op1s - greedy-reward"]) == set(
        i for t in ex.PROFILES["tiny"].tables.values() for i in t
    )
    assert data["decision_ms"]["agent-op1s"] > 0 and data["decision_ms"]["lookahead-contact"] > 0
    for fig in (
        "fig6_learning_curves",
        "fig7_ablation",
        "fig8_overall_pd",
        "fig9_dangerous",
        "fig10_decision_time",
        "fig11_boards",
    ):
        assert (out / f"{fig}.png").stat().st_size > 1000
    assert "Smoke-test profile" in (out / "table1.md").read_text()
    run = json.loads((out / "run.json").read_text())
    assert run["profile"] == "tiny" and run["wall_time_s"] > 0
    assert any(t["name"] == "mwrl-library1-op1s" for t in data["training"])
    assert any(line.startswith("training ") for line in logs)


def test_second_run_reuses_models_and_cells_through_the_cli(tiny_run, monkeypatch, capsys):
    out, res, _ = tiny_run
    monkeypatch.setenv("OREPACK_REPRO_PROFILE", "tiny")
    assert ex.cli_reproduce(argparse.Namespace(quick=True, out=str(out))) == 0
    printed = capsys.readouterr()
    assert "tiny profile" in printed.out
    again = json.loads((out / "results.json").read_text())
    assert again["table1"] == res["table1"] and again["ablation"] == res["ablation"]
    assert "training " not in printed.err
    # every line's ETA is a measured one (the cache's recorded costs), from the first line on
    heads = re.findall(r"^\[(\d+)/(\d+)(, ETA [^\]]+)?\]", printed.err, re.M)
    assert heads and all(eta and eta != ", ETA ?" for d, n, eta in heads if int(d) < int(n))


def test_cached_only_computes_nothing_and_lists_the_missing_cells(tiny_run, tmp_path):
    from dataclasses import replace

    from orepack.experiments.tables import write_tables

    out, _, _ = tiny_run
    tiny = ex.PROFILES["tiny"]
    prof = replace(tiny, tables={**tiny.tables, "table1": ["S-5-1", "S-5-2"]})
    before = sorted((out / "cache").rglob("*.json"))
    res = ex.Harness(prof, out, log=lambda m: None, cached_only=True).run()
    assert sorted((out / "cache").rglob("*.json")) == before  # nothing computed
    assert res["table1"]["S-5-2"] == {} and res["table1"]["S-5-1"]
    assert "S-5-2" in res["missing"]["agent-op1s"] and "S-5-2" in res["missing"]["toledo"]
    assert res["ablation"] == {}  # a variant is whole or left out
    # decision times: kept from the folder's results.json (all its methods have one)
    assert res["decision_ms"] == json.loads((out / "results.json").read_text())["decision_ms"]
    write_tables(res, tmp_path)
    t1 = (tmp_path / "table1.md").read_text()
    assert "agent (OP-1s; ours, learned): not computed yet on S-5-2" in t1
    assert "(1 of 2)" in t1  # an average over fewer instances says so


def test_cli_refuses_bad_profile_and_bad_out(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OREPACK_REPRO_PROFILE", "bogus")
    assert main(["reproduce", "--out", str(tmp_path)]) == 2
    assert "OREPACK_REPRO_PROFILE" in capsys.readouterr().err
    monkeypatch.delenv("OREPACK_REPRO_PROFILE")
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["reproduce", "--quick", "--out", str(f)]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_paper_beside_and_rank_correlation():
    from orepack.experiments.tables import paper_beside, spearman

    assert spearman([1, 2, 3], [10, 20, 30]) == pytest.approx(1.0)
    assert spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 2], [1, 2]) is None
    cell = lambda v, n=100: {"mean": v, "n": n}  # noqa: E731
    cells = {"S-5-1": {"mwrl": cell(0.9), "ppo": cell(0.8), "toledo-seq": cell(0.95, 2)}}
    text = "\n".join(paper_beside("table1", cells, 100))
    row = next(line for line in text.splitlines() if line.startswith("| S-5-1"))
    assert "0.749 | 0.900" in row  # the paper's MWRL beside ours
    assert "0.712 | 0.950 (n=2)" in row  # Toledo: the sequence column, its seed count
    assert "+0.020 | +0.100" in row  # MWRL - PPO: the paper's gap, then ours
    assert "no such table" in "\n".join(paper_beside("table4", {}, 100))


def test_cell_keys_carry_the_code_version_and_the_tensors(tiny_run):
    from orepack.experiments.provenance import code_hash

    out, _, _ = tiny_run
    keys = [json.loads(p.read_text())["key"] for p in (out / "cache").rglob("cells/*.json")]
    assert keys and all(k["code"] == code_hash() for k in keys)
    hashed = [k["hash"] for k in keys if "hash" in k]
    assert hashed and all(len(h) == 16 for h in hashed)


def test_code_hash_ignores_docs_and_comments_not_code(tmp_path):
    from orepack.experiments.provenance import _digest

    a, b, c = tmp_path / "a.py", tmp_path / "b.py", tmp_path / "c.py"
    a.write_text('"""Doc."""\n\ndef f(x):\n    """Twice."""\n    return x + 1  # one\n')
    b.write_text('"""Other doc."""\n# a comment\ndef f(x):\n    return x + 1\n')
    c.write_text('"""Doc."""\n\ndef f(x):\n    return x + 2\n')
    assert _digest(a) == _digest(b) != _digest(c)


def test_tensor_hash_reads_the_weights_not_the_file(tmp_path):
    import numpy as np
    from safetensors.numpy import save_file

    from orepack.experiments.provenance import tensor_hash

    w = {"b": np.arange(3, dtype=np.float32), "a": np.ones((2, 2), np.float32)}
    save_file(w, str(tmp_path / "x.safetensors"), metadata={"who": "one"})
    save_file(dict(reversed(w.items())), str(tmp_path / "y.safetensors"), metadata={"n": "2"})
    assert (tmp_path / "x.safetensors").read_bytes() != (tmp_path / "y.safetensors").read_bytes()
    assert tensor_hash(tmp_path / "x.json") == tensor_hash(tmp_path / "y.safetensors")
    save_file({**w, "a": np.zeros((2, 2), np.float32)}, str(tmp_path / "z.safetensors"))
    assert tensor_hash(tmp_path / "z.safetensors") != tensor_hash(tmp_path / "x.safetensors")
    assert tensor_hash(tmp_path / "missing.json") == "none"


def test_agent_search_columns_play_the_search_and_have_their_own_cells(tmp_path):
    """The agent + search columns (ours): the policy they play searches its top 4, their
    cells are keyed apart from the agent's and by the search, and the cell plays each
    episode as a fresh policy does (its own random futures, seeded by reset)."""
    import copy

    from orepack.experiments.harness import Harness
    from orepack.experiments.profiles import METHODS, PROFILES
    from orepack.experiments.rollouts import play_policies

    h = Harness(PROFILES["tiny"], tmp_path)
    by = {m.key: m for m in METHODS}
    pol, key, note = h.shared_policy(by["agent-search-op1s"], "library1", "S-5-1", (20, 20))
    assert pol.search == 4 and key["search"] == 4 and "search over its top 4" in note
    plain, plain_key, _ = h.shared_policy(by["agent-op1s"], "library1", "S-5-1", (20, 20))
    assert plain.search == 0 and "search" not in plain_key
    assert key["hash"] == plain_key["hash"]  # the same network
    cell = h.online_cell(by["agent-search-op1s"], "table1", "S-5-1")
    assert cell["n"] == h.p.episodes == 2
    shared = play_policies(lambda: copy.copy(pol), "library1", "S-5-1", "op1s", 2, 10_000)
    fresh = play_policies(
        lambda: make_policy("agent", library="library1", mode="op1s", instance="S-5-1", search=4),
        "library1",
        "S-5-1",
        "op1s",
        2,
        10_000,
    )
    assert shared["pd"] == fresh["pd"]
    assert cell["pd"] == fresh["pd"]


def test_cached_only_on_an_empty_folder_writes_the_tables_and_figures(tmp_path):
    # nothing cached yet (a new folder, or a code change since the last run): the figures'
    # axes have no cell to scale to, and the command still writes everything
    res = ex.reproduce("tiny", tmp_path, log=lambda m: None, cached_only=True)
    assert res["table1"] and all(v == {} for v in res["table1"].values())
    assert not list((tmp_path / "cache").rglob("*.json"))
    for f in ("table1.md", "fig7_ablation.png", "fig8_overall_pd.png", "results.json"):
        assert (tmp_path / f).exists(), f


def test_reproduce_methods_runs_only_those_columns(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OREPACK_REPRO_PROFILE", "tiny")
    args = ["reproduce", "--out", str(tmp_path), "--methods", "greedy-contact", "dead-contact"]
    assert main(args) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    cols = {k for row in res["table1"].values() for k in row}
    assert cols == {"greedy-contact", "dead-contact"}
    run = json.loads((tmp_path / "run.json").read_text())
    assert res["ablation"] == {} and "--methods greedy-contact dead-contact" in run["command"]
    assert "dead-contact" in (tmp_path / "table1.md").read_text()
    assert main(["reproduce", "--out", str(tmp_path), "--methods", "dead-kontact"]) == 2
    err = capsys.readouterr().err
    assert "unknown dead-kontact" in err and "expectimax-dead" in err
