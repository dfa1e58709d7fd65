"""Process benchmark: the rate of a real ``glider sim`` process, its ``--speed`` ratio, and its control rate under
a flood of garbage commands (the figures that tests/server/test_vehicle_process.py only checks as conditions).

Each case runs ``glider sim`` as a real process on loopback (multicast scouting off); this process is the
operator. Baselines in the same run: the nominal rate (10 Hz, 1 / dt), the nominal speed, and for the flood the
same process's rate over the same span just before the flood.

    .venv/bin/python bench/process.py [--seconds S]

The last line printed is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server import bus, schema  # noqa: E402

DT_S = 0.1
GARBAGE = [b"{", b"\xff" * 300, b'{"type":"weights","id":"x","w1":NaN,"w2":1}', b"[]" * 100,
           b'{"type":"warp","id":"y"}', b'{"type":"manual","id":"z","u_m":1}', b"x" * 5000]


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Sink:
    """Telemetry records of every glider, with the receive time."""

    def __init__(self, session) -> None:
        self.recs: list[schema.Telemetry] = []
        self._lock = threading.Lock()
        session.declare_subscriber(schema.ALL_TELEMETRY, self._on)

    def _on(self, sample) -> None:
        rec = schema.Telemetry.model_validate_json(bus.payload_bytes(sample))
        with self._lock:
            self.recs.append(rec)

    def since(self, t_wall: float) -> list[schema.Telemetry]:
        with self._lock:
            return [r for r in self.recs if r.wall_time >= t_wall]


def with_sim(args: list[str], body):
    ep = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "server", "--log-level", "WARNING", "sim", "--zenoh-listen", ep,
                             *args], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        with bus.open_session(bus.ZenohOptions(connect=(ep,))) as session:
            sink = Sink(session)
            deadline = time.monotonic() + 60
            while len(sink.recs) < 20:
                if time.monotonic() > deadline:
                    raise RuntimeError("no telemetry from glider sim")
                time.sleep(0.05)
            return body(session, sink)
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(120)  # (a heavily loaded machine can take long; the tests check the clean stop itself)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def rate_hz(recs: list[schema.Telemetry]) -> float:
    wall = np.array([r.wall_time for r in recs])
    return float((len(recs) - 1) / (wall[-1] - wall[0]))


def real_time(seconds: float) -> dict:
    def body(_session, sink: Sink) -> dict:
        t0 = time.time()
        time.sleep(seconds)
        recs = sink.since(t0)
        return {"realtime_rate_hz": rate_hz(recs), "realtime_rate_ratio_vs_nominal": rate_hz(recs) * DT_S,
                "realtime_max_gap_s": float(np.diff([r.wall_time for r in recs]).max())}
    return with_sim(["--id", "bench-rt"], body)


def speed_5(seconds: float) -> dict:
    def body(_session, sink: Sink) -> dict:
        t0 = time.time()
        time.sleep(seconds)
        recs = sink.since(t0)
        ratio = (recs[-1].t_s - recs[0].t_s) / (recs[-1].wall_time - recs[0].wall_time)
        return {"speed5_sim_s_per_wall_s": ratio, "speed5_ratio_vs_nominal": ratio / 5.0}
    return with_sim(["--id", "bench-quick", "--speed", "5"], body)


def flood(seconds: float) -> dict:
    def body(session, sink: Sink) -> dict:
        key = schema.cmd_key("bench-flood")
        t_quiet = time.time()
        time.sleep(seconds)
        quiet = sink.since(t_quiet)
        t_start = time.time()
        sent = 0
        while time.time() - t_start < seconds:  # 20,000 commands/s, paced
            for g in GARBAGE:
                session.put(key, g)
            sent += len(GARBAGE)
            ahead = t_start + sent / 20_000 - time.time()
            if ahead > 0:
                time.sleep(ahead)
        t_end = time.time()
        time.sleep(0.5)
        during = [r for r in sink.since(t_start + 0.2) if r.wall_time <= t_end]
        last = sink.recs[-1].counters
        return {"flood_puts": sent, "flood_puts_per_s": sent / (t_end - t_start),
                "flood_rate_hz": rate_hz(during), "quiet_rate_hz": rate_hz(quiet),
                "flood_rate_ratio_vs_quiet": rate_hz(during) / rate_hz(quiet),
                "flood_max_gap_s": float(np.diff([r.wall_time for r in during]).max()),
                "flood_deadline_misses": last.deadline_misses, "flood_cmds_dropped": last.cmds_dropped,
                "flood_cmds_rejected": last.cmds_rejected}
    return with_sim(["--id", "bench-flood"], body)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each measured span (default 5 s)")
    args = ap.parse_args()
    out: dict = {"seconds": args.seconds, "loadavg_1min": os.getloadavg()[0]}
    for case in (real_time, speed_5, flood):
        res = case(args.seconds)
        print(f"{case.__name__}: {res}", flush=True)
        out.update(res)
    out["loadavg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
