"""Game records, analyses and studies in the lab's SQLite database (``lab.sqlite3``, beside the
leaderboard's ``games`` table; same WAL + ``synchronous=FULL``, one transaction per write).

* ``game_records``: every finished game's moves (both boards' placements and PD histories),
  its setup and its study, written in the same hook that writes the leaderboard row (first),
  so a game on the leaderboard has its record; it is what an analysis re-plays.
* ``analyses``: the cached analysis of a game (:mod:`orepack.analysis`), by game id.
* ``studies``, ``study_players``, ``study_games``: a study's fixed setup, seeds and
  instructions; who plays it (a participant is a client, a browser: one name per client and
  study, and a name belongs to the client that first used it there; the participant's
  rotation of the seed order and completion code); and the games dealt to each participant,
  by seed and by place in their order, finished, open or lost (a game the lab lost unfinished
  is never dealt again: no client plays a seed twice).

The results of a study are computed from the records in :mod:`app.results`.

Why this file is long (about 540 lines): it is the one module that reads and writes these five
tables, so the rules they keep (a game on the leaderboard has its record, one participant per
client and study, a seed dealt once to a participant, who may see a study game's moves) each
live in one place, beside the schema and the migration of an older lab's database.
"""

from __future__ import annotations

import json
import secrets
import sqlite3
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from .errors import Conflict, Forbidden, NotFound
from .sessions import Game, new_id
from .store import transaction

