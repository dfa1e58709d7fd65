"""A junk flood on the bus against the operator service: ``GET /api/health`` latency with and without it.

Processes (no measurement shares a GIL with what it measures):

* the system: ``glider up --gliders 2`` (one Zenoh session shared by the service and two real simulated
  vehicles at 10 Hz, as an operator runs it), its bus on a loopback endpoint;
* the flood: one subprocess putting ``--puts`` (default 1,000,000) junk payloads as fast as it can on
  ``glider/<id>/telemetry`` and ``glider/<id>/event``: half on the two real gliders' keys, half spread over
  1,000 invented ids (so the mailbox's per-key and key-count bounds both work);
* this process: a client timing ``GET /api/health`` one request after another (10 ms apart).

Baseline of the same run: the same client for ``--idle`` seconds before the flood starts. Also reported: what the
service counted (malformed, dropped in the mailbox), the gliders it kept, and the vehicles' deadline misses during
the flood (``glider up`` shares its process with the service, so a flood that stalls the service can cost the
vehicles their deadlines).

Run: ``.venv/bin/python bench/flood.py [--puts 1000000] [--idle 8]``; the last line is one JSON object.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import csv
import json
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# the glider of this interpreter's environment (a worktree has no .venv of its own; PYTHONPATH picks the tree)
GLIDER_BIN = shutil.which("glider") or str(Path(sys.executable).with_name("glider"))
if sys.path and Path(sys.path[0]).resolve() == ROOT / "bench":
    sys.path[0] = str(ROOT)  # run as a script: bench/sim.py must not shadow the sim package
from bench.proc_cpu import thread_cpu_s  # noqa: E402 (the path first)

TOKEN = "flood-bench-token-0123456789"
REAL = ("sg-001", "sg-002")

FLOODER = r'''
import sys, time
from server.bus import ZenohOptions, open_session
endpoint, n = sys.argv[1], int(sys.argv[2])
junk = [b"{junk", b'{"glider": 1}', b"\xff\xfe\x00", b"[" * 64, b'{"type": "ack", "cmd_id": "x"}']
with open_session(ZenohOptions(connect=(endpoint,))) as s:
    keys = [f"glider/{g}/{leaf}" for g in ("sg-001", "sg-002") for leaf in ("telemetry", "event")]
    fake = [f"glider/fake-{i:04d}/telemetry" for i in range(1000)]
    pubs = [s.declare_publisher(k) for k in keys] + [s.declare_publisher(k) for k in fake]
    real, spread = pubs[:len(keys)], pubs[len(keys):]
    time.sleep(1.0)  # let the publishers' routes settle
    t0 = time.perf_counter()
    for i in range(n):
        pub = real[i % len(real)] if i % 2 else spread[(i // 2) % len(spread)]
        pub.put(junk[i % len(junk)])
    print(f"{n} {time.perf_counter() - t0:.3f}", flush=True)
'''


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else float("nan")


def probe(http: Any, stop: threading.Event, out: list[float]) -> None:
    """Time GET /api/health, one after the other, 10 ms apart, until ``stop``."""
    while not stop.is_set():
        t0 = time.perf_counter()
        r = http.get("/api/health")
        out.append((time.perf_counter() - t0) * 1e3)
        r.raise_for_status()
        time.sleep(0.01)


def recorded_seqs(data: Path) -> tuple[int, int]:
    """Rows the recorder wrote for the real gliders' dives, and the seqs missing inside them (records of the real
    gliders lost to the flood: dropped in a bounded queue, they show as the dives' seq gaps)."""
    rows = missing = 0
    for path in data.glob("dives/*/telemetry.csv"):
        with path.open(newline="") as f:
            reader = csv.reader(f)
            header = next(reader, [])
            if "seq" not in header or "glider" not in header:
                continue
            i, g = header.index("seq"), header.index("glider")
            seqs = sorted(int(r[i]) for r in reader if len(r) == len(header) and r[g] in REAL)
        rows += len(seqs)
        missing += seqs[-1] - seqs[0] + 1 - len(set(seqs)) if seqs else 0
    return rows, missing


