"""Operator service latency: vehicle put -> WebSocket client, and REST weight change -> the vehicle's ack.

Processes (so that no measurement shares a GIL with what it measures):

* the service: ``glider serve`` (uvicorn + FleetView), listening on a loopback Zenoh endpoint;
* the bus side, one subprocess each: N real simulated vehicles at 10 Hz
  (``server.vehicle.runtime.start_fleet``, which stamps ``wall_time`` as it builds each record, just before the
  put) plus one more for the ack round trip; and an immediate ack responder;
* this process: a WebSocket client of ``/api/stream`` (every glider) and, as the **baseline** of the same run, a
  plain Zenoh subscriber of the same telemetry: the service's cost is the WebSocket latency over that.

Latency = receive time - ``wall_time`` of the record (one host, one clock). The ack round trip is measured
client-side on ``PUT /api/gliders/<id>/weights``, end to end through the real vehicles: the vehicle's command
desk validates and acks a command on receipt (it applies at the next 0.1 s step), so the round trip no longer
includes the wait for the next step; against the immediate responder it is the service + bus path alone. The
fleet process runs as ``glider sim`` / ``glider up`` do: one OpenBLAS thread, ``gc.freeze()`` after start.

Run: ``.venv/bin/python bench/api.py [--gliders 10,100] [--duration 8]``; the last line is one JSON object.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as server.cli sets it for every glider command

import argparse
import asyncio
import json
import multiprocessing as mp
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if sys.path and Path(sys.path[0]).resolve() == ROOT / "bench":
    sys.path[0] = str(ROOT)  # run as a script: bench/sim.py and friends must not shadow the sim package
TOKEN = "bench-token-0123456789"  # >= 16 characters (Settings.MIN_TOKEN_CHARS)
RATE_HZ = 10.0
ACK_REAL = "ack-veh"
ACK_ECHO = "ack-echo"
# wall_time of each bench glider's telemetry in a stream frame (the vehicle dumps glider, source, seq, t_s,
# wall_time in this order; the service wraps the payload unchanged as {"kind","glider","data"}).
WS_WALL_TIME = re.compile(r'"kind":"telemetry","glider":"b\d+","data":\{"glider":"b\d+","source":"\w+",'
                          r'"seq":\d+,"t_s":[-0-9.e+]+,"wall_time":([0-9.e+]+)')
ZENOH_WALL_TIME = re.compile(rb'"wall_time":([0-9.e+]+)')


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- the bus side (one subprocess each) ----------------------------------------------------------------------
def fleet_side(endpoint: str, n_gliders: int, ready: Any, done: Any) -> None:
    """``n_gliders`` real simulated vehicles ``b000..`` plus ``ack-veh`` (for the acks), until ``done``."""
    import gc

    from server.bus import ZenohOptions, open_session
    from server.vehicle.runtime import start_fleet

    with open_session(ZenohOptions(connect=(endpoint,))) as session:
        fleet = start_fleet(session, [ACK_REAL, *(f"b{i:03d}" for i in range(n_gliders))], scenario="calm",
                            speed=1.0, seed=0)
        gc.freeze()  # as glider sim / glider up do after start_fleet
        ready.set()
        done.wait()
        fleet.stop()


def echo_side(endpoint: str, ready: Any, done: Any) -> None:
    """A responder that acks every command at once: the service + bus path without the vehicle's step."""
    import zenoh

    from server import schema
    from server.bus import ZenohOptions, open_session

    with open_session(ZenohOptions(connect=(endpoint,))) as session:
        def echo(sample: zenoh.Sample) -> None:
            cmd = schema.COMMAND.validate_json(sample.payload.to_bytes())
            ack = schema.AckEvent(glider=ACK_ECHO, t_s=0.0, wall_time=time.time(), cmd_id=cmd.id, ok=True)
            session.put(schema.event_key(ACK_ECHO), ack.model_dump_json(),
                        encoding=zenoh.Encoding.APPLICATION_JSON)

        sub = session.declare_subscriber(schema.cmd_key(ACK_ECHO), echo)
        token = session.liveliness().declare_token(schema.alive_key(ACK_ECHO))
        ready.set()
        done.wait()
        sub.undeclare()
        token.undeclare()


