"""Policies: the ``Policy`` protocol, heuristics, learned checkpoints, exact/offline baselines.

``make_policy(name, ...)`` is the one way the CLI, the lab, the simulator and the experiments
turn a name (or a checkpoint path) into a policy.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from ..errors import OrepackError
from ..ores import Library
from ..reward import RewardConfig
from .base import Decision, Policy, decision, masked_argmax
from .heuristics import BottomLeft, GreedyContact, GreedyReward, Lookahead, RandomPolicy

__all__ = [
    "Decision",
    "Policy",
    "masked_argmax",
    "decision",
    "make_policy",
    "HEURISTICS",
    "LEARNED",
    "POLICY_NAMES",
    "SEARCH",
    "AGENT",
]

HEURISTICS: dict[str, Callable[..., Policy]] = {
    "random": RandomPolicy,
    "bottom-left": BottomLeft,
    "greedy-contact": GreedyContact,
    "greedy-reward": GreedyReward,
    "lookahead": Lookahead,
}
LEARNED = ("mwrl", "ppo")
#: search baselines over after-states and the dead-cell heuristics (orepack/policies/search.py);
#: they need the pool
SEARCH = ("lookahead-contact", "expectimax-contact", "dead-contact", "expectimax-dead")
#: the after-state agent (orepack/agent/)
AGENT = ("agent",)
POLICY_NAMES: tuple[str, ...] = tuple(HEURISTICS) + SEARCH + LEARNED + AGENT


def make_policy(
    name: str,
    library: str | Library | None = None,
    mode: str = "op1s",
    bin: tuple[int, int] | None = None,
    reward: RewardConfig | None = None,
    notice: Callable[[str], None] | None = None,
    instance: str | None = None,
    search: int = 0,
    search_options: dict | None = None,
) -> Policy:
    """Build a policy by name (``POLICY_NAMES``) or from a checkpoint path.

    Args:
        name: a policy name, or the path of a checkpoint (``.json`` / ``.safetensors``).
        library: the library (or its name) the policy will play; picks the matching default
            model, and is what the full-information baselines plan for.
        mode: ``"op1s"`` or ``"op2s"``; a policy that cannot play it is refused.
        bin: the bin size (picks the nearest default model).
        reward: Eq. 7 weights for the reward-based heuristics.
        notice: called with a one-line note (for example which default model was chosen).
        instance: the instance played (the full-information baselines plan for its pool).
        search: decision-time rollout search over the top-N candidates (the ``agent``
            only; docs/agent.md).
        search_options: the search's other settings, passed to
            :func:`orepack.agent.policy.make_agent` (``rollouts``, ``horizon``, ``margin``,
            ``base``, ``search_kind``).

    Raises:
        OrepackError: unknown name, unusable checkpoint, or a mode the policy cannot play.
    """
    agent_file = _agent_checkpoint(name)
    if (search or search_options) and name not in AGENT and agent_file is None:
        raise OrepackError(f"--search is for the policy 'agent', not {name!r}")
    if name in HEURISTICS:
        pol = HEURISTICS[name](reward=reward)
    elif name in SEARCH:
        from .search import POLICIES as _search

        pol = _search[name](library=library, instance=instance, bin=bin, reward=reward)
    elif name in AGENT or agent_file is not None:
        from ..agent.policy import make_agent

        pol = make_agent(
            library=library,
            instance=instance,
            bin=bin,
            mode=mode,
            search=search,
            checkpoint=agent_file,
            notice=notice,
            **(search_options or {}),
        )
    elif name in LEARNED:
        from .learned import LearnedPolicy, default_checkpoint

        lib_name = library.name if isinstance(library, Library) else library
        path, note = default_checkpoint(name, lib_name or "library1", bin, mode)
        if notice:
            notice(note)
        pol = LearnedPolicy.load(path, bin=bin, mode=mode)
    elif name.endswith((".json", ".safetensors")) or Path(name).exists():
        from .learned import LearnedPolicy

        pol = LearnedPolicy.load(Path(name), bin=bin, mode=mode)
    else:
        extra = _extra_policies()
        if name in extra:
            pol = extra[name](library=library, instance=instance, bin=bin, reward=reward)
        else:
            known = ", ".join(list(POLICY_NAMES) + list(extra))
            raise OrepackError(f"unknown policy {name!r}: use one of {known}, or a checkpoint path")
    if mode not in pol.modes:
        raise OrepackError(f"policy {name!r} plays {'/'.join(pol.modes)}, not {mode}")
    if notice:
        for note in getattr(pol, "notes", ()):  # e.g. another bin size or library hash
            notice(note)
    return pol


def _agent_checkpoint(name: str) -> str | None:
    """``name`` without its suffix when it is an agent checkpoint file (``NAME.json`` whose
    format is :data:`orepack.agent.checkpoint.FORMAT`, or its ``.safetensors``), else None."""
    if not name.endswith((".json", ".safetensors")):
        return None
    meta = Path(name).with_suffix(".json")
    try:
        head = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # the learned-policy loader reports what is wrong with it
    from ..agent.checkpoint import FORMAT

    return (
        str(meta.with_suffix(""))
        if isinstance(head, dict) and head.get("format") == FORMAT
        else None
    )


def _extra_policies() -> dict[str, Callable[..., Policy]]:
    """The full-information baselines (exact / offline planners), imported when first asked
    for (they are slower to import). An import error in them is a bug and surfaces as one."""
    from . import albano, exact

    return {**exact.POLICIES, **albano.POLICIES}
