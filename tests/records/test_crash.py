"""Crash safety with a real ``kill -9`` of a ``glider record`` process in the middle of a dive.

A publisher in the test puts a dive's telemetry on real Zenoh (loopback TCP) at 20 Hz and notes when it put each
record; the recorder is a real process, killed with SIGKILL at an arbitrary moment. Every record put more than
0.2 s before the kill must be in the CSV; the restarted recorder marks the dive ``interrupted`` (the glider went
quiet) or goes on appending to it with the gap noted (the glider kept diving).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from support import free_port, wait_for

from server.bus import ZenohOptions, open_session, put_json
from server.records.catalog import Catalog
from server.records.dive_files import read_meta
from server.records.dive_series import read_copy
from server.records.telemetry_csv import read_telemetry_csv
from server.schema import DiveEvent, Telemetry, event_key, telemetry_key

pytestmark = pytest.mark.timeout(120)

GLIDER_BIN = shutil.which("glider") or str(Path(sys.executable).with_name("glider"))
FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "telemetry.json"
GLIDER, DIVE = "kx", "kx-20261215T000000Z-001"
PROMISE_S = 0.2


class Publisher:
    """Puts the dive's records at ``rate_hz`` on its own thread; ``put`` is [(seq, wall time of the put)]."""

    def __init__(self, session: object, rate_hz: float = 20.0) -> None:
        self.session = session
        self.period_s = 1.0 / rate_hz
        self.put: list[tuple[int, float]] = []
        self.seq = 0
        self._run = threading.Event()
        self._quit = threading.Event()
        self._doc = json.loads(FIXTURE.read_text())
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._quit.is_set():
            if self._run.wait(0.05):
                doc = {**self._doc, "glider": GLIDER, "dive": DIVE, "seq": self.seq, "t_s": 0.05 * self.seq,
                       "wall_time": time.time(), "yaw_rad": math.sin(0.05 * self.seq)}
                put_json(self.session, telemetry_key(GLIDER), Telemetry.model_validate(doc))  # type: ignore[arg-type]
                self.put.append((self.seq, time.time()))
                self.seq += 1
                time.sleep(self.period_s)

    def start(self) -> None:
        self._run.set()

    def pause(self) -> None:
        self._run.clear()
        time.sleep(0.1)

    def close(self) -> None:
        self._quit.set()
        self._thread.join(5)


@pytest.fixture
def bus() -> Iterator[tuple[str, object]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohOptions(listen=(endpoint,))) as session:
        yield endpoint, session


def start_recorder(data: Path, endpoint: str, log: Path) -> subprocess.Popen[bytes]:
    err = log.open("ab")
    proc = subprocess.Popen([GLIDER_BIN, "record", "--data", str(data), "--rerun", "off",
                             "--zenoh-connect", endpoint], stdout=subprocess.DEVNULL, stderr=err,
                            start_new_session=True)
    wait_for(lambda: (data / "recorder.json").exists() and json.loads((data / "recorder.json").read_text())
             .get("pid") == proc.pid, 40.0, "the recorder to start")
    return proc


def rows(data: Path) -> list[int]:
    path = data / "dives" / DIVE / "telemetry.csv"
    return [r.seq for r in read_telemetry_csv(path)] if path.exists() else []


def kill9(proc: subprocess.Popen[bytes]) -> float:
    os.kill(proc.pid, signal.SIGKILL)
    t_kill = time.time()
    assert proc.wait(10) == -signal.SIGKILL
    return t_kill


def assert_kept_until(data: Path, pub: Publisher, t_kill: float) -> list[int]:
    """Every record put between the first recorded one and ``t_kill - 0.2 s`` is in the CSV."""
    got = rows(data)
    due = [s for s, t in pub.put if got[0] <= s and t < t_kill - PROMISE_S]
    missing = sorted(set(due) - set(got))
    assert not missing, f"{len(missing)} records put more than {PROMISE_S} s before the kill are not on disk"
    return got


