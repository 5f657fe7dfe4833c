"""``orepack reproduce --ray``: every cell and every learner's training run as a Ray task.

The harness is the local one (:class:`~orepack.experiments.harness.Harness`); only where its work
happens changes. :func:`prefill` runs the harness in rounds in which a cell that is not
cached becomes a Ray task (its own compute function, shipped as it is) and a learner that
is not trained becomes a training task, instead of being computed on the spot; the driver
writes what the tasks return into the cache and the models folder (each file written
beside and renamed, so a run killed at any moment leaves no half file). A round submits
what it can, waits, and the next round submits what the new learners made possible (their
cells); when a round finds everything cached, the ordinary local run assembles the tables
from the cache, so the cell cache and ``results.json`` are those of a local run.

Decision times (a measurement at batch 1) are left to that final local pass.
"""

from __future__ import annotations

import functools
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .._jsonio import atomic_path
from ..distributed import require_ray
from ..errors import OrepackError
from .harness import Harness, checkpoint_name
from .profiles import ABLATIONS, METHODS, Profile

__all__ = ["prefill", "RayHarness", "TASK_RETRIES"]

TASK_RETRIES = 2
"""times Ray reruns a task whose worker died (then the run stops, see RayHarness.drain)"""


class _NotYet(Exception):
    """A learner this cell needs is being trained (in this round)."""


class _Pending(dict):
    """Stands for a cell that is being computed: every statistic reads as 0 (the usual ones
    are real keys, so a copy such as ``{**cell, "note": ...}`` keeps them)."""

    _ZERO = ("mean", "std", "ci95", "placed_mean", "misfits_mean", "dangerous_rate", "solve_s")

    def __init__(self) -> None:
        super().__init__({k: 0.0 for k in self._ZERO}, n=0, pd=[], dangerous=0, steps=0)

    def __missing__(self, key: str) -> Any:
        return 0


def _as_task(fn: Callable) -> Any:
    """``fn`` as a Ray task with ``TASK_RETRIES`` retries, made once (Ray then ships the
    function once, not once per cell)."""
    return _remote(fn, TASK_RETRIES)


@functools.cache
def _remote(fn: Callable, retries: int) -> Any:
    return require_ray().remote(num_cpus=1, max_retries=retries)(fn)


def _cell_task(compute: Callable[[], dict]) -> dict:
    import torch

    torch.set_num_threads(1)  # as the local harness
    return compute()


def _train_task(h: Harness, algo: str, mode: str, library: str, net: dict | None) -> dict:
    """Train in a scratch folder of the worker; returns ``{file name: bytes}``."""
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="orepack-train-") as d:
        h.train_learner(algo, mode, library, net, Path(d))
        return {p.name: p.read_bytes() for p in Path(d).iterdir() if p.is_file()}


class RayHarness(Harness):
    """The harness whose missing cells and learners become Ray tasks (see the module doc)."""

    def __init__(self, profile: Profile, out: Path, log: Callable[[str], None] | None = None):
        super().__init__(profile, out, log)
        # the rounds' own cell lines would show pending cells as zeros: only ours are shown
        self.say, self.log = self.log, lambda m: None
        self._pending: dict[Any, tuple[str, Callable[[Any], None]]] = {}
        self._submitted: set[str] = set()

    def __getstate__(self) -> dict:
        # what a task needs of the harness: the profile and the paths, not the Ray state
        d = dict(self.__dict__)
        d.update(_pending={}, _submitted=set(), _policies={}, log=None, say=None)
        return d

    # ------------------------------------------------------------------ submitting
    def _submit(self, what: str, ref: Any, done: Callable[[Any], None]) -> None:
        self._submitted.add(what)
        self._pending[ref] = (what, done)

    def _cached(self, key: dict, compute: Callable[[], dict]) -> dict:
        value = self.read_cell(key)
        if value is not None:
            return value
        what = str(self.cell_path(key))
        if what not in self._submitted:
            ref = _as_task(_cell_task).remote(compute)
            self._submit(what, ref, lambda v, key=key: self.write_cell(key, v))
        return _Pending()

    def checkpoint(self, algo: str, mode: str, library: str, net: dict | None = None) -> Path:
        name = checkpoint_name(algo, mode, library, net)
        if (self.models / f"{name}.json").exists():
            return super().checkpoint(algo, mode, library, net)
        if name not in self._submitted:
            self.say(f"training {name} for {self.p.train_steps[library]} steps on Ray ...")
            ref = _as_task(_train_task).remote(self, algo, mode, library, net)
            self._submit(name, ref, self._write_model)
        raise _NotYet(name)

    def _write_model(self, files: dict[str, bytes]) -> None:
        self.models.mkdir(parents=True, exist_ok=True)
        # the JSON last: its presence is what says "trained" (Harness.checkpoint)
        for fname in sorted(files, key=lambda f: f.endswith(".json")):
            with atomic_path(self.models / fname) as tmp:
                tmp.write_bytes(files[fname])

    # ------------------------------------------------------------------ cells that wait
    def online_cell(self, m: Any, table: str, iid: str) -> dict | None:
        try:
            return super().online_cell(m, table, iid)
        except _NotYet:
            return _Pending()

    def ablation(self) -> tuple[dict, dict]:
        try:
            return super().ablation()
        except _NotYet:  # submit the other variants' trainings in this round too
            mw = next(m for m in METHODS if m.key == "mwrl")
            for variant, net in ABLATIONS.items():
                if self.p.ablations is None or variant in self.p.ablations:
                    try:
                        self.learned_policy(mw, "library1", net or None)
                    except _NotYet:
                        pass
            return {}, {}

    def decision_ms(self, m: Any, iid: str) -> float | None:
        return None  # measured by the final local pass

    # ------------------------------------------------------------------ waiting
    def drain(self) -> None:
        """Wait for this round's tasks, storing each result as it arrives.

        Raises:
            OrepackError: some tasks failed (after Ray's retries); the others are stored.
        """
        ray = require_ray()
        failed: list[str] = []
        stored = 0
        while self._pending:
            (ref,), _ = ray.wait(list(self._pending), num_returns=1)
            what, done = self._pending.pop(ref)
            try:
                value = ray.get(ref)
            except ray.exceptions.RayError as e:
                msg = str(e).strip().splitlines()
                failed.append(f"{Path(what).name}: {msg[-1] if msg else type(e).__name__}")
                continue
            done(value)
            stored += 1
        if failed:
            raise OrepackError(
                f"reproduce --ray: {len(failed)} task(s) failed (first: {failed[0]}); "
                f"{stored} results were cached, rerun the command to resume"
            )


def prefill(profile: Profile, out: Path, log: Callable[[str], None] | None = None) -> int:
    """Compute every missing cell and learner of ``profile`` on the connected Ray cluster.

    Returns:
        The number of rounds that submitted work.
    """
    h = RayHarness(profile, out, log)
    rounds = 0
    while True:
        h.run()
        if not h._pending:
            return rounds
        rounds += 1
        h.say(f"round {rounds}: {len(h._pending)} Ray tasks ...")
        h.drain()
        h._policies.clear()  # new learners: load them afresh next round
