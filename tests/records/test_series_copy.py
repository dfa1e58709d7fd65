"""series.arrow by the real recorder: written at a dive's close, stale while a dive goes on, rebuilt at start."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from support import wait_for
from test_recorder import record, start_recorder

from server.bus import put_json
from server.records.dive_files import DiveFiles, read_meta, write_json_atomic
from server.records.dive_series import SeriesCache, load_series, read_copy, write_copy
from server.schema import DiveEvent, event_key, telemetry_key

pytestmark = pytest.mark.timeout(90)


def same_as_csv(csv_path: Path) -> int:
    """The copy of ``csv_path`` is current and equals the CSV read, column for column; its rows."""
    copy, text = read_copy(csv_path), load_series(csv_path)
    assert copy is not None, f"no current copy of {csv_path}"
    assert list(copy.values) == list(text.values) and np.array_equal(copy.t_s, text.t_s)
    for c, v in text.values.items():
        assert np.array_equal(copy.values[c], v, equal_nan=True), c
    return copy.rows


def test_a_dive_closed_by_the_recorder_has_its_copy_and_a_resumed_one_a_new_one(buses, tmp_path: Path) -> None:
    rec_bus, pub = buses
    recorder = start_recorder(rec_bus, tmp_path, rerun=False, end_grace_s=0.2)
    try:
        time.sleep(0.5)  # the subscription reaches the publisher's session
        dive, csv_path = "pk-d1", tmp_path / "dives" / "pk-d1" / "telemetry.csv"
        for seq in range(40):
            depth = None if seq % 7 == 0 else 0.1 * seq
            put_json(pub, telemetry_key("pk"), record("pk", dive, seq, depth_m=depth))
        wait_for(lambda: recorder.counts["written"] == 40, what="the dive's rows")
        assert not (csv_path.parent / "series.arrow").exists(), "no copy while the dive is being recorded"
        end = DiveEvent(glider="pk", t_s=3.9, wall_time=time.time(), phase="end", dive=dive, source="sim")
        put_json(pub, event_key("pk"), end)
        wait_for(lambda: (recorder.catalog.dive(dive) or {}).get("state") == "ended", 20.0, "the dive to close")
        wait_for(lambda: recorder.copies.idle() and recorder.copies.counts["written"] == 1, 20.0, "its copy")
        assert same_as_csv(csv_path) == 40
        cache = SeriesCache()
        assert cache.get(csv_path).rows == 40 and cache.loads["copy"] == 1

        for seq in range(40, 55):  # the same dive again (the vehicle kept diving): the copy is stale meanwhile
            put_json(pub, telemetry_key("pk"), record("pk", dive, seq, roll_rad=math.cos(seq)))
        wait_for(lambda: recorder.counts["written"] == 55, what="the resumed rows")
        assert read_copy(csv_path) is None
        fresh = SeriesCache()
        assert fresh.get(csv_path).rows == 55 and fresh.loads["copy_stale"] == 1 and fresh.loads["full"] == 1
    finally:
        recorder.stop()  # closes it interrupted, and waits for its copy
    assert read_meta(csv_path.parent)["state"] == "interrupted"
    assert same_as_csv(csv_path) == 55 and recorder.copies.counts["written"] == 2


def _dive(data: Path, dive: str, rows: int, state: str) -> Path:
    files = DiveFiles(data / "dives" / dive, {"dive": dive, "glider": "pq", "source": "sim", "start_wall": 1.7e9,
                                              "state": state})
    files.write_rows([record("pq", dive, seq) for seq in range(rows)])
    files.close()
    write_json_atomic(files.folder / "meta.json", {**files.meta, "state": state})
    return files.folder / "telemetry.csv"


def test_the_start_up_repair_writes_the_missing_copies(buses, tmp_path: Path) -> None:
    rec_bus, _ = buses
    crashed = _dive(tmp_path, "pq-d1", 30, "recording")  # a crash left it recording, no copy
    with crashed.open("a") as f:
        f.write("pq,sim,30,3.0,17")  # and a torn last row
    old = _dive(tmp_path, "pq-d2", 20, "ended")  # closed by a version without copies (or a crash before it)
    (old.parent / ".series.arrow.123.456.tmp").write_bytes(b"half a copy")  # a copy being written at a crash
    stale = _dive(tmp_path, "pq-d3", 10, "interrupted")
    write_copy(stale)
    with stale.open("a") as f:  # the CSV changed after its copy: rebuilt
        f.write(stale.read_text().splitlines(keepends=True)[1].replace("pq,sim,0,", "pq,sim,10,", 1))
    (tmp_path / "dives" / "pq-d4").mkdir()  # a folder without a CSV or meta.json: left alone
    recorder = start_recorder(rec_bus, tmp_path, rerun=False)
    try:
        wait_for(lambda: recorder.copies.idle() and recorder.copies.counts["written"] == 3, 20.0, "three copies")
        assert read_meta(crashed.parent)["state"] == "interrupted"
        assert same_as_csv(crashed) == 30, "the torn row cut first, then the copy"
        assert same_as_csv(old) == 20 and same_as_csv(stale) == 11
        assert not list(old.parent.glob(".series.arrow.*")), "the leftover of a crash is removed"
        assert dict(recorder.copies.counts) == {"written": 3, "missing": 2, "rebuilt": 1}
    finally:
        recorder.stop()
    restarted = start_recorder(rec_bus, tmp_path, rerun=False)  # every copy current: nothing to do
    try:
        wait_for(restarted.copies.idle, 20.0, "the scan")
        assert restarted.copies.counts["written"] == 0
    finally:
        restarted.stop()
