"""The simulated packing cell: a PyBullet Panda with a hand-eye camera packing irregular ores.

Public face:

* :class:`SimSession` -- ``reset(library, instance, policy, seed)``, ``step() -> SimStep``,
  ``link_poses()`` (every visual part with its pose, for the lab's Viser view), ``close()``.
* :class:`SimStep` -- one pick-perceive-decide-place: camera images, perceived matrices, the
  decision with its probabilities, target and achieved pose, failure, per-phase timing.
* :class:`SimConfig` -- scene, arm, camera and tolerance settings.
* :func:`run_episodes` -- N seeded episodes and their summary (what ``orepack sim`` prints).
* :func:`cli_sim` -- ``orepack sim``.

docs/sim.md explains the scene, the scale model, the loop and the numbers.
"""

from .cli import cli_sim, run_episodes
from .config import SimConfig, SimError
from .session import SimSession
from .summary import SimStep, summarize

__all__ = ["SimSession", "SimStep", "SimConfig", "SimError", "cli_sim", "run_episodes", "summarize"]
