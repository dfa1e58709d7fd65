"""server.records.dive_series: columns of a CSV, min/max decimation, at-or-before, torn and corrupt files."""
from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import numpy as np
import pytest
from test_telemetry_csv import _record

from server.records.dive_series import (
    CopyError,
    DiveSeries,
    SeriesCache,
    config_at,
    dive_marks,
    load_series,
    read_copy,
    write_copy,
)
from server.records.telemetry_csv import TelemetryCsvWriter, read_telemetry_csv


def _rec(seq: int, yaw: float = 0.0, depth: float | None = 1.0, mode: str = "auto"):  # type: ignore[no-untyped-def]
    r = _record(seq=seq, order=2)
    return r.model_copy(update={"yaw_rad": yaw, "depth_m": depth, "mode": mode})


def _write(path: Path, recs: list, append: bool = False) -> None:  # type: ignore[type-arg]
    with TelemetryCsvWriter(path, append=append) as w:
        w.write_many(recs)


def test_columns_equal_the_records_read_back(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, [_rec(i, yaw=math.sin(i / 7), depth=None if i == 3 else 0.5 * i,
                       mode="manual" if i > 5 else "auto") for i in range(20)])
    s = load_series(path)
    back = list(read_telemetry_csv(path))
    assert s.rows == 20 and s.error is None
    assert s.t_s.tolist() == [r.t_s for r in back]
    assert s.values["yaw_rad"].tolist() == [r.yaw_rad for r in back]  # exact: float64 of the shortest repr
    assert math.isnan(s.values["depth_m"][3]) and s.values["depth_m"][4] == 2.0
    assert s.values_at(back[7].t_s)["mode"] == "manual" and s.values_at(0.0)["mode"] == "auto"
    assert s.values_at(0.0)["mpc.status"] == "solved"
    assert "estimate.a[2]" in s.signals() and "estimate.a[3]" not in s.signals()  # order 2: a[3..] empty
    assert "roll_rad" not in s.signals()  # every roll cell is empty in these records


def test_at_or_before_a_time(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, [_rec(i, yaw=0.01 * i) for i in range(10)])  # t_s = 0.0, 0.1, ... 0.9
    s = load_series(path)
    t = s.t_s
    assert s.values_at(t[4])["yaw_rad"] == 0.04, "exactly at a row: that row"
    assert s.values_at(t[4] + 0.05)["yaw_rad"] == 0.04, "between rows: the row before"
    assert s.values_at(t[5] - 1e-9)["yaw_rad"] == 0.04
    assert s.values_at(-0.001) is None, "before the first row: nothing"
    assert s.values_at(100.0)["seq"] == 9, "after the last row: the last"
    assert s.values_at(t[0])["row"] == 0


