"""The data folder's SQLite catalog (``catalog.sqlite``): one table of dives, one of the change history.

The standard library's ``sqlite3`` in WAL mode (readers never block the writer, and a killed writer leaves the
last committed transaction intact), ``synchronous=NORMAL`` (a committed row survives a process crash; a power
cut can lose the last transactions, never corrupt the file). One :class:`Catalog` holds one connection shared
by the threads of a process under a lock; a second process (``glider serve`` beside ``glider record``) opens
its own and SQLite arbitrates, with a busy timeout.

Versioned schema: ``schema_version`` holds one row per migration applied. Opening a file runs the migrations
it lacks, in order, each in one transaction; a file written by *newer* code (a version above
:data:`SCHEMA_VERSION`) is refused with :class:`CatalogError` naming both versions, so old code never writes
into a layout it does not know. The tables (docs/records.md has the full description):

``dives``
    one row per dive: ``dive`` (its id, the folder name under ``dives/``), ``glider``, ``source``,
    ``start_wall`` / ``end_wall`` (UNIX s), ``state`` (``recording`` | ``ended`` | ``interrupted``), ``rows``,
    ``seq_first`` / ``seq_last``, ``gaps`` and ``lost`` (seq gaps and the records they miss), ``parse_errors``,
    ``updated_wall``.
``changes``
    the change history: ``seq`` (1, 2, ... never reused), ``wall_time``, ``glider``, ``dive`` (the glider's dive
    when the change was made, or null), ``cmd_id``, ``type``, ``request`` and ``changes`` (JSON), ``client``,
    ``ack_ms``.
"""
from __future__ import annotations

import contextlib
import json
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

CATALOG_FILE = "catalog.sqlite"
DIVE_STATES = ("recording", "ended", "interrupted")


class CatalogError(RuntimeError):
    """The catalog file cannot be used (newer schema, not a catalog, corrupt): the message says which."""


def _v1(db: sqlite3.Connection) -> None:
    db.execute("""CREATE TABLE dives (
        dive TEXT PRIMARY KEY,
        glider TEXT NOT NULL,
        source TEXT,
        start_wall REAL,
        end_wall REAL,
        state TEXT NOT NULL CHECK (state IN ('recording', 'ended', 'interrupted')),
        rows INTEGER NOT NULL DEFAULT 0,
        seq_first INTEGER,
        seq_last INTEGER,
        gaps INTEGER NOT NULL DEFAULT 0,
        lost INTEGER NOT NULL DEFAULT 0,
        parse_errors INTEGER NOT NULL DEFAULT 0,
        updated_wall REAL NOT NULL)""")
    db.execute("CREATE INDEX dives_by_glider ON dives (glider, start_wall)")
    db.execute("""CREATE TABLE changes (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        wall_time REAL NOT NULL,
        glider TEXT NOT NULL,
        dive TEXT,
        cmd_id TEXT NOT NULL,
        type TEXT NOT NULL,
        request TEXT NOT NULL,
        changes TEXT NOT NULL,
        client TEXT NOT NULL,
        ack_ms REAL NOT NULL)""")


def _v2(db: sqlite3.Connection) -> None:
    # The panel and GET /api/gliders/{id}/history read one glider's changes; the dive page reads one dive's.
    db.execute("CREATE INDEX changes_by_glider ON changes (glider, seq)")
    db.execute("CREATE INDEX changes_by_dive ON changes (dive, seq)")


def _v3(db: sqlite3.Connection) -> None:
    # A weights change keeps the final measured cost of the setting it ended (JSON of schema.SettingCost).
    db.execute("ALTER TABLE changes ADD COLUMN setting_cost TEXT")


# Migration n (1-based) brings a file from version n-1 to n. Append only: never edit a released step.
MIGRATIONS: tuple[Callable[[sqlite3.Connection], None], ...] = (_v1, _v2, _v3)
SCHEMA_VERSION = len(MIGRATIONS)

_DIVE_COLUMNS = ("dive", "glider", "source", "start_wall", "end_wall", "state", "rows", "seq_first", "seq_last",
                 "gaps", "lost", "parse_errors", "updated_wall")
_CHANGE_COLUMNS = ("seq", "wall_time", "glider", "dive", "cmd_id", "type", "request", "changes", "client",
                   "ack_ms", "setting_cost")