__all__ = ["Studies", "Study"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS game_records (
    id TEXT PRIMARY KEY,
    study TEXT,
    player TEXT NOT NULL,
    library TEXT NOT NULL,
    library_json TEXT,
    instance TEXT,
    bin TEXT NOT NULL,
    mode TEXT NOT NULL,
    policy TEXT NOT NULL,
    search INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    human_pd REAL NOT NULL,
    agent_pd REAL NOT NULL,
    human TEXT NOT NULL,
    agent TEXT NOT NULL,
    seconds REAL NOT NULL,
    finished_at REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS game_records_by_study ON game_records (study, finished_at);
CREATE TABLE IF NOT EXISTS analyses (
    game_id TEXT PRIMARY KEY,
    result TEXT NOT NULL,
    created_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS studies (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    owner TEXT NOT NULL,
    library TEXT NOT NULL,
    instance TEXT,
    mode TEXT NOT NULL,
    seeds TEXT NOT NULL,
    policy TEXT NOT NULL,
    search INTEGER NOT NULL,
    created_at REAL NOT NULL,
    instructions TEXT NOT NULL DEFAULT '',
    counterbalance INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS study_players (
    study TEXT NOT NULL,
    player TEXT NOT NULL,
    owner TEXT NOT NULL,
    joined_at REAL NOT NULL,
    rotation INTEGER NOT NULL DEFAULT 0,
    code TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (study, player)
);
CREATE TABLE IF NOT EXISTS study_games (
    game_id TEXT PRIMARY KEY,
    study TEXT NOT NULL,
    player TEXT NOT NULL,
    seed_index INTEGER NOT NULL,
    started_at REAL NOT NULL,
    finished INTEGER NOT NULL DEFAULT 0,
    position INTEGER
);
CREATE INDEX IF NOT EXISTS study_games_by_player ON study_games (study, player, seed_index);
"""

#: columns added since the first version of the tables: (table, column, declaration); a
#: database of an older lab gets them at start (a game's ``position`` is then its seed index,
#: a participant's completion code is drawn)
_ADDED = (
    ("studies", "instructions", "TEXT NOT NULL DEFAULT ''"),
    ("studies", "counterbalance", "INTEGER NOT NULL DEFAULT 0"),
    ("study_players", "rotation", "INTEGER NOT NULL DEFAULT 0"),
    ("study_players", "code", "TEXT NOT NULL DEFAULT ''"),
    ("study_games", "position", "INTEGER"),
)

#: ``study_games.finished``: the game ended (recorded), or the lab lost it unfinished (a
#: restart, an eviction); its seed is not dealt again to that participant
FINISHED, OPEN, LOST = 1, 0, -1

#: the index of the participant's own participation (one per client and study)
_INDEXES = "CREATE INDEX IF NOT EXISTS study_players_by_owner ON study_players (study, owner);"


def completion_code() -> str:
    """A participant's completion code: 8 hexadecimal digits, drawn when they join."""
    return secrets.token_hex(4).upper()


@dataclass(frozen=True)
class Study:
    """A study: every participant plays ``seeds`` in order, one game each, against
    ``policy`` (+ ``search``) on ``library`` / ``instance`` in ``mode``."""

    id: str
    name: str
    owner: str
    library: str
    instance: str | None
    mode: str
    seeds: tuple[int, ...]
    policy: str
    search: int
    created_at: float
    instructions: str = ""
    counterbalance: bool = False

    def order(self, rotation: int) -> list[int]:
        """The seed indices in the order a participant of this ``rotation`` plays them: the
        study's order, or with ``counterbalance`` its rotation by ``rotation`` places (row
        ``rotation`` of the cyclic Latin square: over every ``len(seeds)`` participants each
        seed is played once at each place)."""
        n = len(self.seeds)
        r = rotation % n if self.counterbalance else 0
        return [(r + j) % n for j in range(n)]

    def to_json(self, me: str | None = None, operator: bool = False) -> dict[str, Any]:
        """The study as its creator (or the operator) sees it; to anyone else ``seeds`` is
        null (``n_seeds`` says how many): a participant who knew a seed could work out its
        whole ore stream before playing it."""
        d = asdict(self)
        d.pop("owner")
        d["counterbalance"] = bool(self.counterbalance)
        d["mine"] = me is not None and me == self.owner
        d["seeds"] = list(self.seeds) if d["mine"] or operator else None
        d["n_seeds"] = len(self.seeds)
        d["label"] = f"{self.policy} + search {self.search}" if self.search else self.policy
        return d


class Studies:
    """The tables above on the lab's database file (their own connection; SQLite serialises
    the writers of both connections)."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(
            path, check_same_thread=False, isolation_level=None, timeout=30.0
        )
        self._lock = threading.Lock()
        self._claims: dict[tuple[str, str], threading.Lock] = {}
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_SCHEMA)
            for table, col, decl in _ADDED:
                have = {r[1] for r in self._db.execute(f"PRAGMA table_info({table})")}
                if col not in have:
                    self._db.execute(f"ALTER TABLE {table} ADD COLUMN {col} {decl}")
            # participants of an older lab: a code each (SQLite's own random bytes)
            self._db.execute("UPDATE study_players SET code = hex(randomblob(4)) WHERE code = ''")
            self._db.executescript(_INDEXES)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _write(self, *statements: tuple[str, list[Any]]) -> None:
        with self._lock:
            transaction(self._db, statements)

    def _rows(self, sql: str, args: list[Any] | tuple = ()) -> list[sqlite3.Row]:
        with self._lock:
            cur = self._db.execute(sql, list(args))
            cols = [c[0] for c in cur.description]
            return [dict(zip(cols, r, strict=True)) for r in cur.fetchall()]

    # ------------------------------------------------------------------ game records
    def record_game(self, g: Game) -> None:
        """Keep a finished game's moves (idempotent on its id); a study game is marked
        finished for its participant in the same transaction."""
        h, a = g.human, g.agent
        study = getattr(g, "study", None)
        lib_json = json.dumps(h.library.to_json()) if h.library.name == "user" else None

        def board(s: Any) -> str:
            return json.dumps(
                {"placements": s.placements, "pd_history": [round(v, 6) for v in s.pd_history]}
            )

        cols = (
            "id, study, player, library, library_json, instance, bin, mode, policy, search, "
            "seed, human_pd, agent_pd, human, agent, seconds, finished_at"
        )
        args = [
            g.id,
            study,
            g.player,
            h.library.name,
            lib_json,
            h.instance,
            f"{h.bin[0]}x{h.bin[1]}",
            h.mode,
            a.label,
            int(a.search),
            int(h.seed),
            float(h.info["pd"]),
            float(a.info["pd"]),
            board(h),
            board(a),
            max(0.0, time.monotonic() - g.created),
            time.time(),
        ]
        stmts = [
            (f"INSERT OR IGNORE INTO game_records ({cols}) VALUES ({', '.join('?' * 17)})", args)
        ]
        if study:
            stmts.append(("UPDATE study_games SET finished = 1 WHERE game_id = ?", [g.id]))
        self._write(*stmts)

    def set_study(self, game_id: str, study: str) -> None:
        """Attach a record written before its game was tied to its study (a game over at
        its start)."""
        self._write(
            ("UPDATE game_records SET study = ? WHERE id = ?", [study, game_id]),
            ("UPDATE study_games SET finished = 1 WHERE game_id = ?", [game_id]),
        )

    def game(self, game_id: str) -> dict[str, Any] | None:
        rows = self._rows("SELECT * FROM game_records WHERE id = ?", [game_id])
        if not rows:
            return None
        r = rows[0]
        r["human"], r["agent"] = json.loads(r["human"]), json.loads(r["agent"])
        return r

    def study_game_ids(self, ids: list[str]) -> set[str]:
        """Those of ``ids`` that are games of a study."""
        if not ids:
            return set()
        q = ", ".join("?" * len(ids))
        rows = self._rows(
            f"SELECT id FROM game_records WHERE study IS NOT NULL AND id IN ({q})", list(ids)
        )
        return {r["id"] for r in rows}

    def may_see(self, rec: dict[str, Any], me: str | None, operator: bool = False) -> bool:
        """Whether client ``me`` may see a finished game's moves and seed: any game outside
        a study; a study's game to the study's creator, the operator, and the clients of the
        participants who have finished that seed themselves (its own player included), so
        no participant learns a seed's ores before playing it."""
        if rec.get("study") is None or operator:
            return True
        try:
            s = self.study(rec["study"])
        except NotFound:
            return True  # the study was deleted: its games are ordinary games
        if me is not None and me == s.owner:
            return True
        rows = self._rows(
            "SELECT 1 FROM study_games g JOIN study_games h ON h.study = g.study AND "
            "h.seed_index = g.seed_index JOIN study_players p ON p.study = h.study AND "
            "p.player = h.player WHERE g.game_id = ? AND h.finished = 1 AND p.owner = ? LIMIT 1",
            [rec["id"], me or ""],
        )
        return bool(rows)

    # ------------------------------------------------------------------ analyses
    def analysis(self, game_id: str) -> dict[str, Any] | None:
        rows = self._rows("SELECT result FROM analyses WHERE game_id = ?", [game_id])
        return json.loads(rows[0]["result"]) if rows else None

    def save_analysis(self, game_id: str, result: dict[str, Any]) -> None:
        self._write(
            (
                "INSERT OR REPLACE INTO analyses (game_id, result, created_at) VALUES (?, ?, ?)",
                [game_id, json.dumps(result), time.time()],
            )
        )

    def accuracies(self, game_ids: list[str]) -> dict[str, float | None]:
        if not game_ids:
            return {}
        q = ", ".join("?" * len(game_ids))
        rows = self._rows(f"SELECT game_id, result FROM analyses WHERE game_id IN ({q})", game_ids)
        return {r["game_id"]: json.loads(r["result"]).get("accuracy") for r in rows}

    # ------------------------------------------------------------------ studies
    def create_study(
        self,
        name: str,
        owner: str,
        library: str,
        instance: str | None,
        mode: str,
        seeds: list[int],
        policy: str,
        search: int,
        instructions: str = "",
        counterbalance: bool = False,
    ) -> Study:
        s = Study(
            new_id(),
            name,
            owner,
            library,
            instance,
            mode,
            tuple(seeds),
            policy,
            search,
            time.time(),
            instructions,
            bool(counterbalance),
        )
        self._write(
            (
                "INSERT INTO studies (id, name, owner, library, instance, mode, seeds, policy, "
                "search, created_at, instructions, counterbalance) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    s.id,
                    s.name,
                    s.owner,
                    s.library,
                    s.instance,
                    s.mode,
                    json.dumps(list(s.seeds)),
                    s.policy,
                    s.search,
                    s.created_at,
                    s.instructions,
                    int(s.counterbalance),
                ],
            )
        )
        return s

    def study(self, study_id: str) -> Study:
        """Raises NotFound for an unknown id."""
        rows = self._rows("SELECT * FROM studies WHERE id = ?", [study_id])
        if not rows:
            raise NotFound(f"no study {study_id!r}")
        r = rows[0]
        r["seeds"] = tuple(json.loads(r["seeds"]))
        r["counterbalance"] = bool(r["counterbalance"])
        return Study(**r)

    def studies_of(self, owner: str) -> list[Study]:
        ids = self._rows("SELECT id FROM studies WHERE owner = ? ORDER BY created_at", [owner])
        return [self.study(r["id"]) for r in ids]

    def delete_study(self, study_id: str, owner: str, operator: bool = False) -> None:
        """Only its creator (or the lab's operator) may delete a study; its games stay on
        the leaderboard.

        Raises:
            NotFound, Forbidden."""
        s = self.study(study_id)
        if not operator and s.owner != owner:
            raise Forbidden(
                f"study {study_id!r} was created by another client; only that client (or the "
                "lab's operator, with the token) may delete it"
            )
        self._write(
            ("DELETE FROM studies WHERE id = ?", [study_id]),
            ("DELETE FROM study_players WHERE study = ?", [study_id]),
            ("DELETE FROM study_games WHERE study = ?", [study_id]),
            ("UPDATE game_records SET study = NULL WHERE study = ?", [study_id]),
        )

    # ------------------------------------------------------------------ participants
    def claim_lock(self, study_id: str, owner: str) -> threading.Lock:
        """The lock that serialises one client's joining and starting games in a study."""
        with self._lock:
            return self._claims.setdefault((study_id, owner), threading.Lock())

    def participant_of(self, study_id: str, owner: str) -> dict[str, Any] | None:
        """This client's participant in the study (``player``, ``rotation``, ``code``), or
        None; a client of an older lab that joined under several names is its first."""
        rows = self._rows(
            "SELECT player, rotation, code FROM study_players WHERE study = ? AND owner = ? "
            "ORDER BY joined_at LIMIT 1",
            [study_id, owner],
        )
        return rows[0] if rows else None

    def join(self, s: Study, player: str, owner: str) -> dict[str, Any]:
        """Make ``player`` the participant of client ``owner`` in study ``s`` (or find it):
        one participant per client, and a name belongs to the client that first played
        under it there. A new participant gets the next rotation of the seed order (the
        number of participants before it, modulo the seeds) and a completion code. Call it
        under :meth:`claim_lock` of ``(s.id, owner)``.

        Raises:
            Forbidden: ``owner`` created the study (it knows the seeds: practice instead).
            Conflict: this client plays the study under another name (the detail names it),
            or another client plays under ``player``."""
        if owner == s.owner:
            raise Forbidden(
                "you created this study and know its seeds, so your games would not be blind: "
                "they are not counted; open a practice game (practice: true) to try it"
            )
        mine = self.participant_of(s.id, owner)
        if mine is not None and mine["player"] != player:
            raise Conflict(
                f"this browser plays study {s.name!r} as {mine['player']!r} (one participant "
                f"per browser); continue as {mine['player']!r}"
            )
        if mine is not None:
            return mine
        self._write(
            (
                "INSERT OR IGNORE INTO study_players (study, player, owner, joined_at, rotation, "
                "code) SELECT ?, ?, ?, ?, COUNT(*) % ?, ? FROM study_players WHERE study = ?",
                [s.id, player, owner, time.time(), len(s.seeds), completion_code(), s.id],
            )
        )
        rows = self._rows(
            "SELECT player, owner, rotation, code FROM study_players WHERE study = ? AND "
            "player = ?",
            [s.id, player],
        )
        if rows[0]["owner"] != owner:
            raise Conflict(
                f"the name {player!r} is taken in this study by another participant; "
                "choose another name"
            )
        return {k: rows[0][k] for k in ("player", "rotation", "code")}

    def _dealt(self, study_id: str, player: str) -> list[dict[str, Any]]:
        """The games dealt to a participant: ``game_id``, ``seed_index``, ``position`` (the
        place in their order; a game of an older lab: its seed index) and ``finished``."""
        return self._rows(
            "SELECT game_id, seed_index, COALESCE(position, seed_index) AS position, finished "
            "FROM study_games WHERE study = ? AND player = ?",
            [study_id, player],
        )

    def progress(self, study_id: str, player: str) -> tuple[int, list[str]]:
        """``(next place in the participant's order, unfinished game ids at it)``: the first
        place without a game that finished or was lost."""
        rows = self._dealt(study_id, player)
        dealt = {r["position"] for r in rows if r["finished"] != OPEN}
        nxt = 0
        while nxt in dealt:
            nxt += 1
        open_ = [r["game_id"] for r in rows if r["position"] == nxt and r["finished"] == OPEN]
        return nxt, open_

    def finished_seeds(self, study_id: str, player: str) -> set[int]:
        """The seed indices a participant has finished a game on."""
        return {r["seed_index"] for r in self._dealt(study_id, player) if r["finished"] == FINISHED}

    def mark_lost(self, game_ids: list[str]) -> None:
        """Unfinished games the lab no longer holds: their seed is not dealt again."""
        self._write(
            *[
                (
                    f"UPDATE study_games SET finished = {LOST} WHERE game_id = ? AND finished = ?",
                    [g, OPEN],
                )
                for g in game_ids
            ]
        )

    def add_study_game(
        self, study_id: str, player: str, seed_index: int, game_id: str, position: int
    ) -> None:
        self._write(
            (
                "INSERT INTO study_games (game_id, study, player, seed_index, started_at, "
                "position) VALUES (?, ?, ?, ?, ?, ?)",
                [game_id, study_id, player, seed_index, time.time(), position],
            )
        )

    def standing(self, s: Study, player: str) -> dict[str, Any]:
        """How far a participant got: ``done`` (games finished), ``lost`` (games the lab
        lost unfinished), ``total``, ``complete`` (every seed dealt) and ``next`` (the
        place of the next game in their order; null when complete)."""
        rows = self._dealt(s.id, player)
        done = len({r["position"] for r in rows if r["finished"] == FINISHED})
        lost = len({r["position"] for r in rows if r["finished"] == LOST})
        nxt, _ = self.progress(s.id, player)
        n = len(s.seeds)
        return {
            "done": done,
            "lost": lost,
            "total": n,
            "complete": nxt >= n,
            "next": nxt if nxt < n else None,
        }

    def participants(self, study_id: str) -> list[dict[str, Any]]:
        """Every participant in the order they joined: ``player``, ``done``, ``lost``,
        ``rotation`` and ``code`` (the caller decides who sees the last two)."""
        return self._rows(
            "SELECT p.player AS player, p.rotation AS rotation, p.code AS code, "
            f"COUNT(DISTINCT CASE WHEN g.finished = {FINISHED} THEN COALESCE(g.position, "
            "g.seed_index) END) AS done, "
            f"COUNT(DISTINCT CASE WHEN g.finished = {LOST} THEN COALESCE(g.position, "
            "g.seed_index) END) AS lost "
            "FROM study_players p LEFT JOIN study_games g "
            "ON g.study = p.study AND g.player = p.player WHERE p.study = ? "
            "GROUP BY p.player ORDER BY MIN(p.joined_at)",
            [study_id],
        )

    def study_records(self, study_id: str) -> list[dict[str, Any]]:
        """The finished games of a study (with their seed index and place in their player's
        order), in the order played."""
        rows = self._rows(
            "SELECT r.*, g.seed_index AS seed_index, COALESCE(g.position, g.seed_index) AS "
            "position FROM game_records r JOIN study_games g ON g.game_id = r.id "
            "WHERE r.study = ? ORDER BY r.finished_at",
            [study_id],
        )
        for r in rows:
            r["human"], r["agent"] = json.loads(r["human"]), json.loads(r["agent"])
        return rows
