"""Replay of a long dive: index build, seek latency, the 10x timing contract and 100x without a record skipped.

A synthetic 6-hour dive (216,000 records at 10 Hz, the shape of ``tests/fixtures/telemetry.json``, MPC horizon 5)
is written into a temporary data folder with the recorder's own ``DiveFiles``, so it is a real dive folder. Then:

* **index**: the time to open it for replay (``ReplayDive``: the CSV's time index, the events, the first row);
* **seek**: ~200 seeks to random times of a paused :class:`~server.records.replay_bus.BusReplay`, each timed from
  the call to the moment a Zenoh subscriber (another session, loopback TCP) holds the record at or before that
  time (target p99 <= 100 ms);
* **10x**: 60 s of the dive at 10x on the bus: from the first record received to the last (target 6.0 s +- 2%),
  and the schedule's own lateness (each put against its planned time);
* **100x**: 300 s of the dive at 100x: every record of the window received, in order (target 0 skipped), and
  its duration against the planned 3.0 s.

Baseline of the same run: the machine's wake-up latency (``Event.wait(0.01)`` overshoot, p99), which bounds what
any schedule here can hold. ``/proc/loadavg`` is recorded before and after.

Then the dive view's figures of the same length of dive (``bench/dive_view.py``'s :func:`measure`, after the
replay is done: series load, ``/series`` and ``/at``, the first draw in Chromium with and without the dive's
columnar copy), each key prefixed ``view_`` (``view_first_draw_cold_ms_disk_copy``: a direct link to a dive the
service has not read, from a cold disk; target 1,000 ms). ``--no-browser`` leaves that part out.

Run: ``.venv/bin/python bench/replay.py [--rows 216000] [--seeks 200] [--no-browser]``; the last line is one flat
JSON object.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import random
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if sys.path and Path(sys.path[0]).resolve() == ROOT / "bench":
    sys.path[0] = str(ROOT)  # run as a script: bench/sim.py must not shadow the sim package

FIXTURE = ROOT / "tests" / "fixtures" / "telemetry.json"
DT_S = 0.1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loadavg() -> str:
    return Path("/proc/loadavg").read_text().strip()


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else math.nan


def write_dive(data: Path, dive: str, rows: int) -> tuple[Path, float]:
    """A dive of ``rows`` records (yaw a slow sine, w2 changed half-way with its ack); its folder, seconds."""
    from server.records.dive_files import DiveFiles, dive_dir
    from server.schema import AckEvent, Change, Telemetry

    t0 = time.perf_counter()
    base = Telemetry.model_validate({**json.loads(FIXTURE.read_text()), "dive": dive})
    files = DiveFiles(dive_dir(data, dive), {"dive": dive, "glider": base.glider, "source": "sim",
                                             "start_wall": 1.7e9, "state": "ended"})
    for start in range(0, rows, 10_000):
        files.write_rows([base.model_copy(update={
            "seq": k, "t_s": round(k * DT_S, 6), "wall_time": 1.7e9 + k * DT_S, "yaw_rad": math.sin(1e-3 * k),
            "w2": 0.1 if k < rows // 2 else 0.4}) for k in range(start, min(rows, start + 10_000))])
    half = round(rows // 2 * DT_S, 6)
    files.write_event(AckEvent(glider=base.glider, t_s=half, wall_time=1.7e9 + half, cmd_id="c-1", ok=True,
                               changes={"w2": Change(old=0.1, new=0.4)}).model_dump_json())
    files.write_meta()
    files.close()
    return files.folder, time.perf_counter() - t0


def wake_overshoot_ms(n: int = 200) -> float:
    """p99 of how late ``Event.wait(0.01)`` returns on this machine now, ms (the baseline of any schedule)."""
    ev, late = threading.Event(), []
    for _ in range(n):
        t0 = time.monotonic()
        ev.wait(0.01)
        late.append((time.monotonic() - t0 - 0.01) * 1e3)
    return pct(late, 0.99)


class Heard:
    """Receive times and records of the replay's telemetry on another session."""

    def __init__(self, session: Any, glider: str) -> None:
        from server.schema import telemetry_key

        self.times: list[float] = []
        self.t_s: list[float] = []
        self.seq: list[int] = []
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(telemetry_key(glider), self._on)

    def _on(self, sample: Any) -> None:
        doc = json.loads(bytes(sample.payload.to_bytes()))
        with self.cond:
            self.times.append(time.monotonic())
            self.t_s.append(doc["t_s"])
            self.seq.append(doc["seq"])
            self.cond.notify_all()

    def wait(self, pred: Any, timeout_s: float = 30.0) -> bool:
        with self.cond:
            return self.cond.wait_for(pred, timeout_s)

    def clear(self) -> None:
        with self.cond:
            self.times, self.t_s, self.seq = [], [], []