class Catalog:
    """The dives and the change history of one data folder.

    Parameters
    ----------
    path
        The ``catalog.sqlite`` file (created with its parents if missing), or ``":memory:"`` for a catalog that
        lives as long as this object (a service run without a data folder, tests).

    Raises
    ------
    CatalogError
        If the file is of a newer schema version than this code, or not a readable SQLite catalog.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        try:
            self._db = sqlite3.connect(self.path, timeout=10.0, check_same_thread=False, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._migrate()
        except sqlite3.DatabaseError as exc:
            raise CatalogError(f"{self.path}: not a usable glider catalog ({exc}); move it aside to start a "
                               "new one (the dives/ folders stay readable without it)") from None

    # --- schema -------------------------------------------------------------------------------------------
    def _migrate(self) -> None:
        with self._lock:
            db = self._db
            db.execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER PRIMARY KEY, "
                       "applied_wall REAL NOT NULL)")
            have = self.version()
            if have > SCHEMA_VERSION:
                raise CatalogError(
                    f"{self.path} is catalog schema version {have}, newer than this glider-steering understands "
                    f"(up to {SCHEMA_VERSION}): upgrade glider-steering, or point --data at another folder")
            for version in range(have + 1, SCHEMA_VERSION + 1):
                db.execute("BEGIN IMMEDIATE")
                try:
                    MIGRATIONS[version - 1](db)
                    db.execute("INSERT INTO schema_version VALUES (?, ?)", (version, time.time()))
                    db.execute("COMMIT")
                except BaseException:
                    db.execute("ROLLBACK")
                    raise

    def version(self) -> int:
        """The schema version of the file (0 for a new one)."""
        with self._lock:
            row = self._db.execute("SELECT MAX(version) FROM schema_version").fetchone()
        return int(row[0] or 0)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[None]:
        """Everything inside in one transaction (one commit: the recorder's rows of a cycle)."""
        with self._lock:
            self._db.execute("BEGIN")
            try:
                yield
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    # --- dives --------------------------------------------------------------------------------------------
    def upsert_dive(self, dive: str, **fields: Any) -> None:
        """Insert or update the row of ``dive`` with ``fields`` (columns of ``dives``; ``updated_wall`` is set)."""
        unknown = set(fields) - set(_DIVE_COLUMNS)
        if unknown:
            raise ValueError(f"unknown dive columns {sorted(unknown)}")
        fields = {**fields, "updated_wall": time.time()}
        # column names are checked against _DIVE_COLUMNS above; values always go as parameters
        with self._lock:
            cur = self._db.execute(f"UPDATE dives SET {', '.join(f'{c} = ?' for c in fields)} WHERE dive = ?",
                                   (*fields.values(), dive))
            if cur.rowcount == 0:
                self._db.execute(f"INSERT INTO dives (dive, {', '.join(fields)}) "
                                 f"VALUES (?, {', '.join('?' for _ in fields)})", (dive, *fields.values()))

    def dive(self, dive: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute(f"SELECT {', '.join(_DIVE_COLUMNS)} FROM dives WHERE dive = ?",
                                   (dive,)).fetchone()
        return dict(zip(_DIVE_COLUMNS, row, strict=True)) if row else None

    def dives(self, glider: str | None = None, state: str | None = None, limit: int | None = None,
              ) -> list[dict[str, Any]]:
        """Dives, newest first (by start time), optionally of one glider and/or in one state."""
        where, args = _equal(glider=glider, state=state)
        sql = f"SELECT {', '.join(_DIVE_COLUMNS)} FROM dives"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY start_wall DESC, dive DESC"
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [dict(zip(_DIVE_COLUMNS, r, strict=True)) for r in rows]

    # --- the change history ------------------------------------------------------------------------------
    def add_change(self, *, wall_time: float, glider: str, dive: str | None, cmd_id: str, type: str,
                   request: Mapping[str, Any], changes: Mapping[str, Any], client: str, ack_ms: float,
                   setting_cost: Mapping[str, Any] | None = None) -> int:
        """Append one change (committed before this returns) and return its ``seq``."""
        cost = None if setting_cost is None else json.dumps(setting_cost)
        with self._lock:
            cur = self._db.execute(
                "INSERT INTO changes (wall_time, glider, dive, cmd_id, type, request, changes, client, ack_ms, "
                "setting_cost) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (wall_time, glider, dive, cmd_id, type, json.dumps(request), json.dumps(changes), client, ack_ms,
                 cost))
            seq = cur.lastrowid
        assert seq is not None
        return seq

    def changes(self, glider: str | None = None, dive: str | None = None, since_seq: int = 0,
                limit: int | None = None) -> list[dict[str, Any]]:
        """Changes with ``seq > since_seq``, oldest first; with ``limit``, the last ``limit`` of them."""
        where, args = _equal(glider=glider, dive=dive)
        where, args = ["seq > ?", *where], [since_seq, *args]
        sql = f"SELECT {', '.join(_CHANGE_COLUMNS)} FROM changes WHERE {' AND '.join(where)} ORDER BY seq"
        if limit is not None:
            sql = f"SELECT * FROM ({sql} DESC LIMIT {int(limit)}) ORDER BY seq"
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [_change_row(r) for r in rows]

    def count_changes(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM changes").fetchone()[0])


def _equal(**columns: Any) -> tuple[list[str], list[Any]]:
    """``column = ?`` conditions and their arguments for the columns given a value (None: no condition)."""
    given = [(name, value) for name, value in columns.items() if value is not None]
    return [f"{name} = ?" for name, _ in given], [value for _, value in given]


def _change_row(row: Sequence[Any]) -> dict[str, Any]:
    out = dict(zip(_CHANGE_COLUMNS, row, strict=True))
    out["request"] = json.loads(out["request"])
    out["changes"] = json.loads(out["changes"])
    out["setting_cost"] = None if out["setting_cost"] is None else json.loads(out["setting_cost"])
    return out
