"""The lab's shared objects: catalog, sessions, leaderboard and the Viser view, created in the
FastAPI lifespan (``app/main.py``: :meth:`Lab.start`, then the view) and stopped there
(:meth:`Lab.stop`). Every session (REST, game board, Viser tab) is built by
:meth:`Lab.build_session`.

Why this file is long: :class:`Lab` is the one owner of the lab's shared objects and their life
cycle (start, build a session, stop), so every router and the Viser view reach them through it;
the logic stays in the library and in :mod:`app.sessions`."""

from __future__ import annotations

import functools
import importlib.util
import logging
import secrets
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from orepack.errors import OrepackError
from orepack.ores import Library, resolve_instance

from . import costs
from .boards import Board
from .catalog import HUMAN, Catalog
from .errors import LabStartupError, Unavailable
from .policy_workers import PolicyPool
from .session_store import Reservation, SessionStore
from .sessions import Game, Session
from .settings import LabSettings
from .store import GameRecord, Leaderboard, UserLibrary
from .studies import Studies

if TYPE_CHECKING:
    from .view import LabViser

__all__ = ["Lab", "LabStartupError", "Setup"]

log = logging.getLogger("orepack.lab")


@dataclass(frozen=True)
class Setup:
    """What a create builds, resolved (:meth:`Lab.resolve`) and, from :meth:`Lab.plan`,
    charged (``cost``, ``what`` names it in messages): nothing is built yet."""

    lib: Library
    instance: str | None
    size: tuple[int, int]
    mode: str
    policy: str | None
    search: int = 0
    cost: costs.Cost = costs.Cost(0, 0.0)
    what: str = "a session"


def set_torch_threads(n: int) -> None:
    """Set torch's intra-op thread count for this process (once, when the lab starts). torch
    keeps the count per OpenMP thread: every thread started later (the stepping threads,
    Viser's) reads this value when it first runs an op. Also the inter-op pool when it has
    not started yet."""
    import torch

    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(n)
    except RuntimeError:  # already set or the pool already runs: only settable once
        pass


