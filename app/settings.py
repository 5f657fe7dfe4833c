"""Lab settings: one ``BaseSettings`` (environment variables ``OREPACK_LAB_*`` or arguments)."""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = [
    "LabSettings",
    "default_data_dir",
    "is_loopback",
    "PERCEIVE_UNIT_MM",
    "PERCEIVE_MARKER_MM",
]

TOKEN_PATTERN = r"^[A-Za-z0-9._~-]{8,256}$"
"""What a token may be: it travels in a cookie, a header and an address unescaped."""

PERCEIVE_UNIT_MM = 40.0
"""Default cell size of a photographed ore (the sample libraries' unit)."""
PERCEIVE_MARKER_MM = 50.0
"""Default side of the reference marker's black square (the printed marker of docs/perception.md)."""


def default_data_dir() -> Path:
    """The user's data folder for the lab (``platformdirs``): ``~/.local/share/orepack/lab`` on
    Linux, ``~/Library/Application Support/orepack/lab`` on macOS, ``%LOCALAPPDATA%`` on
    Windows. The same folder wherever the lab is started from."""
    import platformdirs

    return Path(platformdirs.user_data_dir("orepack", appauthor=False)) / "lab"


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and the loopback addresses (127.0.0.0/8, ::1)."""
    h = host.strip().strip("[]").lower()
    if h == "localhost" or h.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


class LabSettings(BaseSettings):
    """Everything the lab can be configured with. ``orepack lab`` fills host, ports, data dir
    and the token options from its flags; the rest comes from ``OREPACK_LAB_<FIELD>``
    environment variables."""

    model_config = SettingsConfigDict(env_prefix="OREPACK_LAB_", extra="ignore")

    host: str = "127.0.0.1"
    """Address both servers bind. Loopback by default; any other address needs a token
    (see ``token``) unless ``no_token`` is set."""
    port: int = Field(8000, ge=0, le=65535)
    """FastAPI port (0 = any free port)."""
    viser_port: int = Field(8080, ge=0, le=65535)
    """Viser port (0 = any free port)."""
    data_dir: Path = Field(default_factory=default_data_dir)
    """User library (``user_library.json``), leaderboard (``lab.sqlite3``), checkpoints folder.
    Default: :func:`default_data_dir`."""

    token: str | None = Field(None, pattern=TOKEN_PATTERN)
    """Access token. None: a random one is made at start when ``host`` is not loopback (and
    none is needed on loopback). Set: always required, on loopback too."""
    no_token: bool = False
    """Serve a non-loopback ``host`` without a token (anyone who can reach the port may use
    the lab; the start-up lines warn)."""
    allowed_hosts: list[str] = Field(default_factory=list)
    """Extra names the ``Host`` header may carry (besides IP addresses, ``localhost`` and this
    machine's names); ``*`` allows any. Guards against DNS rebinding."""

    viser: bool = True
    """Start the Viser view (tests of the REST API switch it off)."""
    viser_max_clients: int = Field(8, ge=1)
    """Viser tabs with their own live session; more tabs get a 'lab is full' note."""
    simulator: bool = True
    """Offer the PyBullet arm panel when ``orepack.sim`` is importable."""

    max_sessions: int = Field(256, ge=1)
    """Sessions and games held at once over all clients."""
    max_sessions_per_client: int = Field(16, ge=1)
    """Sessions and games one client may hold; its least recently used one is evicted."""
    session_idle_s: float = Field(1800.0, gt=0)
    """A session or game not touched for this long is evicted."""

    step_workers: int = Field(2, ge=1, le=64)
    """Threads stepping sessions and games whose decisions run in the lab's own process
    (human boards; all of them with ``policy_workers`` 0), and creating them, at once: more
    only contend for the GIL (4 took 30-35 ms of CPU a default-agent step against 19-25
    with 2). Sessions deciding in a policy worker step on that worker's own threads
    (``policy_worker_threads``)."""
    policy_workers: int = Field(-1, ge=-1, le=64)
    """Processes the policies' boards (env and policy) step and decide in
    (:mod:`app.policy_workers`): -1, one per core when the machine has two or more (else
    0); 0, every board in the lab's own process."""
    policy_worker_threads: int = Field(2, ge=1, le=64)
    """Threads stepping the sessions of one policy worker at once: each worker has its own
    queue, so a step never waits behind another worker's (the lab's part of one step overlaps
    the worker's part of the other)."""
    policy_timeout_s: float = Field(120.0, gt=0)
    """A step or decision not answered by its worker within this long replaces the worker."""
    torch_threads: int = Field(1, ge=1, le=64)
    """torch's intra-op threads for the whole lab process, set once when the lab starts
    (:meth:`app.lab.Lab.start`). The decisions are many small tensor ops run by several
    stepping threads: a second OpenMP thread per op only spin-waits on shared cores (a
    default-agent step took 388 ms with torch's default against 10 ms with one thread)."""

    max_upload_bytes: int = 10 * 1024 * 1024
    """Largest image upload accepted (checked before decoding)."""
    max_image_side: int = 4096
    """Largest image width or height accepted (read from the PNG/JPEG header)."""
    max_body_bytes: int = 256 * 1024
    """Largest JSON request body."""
    request_timeout_s: float = Field(30.0, gt=0, le=3600)
    """A request whose headers, or whose body, take longer than this to arrive is dropped
    (the connection closed; a late body gets 408): half-sent requests do not hold
    connections (``app/timeouts.py``)."""
    http: Literal["auto", "httptools", "h11"] = "auto"
    """uvicorn's HTTP parser: "auto", httptools (C) when installed, else h11 (pure Python)."""
    loop: Literal["auto", "uvloop", "asyncio"] = "auto"
    """uvicorn's event loop: "auto", uvloop when installed (not on Windows), else asyncio."""
    max_user_ores: int = Field(1000, ge=1)
    """Most ores the user library holds (a save beyond is refused with 409)."""
    max_player_steps: int = Field(2000, ge=1)
    """Upper bound on the agent's moves in one game call (the env also truncates)."""

    perceive_unit_mm: float = Field(PERCEIVE_UNIT_MM, gt=0)
    """Cell size used for an ore photo when the request gives none (and the /draw default)."""
    perceive_marker_mm: float = Field(PERCEIVE_MARKER_MM, gt=0)
    """Marker side used for an ore photo when the request gives none (and the /draw default)."""

    # -- memory and scheduling (bin-size costs: app/session_store.session_cost, docs/lab.md) --
    memory_budget_bytes: int = Field(2 * 1024**3, ge=0)
    """Memory the sessions and games may take together, each accounted by its bin size
    before it is built; a create that cannot fit (after evicting unused ones) is refused."""
    max_request_bytes: int = Field(1_400_000_000, ge=0)
    """Most memory one request may cost (a session, a game's two boards, a Viser tab's
    session, a photo), charged by :mod:`app.costs` before any work starts: a setup over it
    is refused with 413 naming the bins that fit. The model rounds every measured cost up,
    so no request grows the lab by more than 1.5 GB."""
    default_search: int = Field(4, ge=0, le=8)
    """The agent's decision-time search when a create leaves ``search`` out (null): the
    lab's default player is the strongest that fits the decision budget, the agent with this
    search wherever its decision by :mod:`app.costs` fits ``default_search_ms``, without it
    elsewhere. 0: never by default."""
    default_search_ms: float = Field(100.0, gt=0)
    """The decision budget of the default search (CPU ms by :mod:`app.costs`)."""
    max_decision_s: float = Field(3.0, gt=0)
    """Most CPU time one decision of a session may take by :mod:`app.costs` (a 512x512
    lookahead decision would take minutes); over it a setup is refused with 413."""
    max_sessions_per_address: int | None = Field(None, ge=1)
    """A hard cap on the sessions and games the clients of one network address hold
    together, even when the lab has room. None (the default): no cap of its own; when the lab
    is full an address keeps at most its fair share (``max_sessions`` over the addresses
    holding something) while others wait (:class:`app.session_store.SessionStore`)."""
    game_keep_s: float = Field(600.0, ge=0)
    """A game in progress touched within this long is not evicted for another address's
    new sessions and games while its own address holds no more than its fair share (a
    player thinking over a move keeps the game through a flood)."""
    game_abandon_s: float = Field(180.0, ge=0)
    """A game in progress not touched for this long is abandoned: it yields to new sessions
    and games of its own client and network address."""
    large_bin_cells: int = Field(100 * 100, ge=1)
    """Bins of at least this many cells step on their own worker limiter."""
    large_step_workers: int = Field(1, ge=1, le=64)
    """Worker threads stepping large-bin sessions at once (apart from ``step_workers``), so
    big bins never hold every worker while small sessions wait."""
    large_bin_duty: float = Field(0.25, gt=0, le=1)
    """Share of one core large-bin work may take: after a step that took ``t`` s of CPU its
    limiter stays held ``t * (1/duty - 1)`` s more (cost-based scheduling)."""

    @property
    def policy_processes(self) -> int:
        """:attr:`policy_workers` resolved (-1: the cores, when there are two or more)."""
        if self.policy_workers >= 0:
            return self.policy_workers
        import os

        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        return n if (n or 1) >= 2 else 0

    @property
    def checkpoints_dir(self) -> Path:
        """User checkpoints (``NAME.json`` + ``NAME.safetensors``) offered by file name."""
        return self.data_dir / "checkpoints"

    @property
    def user_library_path(self) -> Path:
        return self.data_dir / "user_library.json"

    @property
    def db_path(self) -> Path:
        return self.data_dir / "lab.sqlite3"

    @property
    def token_required(self) -> bool:
        """A token is asked for: one was given, or the host is not loopback (and ``no_token``
        is off)."""
        if self.no_token:
            return False
        return self.token is not None or not is_loopback(self.host)
