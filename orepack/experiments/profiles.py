"""The profiles (how much work a run does), the methods (the tables' columns), the ablation
variants, the training library of each table and the paired comparisons."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .paper import PAPER

__all__ = [
    "PAPER",
    "Profile",
    "PROFILES",
    "Method",
    "METHODS",
    "ABLATIONS",
    "TRAIN_LIBRARY",
    "PAIRS",
    "SEQUENCE_SETTINGS",
]

# ---------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class Profile:
    """How much work a run does (one per ``--quick`` / full / tests)."""

    name: str
    """profile name (cache folders are per profile)"""
    episodes: int
    """seeded episodes per online cell (seeds seed .. seed + episodes - 1)"""
    seed: int = 10_000
    """first evaluation seed (distinct from the training seeds 0..)"""
    toledo_time: float = 20.0
    """CP-SAT deterministic time per instance (one worker: reproducible)"""
    albano_beam: int = 8
    """Albano beam width (run with width 1 as well, the better plan kept)"""
    albano_nodes: int = 400
    """Albano node budget per width (deterministic), then width 1"""
    train_steps: dict[str, int] = field(
        default_factory=lambda: {"library1": 20_000, "library2": 5_000}
    )
    """env steps per learner, per training library (the same for every learner)"""
    train_eval_episodes: int = 10
    """episodes of the trainers' own end-of-run evaluation (not used in the tables)"""
    timing_episodes: int = 3
    """episodes played one decision at a time to measure decision time (batch 1)"""
    tables: dict[str, list[str]] = field(
        default_factory=lambda: {
            "table1": ["S-5-1", "S-5-2", "S-5-3", "S-5-4", "S-10-1", "S-10-2", "S-15-1", "S-20-1"],
            "table2": ["E1", "E2", "E3"],
            "table3": ["E-1", "E-2"],
            "table4": [
                "ESICUP-jakobs2",
                "ESICUP-fu",
                "ESICUP-shapes0",
                "ESICUP-swim",
                "ESICUP-blaz1",
            ],
        }
    )
    """instances of each table"""
    timing_instances: tuple[str, str] = ("S-10-1", "E2")
    """a 20x20 and a 60x60 instance for the decision-time table"""
    smoke: bool = False
    """numbers are a smoke test, not results (said in every table)"""
    methods: tuple[str, ...] | None = None
    """the columns to run (None: every method of METHODS)"""
    ablations: tuple[str, ...] | None = None
    """the ablation variants to run (None: all four)"""
    episode_caps: dict[str, tuple[int, int]] = field(default_factory=lambda: {"lookahead": (20, 5)})
    """method -> (episodes on bins of at most 1000 cells, on larger bins) for methods too slow
    per decision to play every episode (the first N seeds, so the same sequences as the
    other methods' first N; 0: not run)"""
    toledo_terms: int = 1_500_000
    """coverage terms above which Toledo's position grid is coarsened"""


PROFILES: dict[str, Profile] = {
    "full": Profile(
        "full",
        episodes=100,
        toledo_time=10.0,
        train_steps={"library1": 15_000, "library2": 4_000},
        episode_caps={"lookahead": (20, 5), "albano-seq": (5, 1), "toledo-seq": (1, 1)},
    ),
    "quick": Profile(
        "quick",
        episodes=4,
        toledo_time=0.5,
        albano_beam=1,
        albano_nodes=40,
        train_steps={"library1": 512, "library2": 128},
        train_eval_episodes=1,
        timing_episodes=1,
        smoke=True,
        episode_caps={"lookahead": (2, 0), "albano-seq": (1, 0), "toledo-seq": (1, 0)},
        toledo_terms=300_000,
    ),
    "tiny": Profile(
        "tiny",
        episodes=2,
        toledo_time=0.2,
        albano_beam=1,
        albano_nodes=5,
        train_steps={"library1": 128, "library2": 64},
        train_eval_episodes=1,
        timing_episodes=1,
        smoke=True,
        tables={"table1": ["S-5-1"], "table3": ["E-1"], "table4": ["ESICUP-shapes0"]},
        timing_instances=("S-5-1", "E-1"),
        methods=(
            "toledo",
            "albano",
            "albano-seq",
            "ddqn",
            "ppo",
            "mwrl",
            "mwrl-default",
            "greedy-reward",
            "lookahead-contact",
            "agent-op1s",
            "bottom-left",
        ),
        ablations=("full", "no-both"),
        episode_caps={},
    ),
}


@dataclass(frozen=True)
class Method:
    """One column of the tables."""

    key: str
    """key in results.json"""
    label: str
    """column header"""
    kind: str
    """'planner' (offline, full information: chooses the ores), 'sequence' (the paper's protocol
    for its exact methods: knows the episode's sequence, packs it in arrival order with a
    rolling horizon), 'heuristic', 'search' (the search baselines over after-states, no
    training), 'learned' (trained here), 'default' (embedded checkpoint of the paper's
    methods) or 'agent' (the embedded after-state agent, ours: docs/agent.md)"""
    mode: str = "op1s"
    """the mode it plays"""
    algo: str | None = None
    """training algorithm (learned)"""
    net: dict[str, Any] = field(default_factory=dict)
    """network overrides (ablations)"""
    in_paper: bool = False
    """a column of the paper's tables"""
    policy: str | None = None
    """the ``make_policy`` name it plays, when not ``key`` (the agent: one policy, two
    columns, one per mode)"""
    search: int = 0
    """the agent's decision-time search over its top N candidates (0: none; its defaults
    otherwise: ``orepack.agent.policy.make_agent``)"""