class Lab:
    """Everything one running lab holds.

    Args:
        settings: the lab's settings.
    """

    def __init__(self, settings: LabSettings):
        self.settings = settings
        self.user_library = UserLibrary(
            settings.user_library_path, db_path=settings.db_path, max_ores=settings.max_user_ores
        )
        self.catalog = Catalog(self.user_library, settings.checkpoints_dir)
        self.sessions = SessionStore(
            settings.max_sessions,
            settings.max_sessions_per_client,
            settings.session_idle_s,
            budget_bytes=settings.memory_budget_bytes,
            max_per_address=settings.max_sessions_per_address,
            game_keep_s=settings.game_keep_s,
            game_abandon_s=settings.game_abandon_s,
        )
        self.leaderboard: Leaderboard | None = None
        self.studies: Studies | None = None  # game records, analyses, studies (same database)
        self.viser: LabViser | None = None  # set by the lifespan when the view starts
        self.viser_error: str | None = None
        self.started_at: float | None = None
        self.bound_port: int | None = None  # the FastAPI port (set by run_lab)
        self._limiter: Any = None
        self._large_limiter: Any = None
        self.policy_pool: PolicyPool | None = None  # decisions in worker processes (start)
        self._worker_limiters: list[Any] = []  # one per policy worker (limiter_for)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Open the database and probe the policies (the Viser view is started by the
        lifespan in ``app/main.py`` and handed to :attr:`viser`)."""
        t = time.perf_counter()
        set_torch_threads(self.settings.torch_threads)
        n = self.settings.policy_processes
        if n:
            # and one worker for the boards of big bins (PolicyPool.board's ``large``)
            self.policy_pool = PolicyPool(
                n, self.settings.torch_threads, self.settings.policy_timeout_s, large_workers=1
            )
        self.settings.data_dir.mkdir(parents=True, exist_ok=True)
        self.leaderboard = Leaderboard(self.settings.db_path)
        self.studies = Studies(self.settings.db_path)
        self.catalog.probe_policies()
        if self.policy_pool is not None:
            self.policy_pool.ping()  # every worker up (they start while the policies probe)
        self.started_at = time.time()
        log.info("lab ready in %.2f s", time.perf_counter() - t)

    def stop(self) -> None:
        if self.viser is not None:
            self.viser.stop()
            self.viser = None
        jobs = getattr(self, "_analysis_jobs", None)  # app/analysis_jobs.jobs_of
        if jobs is not None:
            jobs.close()
        self.sessions.clear()
        if self.policy_pool is not None:
            self.policy_pool.close()
            self.policy_pool = None
        if self.leaderboard is not None:
            self.leaderboard.close()
            self.leaderboard = None
        if self.studies is not None:
            self.studies.close()
            self.studies = None

    @property
    def limiter(self) -> Any:
        """The ``anyio.CapacityLimiter`` of the stepping threads (made on first use, inside the
        server's event loop)."""
        if self._limiter is None:
            import anyio

            self._limiter = anyio.CapacityLimiter(self.settings.step_workers)
        return self._limiter

    @property
    def large_limiter(self) -> Any:
        """The limiter of work on large bins (``settings.large_step_workers`` threads)."""
        if self._large_limiter is None:
            import anyio

            self._large_limiter = anyio.CapacityLimiter(self.settings.large_step_workers)
        return self._large_limiter

    # ------------------------------------------------------------------ info
    @staticmethod
    def perception_available() -> bool:
        return importlib.util.find_spec("orepack.perception") is not None

    @staticmethod
    def simulator_status() -> str | None:
        """None when ``orepack.sim.SimSession`` can be imported, else why not."""
        try:
            from orepack import sim
        except Exception as e:  # a half-written module must not break the lab
            return f"orepack.sim does not import ({e.__class__.__name__}: {e})"
        if not hasattr(sim, "SimSession"):
            return "orepack.sim has no SimSession yet"
        return None

    def default_search(self, policy: str | None, mode: str, size: tuple[int, int]) -> int:
        """The search a create that leaves it out gets: ``settings.default_search`` for the
        agent (``policy``, or the default player when None) where its decision with that
        search fits ``settings.default_search_ms`` on a bin of ``size`` by :mod:`app.costs`
        (by the model, bins up to 3 600 cells: library 2's 60x60 included), else 0 (and 0
        for any other policy, which has no search)."""
        s = self.settings
        if (policy or self.default_policy(mode)) != "agent" or not s.default_search:
            return 0
        ms = costs.policy_cost("agent", s.default_search).decision_ms(*size)
        return s.default_search if ms <= s.default_search_ms else 0

    def default_policy(self, mode: str) -> str:
        """The embedded after-state agent when it loads (with its search where it fits,
        :meth:`default_search`), then the paper's learners, else the best search heuristic."""
        prefs = (
            ("agent", "mwrl", "ppo", "expectimax-contact", "greedy-contact")
            if mode == "op1s"
            else ("agent", "ppo", "mwrl", "lookahead-contact", "greedy-contact")
        )
        for name in prefs:
            info = self.catalog.policies.get(name)
            if info and info.available and mode in info.modes:
                return name
        return "greedy-contact"

    def info(self) -> dict[str, Any]:
        s = self.settings
        return {
            "viser_port": self.viser.port if self.viser else None,
            "viser_error": self.viser_error,
            "perception": self.perception_available(),
            "simulator": self.simulator_status() is None,
            "simulator_reason": self.simulator_status(),
            "default_policy": {m: self.default_policy(m) for m in ("op1s", "op2s")},
            # a create without "search" plays the agent with this search where it fits
            "default_search": {"search": s.default_search, "budget_ms": s.default_search_ms},
            "limits": {
                "max_upload_bytes": s.max_upload_bytes,
                "max_image_side": s.max_image_side,
                "max_sessions": s.max_sessions,
                "max_sessions_per_client": s.max_sessions_per_client,
                "session_idle_s": s.session_idle_s,
                "max_sessions_per_address": s.max_sessions_per_address,
                "game_keep_s": s.game_keep_s,
                "game_abandon_s": s.game_abandon_s,
                "max_request_bytes": s.max_request_bytes,
                "max_decision_s": s.max_decision_s,
                "request_timeout_s": s.request_timeout_s,
            },
            "sessions": len(self.sessions),
        }

    # ------------------------------------------------------------------ sessions and games
    def resolve(
        self, library: Any, instance: Any, bin: Any
    ) -> tuple[Library, str | None, tuple[int, int]]:
        """``(library, instance id, (L, W))`` of a setup, by :func:`orepack.ores.resolve_instance`
        (the one place the rules live: the instance belongs to the library, the bin holds its
        ores). Cheap: nothing is built.

        Raises:
            OrepackError: unknown library or instance, a malformed or too small bin.
        """
        lib = self.catalog.library(library)
        if instance is not None and not isinstance(instance, str):
            raise OrepackError("'instance' must be a string or null")
        if bin is not None and not isinstance(bin, str):
            raise OrepackError("'bin' must be a string LxW or null")
        inst = self.catalog.instances.get(instance, instance) if instance else None
        lib, _pool, size, iid = resolve_instance(lib, inst, bin or None)
        return lib, iid, size

    def plan(
        self,
        library: Any,
        instance: Any,
        bin: Any,
        mode: str,
        policy: str | None,
        search: int | None = 0,
        game: bool = False,
    ) -> Setup:
        """A setup resolved and charged, nothing built (microseconds): the routes plan before
        their create waits for a stepping thread, so a refusal never queues.

        Args:
            library, instance, bin: what is packed (see :meth:`resolve`).
            mode: ``op1s`` or ``op2s``.
            policy: a policy name, a checkpoint file, ``human``, or None for the default.
            search: the agent's decision-time search over its top N candidates (0: none;
                None: the lab's default, :meth:`default_search`).
            game: a game (a human board beside the policy's) instead of one session.

        Raises:
            OrepackError: unknown library or instance, a bad bin, a game without a policy.
            TooLarge: over ``settings.max_request_bytes`` or ``settings.max_decision_s``, or
                over the whole memory budget (413).
        """
        if game and (policy or self.default_policy(mode)) == HUMAN:
            raise OrepackError("the agent of a game needs a policy, not 'human'")
        lib, iid, size = self.resolve(library, instance, None if game else bin)
        if search is None:
            search = self.default_search(policy, mode, size)
        what = f"a {size[0]}x{size[1]} {'game' if game else 'session'}"
        boards = [(HUMAN, 0), (policy, search)] if game else [(policy, search)]
        cost = self.charge(boards, mode, size, what)
        self.sessions.check_fits(cost.bytes, what)
        return Setup(lib, iid, size, mode, policy, int(search or 0), cost, what)

    def build_session(
        self,
        owner: str,
        library: Any,
        instance: Any,
        bin: Any,
        mode: str,
        policy: str | None,
        seed: int | None,
        search: int = 0,
    ) -> Session:
        """A new session (env + policy) for a setup, not held in the store nor charged
        (:meth:`new_session` holds one, :meth:`view_session` charges a Viser tab's).

        Args:
            owner: client id the session belongs to.
            library, instance, bin, mode, policy, search: the setup (:meth:`plan`).
            seed: seed of the ore stream (random when None).
        """
        lib, iid, size = self.resolve(library, instance, bin)
        return self._build(owner, Setup(lib, iid, size, mode, policy, search), seed)

    def charge(
        self, boards: list[tuple[str | None, int]], mode: str, size: tuple[int, int], what: str
    ) -> costs.Cost:
        """What these boards (``(policy or None for the default, search)`` each) on a bin of
        ``size`` cost (:mod:`app.costs`), refused before anything is built when one request
        may not cost that much.

        Raises:
            TooLarge: over ``settings.max_request_bytes`` or ``settings.max_decision_s`` (413).
        """
        s = self.settings
        named = [(p or self.default_policy(mode), int(n or 0)) for p, n in boards]
        return costs.check(named, *size, s.max_request_bytes, s.max_decision_s, what)

    def new_session(
        self, owner: str, setup: Setup, seed: int | None, address: str | None = None
    ) -> Session:
        """Build the session of a :meth:`plan` and hold it for ``owner`` (from network
        ``address``). It is charged by :mod:`app.costs` (the plan's cost) and its room (a
        slot and its memory) is reserved before anything is built, so a refusal costs
        nothing.

        Raises:
            LabFull: no room can be made (429; :class:`app.session_store.SessionStore`).
            TooLarge: this setup costs more than one request may, or more than the whole
                budget (413).
        """
        with self.sessions.reserve(owner, setup.cost.bytes, setup.what, address) as r:
            s = self._build(owner, setup, seed)
            r.hold(s)
        return s

    def view_session(
        self, owner: str, setup: Setup, seed: int | None
    ) -> tuple[Session, Reservation]:
        """A Viser tab's session of a :meth:`plan`, charged and held against the budget like
        a REST session until the tab lets go of it (:meth:`SessionStore.release` of the
        returned room).

        Raises:
            LabFull: as :meth:`new_session`.
        """
        room = self.sessions.hold(owner, setup.cost.bytes, setup.what, address="viser")
        try:
            s = self._build(owner, setup, seed)
        except BaseException:
            self.sessions.release(room)
            raise
        return s, room

    def new_game(
        self,
        owner: str,
        player: str,
        setup: Setup,
        seed: int | None,
        address: str | None = None,
        seed_shown: bool | None = None,
    ) -> Game:
        """Build the game of a :meth:`plan` (``game=True``): a human and an agent board on the
        same ore stream, held for ``owner``. ``seed_shown``: whether the players may see the
        seed before the end (default: when they chose it; a study's seed is the
        experimenter's and stays hidden).

        Raises:
            LabFull, TooLarge: as :meth:`new_session`.
        """
        chosen = seed is not None if seed_shown is None else seed_shown
        seed = secrets.randbelow(2**31) if seed is None else int(seed)
        with self.sessions.reserve(owner, setup.cost.bytes, setup.what, address) as r:
            human = self._build(owner, setup, seed, HUMAN)
            agent = self._build(owner, setup, seed)
            g = Game(
                human,
                agent,
                player,
                owner,
                max_agent_steps=self.settings.max_player_steps,
                seed_chosen=chosen,
            )
            r.hold(g)
        self.record_if_finished(g)
        return g

    def _build(
        self, owner: str, setup: Setup, seed: int | None, policy: str | None = None
    ) -> Session:
        """The session of ``setup`` (``policy``: another player on it, the human of a game)."""
        seed = secrets.randbelow(2**31) if seed is None else int(seed)
        name = policy or setup.policy or self.default_policy(setup.mode)
        search = 0 if policy is not None else setup.search
        if search and name == HUMAN:
            raise OrepackError("search is for the policy 'agent', not 'human'")
        lib, iid, size, mode = setup.lib, setup.instance, setup.size, setup.mode
        env = (lib, iid, size, mode)
        if name == HUMAN:
            board: Any = Board(*env)
        elif self.policy_pool is None:
            board = Board(*env, self.catalog.make(name, lib, mode, size, search, iid))
        else:  # the env and the policy in a worker process (app/policy_workers.py)
            make = functools.partial(self.policy_pool.board, env, large=self.is_large(size))
            board = self.catalog.make(name, lib, mode, size, search, iid, build=make)
        return Session(lib, iid, mode, board, name, seed, owner, search=search)

    def is_large(self, bin_size: tuple[int, int]) -> bool:
        """A big bin (``settings.large_bin_cells`` cells or more): it steps on its own limiter,
        and its board on the big bins' worker."""
        return bin_size[0] * bin_size[1] >= self.settings.large_bin_cells

    def limiter_for(self, bin_size: tuple[int, int] | None, worker: int | None = None) -> Any:
        """The limiter for work on a bin of this size: bins of at least
        ``settings.large_bin_cells`` cells step on their own limiter, so they never hold
        every thread while small sessions wait behind them; a session whose policy decides
        in policy worker ``worker`` steps on that worker's limiter
        (``settings.policy_worker_threads``), so it never waits behind another worker's
        sessions while its own worker idles; the rest on the shared one."""
        if bin_size is not None and self.is_large(bin_size):
            return self.large_limiter
        if worker is not None and self.policy_pool is not None:
            while len(self._worker_limiters) <= worker:
                import anyio

                self._worker_limiters.append(
                    anyio.CapacityLimiter(self.settings.policy_worker_threads)
                )
            return self._worker_limiters[worker]
        return self.limiter

    def record_if_finished(self, g: Game) -> None:
        """Write a finished game to the leaderboard once."""
        if not g.done or g.recorded:
            return
        if self.leaderboard is None:
            raise Unavailable("the leaderboard is not open")
        h, a = g.human, g.agent
        if self.studies is not None:  # its moves first: a game on the leaderboard has them
            self.studies.record_game(g)
        self.leaderboard.add(
            GameRecord(
                id=g.id,
                player=g.player,
                library=h.library.name,
                instance=h.instance,
                bin=f"{h.bin[0]}x{h.bin[1]}",
                mode=h.mode,
                policy=a.label,
                seed=h.seed,
                human_pd=float(h.info["pd"]),
                agent_pd=float(a.info["pd"]),
                human_placed=int(h.info["placed"]),
                agent_placed=int(a.info["placed"]),
                human_misfits=int(h.info["misfits"]),
                agent_misfits=int(a.info["misfits"]),
                finished_at=time.time(),
            )
        )
        g.recorded = True
