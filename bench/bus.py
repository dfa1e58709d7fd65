"""Bus benchmark: throughput of one vehicle process, and put -> subscriber latency at 10 Hz for 1 and 100 gliders.

Every vehicle runs as a real ``glider sim`` process (pinned to one CPU core); the subscriber is this process,
connected over loopback TCP (multicast scouting off). Latency is the subscriber's receive time minus the record's
``wall_time``, which the vehicle stamps just before it serializes and puts the record (same host, same clock).

Baseline, measured in the same run: a bare Zenoh publisher process (no simulator, no autopilot, no pydantic)
putting payloads of the same size on as many keys at 10 Hz; the ratio says what the vehicle runtime adds.

The 1-glider run lasts twice the window (so that its p99 rests on a few hundred records), or
``--drift-seconds`` (600 for the ten-minute drift check). Also reported:
real-time drift of the 1-glider run (the last record's lag behind its deadline
``wall_time[0] + seq * dt``), the CPU share of the 100-glider process (1.0 = one core) and its deadline misses.

    .venv/bin/python bench/bus.py [--seconds S] [--gliders N] [--drift-seconds S]

The last line printed is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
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


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def pin_to_core_0() -> None:
    os.sched_setaffinity(0, {0})


def spawn(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, preexec_fn=pin_to_core_0, start_new_session=True)


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Sink:
    """Subscriber on ``key``: keeps (receive time, payload) and parses later, so the callback stays short."""

    def __init__(self, session, key: str) -> None:
        self.got: list[tuple[float, bytes]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        t = time.time()
        raw = bus.payload_bytes(sample)
        with self._lock:
            self.got.append((t, raw))

    def take(self) -> list[tuple[float, bytes]]:
        with self._lock:
            out, self.got = self.got, []
        return out


def wait_for_gliders(sink: Sink, n: int, timeout_s: float = 60.0) -> None:
    seen: set[str] = set()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        seen |= {json.loads(raw)["glider"] for _, raw in sink.take()}
        if len(seen) >= n:
            return
        time.sleep(0.1)
    raise RuntimeError(f"only {len(seen)} of {n} gliders publishing after {timeout_s} s")


def run_sim(extra: list[str], n_gliders: int, seconds: float) -> dict:
    """Run ``glider sim`` with ``extra`` args; collect ``seconds`` of telemetry after every glider is up."""
    ep = free_endpoint()
    proc = spawn(["-m", "server", "--log-level", "WARNING", "sim", *extra, "--zenoh-listen", ep])
    try:
        with bus.open_session(bus.ZenohOptions(connect=(ep,))) as session:
            sink = Sink(session, schema.ALL_TELEMETRY)
            wait_for_gliders(sink, n_gliders)
            time.sleep(0.5)
            sink.take()
            cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
            time.sleep(seconds)
            got = sink.take()
            cpu = (cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - t0)
    finally:
        stop(proc)
    recs = [(t, schema.Telemetry.model_validate_json(raw)) for t, raw in got]
    return {"recs": recs, "cpu": cpu, "bytes": float(np.mean([len(raw) for _, raw in got]))}


def gaps(recs) -> int:
    """Records missing between the first and last seq received, summed over gliders."""
    by: dict[str, list[int]] = {}
    for _, r in recs:
        by.setdefault(r.glider, []).append(r.seq)
    return sum(max(s) - min(s) + 1 - len(set(s)) for s in by.values())


def latency_ms(recs) -> np.ndarray:
    return np.array([(t - r.wall_time) * 1e3 for t, r in recs])


def baseline(n_keys: int, payload_bytes: int, seconds: float) -> np.ndarray:
    """Latency of a bare Zenoh publisher process at 10 Hz on ``n_keys`` keys (same payload size)."""
    ep = free_endpoint()
    proc = spawn([str(Path(__file__).resolve()), "--publisher", ep, str(n_keys), str(payload_bytes)])
    try:
        with bus.open_session(bus.ZenohOptions(connect=(ep,))) as session:
            sink = Sink(session, "bench/**")
            deadline = time.monotonic() + 60
            while len({json.loads(raw)["k"] for _, raw in sink.got}) < n_keys and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(0.5)
            sink.take()
            time.sleep(seconds)
            got = sink.take()
    finally:
        stop(proc)
    return np.array([(t - json.loads(raw)["wall_time"]) * 1e3 for t, raw in got])


def publisher(ep: str, n_keys: int, payload_bytes: int) -> None:
    """The baseline publisher: deadline-scheduled 10 Hz ticks, one put per key per tick."""
    with bus.open_session(bus.ZenohOptions(listen=(ep,))) as session:
        pubs = [bus.declare_json_publisher(session, f"bench/{k}") for k in range(n_keys)]
        pad = "x" * max(0, payload_bytes - 60)
        t0 = time.monotonic()
        for tick in range(10**9):
            delay = t0 + tick * DT_S - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            for k, pub in enumerate(pubs):
                pub.put(json.dumps({"k": k, "wall_time": time.time(), "pad": pad}))


def pct(a: np.ndarray, q: float) -> float:
    return round(float(np.percentile(a, q)), 3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="measurement window per run (default 10)")
    parser.add_argument("--gliders", type=int, default=100, help="gliders of the fleet run (default 100)")
    parser.add_argument("--drift-seconds", type=float, default=None,
                        help="length of the 1-glider run (default twice --seconds; 600 for the ten-minute check)")
    parser.add_argument("--publisher", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.publisher:
        publisher(args.publisher[0], int(args.publisher[1]), int(args.publisher[2]))
        return
    secs, n = args.seconds, args.gliders

    fast = run_sim(["--id", "bench-fast", "--fast"], 1, min(secs, 5.0))
    fast_recs = fast["recs"]
    span = fast_recs[-1][1].wall_time - fast_recs[0][1].wall_time
    published_per_s = (fast_recs[-1][1].seq - fast_recs[0][1].seq) / span
    received_per_s = (len(fast_recs) - 1) / span
    print(f"fast: {received_per_s:.0f} records/s received ({published_per_s:.0f}/s published, "
          f"{gaps(fast_recs)} lost), {fast['bytes']:.0f} B/record, cpu {fast['cpu']:.2f} core")

    drift_s = args.drift_seconds or 2 * secs
    one = run_sim(["--id", "bench-one"], 1, drift_s)
    lat1 = latency_ms(one["recs"])
    seqs = np.array([r.seq for _, r in one["recs"]])
    walls = np.array([r.wall_time for _, r in one["recs"]])
    lag_ms = (walls - (walls[0] + (seqs - seqs[0]) * DT_S)) * 1e3
    print(f"1 glider @10 Hz: latency p50 {pct(lat1, 50)} ms, p99 {pct(lat1, 99)} ms, {len(lat1)} records, "
          f"{gaps(one['recs'])} lost; drift after {drift_s:.0f} s: {lag_ms[-1]:.2f} ms "
          f"(max lag {lag_ms.max():.2f} ms, {one['recs'][-1][1].counters.deadline_misses} deadline misses)")

    fleet = run_sim(["--id", "bf", "--count", str(n)], n, secs)
    latn = latency_ms(fleet["recs"])
    misses = max(r.counters.deadline_misses for _, r in fleet["recs"])
    rate = len(fleet["recs"]) / secs / n
    print(f"{n} gliders @10 Hz: latency p50 {pct(latn, 50)} ms, p99 {pct(latn, 99)} ms, {len(latn)} records "
          f"({rate:.2f} Hz per glider), {gaps(fleet['recs'])} lost, cpu {fleet['cpu']:.2f} core, "
          f"deadline misses {misses}, {fleet['bytes']:.0f} B/record")

    base = baseline(n, int(fleet["bytes"]), secs)
    print(f"baseline bare Zenoh, {n} keys @10 Hz: latency p50 {pct(base, 50)} ms, p99 {pct(base, 99)} ms")

    print(json.dumps({
        "records_per_s": round(received_per_s, 1),
        "records_per_s_published": round(published_per_s, 1),
        "latency_ms_p50": pct(latn, 50),
        "latency_ms_p99": pct(latn, 99),
        "gliders": n,
        "rate_hz_per_glider": round(rate, 3),
        "cpu_cores": round(fleet["cpu"], 3),
        "deadline_misses": misses,
        "lost": gaps(fleet["recs"]),
        "latency_ms_p50_1": pct(lat1, 50),
        "latency_ms_p99_1": pct(lat1, 99),
        "drift_ms_1": round(float(lag_ms[-1]), 3),
        "drift_max_lag_ms_1": round(float(lag_ms.max()), 3),
        "drift_seconds_1": drift_s,
        "baseline_latency_ms_p50": pct(base, 50),
        "baseline_latency_ms_p99": pct(base, 99),
        "p99_ratio_vs_baseline": round(pct(latn, 99) / max(pct(base, 99), 1e-3), 2),
        "record_bytes": round(fleet["bytes"]),
        "seconds": secs,
        "loadavg_1min": round(os.getloadavg()[0], 2),
    }))


if __name__ == "__main__":
    main()