def test_kill9_then_the_glider_goes_quiet_marks_the_dive_interrupted(bus, tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    endpoint, session = bus
    data, log = tmp_path / "data", tmp_path / "recorder.log"
    proc = start_recorder(data, endpoint, log)
    pub = Publisher(session)
    try:
        pub.start()
        wait_for(lambda: len(rows(data)) >= 30, 20.0, "30 rows on disk")
        time.sleep(0.37)  # an arbitrary moment between two flushes
        t_kill = kill9(proc)
        pub.pause()
    finally:
        pub.close()
    got = assert_kept_until(data, pub, t_kill)
    csv_path = data / "dives" / DIVE / "telemetry.csv"
    with csv_path.open("a") as f:  # as if the kill had come in the middle of a row
        f.write("kx,sim,99999,0.5,17")
    assert rows(data) == got, "the torn line is dropped when read"
    assert read_meta(data / "dives" / DIVE)["state"] == "recording"

    proc = start_recorder(data, endpoint, log)
    try:
        meta = read_meta(data / "dives" / DIVE)
        assert meta["state"] == "interrupted" and "crash" in meta["interrupted"]
        assert (meta["rows"], meta["seq_last"], meta["lost"]) == (len(got), got[-1], 0)
        row = Catalog(data / "catalog.sqlite").dive(DIVE)
        assert row is not None and row["state"] == "interrupted" and row["rows"] == len(got)
        assert not csv_path.read_text().endswith("17"), "the torn tail was cut before anything is appended"
        store = RrdReader(data / "dives" / DIVE / "recording.rrd").stream().collect()  # rebuilt from the CSV
        frame = store.reader(index="sim_time", contents="/glider/**", fill_latest_at=False).to_pandas()
        assert frame[f"/glider/{GLIDER}/yaw_rad:Scalars:scalars"].notna().sum() == len(got)
        copy = wait_for(lambda: read_copy(csv_path), 20.0, "series.arrow written after the repair")
        assert copy.values["seq"].tolist() == got, "the dive view's columnar copy, from the repaired CSV"
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    assert "torn last line" in log.read_text()


def test_kill9_while_the_glider_keeps_diving_resumes_the_dive_with_the_gap_noted(bus, tmp_path: Path) -> None:
    endpoint, session = bus
    data, log = tmp_path / "data", tmp_path / "recorder.log"
    proc = start_recorder(data, endpoint, log)
    pub = Publisher(session)
    try:
        pub.start()
        wait_for(lambda: len(rows(data)) >= 20, 20.0, "20 rows on disk")
        time.sleep(0.21)
        t_kill = kill9(proc)
        before = assert_kept_until(data, pub, t_kill)
        proc = start_recorder(data, endpoint, log)  # the glider dives on meanwhile
        n_restart = pub.seq
        wait_for(lambda: len(rows(data)) >= len(before) + 20, 20.0, "rows after the restart")
        pub.pause()
        put_json(session, event_key(GLIDER), DiveEvent(glider=GLIDER, t_s=0.05 * pub.seq, wall_time=time.time(),  # type: ignore[arg-type]
                                                       phase="end", dive=DIVE, source="sim"))
        wait_for(lambda: Catalog(data / "catalog.sqlite").dive(DIVE)["state"] == "ended", 20.0,  # type: ignore[index]
                 "the dive to end")
    finally:
        pub.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    got = rows(data)
    assert got[: len(before)] == before and len(got) == len(set(got)), "appended to the same file, no duplicate"
    assert got == sorted(got) and got[-1] == pub.seq - 1
    meta = read_meta(data / "dives" / DIVE)
    assert meta["state"] == "ended" and len(meta["resumes"]) == 1
    assert meta["resumes"][0]["after_seq"] == before[-1] and meta["resumes"][0]["previous_state"] == "interrupted"
    gaps = meta["gaps"]
    assert len(gaps) == 1 and gaps[0]["cause"] == "recorder down" and gaps[0]["after_seq"] == before[-1]
    assert before[-1] < gaps[0]["next_seq"] <= n_restart + 20
    assert meta["rows"] == len(got) and meta["lost"] == gaps[0]["missing"]
    events = [json.loads(x) for x in (data / "dives" / DIVE / "events.jsonl").read_text().splitlines()]
    assert [e["type"] for e in events if e["type"] != "dive"] == ["recorder", "recorder"]  # repaired, resumed