def misses(http: Any) -> int:
    return sum(http.get(f"/api/gliders/{g}").json()["telemetry"]["counters"]["deadline_misses"] for g in REAL)


def main() -> None:
    import httpx2 as httpx

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--puts", type=int, default=1_000_000)
    ap.add_argument("--idle", type=float, default=8.0, help="baseline seconds before the flood")
    args = ap.parse_args()

    load0 = os.getloadavg()[0]
    port, endpoint = free_port(), f"tcp/127.0.0.1:{free_port()}"
    data = Path(tempfile.mkdtemp(prefix="flood-bench-"))
    system = subprocess.Popen([GLIDER_BIN, "--log-level", "ERROR", "up", "--gliders", "2",
                               "--port", str(port), "--zenoh-listen", endpoint, "--data", str(data)],
                              env={**os.environ, "GLIDER_TOKEN": TOKEN},
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30.0) as http:
            deadline = time.monotonic() + 60
            while True:
                try:
                    rows = http.get("/api/gliders").json()
                    if {r["glider"] for r in rows} >= set(REAL) and all(not r["stale"] for r in rows):
                        break
                except httpx.TransportError:
                    pass
                if time.monotonic() > deadline:
                    raise SystemExit("glider up did not come up")
                time.sleep(0.2)
            time.sleep(2.0)  # past the start-up (the kernel compile, the first dives)

            idle: list[float] = []
            stop = threading.Event()
            t = threading.Thread(target=probe, args=(http, stop, idle))
            t.start()
            time.sleep(args.idle)
            stop.set()
            t.join()

            before, misses0 = http.get("/api/health").json(), misses(http)
            threads0 = thread_cpu_s(system.pid, descendants=False)
            flood: list[float] = []
            stop = threading.Event()
            t = threading.Thread(target=probe, args=(http, stop, flood))
            t.start()
            flooder = subprocess.run([sys.executable, "-c", FLOODER, endpoint, str(args.puts)], cwd=ROOT,
                                     capture_output=True, text=True, timeout=900)
            time.sleep(1.0)  # what the flood queued drains
            stop.set()
            t.join()
            threads1 = thread_cpu_s(system.pid, descendants=False)
            after, misses1 = http.get("/api/health").json(), misses(http)
            rows = {r["glider"]: r for r in http.get("/api/gliders").json()}
    finally:
        os.killpg(system.pid, signal.SIGTERM)
        system.wait(30)
    recorded, missing = recorded_seqs(data)
    shutil.rmtree(data, ignore_errors=True)
    n_put, flood_s = flooder.stdout.split()
    result = {
        "bench": "flood",
        "junk_puts": int(n_put),
        "flood_s": float(flood_s),
        "puts_per_s": round(int(n_put) / float(flood_s)),
        "health_idle_ms": {"n": len(idle), "p50": round(pct(idle, 50), 2), "p99": round(pct(idle, 99), 2),
                           "max": round(max(idle), 2)},
        "health_flood_ms": {"n": len(flood), "p50": round(pct(flood, 50), 2), "p99": round(pct(flood, 99), 2),
                            "max": round(max(flood), 2)},
        "p99_ratio_flood_over_idle": round(pct(flood, 99) / pct(idle, 99), 2),
        "malformed_counted": after["malformed"] - before["malformed"],
        "dropped_in_mailbox": after.get("bus_dropped", 0) - before.get("bus_dropped", 0),
        "gliders_after": after["gliders"],
        "real_gliders_fresh_after": all(not rows[g]["stale"] for g in REAL),
        "deadline_misses_during_flood": misses1 - misses0,
        "handover_lag_ms_max_60s": after["handover_lag_ms_max_60s"],
        "recorded_rows_real": recorded,
        "recorded_seq_missing_real": missing,
        "threads_cpu_s_during_flood": {k: round(v - threads0.get(k, 0.0), 2) for k, v in
                                       sorted(threads1.items(), key=lambda kv: threads0.get(kv[0], 0.0) - kv[1])
                                       if v - threads0.get(k, 0.0) >= 0.01},
        "loadavg_1min_start_end": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "cpus": os.cpu_count(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