def bus_case(sessions: tuple[Any, Any], dive: Any, glider: str, **kw: Any) -> tuple[Any, Heard]:
    from server.records.replay_bus import BusReplay

    rep = BusReplay(sessions[0], dive, glider=glider, **kw)
    heard = Heard(sessions[1], glider)
    probe = sessions[0].declare_publisher(f"glider/{glider}/telemetry")  # wait until the subscriber is known
    deadline = time.monotonic() + 10
    while not probe.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    probe.undeclare()
    return rep, heard


def seeks(sessions: tuple[Any, Any], dive: Any, n: int) -> list[float]:
    rep, heard = bus_case(sessions, dive, "bench-seek", speed=1.0)
    rep.start()
    heard.wait(lambda: heard.t_s)
    rep.replay.pause()
    time.sleep(0.2)
    rng = random.Random(1)
    out = []
    try:
        for _ in range(n):
            t = rng.uniform(dive.t_first, dive.t_last)
            expected = float(dive.index.t_s[dive.index.last_at_or_before(t)])
            count = len(heard.t_s)
            t0 = time.monotonic()
            rep.replay.seek(t)
            if not heard.wait(lambda c=count: len(heard.t_s) > c, 10.0):
                raise RuntimeError(f"no record after a seek to {t}")
            out.append(heard.times[count] - t0)
            if heard.t_s[count] != expected:
                raise RuntimeError(f"seek to {t}: got t_s {heard.t_s[count]}, expected {expected}")
    finally:
        rep.close()
    return out


def timed(sessions: tuple[Any, Any], dive: Any, glider: str, speed: float, from_s: float,
          to_s: float) -> dict[str, Any]:
    rep, heard = bus_case(sessions, dive, glider, speed=speed, from_s=from_s, to_s=to_s)
    idx = dive.index
    expected = [float(t) for t in idx.t_s[max(idx.last_at_or_before(from_s), 0): idx.first_after(to_s)]]
    rep.start()
    try:
        if not heard.wait(lambda: len(heard.t_s) >= len(expected), (to_s - from_s) / speed + 30):
            raise RuntimeError(f"only {len(heard.t_s)} of {len(expected)} records received")
        time.sleep(0.3)  # anything more would be a duplicate
        late = list(rep.replay.lateness)
    finally:
        rep.close()
    duration = heard.times[len(expected) - 1] - heard.times[0]
    planned = (to_s - from_s) / speed
    in_order = heard.t_s == expected and heard.seq == list(range(len(heard.seq)))
    return {"expected": len(expected), "received": len(heard.t_s), "in_order": in_order,
            "skipped": len(set(expected) - set(heard.t_s)), "duration_s": duration, "planned_s": planned,
            "error_pct": 100.0 * (duration - planned) / planned, "lateness_ms_p50": pct(late, 0.5) * 1e3,
            "lateness_ms_p99": pct(late, 0.99) * 1e3, "lateness_ms_max": max(late) * 1e3}


