"""The paper's tables and figures, and ours: ``orepack reproduce [--quick] [--out results/]``.

One command regenerates §4 of the paper on our libraries (docs/experiments.md explains every
choice; results/README.md discusses the full run):

* Table 1: library 1, S-5-1 ... S-20-1; Table 2: library 2, E1-E3 (bins 40x60, 60x60,
  80x60); Table 3: the generalization ores, E-1 and E-2; Table 4 (ours): ESICUP shapes
  rasterized into libraries (``sample_libraries/esicup_*``). Every table has the same columns:
  Toledo (exact, offline), Albano (search, offline), Q-learning, DDQN, Dueling DQN, PPO
  (OP-2s), MWRL (OP-1s), then our extra columns: PPO on OP-1s, the embedded default models
  (when shipped), greedy-reward, greedy-contact, lookahead (OP-2s), bottom-left, random.
* Fig. 6 learning curves, Fig. 7 ablation (full network, without NFM, without attention,
  without both), Fig. 8 average PD per method, Fig. 9 share of dangerous actions per method,
  Fig. 10 decision time per method.

Honesty rules built in: every online cell is the mean over the same seeded episodes (episode
``i`` uses seed ``seed + i`` for every method, so a row compares methods on identical ore
sequences) with a 95% t confidence interval; the offline planners (Toledo, Albano) solve each
instance once (they choose their own ores, so they do not play the sequences) and report one
deterministic value (Toledo with its proven bound and gap). Nothing is tuned per table: the
learners are trained with one fixed, recorded budget per library and reused for every table.

Learners: every learner column is trained here with the profile's budget (cached under
``OUT/models/PROFILE/``, so a second run only evaluates); the embedded default checkpoints,
trained by the learning recipes with their own budget, get columns of their own when present.

Profiles: ``full`` (the default: 100 episodes, the results in ``results/``), ``quick``
(``--quick``: a smoke test of every table and figure in a few minutes; its learners are
barely trained, its numbers are not results) and ``tiny`` (the test suite; chosen with the
environment variable ``OREPACK_REPRO_PROFILE=tiny``).

The package, one file each: :mod:`.profiles` (profiles, methods, ablations), :mod:`.statistics`
(t quantile, CI, cells), :mod:`.rollouts` (how each kind of method plays a cell, on
:func:`orepack.rollout.rollout`), :mod:`.harness` (the cached run and the checkpoint naming),
:mod:`.tables` (Markdown), :mod:`.figures` (PNG), :mod:`.cli` (``reproduce``, ``rewrite``,
``orepack reproduce``) and :mod:`.distributed` (``--ray``: the cells and learners as Ray
tasks; imported only then).
"""

from .cli import cli_reproduce, reproduce, rewrite
from .figures import board_figure, write_figures
from .harness import Harness, checkpoint_name
from .profiles import ABLATIONS, METHODS, PAIRS, PAPER, PROFILES, TRAIN_LIBRARY, Method, Profile
from .rollouts import play_board, play_network, play_policies
from .statistics import ci95, summarize, t_quantile
from .tables import write_tables

__all__ = [
    "Profile",
    "PROFILES",
    "METHODS",
    "Method",
    "ABLATIONS",
    "PAIRS",
    "PAPER",
    "TRAIN_LIBRARY",
    "ci95",
    "t_quantile",
    "summarize",
    "play_policies",
    "play_network",
    "play_board",
    "Harness",
    "checkpoint_name",
    "write_tables",
    "write_figures",
    "board_figure",
    "reproduce",
    "rewrite",
    "cli_reproduce",
]
