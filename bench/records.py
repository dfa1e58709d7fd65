"""The dive recorder under a fleet: 100 gliders at 10 Hz for 60 s, with the recorder and Rerun live on.

Processes:

* a publisher (this file with ``--publish``): N gliders' telemetry on Zenoh at 10 Hz, one dive each (``dive``
  start and end events around it), built from ``tests/fixtures/telemetry.json`` with ``wall_time`` stamped just
  before each put; it counts what it put;
* the service, ``glider serve`` on a loopback Zenoh endpoint, run twice with the same publisher:
  the **baseline** ``--no-record`` (no recorder, Rerun off: the service's own fleet view still reads every
  record), then **recording** ``--rerun serve`` (the recorder, the per-dive ``.rrd`` and the Rerun gRPC server
  with its web viewer, a child process whose CPU is counted with the service's).

Figures: the extra CPU of recording (cores: the service's process tree, recording minus baseline, over the
publishing window), records written (CSV rows of every dive) against records published (0 lost), and the
recorder's own put -> flushed delay (``recorder.json``: flush time minus the record's ``wall_time``, p50/p99).

Run: ``.venv/bin/python bench/records.py [--gliders 100] [--duration 60]``; the last line is one JSON object.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import csv
import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if sys.path and Path(sys.path[0]).resolve() == ROOT / "bench":
    sys.path[0] = str(ROOT)  # run as a script: bench/sim.py must not shadow the sim package
from bench.proc_cpu import proc_cpu_s, thread_cpu_s, tree_cpu_s  # noqa: E402 (the path first)

GLIDER_BIN = shutil.which("glider") or str(Path(sys.executable).with_name("glider"))
RATE_HZ = 10.0
LINK = re.compile(r"dashboard: http://127\.0\.0\.1:(\d+)/")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- the publisher process ------------------------------------------------------------------------------------
def publish(endpoint: str, n: int, duration_s: float) -> int:
    import zenoh

    from server.bus import JSON, ZenohOptions, open_session
    from server.schema import DiveEvent, event_key, telemetry_key

    doc = json.loads((ROOT / "tests" / "fixtures" / "telemetry.json").read_text())
    gliders = [f"b{i:03d}" for i in range(n)]
    dives = {g: f"{g}-bench-{int(time.time())}" for g in gliders}
    with open_session(ZenohOptions(connect=(endpoint,))) as session:
        # Blocking congestion control: what the bench counts as published has left this process, so a
        # record missing on disk is the recorder's loss, not the transmit queue's (the vehicles' default drops)
        pubs = {g: session.declare_publisher(telemetry_key(g), encoding=JSON,
                                             congestion_control=zenoh.CongestionControl.BLOCK) for g in gliders}
        time.sleep(2.0)  # the service's subscriptions reach this session
        for g in gliders:
            session.put(event_key(g), DiveEvent(glider=g, t_s=0.0, wall_time=time.time(), phase="start",
                                                dive=dives[g], source="sim").model_dump_json())
        print("putting", flush=True)
        steps = int(duration_s * RATE_HZ)
        t0 = time.monotonic()
        for k in range(steps):
            for g in gliders:
                rec = {**doc, "glider": g, "dive": dives[g], "seq": k, "t_s": k / RATE_HZ}
                pubs[g].put(json.dumps({**rec, "wall_time": time.time()}))
            delay = t0 + (k + 1) / RATE_HZ - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        for g in gliders:
            session.put(event_key(g), DiveEvent(glider=g, t_s=steps / RATE_HZ, wall_time=time.time(), phase="end",
                                                dive=dives[g], source="sim").model_dump_json())
        time.sleep(0.5)
        print(json.dumps({"published": steps * n, "per_glider": steps}), flush=True)
    return 0


# --- one run --------------------------------------------------------------------------------------------------
def run_case(recording: bool, n: int, duration_s: float, data: Path, rerun: str = "serve") -> dict[str, Any]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("GLIDER_")}
    env["GLIDER_TOKEN"] = "bench-token-0123456789"
    args = [GLIDER_BIN, "--log-level", "WARNING", "serve", "--port", str(port), "--zenoh-listen", endpoint]
    args += (["--data", str(data), "--rerun", rerun, "--rerun-grpc-port", str(free_port()), "--rerun-web-port",
              str(free_port())] if recording else ["--no-record"])
    server = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                              start_new_session=True, env=env)
    try:
        assert server.stdout is not None
        for line in server.stdout:
            if LINK.search(line):
                break
        pub = subprocess.Popen([sys.executable, __file__, "--publish", endpoint, "--gliders", str(n), "--duration",
                                str(duration_s)], stdout=subprocess.PIPE, text=True, env=env)
        assert pub.stdout is not None
        assert pub.stdout.readline().strip() == "putting"
        cpu0, main0, th0, t0 = tree_cpu_s(server.pid), proc_cpu_s(server.pid), thread_cpu_s(server.pid), \
            time.monotonic()
        result = json.loads(pub.stdout.readline())
        cpu1, main1, th1, t1 = tree_cpu_s(server.pid), proc_cpu_s(server.pid), thread_cpu_s(server.pid), \
            time.monotonic()
        pub.wait(30)
        time.sleep(4.0)  # the recorder's end grace (3 s): every dive closes as ended
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(60)
    case: dict[str, Any] = {"recording": recording, "cpu_cores": (cpu1 - cpu0) / (t1 - t0), "seconds": t1 - t0,
                            "service_process_cpu_cores": (main1 - main0) / (t1 - t0),
                            "published": result["published"],
                            "threads_cpu_cores": {k: round((v - th0.get(k, 0.0)) / (t1 - t0), 4) for k, v in
                                                  sorted(th1.items(), key=lambda kv: th0.get(kv[0], 0.0) - kv[1])
                                                  if v - th0.get(k, 0.0) > 0}}
    if recording:
        rows = gaps = 0
        states: dict[str, int] = {}
        for meta_path in (data / "dives").glob("*/meta.json"):
            meta = json.loads(meta_path.read_text())
            states[meta["state"]] = states.get(meta["state"], 0) + 1
            gaps += meta["lost"]
            with (meta_path.parent / "telemetry.csv").open(newline="") as f:
                rows += sum(1 for _ in csv.reader(f)) - 1
        status = json.loads((data / "recorder.json").read_text())
        case |= {"written": rows, "lost": result["published"] - rows, "lost_in_seq_gaps": gaps, "dives": states,
                 "flush_lag_ms_p50": status["flush_lag_s"]["p50"] * 1e3,
                 "flush_lag_ms_p99": status["flush_lag_s"]["p99"] * 1e3,
                 "flush_lag_ms_max": status["flush_lag_s"]["max"] * 1e3, "flush_lag_n": status["flush_lag_s"]["n"],
                 "parse_errors": status["parse_errors"], "inbox_dropped": status["dropped"],
                 "rerun_dropped": (status.get("rerun") or {}).get("dropped"),
                 "bytes_on_disk": sum(p.stat().st_size for p in (data / "dives").rglob("*") if p.is_file())}
    return case


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gliders", type=int, default=100)
    parser.add_argument("--duration", type=float, default=60.0, help="publishing seconds per run (default 60)")
    parser.add_argument("--rerun", default="serve", choices=("serve", "off"),
                        help="Rerun mode of the recording run (default serve; off: the .rrd files only)")
    parser.add_argument("--publish", default=None, metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.publish:
        return publish(args.publish, args.gliders, args.duration)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-records-") as tmp:
        base = run_case(False, args.gliders, args.duration, Path(tmp) / "none")
        rec = run_case(True, args.gliders, args.duration, Path(tmp) / "data", args.rerun)
    extra = rec["cpu_cores"] - base["cpu_cores"]
    print(f"{args.gliders} gliders x {RATE_HZ:g} Hz x {args.duration:g} s: written {rec['written']}/"
          f"{rec['published']} (lost {rec['lost']}); service CPU {base['cpu_cores']:.3f} cores without recording, "
          f"{rec['cpu_cores']:.3f} with (extra {extra:.3f}); put -> flushed p50 {rec['flush_lag_ms_p50']:.0f} ms, "
          f"p99 {rec['flush_lag_ms_p99']:.0f} ms, max {rec['flush_lag_ms_max']:.0f} ms", file=sys.stderr)
    summary = {"gliders": args.gliders, "rerun": args.rerun, "rate_hz": RATE_HZ, "seconds": args.duration,
               "published": rec["published"], "written": rec["written"], "lost": rec["lost"],
               "extra_cpu_cores": extra,
               "baseline_cpu_cores": base["cpu_cores"], "recording_cpu_cores": rec["cpu_cores"],
               "flush_lag_ms_p50": rec["flush_lag_ms_p50"], "flush_lag_ms_p99": rec["flush_lag_ms_p99"],
               "flush_lag_ms_max": rec["flush_lag_ms_max"], "cases": [base, rec], "loadavg_1min": load0,
               "loadavg_1min_end": os.getloadavg()[0],
               "targets": {"lost": 0, "extra_cpu_cores": 0.1, "flush_lag_ms_p99": 200.0}}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