def main() -> int:
    from server.bus import ZenohOptions, open_session
    from server.records.replay_dive import ReplayDive

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=216_000, help="records of the dive (default 6 h at 10 Hz)")
    parser.add_argument("--seeks", type=int, default=200)
    parser.add_argument("--no-browser", action="store_true", help="leave out the dive view (Chromium) figures")
    args = parser.parse_args()
    load0 = loadavg()
    baseline = wake_overshoot_ms()
    with tempfile.TemporaryDirectory(prefix="bench-replay-") as tmp:
        folder, write_s = write_dive(Path(tmp), "bench-20261215T000000Z-001", args.rows)
        size_mb = (folder / "telemetry.csv").stat().st_size / 1e6
        t0 = time.perf_counter()
        dive = ReplayDive(folder)
        open_s = time.perf_counter() - t0
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        with open_session(ZenohOptions(listen=(endpoint,))) as a, \
                open_session(ZenohOptions(connect=(endpoint,))) as b:
            seek_s = seeks((a, b), dive, args.seeks)
            mid = round(dive.t_last / 2, 1)
            ten = timed((a, b), dive, "bench-10x", 10.0, mid, mid + 60.0)
            hundred = timed((a, b), dive, "bench-100x", 100.0, mid + 100.0, mid + 400.0)
    summary = {
        "rows": len(dive.index), "csv_mb": round(size_mb, 1), "write_s": round(write_s, 2),
        "index_build_s": round(dive.index.build_s, 3), "open_s": round(open_s, 3),
        "index_rows_per_s": round(len(dive.index) / dive.index.build_s),
        "seek_ms_p50": round(pct(seek_s, 0.5) * 1e3, 2), "seek_ms_p99": round(pct(seek_s, 0.99) * 1e3, 2),
        "seek_ms_max": round(max(seek_s) * 1e3, 2), "seeks": len(seek_s),
        "x10_window_s": 60.0, "x10_duration_s": round(ten["duration_s"], 4),
        "x10_error_pct": round(ten["error_pct"], 3), "x10_lateness_ms_p50": round(ten["lateness_ms_p50"], 2),
        "x10_lateness_ms_p99": round(ten["lateness_ms_p99"], 2),
        "x10_received": ten["received"], "x10_expected": ten["expected"],
        "x100_window_s": 300.0, "x100_expected": hundred["expected"], "x100_received": hundred["received"],
        "x100_skipped": hundred["skipped"], "x100_in_order": hundred["in_order"],
        "x100_duration_s": round(hundred["duration_s"], 4), "x100_error_pct": round(hundred["error_pct"], 3),
        "x100_lateness_ms_p50": round(hundred["lateness_ms_p50"], 2),
        "x100_lateness_ms_p99": round(hundred["lateness_ms_p99"], 2),
        "x100_lateness_ms_max": round(hundred["lateness_ms_max"], 2),
        "baseline_wake_overshoot_ms_p99": round(baseline, 3),
        "seek_p99_over_wake_p99": round(pct(seek_s, 0.99) * 1e3 / baseline, 2) if baseline > 0 else None,
        "target_seek_ms": 100.0, "target_x10_error_pct": 2.0, "target_x100_skipped": 0,
        "loadavg_start": load0, "loadavg_end": loadavg(),
        "seek_median_ms": round(statistics.median(seek_s) * 1e3, 2),
    }
    print(f"{summary['rows']} rows ({summary['csv_mb']} MB) indexed in {summary['index_build_s']} s; seek p50 "
          f"{summary['seek_ms_p50']} ms p99 {summary['seek_ms_p99']} ms; 60 s at 10x took "
          f"{ten['duration_s']:.3f} s "
          f"({ten['error_pct']:+.2f}%); 300 s at 100x: {hundred['received']}/{hundred['expected']} received, "
          f"{hundred['skipped']} skipped, {hundred['duration_s']:.3f} s ({hundred['error_pct']:+.2f}%); "
          f"load {summary['loadavg_start']}", file=sys.stderr)
    if not args.no_browser:
        summary.update(dive_view(args.rows))
    print(json.dumps(summary))
    return 0


def dive_view(rows: int) -> dict[str, Any]:
    """``bench/dive_view.py``'s figures for a dive of ``rows`` records, keys prefixed ``view_`` (lists as text:
    the summary stays one flat object)."""
    from bench.dive_view import measure

    view = measure(rows)
    print(f"dive view: first draw, direct link, cold disk: {view.get('first_draw_cold_ms_disk')} ms from the CSV, "
          f"{view.get('first_draw_cold_ms_disk_copy')} ms with series.arrow (target "
          f"{view['target_first_draw_ms']} ms)", file=sys.stderr)
    return {f"view_{k}": " ".join(f"{x:.2f}" for x in v) if isinstance(v, list) else v
            for k, v in view.items() if k != "bench"}


if __name__ == "__main__":
    raise SystemExit(main())
