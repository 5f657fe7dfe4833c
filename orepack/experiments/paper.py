"""The paper's numbers (its §4): Tables 1-3 as fractions, and its quoted timings.

Transcribed from the paper's text (Table 1: library 1; Table 2: library 2 on bins 40x60,
60x60, 80x60; Table 3: generalization). Each value is the mean PD of 100 simulations on random
sequences of the paper's own libraries, which differ from ours (the paper shows them only in
figures): compare orderings and gaps (method A minus method B on the same instance), not
absolute densities. "DDQN" is the paper's DDQN1 (double DQN), "Dueling DQN" its DDQN2.
"""

from __future__ import annotations

from typing import Any

__all__ = ["PAPER", "PAPER_TABLES", "PAPER_COLUMNS", "paper_value"]

#: table -> instance -> the paper's column -> PD (fraction)
PAPER_TABLES: dict[str, dict[str, dict[str, float]]] = {
    "table1": {
        "S-5-1": {
            "Toledo": 0.7122,
            "Albano": 0.6619,
            "Q-learning": 0.4873,
            "DDQN": 0.5927,
            "Dueling DQN": 0.6138,
            "PPO": 0.7289,
            "MWRL": 0.7493,
        },
        "S-5-2": {
            "Toledo": 0.7737,
            "Albano": 0.6675,
            "Q-learning": 0.4924,
            "DDQN": 0.6231,
            "Dueling DQN": 0.6536,
            "PPO": 0.7254,
            "MWRL": 0.7869,
        },
        "S-5-3": {
            "Toledo": 0.8341,
            "Albano": 0.7915,
            "Q-learning": 0.5449,
            "DDQN": 0.7477,
            "Dueling DQN": 0.7235,
            "PPO": 0.7936,
            "MWRL": 0.8523,
        },
        "S-5-4": {
            "Toledo": 0.7393,
            "Albano": 0.6495,
            "Q-learning": 0.4936,
            "DDQN": 0.6387,
            "Dueling DQN": 0.6216,
            "PPO": 0.7033,
            "MWRL": 0.7494,
        },
        "S-10-1": {
            "Toledo": 0.7335,
            "Albano": 0.6733,
            "Q-learning": 0.4645,
            "DDQN": 0.6692,
            "Dueling DQN": 0.6874,
            "PPO": 0.7431,
            "MWRL": 0.7536,
        },
        "S-10-2": {
            "Toledo": 0.775,
            "Albano": 0.6929,
            "Q-learning": 0.5082,
            "DDQN": 0.6846,
            "Dueling DQN": 0.6997,
            "PPO": 0.7725,
            "MWRL": 0.7855,
        },
        "S-15-1": {
            "Toledo": 0.7583,
            "Albano": 0.6848,
            "Q-learning": 0.4556,
            "DDQN": 0.6902,
            "Dueling DQN": 0.6729,
            "PPO": 0.7231,
            "MWRL": 0.7865,
        },
        "S-20-1": {
            "Toledo": 0.7773,
            "Albano": 0.7061,
            "Q-learning": 0.4611,
            "DDQN": 0.669,
            "Dueling DQN": 0.7239,
            "PPO": 0.7377,
            "MWRL": 0.792,
        },
    },
    "table2": {
        "E1": {
            "Toledo": 0.5186,
            "Albano": 0.5097,
            "Q-learning": 0.3977,
            "DDQN": 0.4589,
            "Dueling DQN": 0.4379,
            "PPO": 0.5317,
            "MWRL": 0.6074,
        },
        "E2": {
            "Toledo": 0.4794,
            "Albano": 0.4646,
            "Q-learning": 0.3941,
            "DDQN": 0.5049,
            "Dueling DQN": 0.4889,
            "PPO": 0.5135,
            "MWRL": 0.6141,
        },
        "E3": {
            "Toledo": 0.4276,
            "Albano": 0.4025,
            "Q-learning": 0.4315,
            "DDQN": 0.4816,
            "Dueling DQN": 0.4943,
            "PPO": 0.5671,
            "MWRL": 0.6496,
        },
    },
    "table3": {
        "E-1": {"Toledo": 0.6122, "MWRL": 0.6219},
        "E-2": {"Toledo": 0.5937, "MWRL": 0.6175},
    },
}

#: the paper's column -> our column (results key) that plays the same method. Toledo and
#: Albano ran on the learners' random sequences in the paper (§4.4): our ``toledo-seq`` /
#: ``albano-seq`` columns are that protocol; the offline planners are upper bounds.
PAPER_COLUMNS: dict[str, str] = {
    "Toledo": "toledo-seq",
    "Albano": "albano-seq",
    "Q-learning": "qlearning",
    "DDQN": "ddqn",
    "Dueling DQN": "dueling",
    "PPO": "ppo",
    "MWRL": "mwrl",
}

PAPER: dict[str, Any] = {
    "decision_ms": {"mwrl": 530.0, "toledo-seq": 16270.0},
    "tables": PAPER_TABLES,
    "claims": {
        "mwrl_gain_over_qlearning_ddqn_dueling_ppo_toledo_library1": [
            0.6006,
            0.177,
            0.1591,
            0.0553,
            0.0219,
        ],
        "mwrl_gain_over_toledo_library2": 0.3125,
        "physical_cubes_s_per_step": 37.85,
    },
    "note": "The paper's values (its Tables 1-3) are on its own libraries, which differ from "
    "ours: compare orderings and gaps (method A minus method B on the same instance), not "
    "absolute densities. Its Toledo and Albano ran on the learners' random sequences (§4.4), "
    "like our Toledo (sequence) and Albano (sequence) columns.",
}


def paper_value(table: str, instance: str, column: str) -> float | None:
    """The paper's value of ``column`` (a paper column name) on ``instance``, or None."""
    return PAPER_TABLES.get(table, {}).get(instance, {}).get(column)