METHODS: list[Method] = [
    Method("toledo", "Toledo", "planner", in_paper=True),
    Method("albano", "Albano", "planner", in_paper=True),
    Method("toledo-seq", "Toledo (sequence)", "sequence", in_paper=True),
    Method("albano-seq", "Albano (sequence)", "sequence", in_paper=True),
    Method("qlearning", "Q-learning", "learned", algo="qlearning", in_paper=True),
    Method("ddqn", "DDQN", "learned", algo="ddqn", in_paper=True),
    Method("dueling", "Dueling DQN", "learned", algo="dueling", in_paper=True),
    Method("ppo", "PPO (OP-2s)", "learned", "op2s", algo="ppo", in_paper=True),
    Method("mwrl", "MWRL (OP-1s)", "learned", algo="mwrl", in_paper=True),
    Method("ppo-op1s", "PPO (OP-1s)", "learned", algo="ppo"),
    Method("mwrl-default", "MWRL default", "default"),
    Method("ppo-default", "PPO default (OP-2s)", "default", "op2s"),
    Method("ppo-op1s-default", "PPO default (OP-1s)", "default", "op1s"),
    Method("agent-op1s", "agent (OP-1s; ours, learned)", "agent", "op1s", policy="agent"),
    Method("agent-op2s", "agent (OP-2s; ours, learned)", "agent", "op2s", policy="agent"),
    Method(
        "agent-search-op1s",
        "agent + search 4 (OP-1s; ours)",
        "agent",
        "op1s",
        policy="agent",
        search=4,
    ),
    Method(
        "agent-search-op2s",
        "agent + search 4 (OP-2s; ours)",
        "agent",
        "op2s",
        policy="agent",
        search=4,
    ),
    Method("greedy-reward", "greedy-reward", "heuristic"),
    Method("greedy-contact", "greedy-contact", "heuristic"),
    Method("lookahead", "lookahead (OP-2s)", "heuristic", "op2s"),
    Method("lookahead-contact", "lookahead-contact (OP-2s)", "search", "op2s"),
    Method("expectimax-contact", "expectimax-contact (OP-1s)", "search", "op1s"),
    Method("dead-contact", "dead-contact (OP-1s)", "search", "op1s"),
    Method("expectimax-dead", "expectimax-dead (OP-1s)", "search", "op1s"),
    Method("bottom-left", "bottom-left", "heuristic"),
    Method("random", "random", "heuristic"),
]

#: The settings the sequence columns play with (the policies' defaults; part of their cells'
#: cache keys): ``albano-seq`` horizon 4 ores, beam 4, 8 children per node; ``toledo-seq``
#: horizon 4, 0.5 deterministic CP-SAT units per decision, warm start Albano beam 2 x 4.
SEQUENCE_SETTINGS: dict[str, dict[str, Any]] = {
    "albano-seq": {"horizon": 4, "beam": 4, "branch": 8},
    "toledo-seq": {"horizon": 4, "time_limit": 0.5, "hint": "albano-seq beam 2 branch 4"},
}

#: The ablation variants of Fig. 7: MWRL (OP-1s) with the switches of the network.
ABLATIONS: dict[str, dict[str, bool]] = {
    "full": {},
    "no-nfm": {"use_nfm": False},
    "no-attention": {"use_attention": False},
    "no-both": {"use_nfm": False, "use_attention": False},
}

#: The library a table's learners were trained on (generalization and ESICUP use library 1:
#: their ores are at library-1 scale and were never seen in training).
TRAIN_LIBRARY = {
    "table1": "library1",
    "table2": "library2",
    "table3": "library1",
    "table4": "library1",
}

#: Paired comparisons reported in paired.md (same seeds, so the difference of each episode).
PAIRS = [
    ("mwrl", "greedy-reward"),
    ("mwrl", "bottom-left"),
    ("ppo", "lookahead"),
    ("ppo", "mwrl"),
    ("ppo-op1s", "mwrl"),
    ("mwrl-default", "greedy-reward"),
    ("ppo-default", "lookahead"),
    ("ppo-op1s-default", "mwrl-default"),
    ("lookahead-contact", "greedy-contact"),
    ("expectimax-contact", "greedy-contact"),
    ("agent-op1s", "greedy-contact"),
    ("agent-op2s", "greedy-contact"),
    ("agent-op1s", "greedy-reward"),
    ("agent-op2s", "greedy-reward"),
    ("agent-op1s", "expectimax-contact"),
    ("agent-op2s", "lookahead-contact"),
    ("agent-op1s", "mwrl-default"),
    ("agent-op2s", "ppo-default"),
    ("agent-search-op1s", "agent-op1s"),
    ("agent-search-op2s", "agent-op2s"),
    ("agent-search-op1s", "greedy-contact"),
    ("agent-search-op2s", "greedy-contact"),
    ("agent-search-op1s", "expectimax-contact"),
    ("agent-search-op2s", "lookahead-contact"),
    ("agent-search-op1s", "albano-seq"),
    ("agent-search-op2s", "albano-seq"),
    ("dead-contact", "greedy-contact"),
    ("dead-contact", "expectimax-contact"),
    ("expectimax-dead", "expectimax-contact"),
    ("agent-op1s", "dead-contact"),
    ("agent-search-op1s", "dead-contact"),
]
