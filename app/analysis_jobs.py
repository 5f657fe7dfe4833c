"""Analyses of finished games in the background (:mod:`orepack.analysis` on the records of
:mod:`app.studies`), one game at a time, each move's search scheduled as one piece of the
lab's work (:func:`app.deps.blocking`: the stepping threads, or the large-bin limiter with its
duty cycle), so an analysis takes turns with the players' moves. Done analyses are cached in
the database; the progress of a running one is held here (a restart forgets it, and the next
request starts it again)."""

from __future__ import annotations

import asyncio
import collections
import json
import logging
from dataclasses import dataclass, field
from typing import Any

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from orepack.analysis import AnalysisConfig, GameAnalysis
from orepack.errors import OrepackError
from orepack.ores import Library, parse_bin

from .errors import LabFull, TooLarge, Unavailable

__all__ = ["AnalysisSettings", "AnalysisJobs", "jobs_of"]

log = logging.getLogger("orepack.lab")


class AnalysisSettings(BaseSettings):
    """``OREPACK_LAB_ANALYSIS_<FIELD>`` variables (docs/lab.md, *Analysis*)."""

    model_config = SettingsConfigDict(env_prefix="OREPACK_LAB_ANALYSIS_")

    candidates: int = Field(4, ge=1, le=16)
    """the network's top N placements evaluated beside the player's"""
    rollouts: int = Field(16, ge=1, le=256)
    """sampled ore futures per move (the same for every placement)"""
    horizon: str = Field("auto", pattern="^(auto|end|[1-9][0-9]*)$")
    """the playouts' horizon: auto (as the agent's search), end, or a number of placements"""
    chunk: int = Field(8, ge=1, le=64)
    """moves analysed in one batch, one piece of the lab's work (fewer batched steps)"""
    max_queue: int = Field(32, ge=1)
    """analyses waiting at most; more are refused with 429"""
    max_moves: int = Field(2000, ge=1)
    """games with more human placements are not analysed (413)"""

    def config(self) -> AnalysisConfig:
        h = self.horizon if self.horizon in ("auto", "end") else int(self.horizon)
        return AnalysisConfig(candidates=self.candidates, rollouts=self.rollouts, horizon=h)


@dataclass
class Job:
    game_id: str
    status: str = "queued"  # queued, running, failed (done ones live in the database)
    done: int = 0
    total: int = 0
    error: str | None = None
    moves: list[dict[str, Any]] = field(default_factory=list)


class AnalysisJobs:
    """The analysis queue of one lab (made by :func:`jobs_of` inside the server's loop)."""

    def __init__(self, lab: Any, settings: AnalysisSettings | None = None):
        self.lab = lab
        self.settings = settings or AnalysisSettings()
        self.jobs: dict[str, Job] = {}
        self._queue: collections.deque[str] = collections.deque()
        self._task: asyncio.Task | None = None

    def job(self, game_id: str) -> Job | None:
        return self.jobs.get(game_id)

    def position(self, game_id: str) -> int:
        """How many analyses wait before this one (0: it runs or is next)."""
        try:
            return list(self._queue).index(game_id)
        except ValueError:
            return 0

    def submit(self, record: dict[str, Any]) -> Job:
        """Queue the analysis of a game record (the running or queued job if there is one).

        Raises:
            TooLarge: more human placements than ``max_moves``.
            LabFull: ``max_queue`` analyses wait already.
        """
        gid = record["id"]
        j = self.jobs.get(gid)
        if j is not None and j.status in ("queued", "running"):
            return j
        n = len(record["human"]["placements"])
        if n > self.settings.max_moves:
            raise TooLarge(
                f"this game has {n} moves; the lab analyses games of at most "
                f"{self.settings.max_moves} (OREPACK_LAB_ANALYSIS_MAX_MOVES)"
            )
        if len(self._queue) >= self.settings.max_queue:
            raise LabFull(
                f"{len(self._queue)} analyses are waiting (at most "
                f"{self.settings.max_queue}); try again shortly"
            )
        if len(self.jobs) > 4 * self.settings.max_queue:  # forget old failures
            for k in [k for k, v in self.jobs.items() if v.status == "failed"]:
                self.jobs.pop(k)
        j = Job(gid, total=n)
        self.jobs[gid] = j
        self._queue.append(gid)
        if self._task is None or self._task.done():
            self._task = asyncio.get_running_loop().create_task(self._work())
        return j

    async def _work(self) -> None:
        while self._queue:
            gid = self._queue[0]
            try:
                await self._run(self.jobs[gid])
            finally:
                self._queue.popleft()

    async def _run(self, job: Job) -> None:
        from .deps import blocking

        lab = self.lab
        job.status = "running"
        try:
            rec = lab.studies.game(job.game_id) if lab.studies is not None else None
            if rec is None:
                raise Unavailable("the game's record is gone")
            size = parse_bin(rec["bin"])
            lib = (
                Library.from_json(json.loads(rec["library_json"]))
                if rec["library_json"]
                else lab.catalog.library(rec["library"])
            )
            actions = [int(p["action"]) for p in rec["human"]["placements"]]

            def build() -> GameAnalysis:
                return GameAnalysis(
                    lib,
                    rec["instance"],
                    size,
                    rec["mode"],
                    rec["seed"],
                    actions,
                    self.settings.config(),
                )

            ga = await blocking(lab, build, bin_size=size)
            while not ga.finished:
                job.moves += await blocking(lab, ga.step, self.settings.chunk, bin_size=size)
                job.done = len(job.moves)
            result = ga.result()
            if lab.studies is not None:
                lab.studies.save_analysis(job.game_id, result)
            self.jobs.pop(job.game_id, None)
        except OrepackError as e:
            job.status, job.error = "failed", str(e)
        except Exception as e:  # a bug must not stop the queue
            log.exception("analysis of %s failed", job.game_id)
            job.status, job.error = "failed", f"the analysis failed ({e.__class__.__name__})"


def jobs_of(lab: Any) -> AnalysisJobs:
    """The lab's analysis queue (made on first use, in the server's event loop)."""
    j = getattr(lab, "_analysis_jobs", None)
    if j is None:
        j = lab._analysis_jobs = AnalysisJobs(lab)
    return j
