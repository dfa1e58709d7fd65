"""``glider replay DIVE`` as a process on a real bus, its damage report, and ``--rerun``'s stream (no GUI here)."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import rerun as rr
from dive_maker import write_dive
from support import free_port, wait_for

from server.bus import ZenohOptions, open_session
from server.records.replay_dive import ReplayDive
from server.records.replay_rerun import log_dive, viewer_command
from server.records.telemetry_csv import read_telemetry_csv
from server.schema import Telemetry, telemetry_key

pytestmark = pytest.mark.timeout(90)
GLIDER_BIN = shutil.which("glider") or str(Path(sys.executable).with_name("glider"))
DIVE = "sg-042-20261215T100000Z-007"


def _glider(*args: str) -> subprocess.Popen[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GLIDER_")}
    return subprocess.Popen([GLIDER_BIN, "replay", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env, start_new_session=True)


def test_glider_replay_puts_the_dive_on_the_bus_as_another_glider_and_prints_progress(tmp_path: Path) -> None:
    write_dive(tmp_path, DIVE, 300)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[Telemetry] = []
    with open_session(ZenohOptions(listen=(endpoint,))) as session:
        session.declare_subscriber(telemetry_key("pilot-view"), lambda s: got.append(
            Telemetry.model_validate_json(bytes(s.payload.to_bytes()))))
        proc = _glider(DIVE, "--data", str(tmp_path), "--speed", "20", "--from", "5", "--to", "15", "--loop",
                       "--as", "pilot-view", "--zenoh-connect", endpoint)
        try:
            wait_for(lambda: len(got) >= 300, 30.0, "records of the replay")  # three passes of 101, 1.5 s
        finally:
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    assert "as glider pilot-view (source replay)" in out and "glider replay: t_s " in out and "done:" in out
    assert {(r.glider, r.source) for r in got} == {("pilot-view", "replay")}
    assert all(5.0 <= r.t_s <= 15.0 for r in got)
    assert [r.seq for r in got] == list(range(got[0].seq, got[0].seq + len(got)))


def test_glider_replay_says_where_a_damaged_dive_stops(tmp_path: Path) -> None:
    folder = write_dive(tmp_path, DIVE, 60)
    csv = folder / "telemetry.csv"
    csv.write_text(csv.read_text()[:-40])  # torn in the middle of its last row (line 61)
    proc = _glider(str(folder), "--speed", "1000", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    assert "replay stops at telemetry.csv line 61 (after t_s 5.8 s): a torn last line" in out
    assert "59 records" in out and "stopped at telemetry.csv line 61" in out


def test_glider_replay_refuses_an_unknown_dive_and_a_bad_speed(tmp_path: Path) -> None:
    out, _ = _glider("nope-1", "--data", str(tmp_path)).communicate(timeout=60)
    assert "no dive 'nope-1'" in out
    write_dive(tmp_path, DIVE, 10)
    proc = _glider(DIVE, "--data", str(tmp_path), "--speed", "0")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "speed must be in [0.25, 1000]" in out


def test_rerun_opens_the_rrd_or_logs_the_rows_of_a_dive_without_one(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    folder = write_dive(tmp_path, DIVE, 50)
    assert viewer_command(folder) is None  # no recording.rrd: the rows are logged instead
    dive = ReplayDive(folder)
    out = tmp_path / "logged.rrd"
    rec = rr.RecordingStream("glider_steering", recording_id="t")
    rec.save(str(out))
    assert log_dive(rec, dive, from_s=1.0, to_s=3.0) == 21
    rec.flush(timeout_sec=10.0)
    rec.disconnect()
    df = RrdReader(out).stream().collect().reader(index="sim_time", contents="/glider/**").to_pandas()
    yaw = df[["sim_time", "/glider/sg-042/yaw_rad:Scalars:scalars"]].dropna()
    csv_rows = [r for r in read_telemetry_csv(folder / "telemetry.csv") if 1.0 <= r.t_s <= 3.0]
    assert [v[0] for v in yaw.iloc[:, 1]] == [r.yaw_rad for r in csv_rows]
    (folder / "recording.rrd").write_bytes(out.read_bytes())
    cmd = viewer_command(folder)
    assert cmd is not None and cmd[1] == str(folder / "recording.rrd") and Path(cmd[0]).name == "rerun"
