"""Persistence: the leaderboard in SQLite and the user ore library as a library JSON file.

SQLite runs in WAL mode with ``synchronous=FULL`` and every write in one transaction, so a
finished game that was acknowledged survives a crash. The user library is written to a
temporary file, flushed to disk and renamed over the old one (atomic on POSIX), so a crash
leaves either the old or the new library, never half a file; it is an ordinary library file
(``orepack evaluate --library DATA_DIR/user_library.json`` works on it). Its extra top-level
``owners`` object maps each ore to a hash of the client that saved it (other readers ignore
it); only that client, or the lab's operator, may delete the ore.
"""

from __future__ import annotations

import json
import os
import sqlite3
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orepack.errors import OrepackError
from orepack.ores import Library, LibraryError, Ore, load_library

from .errors import Conflict, Forbidden

__all__ = ["Leaderboard", "GameRecord", "UserLibrary", "USER_LIBRARY"]

USER_LIBRARY = "user"
"""Name of the persisted user library in the lab (its file is ``user_library.json``)."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS games (
    id TEXT PRIMARY KEY,
    player TEXT NOT NULL,
    library TEXT NOT NULL,
    instance TEXT,
    bin TEXT NOT NULL,
    mode TEXT NOT NULL,
    policy TEXT NOT NULL,
    seed INTEGER NOT NULL,
    human_pd REAL NOT NULL,
    agent_pd REAL NOT NULL,
    human_placed INTEGER NOT NULL,
    agent_placed INTEGER NOT NULL,
    human_misfits INTEGER NOT NULL,
    agent_misfits INTEGER NOT NULL,
    finished_at REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS games_by_pd ON games (human_pd DESC, finished_at ASC);
"""


@dataclass(frozen=True)
class GameRecord:
    """One finished human-versus-agent game."""

    id: str
    player: str
    library: str
    instance: str | None
    bin: str
    mode: str
    policy: str
    seed: int
    human_pd: float
    agent_pd: float
    human_placed: int
    agent_placed: int
    human_misfits: int
    agent_misfits: int
    finished_at: float


class Leaderboard:
    """Finished games in SQLite (WAL, one transaction per write).

    Args:
        path: database file (created with its folder when missing).
    """

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        # One connection shared by the request threads, serialised by a lock: the writes are
        # tiny and rare, and one connection keeps WAL checkpoints simple.
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._lock = threading.Lock()
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_SCHEMA)

    def add(self, rec: GameRecord) -> None:
        """Record a finished game (idempotent on its id)."""
        cols = list(GameRecord.__dataclass_fields__)
        sql = (
            f"INSERT OR IGNORE INTO games ({', '.join(cols)}) "
            f"VALUES ({', '.join('?' for _ in cols)})"
        )
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute(sql, [getattr(rec, c) for c in cols])
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    def top(
        self, limit: int = 50, library: str | None = None, instance: str | None = None
    ) -> list[GameRecord]:
        """Finished games, best human PD first (earlier game first on ties)."""
        where, args = [], []
        if library:
            where.append("library = ?")
            args.append(library)
        if instance:
            where.append("instance = ?")
            args.append(instance)
        sql = "SELECT * FROM games"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY human_pd DESC, finished_at ASC LIMIT ?"
        args.append(int(limit))
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [GameRecord(*r) for r in rows]

    def count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM games").fetchone()[0])

    def close(self) -> None:
        with self._lock:
            self._db.close()


