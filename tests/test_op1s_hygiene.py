"""OP-1s hygiene: the next ore of the stream never reaches a policy.

The engine draws the next ore in both modes (the episode rules are the same); in OP-1s
``engine_info`` hides it, so every policy that plays OP-1s decides the same whatever the hidden
next ore is.
"""

import numpy as np
import pytest

from orepack.env import OrePackEnv
from orepack.policies import make_policy
from orepack.types import engine_info, engine_observation

OP1S_POLICIES = ["bottom-left", "greedy-contact", "greedy-reward", "expectimax-contact", "agent"]


def _states(mode: str, seed: int = 3, steps: int = 6):
    env = OrePackEnv(library="library1", instance="S-10-1", mode=mode)
    obs, info = env.reset(seed=seed)
    pol = make_policy("greedy-contact", library="library1", instance="S-10-1", mode=mode)
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(pol.decide(obs, info).action)
        assert not (term or trunc)
    return env


def test_op1s_info_carries_no_next_ore_and_op2s_does():
    e1 = _states("op1s")
    _, info = e1.engine, engine_info(e1.engine, 0)
    assert info["next_ore"] is None and info["next_ore_matrix"] is None
    assert int(e1.engine.nxt[0]) >= 0  # the stream has one: it is hidden, not missing
    e2 = _states("op2s")
    info2 = engine_info(e2.engine, 0)
    assert info2["next_ore"] is not None and info2["next_ore_matrix"] is not None


@pytest.mark.parametrize("name", OP1S_POLICIES)
def test_op1s_decisions_do_not_depend_on_the_hidden_next_ore(name):
    env = _states("op1s")
    eng = env.engine
    pol = make_policy(name, library="library1", instance="S-10-1", mode="op1s")
    actions = set()
    for j in range(eng.N):  # every ore of the pool as the hidden next one
        eng.nxt[0] = j
        obs, info = engine_observation(eng, 0), engine_info(eng, 0)
        assert "next_nfm" not in obs and info["next_ore_matrix"] is None
        pol.reset(seed=0)
        d = pol.decide(obs, info)
        actions.add(
            (d.action, None if d.probabilities is None else np.round(d.probabilities, 6).tobytes())
        )
    assert len(actions) == 1, f"{name}: OP-1s decisions changed with the hidden next ore"
