"""Checkpoints: round trip, refusals, the learned policy and the choice of embedded default."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from orepack.checkpoints import checkpoint_paths, load_checkpoint, save_checkpoint
from orepack.env import OrePackEnv
from orepack.errors import OrepackError
from orepack.nn import ActorCritic, NetConfig, QNetwork
from orepack.policies.learned import MODELS_DIR, LearnedPolicy, default_checkpoint, embedded_models
from orepack.vector import PackEngine


def _meta(mode="op1s", library="library1", bin=(20, 20), algo="mwrl"):
    from orepack.ores import load_library

    lib = load_library(library)
    return {
        "algo": algo,
        "env": {
            "library": lib.name,
            "library_hash": lib.content_hash(),
            "instance": None,
            "bin": list(bin),
            "mode": mode,
            "max_steps": 100,
        },
        "reward": {},
        "train": {},
        "steps": 0,
        "wall_time_s": 0.0,
        "evaluation": {},
    }


@pytest.fixture
def ckpt(tmp_path):
    torch.manual_seed(0)
    net = ActorCritic(NetConfig())
    save_checkpoint(tmp_path / "m", net, _meta())
    return tmp_path / "m", net


def _obs():
    e = PackEngine("library1", "S-5-1", num_envs=2)
    e.reset([0, 1])
    return e.observe()


def test_round_trip_same_outputs(ckpt):
    path, net = ckpt
    for p in (path, path.with_suffix(".json"), path.with_suffix(".safetensors")):
        c = load_checkpoint(p)
        o = _obs()
        a, b = net.eval()(o), c.net(o)
        assert torch.equal(a.logits, b.logits) and torch.equal(a.value, b.value)
        assert c.mode == "op1s" and c.bin == (20, 20)


def test_round_trip_q_network(tmp_path):
    torch.manual_seed(0)
    q = QNetwork(NetConfig(), dueling=True)
    save_checkpoint(tmp_path / "q", q, _meta(algo="dqn-dueling"))
    c = load_checkpoint(tmp_path / "q.json")
    assert c.meta["head"] == "dueling-q"
    o = _obs()
    assert torch.equal(q.eval()(o), c.net(o))


def test_no_pickle_in_files(ckpt):
    path, _ = ckpt
    j, w = checkpoint_paths(path)
    json.loads(j.read_text())  # plain JSON
    assert w.read_bytes()[8:9] == b"{"  # safetensors: 8-byte header length, then a JSON header


def _edit(path, fn):
    j = path.with_suffix(".json")
    d = json.loads(j.read_text())
    fn(d)
    j.write_text(json.dumps(d))


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda d: d["network"].update(channels=8), "do not match"),
        (lambda d: d["network"].update(next_ore=True), "next_ore"),
        (lambda d: d["network"].update(bogus=1), "unknown network option"),
        (lambda d: d["network"].update(channels="wide"), "bad 'network' config"),
        (lambda d: d.update(format="other"), "not an orepack checkpoint"),
        (lambda d: d.update(version=99), "version"),
        (lambda d: d.pop("network"), "missing 'network'"),
        (lambda d: d["env"].update(mode="op3s"), "env.mode"),
        (lambda d: d["env"].update(bin=[20]), "env.bin"),
        (lambda d: d.update(head="transformer"), "unknown head"),
        (lambda d: d["tensors"].popitem(), "tensor list"),
    ],
)
def test_refuses_config_that_does_not_match(ckpt, edit, match):
    path, _ = ckpt
    _edit(path, edit)
    with pytest.raises(OrepackError, match=match) as e:
        load_checkpoint(path)
    assert str(path.parent) in str(e.value)


def test_refuses_weights_of_another_network(ckpt, tmp_path):
    path, _ = ckpt
    other = ActorCritic(NetConfig(channels=8))
    save_checkpoint(tmp_path / "other", other, _meta())
    shutil.copy(tmp_path / "other.safetensors", path.with_suffix(".safetensors"))
    with pytest.raises(OrepackError, match="do not match"):
        load_checkpoint(path)


@pytest.mark.parametrize(
    "damage,match",
    [
        (lambda p: p.with_suffix(".json").write_text("{not json"), "not valid JSON"),
        (lambda p: p.with_suffix(".safetensors").write_bytes(b"\x00" * 20), "unreadable weights"),
        (lambda p: p.with_suffix(".safetensors").unlink(), "weights file not found"),
        (lambda p: p.with_suffix(".json").unlink(), "config file not found"),
    ],
)
def test_refuses_malformed_files(ckpt, damage, match):
    path, _ = ckpt
    damage(path)
    with pytest.raises(OrepackError, match=match):
        load_checkpoint(path)


def test_learned_policy_decides_on_the_gym_env(ckpt):
    path, _ = ckpt
    pol = LearnedPolicy.load(path, library="library1", bin=(20, 20), mode="op1s")
    assert pol.notes == []
    env = OrePackEnv("library1", "S-5-1")
    obs, info = env.reset(seed=0)
    pol.reset(0)
    for _ in range(10):
        d = pol.decide(obs, info)
        mask = info["action_mask"]
        assert mask[d.action]
        assert d.probabilities.shape == mask.shape and np.all(d.probabilities[~mask] == 0)
        assert d.probabilities.sum() == pytest.approx(1.0)
        assert d.action == int(np.argmax(np.where(mask, d.probabilities, -1)))
        assert np.isfinite(d.value)
        obs, _, term, trunc, info = env.step(d.action)
        assert info["valid"]
        if term or trunc:
            break


def test_learned_policy_sampling_is_seeded(ckpt):
    path, _ = ckpt
    pol = LearnedPolicy.load(path, deterministic=False)
    env = OrePackEnv("library1", "S-5-1")
    obs, info = env.reset(seed=0)
    acts = []
    for _ in range(2):
        pol.reset(7)
        acts.append([pol.decide(obs, info).action for _ in range(5)])
    assert acts[0] == acts[1]


def test_notes_for_other_library_and_bin_and_refusal_of_mode(tmp_path):
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "p", ActorCritic(NetConfig(next_ore=True)), _meta(mode="op2s"))
    with pytest.raises(OrepackError, match="cannot play op1s"):
        LearnedPolicy.load(tmp_path / "p", mode="op1s")
    pol = LearnedPolicy.load(tmp_path / "p", library="generalization", bin="30x30", mode="op2s")
    assert any("30x30" in n for n in pol.notes)
    assert any("generalization" in n for n in pol.notes)
    env = OrePackEnv("generalization", "E-2", bin="30x30", mode="op2s")
    obs, info = env.reset(seed=1)
    assert info["action_mask"][pol.decide(obs, info).action]


def test_op1s_model_plays_op2s_with_a_note(ckpt):
    path, _ = ckpt
    pol = LearnedPolicy.load(path, mode="op2s")
    assert pol.modes == ("op1s", "op2s") and any("ignores the next ore" in n for n in pol.notes)


def test_default_checkpoint_choice(tmp_path):
    torch.manual_seed(0)
    for name, mode, lib, b in [
        ("mwrl-library1-op1s", "op1s", "library1", (20, 20)),
        ("mwrl-library2-op1s", "op1s", "library2", (60, 60)),
        ("ppo-library1-op2s", "op2s", "library1", (20, 20)),
    ]:
        net = ActorCritic(NetConfig(next_ore=mode == "op2s"))
        save_checkpoint(tmp_path / name, net, _meta(mode, lib, b, name.split("-")[0]))
    p, note = default_checkpoint("mwrl", "library2", None, "op1s", tmp_path)
    assert p.stem == "mwrl-library2-op1s" and "mwrl-library2-op1s" in note
    p, note = default_checkpoint("mwrl", "generalization", (20, 20), "op1s", tmp_path)
    assert p.stem == "mwrl-library1-op1s" and "generalization" in note
    p, _ = default_checkpoint("mwrl", "my_lib", (55, 60), "op1s", tmp_path)
    assert p.stem == "mwrl-library2-op1s"
    p, note = default_checkpoint("mwrl", "library1", None, "op2s", tmp_path)
    assert p.stem == "mwrl-library1-op1s" and "ignores the next ore" in note
    with pytest.raises(OrepackError, match="plays op1s"):
        default_checkpoint("ppo", "library1", None, "op1s", tmp_path)
    with pytest.raises(OrepackError, match="no embedded 'dqn'"):
        default_checkpoint("dqn", "library1", None, "op1s", tmp_path)


def test_embedded_models_load():
    """Every model shipped in orepack/models loads and has a model card."""
    for m in embedded_models():
        c = load_checkpoint(m["path"])
        assert c.meta["env"]["library"] == m["library"]
        assert (MODELS_DIR / f"{m['path'].stem}.md").exists()


def test_embedded_library1_defaults_beat_bottom_left_without_danger():
    """A regression guard on the shipped models (5 seeded episodes; the full table is in the
    model cards): denser than bottom-left on S-5-1 and S-20-1, no dangerous action."""
    from orepack.evaluate import evaluate
    from orepack.rollout import greedy_actor, greedy_eval

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for m in [m for m in embedded_models() if m["library"] == "library1"]:
            net = load_checkpoint(m["path"]).net
            got = greedy_eval(
                greedy_actor(net), "library1", ["S-5-1", "S-20-1"], m["mode"], episodes=5
            )
            for inst, r in got.items():
                bl = evaluate("bottom-left", "library1", inst, episodes=5)
                assert r["dangerous_rate"] == 0.0
                assert r["pd_mean"] > bl["pd_mean"], (m["path"].stem, inst)
    finally:
        torch.set_num_threads(n)


def test_ablation_checkpoint_without_nfm_plays(tmp_path):
    torch.manual_seed(0)
    save_checkpoint(
        tmp_path / "raw", ActorCritic(NetConfig(use_nfm=False, use_attention=False)), _meta()
    )
    pol = LearnedPolicy.load(tmp_path / "raw")
    env = OrePackEnv("library1", "S-5-1")
    obs, info = env.reset(seed=0)
    d = pol.decide(obs, info)  # uses info["ore_matrix"] instead of the NFM
    assert info["action_mask"][d.action] and np.all(d.probabilities[~info["action_mask"]] == 0)