class UserLibrary:
    """The ores users drew or photographed, persisted as ``user_library.json``.

    The file is an ordinary library (name ``user``, unit 40 mm, default bin 20x20). It does not
    exist until the first ore is saved, because a library must hold at least one ore. Each ore
    belongs to the client that saved it (``owners`` in the file, by
    :func:`app.middleware.client_owner` hash).

    Args:
        path: the library file.
        bin: default bin of the library; every saved ore must fit it in some rotation.
    """

    MAX_SIDE = 20
    NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_. ")

    def __init__(self, path: Path, bin: tuple[int, int] = (20, 20)):
        self.path = path
        self.bin = bin
        self._lock = threading.Lock()
        # The lab is the only writer, so the library is held in memory and the file is only
        # read once; a corrupt file fails here with a clear message (the CLI exits with 2).
        self._lib: Library | None = load_library(path) if path.exists() else None
        self._owners: dict[str, str] = _read_owners(path) if self._lib is not None else {}

    def library(self) -> Library | None:
        """The current library, or None when no ore has been saved yet."""
        return self._lib

    def check_name(self, name: Any) -> str:
        if not isinstance(name, str) or not name.strip():
            raise OrepackError("ore name must be a non-empty string")
        name = name.strip()
        if len(name) > 40:
            raise OrepackError(f"ore name is {len(name)} characters long; at most 40")
        bad = set(name) - self.NAME_CHARS
        if bad:
            raise OrepackError(
                f"ore name {name!r} has characters other than letters, digits, '-', '_', '.' "
                f"and spaces: {''.join(sorted(bad))!r}"
            )
        return name

    def owner_of(self, name: str) -> str | None:
        """The owner hash of an ore (None: saved before owners were recorded, or no such ore)."""
        return self._owners.get(name)

    def add(self, name: str, rows: Any, kind: str = "drawn", owner: str | None = None) -> Ore:
        """Validate and append an ore; returns it (trimmed to its tight box).

        Args:
            owner: who saved it (:func:`app.middleware.client_owner` of the client id).

        Raises:
            OrepackError: bad name, bad rows, too large, or a name already taken.
        """
        name = self.check_name(name)
        ore = Ore.from_rows(name, rows, kind=kind)
        h, w = ore.shape
        if max(h, w) > self.MAX_SIDE or not ore.fits_bin(*self.bin):
            raise LibraryError(
                f"ore {name!r} is {h}x{w} cells; the user library takes ores up to "
                f"{self.MAX_SIDE}x{self.MAX_SIDE} that fit its {self.bin[0]}x{self.bin[1]} bin"
            )
        with self._lock:
            old = self._lib.ores if self._lib else ()
            if any(o.id == name for o in old):
                raise Conflict(f"the user library already has an ore named {name!r}")
            owners = dict(self._owners)
            if owner is not None:
                owners[name] = owner
            self._write(old + (ore,), owners)
        return ore

    def remove(
        self,
        name: str,
        owner: str | None = None,
        operator: bool = False,
        unowned_ok: bool = False,
    ) -> bool:
        """Delete an ore by name; False when there is none. Deleting the last ore deletes the
        file (a library cannot be empty).

        Args:
            owner: the requesting client's owner hash; it must be the ore's owner.
            operator: the lab's operator (a script holding the token) may delete any ore.
            unowned_ok: an ore with no recorded owner (saved by an older lab) may be deleted
                by anyone (the lab passes True when it has no token).

        Raises:
            Forbidden: the ore belongs to another client (or to no one recorded).
        """
        with self._lock:
            if self._lib is None:
                return False
            old = self._lib.ores
            new = tuple(o for o in old if o.id != name)
            if len(new) == len(old):
                return False
            recorded = self._owners.get(name)
            mine = owner is not None and recorded == owner
            if not (operator or mine or (recorded is None and unowned_ok)):
                raise Forbidden(
                    f"ore {name!r} was saved by another client; only that client (or the "
                    "lab's operator, with the token) may delete it"
                )
            owners = {k: v for k, v in self._owners.items() if k != name}
            if new:
                self._write(new, owners)
            else:
                self.path.unlink()
                self._lib = None
                self._owners = {}
            return True

    def _write(self, ores: tuple[Ore, ...], owners: dict[str, str]) -> None:
        lib = Library(
            name=USER_LIBRARY,
            ores=ores,
            unit_length_mm=40.0,
            bins={"default": self.bin},
            source=str(self.path),
        )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        ids = {o.id for o in ores}
        owners = {k: v for k, v in owners.items() if k in ids}
        text = json.dumps(lib.to_json() | {"owners": owners}, indent=1) + "\n"
        fd, tmp = tempfile.mkstemp(prefix=".user_library.", suffix=".tmp", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        self._lib = lib
        self._owners = owners
        dir_fd = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


def _read_owners(path: Path) -> dict[str, str]:
    """The ``owners`` object of a user library file (empty when absent or malformed: then
    only the operator may delete those ores)."""
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    o = d.get("owners") if isinstance(d, dict) else None
    if not isinstance(o, dict):
        return {}
    return {str(k): str(v) for k, v in o.items() if isinstance(v, str)}
