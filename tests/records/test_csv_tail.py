"""telemetry.csv after a crash: a torn last line is dropped with a warning, appends resume cleanly, windows."""
from __future__ import annotations

import logging
from pathlib import Path

import pytest
from test_telemetry_csv import _record

from server.records.telemetry_csv import (
    TelemetryCsvWriter,
    drop_torn_tail,
    iter_csv_window,
    read_telemetry_csv,
)


def _write(path: Path, n: int, horizon: int = 5) -> None:
    with TelemetryCsvWriter(path, horizon) as w:
        w.write_many([_record(seq=i) for i in range(n)])


def test_a_torn_last_line_is_dropped_with_a_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, 5)
    whole = path.read_text()
    last = whole.splitlines(keepends=True)[-1]
    path.write_text(whole + last[: len(last) // 2])  # the writer died halfway through row 6
    with caplog.at_level(logging.WARNING):
        back = list(read_telemetry_csv(path))
    assert [r.seq for r in back] == [0, 1, 2, 3, 4]
    assert "torn last line" in caplog.text
    chunks = "".join(iter_csv_window(path))
    assert chunks == whole, "the window reader drops the torn line too"


def test_a_file_torn_inside_its_header_reads_as_empty(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    path.write_text("glider,source,se")
    assert list(read_telemetry_csv(path)) == []
    path.write_text("")
    assert list(read_telemetry_csv(path)) == []


def test_append_after_cutting_the_torn_tail(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, 3)
    with path.open("a") as f:
        f.write("sg-042,sim,3,0.3")  # torn
    assert drop_torn_tail(path) == len("sg-042,sim,3,0.3")
    with TelemetryCsvWriter(path, 5, append=True) as w:  # no second header
        w.write_many([_record(seq=i) for i in range(3, 6)])
    assert [r.seq for r in read_telemetry_csv(path)] == [0, 1, 2, 3, 4, 5]
    with pytest.raises(ValueError, match="cannot append"):
        TelemetryCsvWriter(path, 7, append=True)  # another horizon: other columns


def test_a_window_keeps_the_rows_within_from_s_and_to_s(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    _write(path, 50)  # t_s = 0.0, 0.1, ... 4.9
    text = "".join(iter_csv_window(path, from_s=1.0, to_s=2.0, chunk_lines=3))
    lines = text.splitlines()
    assert lines[0].startswith("glider,source,seq,t_s")
    seqs = [int(line.split(",")[2]) for line in lines[1:]]
    assert seqs == [s for s in range(50) if 1.0 <= 0.1 * s <= 2.0]
    assert "".join(iter_csv_window(path, from_s=10.0)).count("\n") == 1, "only the header"