# --- this process ---------------------------------------------------------------------------------------------
def cpu_s(pid: int) -> float:
    """User + system CPU time of a process, s (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


async def ws_latencies(url: str, duration_s: float, warmup_s: float) -> list[float]:
    import websockets

    out: list[float] = []
    async with websockets.connect(url, max_queue=None, max_size=None) as ws:
        t_start = time.monotonic()
        while (elapsed := time.monotonic() - t_start) < duration_s:
            try:
                text = await asyncio.wait_for(ws.recv(), timeout=max(0.05, duration_s - elapsed))
            except TimeoutError:
                break
            now = time.time()
            if elapsed > warmup_s:  # a regex, not json.loads: the client must not be what is measured
                out.extend((now - float(w)) * 1e3 for w in WS_WALL_TIME.findall(text))
    return out


def ack_round_trips(http: Any, glider: str, n: int) -> tuple[list[float], list[float], int]:
    """Client-side and service-reported (``ack_ms``) round trips of ``n`` weight changes (ms), and the 504s."""
    client_ms, service_ms, timeouts = [], [], 0
    rng = np.random.default_rng(0)
    for i in range(n):
        body = {"w1": 1.0, "w2": 0.1 + 0.01 * (i % 7)}
        t0 = time.perf_counter()
        r = http.put(f"/api/gliders/{glider}/weights", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
        if r.status_code == 504:  # counted, not timed: the 2 s timeout would only measure itself
            timeouts += 1
            continue
        client_ms.append((time.perf_counter() - t0) * 1e3)
        r.raise_for_status()
        service_ms.append(r.json()["ack_ms"])
        time.sleep(float(rng.uniform(0.0, 0.1)))  # sample every phase of the vehicle's 0.1 s step
    return client_ms, service_ms, timeouts


def run_case(n_gliders: int, duration_s: float, n_acks: int) -> dict[str, Any]:
    import httpx2 as httpx

    from server.bus import ZenohOptions, open_session

    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    env = {**os.environ, "GLIDER_TOKEN": TOKEN}
    cmd = [str(ROOT / ".venv/bin/glider"), "--log-level", "WARNING", "serve", "--port", str(port),
           "--zenoh-listen", endpoint]
    server = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    ctx = mp.get_context("spawn")
    done = ctx.Event()
    readies = [ctx.Event() for _ in range(2)]
    sides = [ctx.Process(target=fleet_side, args=(endpoint, n_gliders, readies[0], done), daemon=True),
             ctx.Process(target=echo_side, args=(endpoint, readies[1], done), daemon=True)]
    base = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=base, timeout=10.0) as http:
            for _ in range(200):
                try:
                    if http.get("/api/health").status_code == 200:
                        break
                except httpx.TransportError:
                    time.sleep(0.05)
            for p in sides:
                p.start()
            if not all(r.wait(60) for r in readies):
                raise RuntimeError("the bus side did not start")
            with open_session(ZenohOptions(connect=(endpoint,))) as session:
                baseline: list[float] = []
                t_start = time.monotonic()
                warmup_s = 2.0  # vehicles start, numba code warms up, streams prime

                def on_tel(sample: Any) -> None:
                    now = time.time()
                    if time.monotonic() - t_start > warmup_s:
                        m = ZENOH_WALL_TIME.search(sample.payload.to_bytes())
                        if m:
                            baseline.append((now - float(m.group(1))) * 1e3)

                session.declare_subscriber("glider/b$*/telemetry", on_tel)
                cpu0, wall0 = cpu_s(server.pid), time.monotonic()
                ws_ms = asyncio.run(ws_latencies(base.replace("http", "ws") + "/api/stream", duration_s, warmup_s))
                service_cpu = (cpu_s(server.pid) - cpu0) / (time.monotonic() - wall0)
                handover_lag = http.get("/api/health").json()["handover_lag_ms_max_60s"]
                zenoh_ms = list(baseline)
            for g in (ACK_REAL, ACK_ECHO):
                deadline = time.monotonic() + 10
                while not any(r["glider"] == g for r in http.get("/api/gliders").json()):
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"{g} never appeared")
                    time.sleep(0.05)
            real_client, real_service, real_timeouts = ack_round_trips(http, ACK_REAL, n_acks)
            echo_client, echo_service, echo_timeouts = ack_round_trips(http, ACK_ECHO, n_acks)
            health = http.get("/api/health").json()
        expected = n_gliders * RATE_HZ * (duration_s - warmup_s)
        return {
            "gliders": n_gliders, "rate_hz": RATE_HZ,
            "ws_messages": len(ws_ms), "ws_expected": int(expected),
            "ws_latency_ms_p50": pct(ws_ms, 50), "ws_latency_ms_p99": pct(ws_ms, 99),
            "ws_latency_ms_max": max(ws_ms, default=float("nan")),
            "zenoh_baseline_ms_p50": pct(zenoh_ms, 50), "zenoh_baseline_ms_p99": pct(zenoh_ms, 99),
            "ws_over_baseline_p50": pct(ws_ms, 50) / pct(zenoh_ms, 50),
            "ack_ms_p50": pct(real_client, 50), "ack_ms_p99": pct(real_client, 99),
            "ack_service_ms_p50": pct(real_service, 50),
            "ack_immediate_ms_p50": pct(echo_client, 50), "ack_immediate_ms_p99": pct(echo_client, 99),
            "ack_immediate_service_ms_p50": pct(echo_service, 50),
            "ack_timeouts": real_timeouts, "ack_immediate_timeouts": echo_timeouts,
            "ws_dropped": health["ws_dropped"], "malformed": health["malformed"],
            "service_cpu_cores": service_cpu, "service_handover_lag_ms_max": handover_lag,
            "load_avg_1min": os.getloadavg()[0], "cpus": os.cpu_count(),
        }
    finally:
        done.set()
        for p in sides:
            if p.is_alive():
                p.join(20)
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGTERM)
            server.wait(15)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gliders", default="10,100", help="comma-separated fleet sizes (default 10,100)")
    parser.add_argument("--duration", type=float, default=12.0, help="telemetry seconds per fleet size")
    parser.add_argument("--acks", type=int, default=40, help="weight changes per ack measurement")
    args = parser.parse_args()
    sizes = [int(x) for x in args.gliders.split(",")]
    cases = []
    for n in sizes:
        case = run_case(n, args.duration, args.acks)
        cases.append(case)
        print(f"{n:4d} gliders: WS p50 {case['ws_latency_ms_p50']:.2f} ms, p99 {case['ws_latency_ms_p99']:.2f} ms "
              f"({case['ws_messages']}/{case['ws_expected']} msgs, {case['ws_dropped']} dropped); Zenoh baseline "
              f"p50 {case['zenoh_baseline_ms_p50']:.2f} ms; ack p50 {case['ack_ms_p50']:.1f} ms (real vehicle), "
              f"{case['ack_immediate_ms_p50']:.2f} ms (immediate responder)", file=sys.stderr)
    largest = max(cases, key=lambda c: c["gliders"])
    summary = {k: largest[k] for k in ("ws_latency_ms_p50", "ws_latency_ms_p99", "ack_ms_p50", "gliders")}
    summary |= {"ack_immediate_ms_p50": largest["ack_immediate_ms_p50"], "cases": cases,
                "targets": {"ws_latency_ms_p99_at_100": 20.0, "ack_ms_p50": 5.0}}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    raise SystemExit(main())
