"""The time a ``reproduce`` run has left, from measured cell costs.

Every cell of a run is planned before it starts (:class:`PlannedCell`: its method, its work
in units, whether the cache already holds it, the learner it trains first). A cell's work is
its episodes times its bin's cells (a planner's solve: one unit, its cost is its time
limit); a learner's is its env steps. What a unit costs is measured, per method: the cells
computed so far in this run, and the seconds recorded with the cells of earlier runs in the
cache (:meth:`Harness.write_cell` keeps them beside each value). The time left is the sum,
over the cells not done, of their units times their method's seconds per unit (a method not
measured yet: the pooled rate of its kind, else of the methods with like units), plus the learners still to
train at the measured seconds per step; cells the cache holds cost nothing. Until anything
is measured there is no estimate (None). (A per-cell average, elapsed / cells done x cells
left, jumps with every cached or slow cell: cells cost from milliseconds to minutes.)"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

__all__ = ["PlannedCell", "CellCosts"]


@dataclass(frozen=True)
class PlannedCell:
    """One cell of a run's plan (in the order the run computes them)."""

    method: str
    """the method key (an ablation variant: ``mwrl-VARIANT``)"""
    kind: str
    """the method's kind (heuristic, planner, learned, ...): the fallback rate"""
    units: float
    """episodes x bin cells (a planner's solve: 1)"""
    cached: bool = False
    """the cache holds it already (costs nothing)"""
    trains: str | None = None
    """the learner it trains first (not trained yet), if any"""
    train_steps: int = 0
    """that learner's env steps"""


class CellCosts:
    """Seconds per unit measured per method and per learner step; the seconds a plan has left."""

    def __init__(self, plan: list[PlannedCell]):
        self.plan = plan
        self._kind = {c.method: c.kind for c in plan}
        self._secs: dict[str, float] = defaultdict(float)
        self._units: dict[str, float] = defaultdict(float)
        self._train_s = 0.0
        self._train_steps = 0
        self.trained: set[str] = set()
        """the learners trained in this run (their cost is spent)"""

    def cell(self, method: str, units: float, seconds: float, kind: str | None = None) -> None:
        """A cell of ``method`` computed in ``seconds`` (this run's or a cached one's)."""
        if units > 0 and seconds >= 0:
            self._secs[method] += seconds
            self._units[method] += units
            if kind is not None:
                self._kind.setdefault(method, kind)

    def training(self, steps: int, seconds: float, name: str | None = None) -> None:
        """A learner (``name``: one of this run's) trained for ``steps`` env steps in
        ``seconds``."""
        if name is not None:
            self.trained.add(name)
        if steps and steps > 0 and seconds and seconds > 0:
            self._train_steps += int(steps)
            self._train_s += float(seconds)

    def rate(self, method: str) -> float | None:
        """Seconds per unit of ``method``; until it is measured, those of the methods of its
        kind, else of every method whose units are alike (a planner's are solves, the
        others' episodes x cells), pooled."""
        if self._units.get(method):
            return self._secs[method] / self._units[method]
        kind = self._kind.get(method)
        planner = kind == "planner"
        for pick in (
            lambda m: self._kind.get(m) == kind,
            lambda m: (self._kind.get(m) == "planner") == planner,
        ):
            ms = [m for m in self._units if self._units[m] and pick(m)]
            if ms:
                return sum(self._secs[m] for m in ms) / sum(self._units[m] for m in ms)
        return None

    def seconds_left(self, done: int) -> float | None:
        """The predicted seconds of the cells after the first ``done`` (None: nothing measured
        yet to predict them from)."""
        total = 0.0
        trained = set(self.trained)
        for c in self.plan[done:]:
            if c.trains and c.trains not in trained:
                trained.add(c.trains)
                if self._train_steps == 0:
                    return None
                total += c.train_steps * self._train_s / self._train_steps
            if c.cached or c.units <= 0:
                continue
            r = self.rate(c.method)
            if r is None:
                return None
            total += r * c.units
        return total
