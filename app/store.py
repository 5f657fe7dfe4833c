"""Persistence: the leaderboard and the user ore library in SQLite (``lab.sqlite3``).

SQLite runs in WAL mode with ``synchronous=FULL`` and every write in one transaction, so a
finished game or a saved ore that was acknowledged survives a crash. The user library is also
exported as a library JSON file after every change (``orepack evaluate --library
DATA_DIR/user_library.json`` works on it); its extra top-level ``owners`` object maps each ore
to a hash of the client that saved it (other readers ignore it); only that client, or the
lab's operator, may delete the ore.
"""

from __future__ import annotations

import json
import os
import sqlite3
import tempfile
import threading
from collections.abc import Sequence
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


def transaction(db: sqlite3.Connection, statements: Sequence[tuple[str, Sequence[Any]]]) -> None:
    """Run ``(sql, args)`` statements as one transaction (all or none) on a connection in
    autocommit mode; the lab's two SQLite stores (ores here, games and studies in
    ``studies.py``) write through it."""
    db.execute("BEGIN IMMEDIATE")
    try:
        for sql, args in statements:
            db.execute(sql, args)
        db.execute("COMMIT")
    except BaseException:
        db.execute("ROLLBACK")
        raise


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
    """The ores users drew or photographed: a table of the lab's SQLite database
    (``lab.sqlite3``, one transaction per save or delete, WAL, ``synchronous=FULL``), at most
    ``max_ores`` of them, and exported as ``user_library.json``.

    The export is an ordinary library file (name ``user``, unit 40 mm, default bin 20x20) so
    ``orepack evaluate --library DATA_DIR/user_library.json`` works on it; it is rewritten
    (temporary file renamed over it) after every change, without an fsync: the database is
    what survives a crash, and the export is written again from it when the lab starts. It
    does not exist while the library is empty (a library holds at least one ore). A library
    file found with an empty table (a lab before this one) is imported. Each ore belongs to
    the client that saved it (its :func:`app.middleware.client_owner` hash, also the export's
    ``owners`` object).

    Args:
        path: the export file.
        bin: default bin of the library; every saved ore must fit it in some rotation.
        db_path: the database (default: ``lab.sqlite3`` beside ``path``).
        max_ores: most ores the library holds.
    """

    MAX_SIDE = 20
    NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_. ")

    def __init__(
        self,
        path: Path,
        bin: tuple[int, int] = (20, 20),
        db_path: Path | None = None,
        max_ores: int = 1000,
    ):
        self.path = path
        self.bin = bin
        self.max_ores = max_ores
        self._lock = threading.Lock()
        path.parent.mkdir(parents=True, exist_ok=True)
        _clean_leftovers(path.parent)
        self._db = sqlite3.connect(
            db_path or path.parent / "lab.sqlite3", check_same_thread=False, isolation_level=None
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_ORES_SCHEMA)
        n = self._db.execute("SELECT COUNT(*) FROM ores").fetchone()[0]
        if n == 0 and path.exists():
            # a corrupt file fails here with a clear message (the CLI exits with 2)
            old = load_library(path)
            owners = _read_owners(path)
            transaction(
                self._db,
                [
                    (
                        "INSERT OR IGNORE INTO ores VALUES (?, ?, ?, ?, ?)",
                        (o.id, "\n".join(o.rows), o.kind, owners.get(o.id), i),
                    )
                    for i, o in enumerate(old.ores)
                ],
            )
        self._load()
        self._export()

    # ------------------------------------------------------------------ reading
    def _load(self) -> None:
        """Read the table (at start; later changes update the held library in place)."""
        rows = self._db.execute("SELECT name, rows, kind, owner FROM ores ORDER BY seq").fetchall()
        ores = tuple(Ore.from_rows(n, r.split("\n"), kind=k) for n, r, k, _ in rows)
        self._owners = {n: o for n, _, _, o in rows if o is not None}
        self._hold(ores)

    def _hold(self, ores: tuple[Ore, ...]) -> None:
        self._lib = (
            Library(
                name=USER_LIBRARY,
                ores=ores,
                unit_length_mm=40.0,
                bins={"default": self.bin},
                source=str(self.path),
            )
            if ores
            else None
        )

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

    # ------------------------------------------------------------------ writing
    def add(self, name: str, rows: Any, kind: str = "drawn", owner: str | None = None) -> Ore:
        """Validate and append an ore; returns it (trimmed to its tight box).

        Args:
            owner: who saved it (:func:`app.middleware.client_owner` of the client id).

        Raises:
            OrepackError: bad name, bad rows, too large, or a name already taken (409), or
                the library is full (409).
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
            if len(old) >= self.max_ores:
                raise Conflict(
                    f"the user library is full ({self.max_ores} ores, "
                    "OREPACK_LAB_MAX_USER_ORES); delete one of yours first"
                )
            seq = self._db.execute("SELECT COALESCE(MAX(seq), -1) + 1 FROM ores").fetchone()[0]
            transaction(
                self._db,
                [
                    (
                        "INSERT INTO ores VALUES (?, ?, ?, ?, ?)",
                        (name, "\n".join(ore.rows), ore.kind, owner, seq),
                    )
                ],
            )
            if owner is not None:
                self._owners[name] = owner
            self._hold(old + (ore,))
            self._export()
        return ore

    def remove(
        self,
        name: str,
        owner: str | None = None,
        operator: bool = False,
        unowned_ok: bool = False,
    ) -> bool:
        """Delete an ore by name; False when there is none. Deleting the last ore deletes the
        export (a library cannot be empty).

        Args:
            owner: the requesting client's owner hash; it must be the ore's owner.
            operator: the lab's operator (a script holding the token) may delete any ore.
            unowned_ok: an ore with no recorded owner (saved by an older lab) may be deleted
                by anyone (the lab passes True when it has no token).

        Raises:
            Forbidden: the ore belongs to another client (or to no one recorded).
        """
        with self._lock:
            if self._lib is None or all(o.id != name for o in self._lib.ores):
                return False
            recorded = self._owners.get(name)
            mine = owner is not None and recorded == owner
            if not (operator or mine or (recorded is None and unowned_ok)):
                raise Forbidden(
                    f"ore {name!r} was saved by another client; only that client (or the "
                    "lab's operator, with the token) may delete it"
                )
            transaction(self._db, [("DELETE FROM ores WHERE name = ?", (name,))])
            self._owners.pop(name, None)
            self._hold(tuple(o for o in self._lib.ores if o.id != name))
            self._export()
            return True

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _export(self) -> None:
        """Write ``user_library.json`` from the table (renamed into place, no fsync)."""
        if self._lib is None:
            self.path.unlink(missing_ok=True)
            return
        # compact: json's C encoder (indent would take the pure-Python one, ~10x slower)
        text = json.dumps(self._lib.to_json() | {"owners": self._owners}) + "\n"
        fd, tmp = tempfile.mkstemp(prefix=".user_library.", suffix=".tmp", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


_ORES_SCHEMA = """
CREATE TABLE IF NOT EXISTS ores (
    name TEXT PRIMARY KEY,
    rows TEXT NOT NULL,
    kind TEXT NOT NULL,
    owner TEXT,
    seq INTEGER NOT NULL
);
"""


def _clean_leftovers(folder: Path) -> None:
    """Remove the temporary files a killed lab left behind (``.user_library.*.tmp``)."""
    for p in folder.glob(".user_library.*.tmp"):
        try:
            p.unlink()
        except OSError:
            pass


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
