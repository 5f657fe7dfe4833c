"""Analyses of finished games in the background (:mod:`orepack.analysis` on the records of
:mod:`app.studies`), one game at a time. With policy workers (the default on two cores or
more) an analysis runs in a process of its own at the lowest CPU priority
(:class:`app.policy_workers.BackgroundWorker`, ``nice`` 19), so it takes only the CPU the
players' steps leave; without, each chunk of moves is one piece of the lab's work
(:func:`app.deps.blocking`: the stepping threads, or the large-bin limiter with its duty
cycle) and takes turns with the players' moves. Done analyses are cached in the database;
the progress of a running one is held here (a restart forgets it, and the next request
starts it again)."""

from __future__ import annotations

import asyncio
import collections
import functools
import json
import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from orepack.analysis import AnalysisConfig, GameAnalysis
from orepack.errors import OrepackError
from orepack.nfm import canonical_rotations, landing_np
from orepack.ores import Library, parse_bin

from .errors import Conflict, LabFull, NotFound, TooLarge, Unavailable
from .policy_workers import BackgroundWorker
from .sessions import _ore_json, _rows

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
    background: bool | None = None
    """analyses in a process of their own at CPU priority ``nice`` (None: when the lab runs
    policy workers); false, in the lab's process on its stepping threads"""
    nice: int = Field(19, ge=0, le=19)
    """how much lower the background process's CPU priority is than the lab's"""
    timeout_s: float = Field(3600.0, gt=0)
    """one chunk of an analysis may take this long in the background process (a busy
    machine gives it little CPU); over it the process is replaced and the analysis fails"""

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
        self._retrying: asyncio.Semaphore | None = None  # made in the server's loop
        self._retry_waiting = 0
        self._background: BackgroundWorker | None = None  # background_worker()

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

    def background_worker(self) -> BackgroundWorker | None:
        """The low-priority process analyses run in (started with the first), or None when
        they run in the lab's process (``settings.background``)."""
        on = self.settings.background
        if on is None:
            on = getattr(self.lab, "policy_pool", None) is not None
        if on and self._background is None:
            s = self.settings
            threads = self.lab.settings.torch_threads
            self._background = BackgroundWorker(threads, s.nice, s.timeout_s)
        return self._background if on else None

    def close(self) -> None:
        """Stop the background process (the lab stops)."""
        if self._background is not None:
            self._background.close()
            self._background = None

    async def _run(self, job: Job) -> None:
        import anyio

        from .deps import blocking

        lab = self.lab
        job.status = "running"
        try:
            rec = lab.studies.game(job.game_id) if lab.studies is not None else None
            if rec is None:
                raise Unavailable("the game's record is gone")
            size, build = self._builder(rec)
            bg = self.background_worker()
            chunk = self.settings.chunk
            if bg is None:  # each chunk one piece of the lab's work, in turn with the moves
                ga: Any = await blocking(lab, build, bin_size=size)
                step = functools.partial(blocking, lab, ga.step, chunk, bin_size=size)
            else:  # at low priority: no stepping thread, only the CPU the players leave
                ga = await anyio.to_thread.run_sync(bg.analysis, *build.args)
                step = functools.partial(anyio.to_thread.run_sync, ga.step, chunk)
            while not ga.finished:
                job.moves += await step()
                job.done = len(job.moves)
            result = await anyio.to_thread.run_sync(ga.result)
            if lab.studies is not None:
                lab.studies.save_analysis(job.game_id, result)
            self.jobs.pop(job.game_id, None)
        except OrepackError as e:
            job.status, job.error = "failed", str(e)
        except Exception as e:  # a bug must not stop the queue
            log.exception("analysis of %s failed", job.game_id)
            job.status, job.error = "failed", f"the analysis failed ({e.__class__.__name__})"

    def _builder(self, rec: dict[str, Any]) -> tuple[tuple[int, int], Any]:
        """The bin of a game record and a function that builds its :class:`GameAnalysis`
        (the lab's analysis settings)."""
        size = parse_bin(rec["bin"])
        lib = (
            Library.from_json(json.loads(rec["library_json"]))
            if rec["library_json"]
            else self.lab.catalog.library(rec["library"])
        )
        actions = [int(p["action"]) for p in rec["human"]["placements"]]
        # a partial: its ``args`` build the same analysis in the background process
        args = (lib, rec["instance"], size, rec["mode"], rec["seed"], actions)
        return size, functools.partial(GameAnalysis, *args, self.settings.config())

    # ------------------------------------------------------------------ retry a move
    async def _at_move(self, rec: dict[str, Any], move: int, then: Any) -> Any:
        """``then(analysis)`` on the state before the player's move ``move`` of a game
        record, as one piece of the lab's work; at most one retry runs at a time and
        ``max_queue`` wait (more: 429).

        Raises:
            NotFound: the game has no move ``move``. LabFull: too many waiting."""
        n = len(rec["human"]["placements"])
        if not 0 <= move < n:
            raise NotFound(f"game {rec['id']!r} has {n} moves of the player (0..{n - 1})")
        if self._retrying is None:
            self._retrying = asyncio.Semaphore(1)
        if self._retry_waiting >= self.settings.max_queue:
            raise LabFull(
                f"{self._retry_waiting} retries are waiting (at most {self.settings.max_queue}); "
                "try again shortly"
            )
        from .deps import blocking

        size, build = self._builder(rec)

        def work() -> Any:
            ga = build()
            ga.seek(move)
            return then(ga)

        self._retry_waiting += 1
        try:
            async with self._retrying:
                return await blocking(self.lab, work, bin_size=size)
        finally:
            self._retry_waiting -= 1

    async def move_state(self, rec: dict[str, Any], move: int) -> dict[str, Any]:
        """The state before the player's move ``move`` (docs/lab.md, *Retry a move*): the
        bin, the ore (and in OP-2s the known next ore), the mask and every landing row, so a
        page previews a placement without packing rules; ``played`` the move made."""

        def then(ga: GameAnalysis) -> dict[str, Any]:
            p = rec["human"]["placements"][move]
            obs, info = ga.obs, ga.info
            L, W = ga.env.bin_size
            op2s = rec["mode"] == "op2s"
            return {
                "game": rec["id"],
                "move": move,
                "moves": len(rec["human"]["placements"]),
                "bin_size": [L, W],
                "bin": _rows(obs["bin"] > 0.5),
                "placements": rec["human"]["placements"][:move],
                "ore": _ore_json(info["ore"], info["ore_matrix"]),
                "next_ore": _ore_json(info["next_ore"], info["next_ore_matrix"]) if op2s else None,
                "mask": [bool(v) for v in info["action_mask"]],
                "landing": landing_np(obs["nfm"]).tolist(),
                "pd": round(float(info["pd"]), 6),
                "played": {k: p[k] for k in ("rotation", "column", "row", "cells")},
            }

        return await self._at_move(rec, move, then)

    async def retry(self, rec: dict[str, Any], move: int, rotation: int, column: int) -> dict:
        """Another placement of move ``move``'s ore graded by the search
        (:meth:`orepack.analysis.GameAnalysis.retry`). A rotation equal to an earlier one
        is played as that one (the mask's rule, as in a game).

        Raises:
            Conflict: the column is outside the bin, or the ore does not fit there."""

        def then(ga: GameAnalysis) -> dict[str, Any]:
            W = ga.env.bin_size[1]
            if column >= W:
                raise Conflict(f"column {column} out of range 0..{W - 1} for this {W}-column bin")
            k = int(canonical_rotations(np.asarray(ga.info["ore_matrix"]))[rotation])
            a = k * W + column
            if not bool(ga.info["action_mask"][a]):
                raise Conflict(
                    f"the ore does not fit at rotation {rotation}, column {column} of this state"
                )
            return {"game": rec["id"]} | ga.retry(a)

        return await self._at_move(rec, move, then)


def jobs_of(lab: Any) -> AnalysisJobs:
    """The lab's analysis queue (made on first use, in the server's event loop)."""
    j = getattr(lab, "_analysis_jobs", None)
    if j is None:
        j = lab._analysis_jobs = AnalysisJobs(lab)
    return j
