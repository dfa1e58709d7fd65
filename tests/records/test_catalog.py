"""server.records.catalog on a real SQLite file: WAL, versioned migrations, a newer file refused, the history."""
from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from server.records.catalog import MIGRATIONS, SCHEMA_VERSION, Catalog, CatalogError
from server.service.history import ChangeHistory


def test_a_new_catalog_is_wal_at_the_current_version(tmp_path: Path) -> None:
    cat = Catalog(tmp_path / "sub" / "catalog.sqlite")
    assert cat.version() == SCHEMA_VERSION
    cat.close()
    db = sqlite3.connect(tmp_path / "sub" / "catalog.sqlite")
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    versions = [r[0] for r in db.execute("SELECT version FROM schema_version ORDER BY version")]
    assert versions == list(range(1, SCHEMA_VERSION + 1))


def test_an_older_file_is_migrated_and_keeps_its_rows(tmp_path: Path) -> None:
    path = tmp_path / "catalog.sqlite"
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("CREATE TABLE schema_version (version INTEGER PRIMARY KEY, applied_wall REAL NOT NULL)")
    MIGRATIONS[0](db)  # a file written by the first release
    db.execute("INSERT INTO schema_version VALUES (1, 0)")
    db.execute("INSERT INTO changes (wall_time, glider, dive, cmd_id, type, request, changes, client, ack_ms) "
               "VALUES (1.0, 'ga', NULL, 'c1', 'weights', '{}', '{}', 'x', 1.0)")
    db.close()
    cat = Catalog(path)
    assert cat.version() == SCHEMA_VERSION
    assert [c["cmd_id"] for c in cat.changes(glider="ga")] == ["c1"]
    names = {r[0] for r in cat._db.execute("SELECT name FROM sqlite_master WHERE type = 'index'")}
    assert {"changes_by_glider", "changes_by_dive"} <= names


def test_a_newer_file_is_refused_with_both_versions(tmp_path: Path) -> None:
    path = tmp_path / "catalog.sqlite"
    Catalog(path).close()
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("INSERT INTO schema_version VALUES (?, 0)", (SCHEMA_VERSION + 7,))
    db.close()
    with pytest.raises(CatalogError, match=rf"version {SCHEMA_VERSION + 7}.*up to {SCHEMA_VERSION}"):
        Catalog(path)


def test_a_file_that_is_not_sqlite_is_refused_clearly(tmp_path: Path) -> None:
    path = tmp_path / "catalog.sqlite"
    path.write_bytes(b"this is not a database" * 100)
    with pytest.raises(CatalogError, match="not a usable glider catalog"):
        Catalog(path)


def test_dives_newest_first_filtered_and_updated(tmp_path: Path) -> None:
    cat = Catalog(tmp_path / "catalog.sqlite")
    cat.upsert_dive("a-1", glider="a", source="sim", start_wall=10.0, state="recording")
    cat.upsert_dive("b-1", glider="b", source="sim", start_wall=20.0, state="recording")
    cat.upsert_dive("a-2", glider="a", source="sim", start_wall=30.0, state="recording")
    cat.upsert_dive("a-1", state="ended", rows=12, end_wall=15.0)
    assert [d["dive"] for d in cat.dives()] == ["a-2", "b-1", "a-1"]
    assert [d["dive"] for d in cat.dives(glider="a")] == ["a-2", "a-1"]
    assert [d["dive"] for d in cat.dives(state="ended")] == ["a-1"]
    row = cat.dive("a-1")
    assert row is not None and (row["rows"], row["state"], row["start_wall"]) == (12, "ended", 10.0)
    with pytest.raises(ValueError, match="unknown dive columns"):
        cat.upsert_dive("a-1", **{"state = 'x'; --": 1})
    with pytest.raises(sqlite3.IntegrityError):
        cat.upsert_dive("a-1", state="lost")


def _change(history: ChangeHistory, glider: str, w2: float, dive: str | None = None) -> int:
    return history.append(wall_time=100.0 + w2, glider=glider, dive=dive, cmd_id=f"c{w2}", type="weights",
                          request={"w1": 1.0, "w2": w2}, changes={"w2": {"old": 0.1, "new": w2}},
                          client="127.0.0.1:5000 (test)", ack_ms=3.5).seq


def test_the_change_history_survives_a_restart(tmp_path: Path) -> None:
    path = tmp_path / "catalog.sqlite"
    first = ChangeHistory(Catalog(path))
    seqs = [_change(first, "ga", 0.2, "ga-d1"), _change(first, "gb", 0.3), _change(first, "ga", 0.4, "ga-d1")]
    assert seqs == [1, 2, 3]
    before = first.records()
    first.catalog.close()

    again = ChangeHistory(Catalog(path))  # a new process on the same file
    assert again.records() == before
    assert [r.seq for r in again.records(glider="ga")] == [1, 3]
    assert [r.seq for r in again.records(dive="ga-d1")] == [1, 3]
    assert [r.seq for r in again.records(since_seq=1, limit=1)] == [3]
    assert again.records()[0].changes["w2"].new == 0.2 and again.records()[0].request == {"w1": 1.0, "w2": 0.2}
    assert _change(again, "gb", 0.5) == 4, "seq goes on after the restart, never reused"
    assert len(again) == 4


def test_an_in_memory_history_numbers_from_one() -> None:
    h = ChangeHistory()
    assert [_change(h, "ga", 0.2), _change(h, "ga", 0.3)] == [1, 2]
    seen = []
    h.add_listener(seen.append)
    _change(h, "gb", 0.6)
    assert [r.seq for r in seen] == [3]
