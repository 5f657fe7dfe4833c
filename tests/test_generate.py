"""Generated tasks and the seed ranges: disjoint by construction, and every trainer's episode
streams in the training range."""

import numpy as np
import pytest

from orepack import generate as g
from orepack.agent.expert import ExpertConfig


def test_seed_ranges_are_disjoint_and_named():
    rs = [g.SCREEN_SEEDS, g.EVAL_SEEDS, g.TRAIN_SEEDS]
    for a in range(3):
        for b in range(a + 1, 3):
            assert rs[a].stop <= rs[b].start or rs[b].stop <= rs[a].start
    assert g.seed_range_of(0) == "screen"
    assert g.seed_range_of(10_000) == "eval"  # the reproduce cells' first seed
    assert g.seed_range_of(10_099) == "eval"
    assert g.seed_range_of(1_000_000) == "train"
    with pytest.raises(ValueError):
        g.seed_range_of(-1)


def test_train_seeds_are_distinct_and_in_the_training_range():
    seen = set()
    for parts in [(0, 1, 2), (0, 1, 2, 0), (0, 12), (1, 0, 2), (999, 999, 999, 999), (0,)]:
        s = g.train_seed(*parts)
        assert s in g.TRAIN_SEEDS and s not in seen
        seen.add(s)
    with pytest.raises(ValueError):
        g.train_seed(1000)


def test_generated_tasks_are_deterministic_and_vary():
    a, b = g.generated_task(2_000_123), g.generated_task(2_000_123)
    assert a.library.to_json() == b.library.to_json() and a.bin == b.bin
    tasks = [g.generated_task(2_000_000 + i) for i in range(16)]
    bins = {t.bin for t in tasks}
    pools = [len(t.library.ores) for t in tasks]
    kinds = {k for t in tasks for k in t.kind.split("+")}
    assert any(L != W for L, W in bins) and len(bins) > 10
    assert min(min(b) for b in bins) >= 10 and max(max(b) for b in bins) <= 60
    assert all(3 <= n <= 25 for n in pools) and len(set(pools)) > 6
    assert kinds == {"blob", "polygon", "polyomino", "rectangle"}
    for t in tasks:
        L, W = t.bin
        keys = {g._canonical(o.matrix) for o in t.library.ores}
        assert len(keys) == len(t.library.ores)  # distinct up to rotation
        assert all(o.area >= 4 and o.fits_bin(L, W) for o in t.library.ores)
    nonconvex = sum(
        int(o.area < o.matrix.size) for t in tasks for o in t.library.ores if o.kind != "rectangle"
    )
    assert nonconvex > 20


def test_polyomino_is_one_piece():
    import cv2

    rng = np.random.default_rng(1)
    for _ in range(20):
        o = g.random_polyomino(rng, (6, 5))
        n, _ = cv2.connectedComponents(o.matrix.astype(np.uint8), connectivity=4)
        assert n == 2 and o.shape[0] <= 6 and o.shape[1] <= 5


def test_training_and_heldout_tasks_never_share_a_seed():
    cfg = ExpertConfig()
    train = {s for r in range(1, 50) for kind, s in cfg.tasks(r) if kind == "gen"}
    assert all(g.seed_range_of(s) == "train" for s in train)
    held = set(g.heldout_seeds(1000))
    assert [t.seed for t in g.heldout_tasks(2)] == g.heldout_seeds(2)
    assert all(g.seed_range_of(s) == "eval" for s in held) and not train & held


def _captured_reset_seeds(monkeypatch, fn):
    """The seeds a trainer hands PackEngine.reset, captured before any training step."""
    from orepack import vector

    seen: list[int] = []

    class Stop(Exception):
        pass

    def reset(self, seeds=None):
        seen.extend(seeds or [])
        raise Stop

    monkeypatch.setattr(vector.PackEngine, "reset", reset)
    with pytest.raises(Stop):
        fn()
    return seen


def test_every_agent_trainer_plays_training_seeds_only(monkeypatch):
    from orepack.agent import finetune, train, value
    from orepack.agent.net import AfterStateNet

    runs = [
        lambda: train.train_agent(train.AgentTrainConfig(rounds=1, steps_per_round=1)),
        lambda: finetune.make_engines(finetune.FinetuneConfig()),
        lambda: value.paired_targets(AfterStateNet(), seed=0),
    ]
    for fn in runs:
        seeds = _captured_reset_seeds(monkeypatch, fn)
        assert seeds and all(g.seed_range_of(s) == "train" for s in seeds), seeds


def test_expert_iteration_plays_training_seeds_only(monkeypatch):
    from orepack.agent import expert
    from orepack.agent.net import AfterStateNet

    seen = []

    def fake(sd, nc, ref, seeds, c):
        seen.append(seeds)
        return {"shape": (1, 1), "decisions": 0, "pd": [0.0], "seconds": 0.0}

    monkeypatch.setattr(expert, "label_task", fake)
    cfg = ExpertConfig()
    for rnd in (1, 2):
        expert._run_tasks(AfterStateNet(), cfg, rnd, None, log=lambda s: None)
    flat = [s for ss in seen for s in ss]
    assert len(flat) == len(set(flat)) == 2 * len(cfg.tasks(1)) * cfg.envs
    assert all(g.seed_range_of(s) == "train" for s in flat)


def test_expert_library1_turns_are_the_library1_instances():
    from orepack.agent.expert import LIB1_INSTANCES
    from orepack.ores import load_instances

    assert set(LIB1_INSTANCES) == {
        i.id for i in load_instances().values() if i.library == "library1"
    }
