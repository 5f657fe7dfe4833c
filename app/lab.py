"""The lab's shared objects: catalog, sessions, leaderboard, Viser view and simulator, created
in the FastAPI lifespan (:meth:`Lab.start`) and stopped there (:meth:`Lab.stop`)."""

from __future__ import annotations

import importlib.util
import logging
import secrets
import time
from typing import Any

import torch

from orepack.errors import OrepackError

from .catalog import HUMAN, Catalog
from .errors import LabStartupError, Unavailable
from .sessions import Game, Session, SessionStore
from .settings import LabSettings
from .store import GameRecord, Leaderboard, UserLibrary

__all__ = ["Lab", "LabStartupError"]

log = logging.getLogger("orepack.lab")


class Lab:
    """Everything one running lab holds.

    Args:
        settings: the lab's settings.
    """

    def __init__(self, settings: LabSettings):
        self.settings = settings
        self.user_library = UserLibrary(settings.user_library_path)
        self.catalog = Catalog(self.user_library, settings.checkpoints_dir)
        self.sessions = SessionStore(
            settings.max_sessions, settings.max_sessions_per_client, settings.session_idle_s
        )
        self.leaderboard: Leaderboard | None = None
        self.viser: Any = None  # app.viser_view.LabViser when started
        self.viser_error: str | None = None
        self.started_at: float | None = None
        self.bound_port: int | None = None  # the FastAPI port (set by run_lab)
        self._limiter: Any = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Open the database, probe the policies, start the Viser view.

        Raises:
            LabStartupError: the Viser port is taken.
        """
        t = time.perf_counter()
        # Many request threads step small tensors at once; intra-op threads only contend.
        torch.set_num_threads(1)
        self.settings.data_dir.mkdir(parents=True, exist_ok=True)
        self.leaderboard = Leaderboard(self.settings.db_path)
        self.catalog.probe_policies()
        if self.settings.viser:
            from .viser_view import LabViser

            self.viser = LabViser(self)
            try:
                self.viser.start(self.settings.host, self.settings.viser_port)
            except BaseException:
                self.viser = None
                self.leaderboard.close()
                raise
        self.started_at = time.time()
        log.info("lab ready in %.2f s", time.perf_counter() - t)

    def stop(self) -> None:
        if self.viser is not None:
            self.viser.stop()
            self.viser = None
        self.sessions.clear()
        if self.leaderboard is not None:
            self.leaderboard.close()
            self.leaderboard = None

    @property
    def limiter(self) -> Any:
        """The ``anyio.CapacityLimiter`` of the stepping threads (made on first use, inside the
        server's event loop)."""
        if self._limiter is None:
            import anyio

            self._limiter = anyio.CapacityLimiter(self.settings.step_workers)
        return self._limiter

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

    def default_policy(self, mode: str) -> str:
        """The embedded learned model for the mode when it loads, else the best heuristic."""
        prefs = ("mwrl", "ppo", "greedy-reward") if mode == "op1s" else ("ppo", "mwrl", "lookahead")
        for name in prefs:
            info = self.catalog.policies.get(name)
            if info and info.available and mode in info.modes:
                return name
        return "greedy-reward"

    def info(self) -> dict[str, Any]:
        s = self.settings
        return {
            "viser_port": self.viser.port if self.viser else None,
            "viser_error": self.viser_error,
            "perception": self.perception_available(),
            "simulator": self.simulator_status() is None,
            "simulator_reason": self.simulator_status(),
            "default_policy": {m: self.default_policy(m) for m in ("op1s", "op2s")},
            "limits": {
                "max_upload_bytes": s.max_upload_bytes,
                "max_image_side": s.max_image_side,
                "max_sessions": s.max_sessions,
                "max_sessions_per_client": s.max_sessions_per_client,
                "session_idle_s": s.session_idle_s,
            },
            "sessions": len(self.sessions),
        }

    # ------------------------------------------------------------------ sessions and games
    def new_session(
        self,
        owner: str,
        library: str,
        instance: str | None,
        bin: str | None,
        mode: str,
        policy: str | None,
        seed: int | None,
    ) -> Session:
        lib = self.catalog.library(library)
        inst = self.catalog.instance(library, instance)
        seed = secrets.randbelow(2**31) if seed is None else int(seed)
        name = policy or self.default_policy(mode)
        pol = None
        if name != HUMAN:
            L, W = _bin_of(lib, inst, bin)
            pol = self.catalog.make(name, lib, mode, (L, W))
        s = Session(lib, inst.id if inst else None, mode, pol, name, seed, owner, bin=_parsed(bin))
        self.sessions.add(s)
        return s

    def new_game(
        self,
        owner: str,
        player: str,
        library: str,
        instance: str | None,
        mode: str,
        policy: str | None,
        seed: int | None,
    ) -> Game:
        lib = self.catalog.library(library)
        inst = self.catalog.instance(library, instance)
        seed = secrets.randbelow(2**31) if seed is None else int(seed)
        name = policy or self.default_policy(mode)
        if name == HUMAN:
            raise OrepackError("the agent of a game needs a policy, not 'human'")
        L, W = _bin_of(lib, inst, None)
        pol = self.catalog.make(name, lib, mode, (L, W))
        iid = inst.id if inst else None
        human = Session(lib, iid, mode, None, HUMAN, seed, owner)
        agent = Session(lib, iid, mode, pol, name, seed, owner)
        g = Game(human, agent, player, owner, max_agent_steps=self.settings.max_player_steps)
        self.sessions.add(g)
        self.record_if_finished(g)
        return g

    def record_if_finished(self, g: Game) -> None:
        """Write a finished game to the leaderboard once."""
        if not g.done or g.recorded:
            return
        if self.leaderboard is None:
            raise Unavailable("the leaderboard is not open")
        h, a = g.human, g.agent
        self.leaderboard.add(
            GameRecord(
                id=g.id,
                player=g.player,
                library=h.library.name,
                instance=h.instance,
                bin=f"{h.bin[0]}x{h.bin[1]}",
                mode=h.mode,
                policy=a.policy_name,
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


def _parsed(bin: str | None) -> tuple[int, int] | None:
    if bin is None or bin == "":
        return None
    from orepack.ores import parse_bin

    return parse_bin(bin)


def _bin_of(lib, inst, bin: str | None) -> tuple[int, int]:
    b = _parsed(bin)
    if b is not None:
        return b
    if inst is not None:
        return inst.bin
    return lib.default_bin
