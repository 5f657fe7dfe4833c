"""Lab settings: one ``BaseSettings`` (environment variables ``OREPACK_LAB_*`` or arguments)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["LabSettings"]


class LabSettings(BaseSettings):
    """Everything the lab can be configured with. ``orepack lab`` fills host, ports and data dir
    from its options; the rest comes from ``OREPACK_LAB_<FIELD>`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="OREPACK_LAB_", extra="ignore")

    host: str = "127.0.0.1"
    """Address both servers bind (loopback by default: the lab has no authentication)."""
    port: int = Field(8000, ge=0, le=65535)
    """FastAPI port (0 = any free port)."""
    viser_port: int = Field(8080, ge=0, le=65535)
    """Viser port (0 = any free port)."""
    data_dir: Path = Path("lab_data")
    """User library (``user_library.json``), leaderboard (``lab.sqlite3``), checkpoints folder."""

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
    """Worker threads stepping sessions and games at once (more only contend for the GIL)."""

    max_upload_bytes: int = 10 * 1024 * 1024
    """Largest image upload accepted (checked before decoding)."""
    max_image_side: int = 4096
    """Largest image width or height accepted (read from the PNG/JPEG header)."""
    max_body_bytes: int = 256 * 1024
    """Largest JSON request body."""
    max_player_steps: int = Field(2000, ge=1)
    """Upper bound on the agent's moves in one game call (the env also truncates)."""

    # -- memory and scheduling (bin-size costs: app/session_store.session_cost, docs/lab.md) --
    memory_budget_bytes: int = Field(2 * 1024**3, ge=0)
    """Memory the sessions and games may take together, each accounted by its bin size
    before it is built; a create that cannot fit (after evicting unused ones) is refused."""
    large_bin_cells: int = Field(100 * 100, ge=1)
    """Bins of at least this many cells step on their own worker limiter."""
    large_step_workers: int = Field(1, ge=1, le=64)
    """Worker threads stepping large-bin sessions at once (apart from ``step_workers``), so
    big bins never hold every worker while small sessions wait."""
    large_bin_duty: float = Field(0.25, gt=0, le=1)
    """Share of one core large-bin work may take: after a step that took ``t`` s of CPU its
    limiter stays held ``t * (1/duty - 1)`` s more (cost-based scheduling)."""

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