def test_decimation_keeps_every_extreme(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    rng = np.random.default_rng(4)
    yaw = rng.uniform(-0.5, 0.5, 3000)
    yaw[1234], yaw[2999], yaw[0] = 1.5, -1.4, 1.2  # single-row spikes: a decimation by stride would miss them
    _write(path, [_rec(i, yaw=float(y)) for i, y in enumerate(yaw)])
    s = load_series(path)
    d = s.decimate(float(s.t_s[0]), float(s.t_s[-1]), 100, ["yaw_rad"])
    assert d["decimated"] and d["buckets"] == 100 and d["rows"] == 3000
    lo, hi = d["signals"]["yaw_rad"]["min"], d["signals"]["yaw_rad"]["max"]
    assert max(hi) == 1.5 and min(lo) == -1.4 and hi[0] == 1.2 and lo[-1] == -1.4
    # every bucket's min/max is the min/max of the rows in it
    width = (s.t_s[-1] - s.t_s[0]) / 100
    b = np.minimum(((s.t_s - s.t_s[0]) / width).astype(int), 99)
    for k in (0, 41, 99):
        assert lo[k] == yaw[b == k].min() and hi[k] == yaw[b == k].max()
    # a window with fewer rows than buckets: the rows themselves
    few = s.decimate(float(s.t_s[10]), float(s.t_s[19]), 100, ["yaw_rad"])
    assert not few["decimated"] and few["t_s"] == s.t_s[10:20].tolist()
    assert few["signals"]["yaw_rad"]["min"] == yaw[10:20].tolist()


def test_empty_buckets_and_empty_cells_are_null(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    recs = [_rec(i, depth=None if i < 10 else 2.0) for i in range(20)]
    recs += [_rec(i).model_copy(update={"t_s": 10.0 + 0.1 * i}) for i in range(20, 40)]  # a 8 s hole
    _write(path, recs)
    s = load_series(path)
    d = s.decimate(0.0, 12.0, 12, ["depth_m"])
    depth = d["signals"]["depth_m"]
    assert depth["min"][0] is None, "a bucket whose cells are all empty"
    assert depth["max"][1] == 2.0
    assert depth["min"][5] is None and depth["max"][5] is None, "a bucket without rows"


def test_unwrapped_angles_stay_continuous(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    yaw = [3.1, 3.13, -3.13, -3.1]  # through +-180 degrees
    recs = [_rec(i, yaw=y).model_copy(update={"ref_yaw_rad": -3.0}) for i, y in enumerate(yaw)]
    _write(path, recs)
    s = load_series(path)
    assert np.allclose(s.drawn("yaw_rad"), [3.1, 3.13, 2 * math.pi - 3.13, 2 * math.pi - 3.1])
    assert np.allclose(s.drawn("ref_yaw_rad"), 2 * math.pi - 3.0), "the reference within pi of the yaw"
    assert s.values_at(1.0)["yaw_rad"] == -3.1, "the values themselves stay as recorded"


def test_a_torn_last_line_waits_until_it_is_complete(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, [_rec(i) for i in range(5)])
    whole = path.read_text()
    last = _line_of(tmp_path, _rec(5))
    path.write_text(whole + last[:30])
    cache = SeriesCache()
    s = cache.get(path)
    assert s.rows == 5 and s.error is None
    with path.open("a") as f:
        f.write(last[30:])
    s = cache.get(path)
    assert s.rows == 6 and s.values["seq"][-1] == 5 and cache.loads["appended"] == 1


def _line_of(tmp_path: Path, rec) -> str:  # type: ignore[no-untyped-def]
    p = tmp_path / "one.csv"
    _write(p, [rec])
    return p.read_text().splitlines(keepends=True)[1]


def test_a_corrupt_line_stops_the_load_and_is_reported(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, [_rec(i) for i in range(6)])
    lines = path.read_text().splitlines(keepends=True)
    lines[4] = lines[4].replace(",auto,", ",auto,oops,", 1)  # row seq 3 (line 5) gets a cell too many
    path.write_text("".join(lines))
    with caplog.at_level(logging.WARNING):
        s = load_series(path)
    assert s.rows == 3 and s.values["seq"].tolist() == [0, 1, 2]
    assert s.error is not None and s.error.startswith("line 5:") and "cells" in s.error
    assert "line 5" in caplog.text
    lines = path.read_text().splitlines(keepends=True)
    lines[4] = lines[4].replace(",auto,oops,", ",auto,", 1)
    cells = lines[2].split(",")
    cells[6] = "north"  # yaw_rad of line 3 is not a number
    lines[2] = ",".join(cells)
    path.write_text("".join(lines))
    s = load_series(path)
    assert s.rows == 1 and s.error is not None and s.error.startswith("line 3:") and "yaw_rad" in s.error


def test_a_growing_file_reads_only_what_was_appended(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, [_rec(i, yaw=0.01 * i) for i in range(50)])
    cache = SeriesCache()
    first = cache.get(path)
    assert first.rows == 50 and cache.loads == {"full": 1, "appended": 0, "cached": 0, "copy": 0, "copy_stale": 0,
                                             "copy_errors": 0}
    assert cache.get(path) is first and cache.loads["cached"] == 1
    _write(path, [_rec(i, yaw=0.01 * i) for i in range(50, 80)], append=True)
    grown = cache.get(path)
    assert grown.rows == 80 and cache.loads["appended"] == 1 and cache.loads["full"] == 1
    assert grown.values["yaw_rad"].tolist() == [r.yaw_rad for r in read_telemetry_csv(path)]
    assert grown.values_at(7.95)["seq"] == 79
    _write(path, [_rec(i) for i in range(10)])  # rewritten shorter: loaded again
    again = cache.get(path)
    assert again.rows == 10 and cache.loads["full"] == 2


def test_the_cache_is_bounded_by_rows(tmp_path: Path) -> None:
    cache = SeriesCache(max_rows=25)
    paths = []
    for k in range(3):
        p = tmp_path / f"d{k}.csv"
        _write(p, [_rec(i) for i in range(10)])
        paths.append(p)
        cache.get(p)
    assert len(cache._items) == 2 and paths[0] not in cache._items


def test_marks_and_the_configuration_in_force(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, [_rec(i) for i in range(40)])  # t_s 0.0 .. 3.9, wall 1.7e9 + t_s
    s = load_series(path)
    events = [
        {"type": "dive", "phase": "start", "dive": "d-1", "t_s": 0.0, "wall_time": 1.7e9},
        {"type": "ack", "cmd_id": "c1", "ok": True, "t_s": 1.0, "wall_time": 1.7e9 + 0.95,
         "changes": {"w2": {"old": 0.1, "new": 0.4}, "w1": {"old": 1.0, "new": 1.0}}},
        {"type": "change", "cmd_type": "weights", "cmd_id": "c1", "wall_time": 1.7e9 + 0.96,
         "changes": {"w2": {"old": 0.1, "new": 0.4}}, "client": "127.0.0.1 (panel)"},
        {"type": "ack", "cmd_id": "c2", "ok": False, "error": "w2: too big", "t_s": 1.5, "wall_time": 1.7e9 + 1.5},
        {"type": "change", "cmd_type": "estimator", "cmd_id": "c3", "wall_time": 1.7e9 + 2.0,
         "changes": {"estimator.order": {"old": 2, "new": 5}}, "client": "cli"},  # no ack on file
    ]
    marks = dive_marks(events, s)
    assert [(m["t_s"], m["type"]) for m in marks] == [(0.0, "dive"), (1.0, "weights"), (1.5, "refused"),
                                                       (s.t_s[20], "estimator")]
    assert marks[1]["client"] == "127.0.0.1 (panel)" and marks[1]["changes"]["w2"] == {"old": 0.1, "new": 0.4}
    start = {"w1": 1.0, "w2": 0.1, "mode": "auto", "estimator": {"order": 2, "forgetting": 1.0}, "dt_s": 0.1}
    before = config_at(start, marks, 0.99, None)
    after = config_at(start, marks, 1.0, None)
    assert before["w2"] == 0.1 and after["w2"] == 0.4 and after["dt_s"] == 0.1
    assert config_at(start, marks, 3.0, None)["estimator"] == {"order": 5, "forgetting": 1.0}
    row = s.values_at(0.5)
    assert config_at(start, marks, 0.5, row)["w2"] == row["w2"], "the row's own account wins"
    assert start["w2"] == 0.1, "the start configuration is not modified"


# --- the columnar copy (series.arrow) ----------------------------------------------------------------------------
def _same(a: DiveSeries, b: DiveSeries) -> None:
    """Every array bit for bit (NaN where NaN) and the load's own account."""
    assert list(a.values) == list(b.values) and a.header == b.header
    assert np.array_equal(a.t_s, b.t_s)
    for c in a.values:
        assert a.values[c].dtype == b.values[c].dtype == np.float64
        assert np.array_equal(a.values[c], b.values[c], equal_nan=True), c
    assert (a.offset, a.lines, a.error, a.size, a.mtime_ns, a.unsorted) == \
        (b.offset, b.lines, b.error, b.size, b.mtime_ns, b.unsorted)


def test_the_copy_equals_the_csv_read_exactly(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    recs = [_rec(i, yaw=math.sin(i / 7) / 3, depth=None if i % 5 == 0 else 0.1 * i + 1e-13,
                 mode="manual" if i > 20 else "auto") for i in range(60)]
    recs += [_rec(i).model_copy(update={"t_s": 0.05 * (i - 60)}) for i in range(60, 70)]  # t_s going back
    _write(path, recs)
    assert write_copy(path) == tmp_path / "series.arrow"
    csv_read, copy = load_series(path), read_copy(path)
    assert copy is not None and copy.rows == 70 and copy.unsorted
    _same(csv_read, copy)
    assert "estimate.a[3]" in copy.values and "estimate.a[3]" not in copy.signals(), "order 2: kept, all empty"
    assert copy.values_at(copy.t_s[40]) == csv_read.values_at(csv_read.t_s[40])
    d = {"from_s": 0.0, "to_s": 6.0, "buckets": 7, "signals": ["yaw_rad", "depth_m", "mode"]}
    assert copy.decimate(**d) == csv_read.decimate(**d)  # type: ignore[arg-type]
    cache = SeriesCache()
    assert cache.get(path).values_at(2.0) == csv_read.values_at(2.0)
    assert cache.loads["copy"] == 1 and cache.loads["full"] == 0, "the service reads the copy, not the CSV"
    # a CSV that stops at a corrupt line: the copy says so too
    lines = path.read_text().splitlines(keepends=True)
    lines[10] = lines[10].replace(",auto,", ",auto,oops,", 1)
    path.write_text("".join(lines))
    write_copy(path)
    copy = read_copy(path)
    assert copy is not None and copy.rows == 9 and copy.error is not None and copy.error.startswith("line 11:")
    _same(load_series(path), copy)


def test_a_stale_copy_is_not_used(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, [_rec(i, yaw=0.01 * i) for i in range(30)])
    write_copy(path)
    _write(path, [_rec(i, yaw=0.01 * i) for i in range(30, 40)], append=True)  # the dive went on after a restart
    assert read_copy(path) is None, "the CSV is longer than the copy says"
    cache = SeriesCache()
    s = cache.get(path)
    assert s.rows == 40 and s.values["yaw_rad"][-1] == 0.39
    assert cache.loads["copy_stale"] == 1 and cache.loads["full"] == 1 and cache.loads["copy"] == 0
    write_copy(path)
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))  # same size, another mtime: rewritten
    assert read_copy(path) is None
    s = SeriesCache().get(path)
    assert s.rows == 40 and s.mtime_ns == path.stat().st_mtime_ns


def test_a_corrupt_copy_falls_back_to_the_csv(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, [_rec(i, yaw=0.01 * i) for i in range(50)])
    good = load_series(path)
    write_copy(path)
    blob = (tmp_path / "series.arrow").read_bytes()
    yaw = np.ascontiguousarray(good.values["yaw_rad"]).tobytes()
    at = blob.index(yaw)  # the yaw column's bytes in the file
    flipped = blob[:at + 81] + bytes([blob[at + 81] ^ 0x10]) + blob[at + 82:]
    cases = {"checksum": flipped, "unreadable": blob[: len(blob) // 2], "unreadable ": b"x" * 200,
             " unreadable": b""}  # a flipped bit in the rows, truncated, not Arrow, empty
    for k, (case, data) in enumerate(cases.items(), start=1):
        (tmp_path / "series.arrow").write_bytes(data)
        with pytest.raises(CopyError, match=case.strip()):
            read_copy(path)
        cache = SeriesCache()
        with caplog.at_level(logging.WARNING):
            s = cache.get(path)
        _same(good, s)
        assert cache.loads["copy_errors"] == 1 and cache.loads["full"] == 1, case
        assert "series.arrow" in caplog.text and len(caplog.records) >= k, case
    (tmp_path / "series.arrow").write_bytes(blob)
    assert read_copy(path) is not None, "the intact copy itself reads"
