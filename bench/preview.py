"""What-if preview speed: a 25-candidate sweep and one candidate over 120 s, at the API and in the numerics.

Processes (the preview must not share a GIL with what feeds it):

* the service: ``python -m server serve`` on a free port, listening on a loopback Zenoh endpoint;
* one real simulated vehicle (``start_fleet``, the recommended preset, 10x real time) in a subprocess; the bench
  turns it 20° and back first, so that its estimate has learnt from a manoeuvre, and waits for a full minute of
  history (600 records);
* this process: the HTTP client, timing ``POST /api/gliders/<id>/preview`` end to end (client side), and, as the
  **baselines** of the same run, timed just before each request (same load): the numerics alone,
  ``sim.preview.preview`` for one candidate on a local start of the same kind, by the fast path (the default:
  the frozen law, docs/control.md *Frozen law*) and by ``Autopilot.step`` (``fast=False``), and the bare
  ``Autopilot.step`` the latter repeats (a closed loop on the ARX plant, same preset). ``*_over_floor`` = API
  time / (closed loops x steps x bare step): below 1, the fast path beats stepping the autopilot.

Targets (issue 17): the 25-candidate sweep answered within 250 ms; one candidate within 20 ms. Note that the API
always simulates the setting in force too (the baseline row): "one candidate" is two closed loops. A third case,
``one_sixdof`` (one candidate on both models), records what the six-DOF preview costs (no target; it steps the
autopilot).

``*_service_cpu_ms_median``: the service process's CPU per request (all its threads, from
``/proc/<pid>/task/*/schedstat``, less its idle rate measured over 2 s before the requests), which the machine's
load changes little where it stretches every latency.

Run: ``.venv/bin/python bench/preview.py [--repeats 5] [--cases one]``; the last line is one JSON object.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as server.cli sets it for every glider command

import argparse
import json
import math
import multiprocessing as mp
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if sys.path and Path(sys.path[0]).resolve() == ROOT / "bench":
    sys.path[0] = str(ROOT)  # run as a script: bench/sim.py must not shadow the sim package
TOKEN = "bench-preview-token"
GLIDER = "pv"
SPAN_S = 120.0
SWEEP = {"w1": [0.5, 1.0, 2.0, 4.0, 8.0], "w2": [0.01, 0.05, 0.1, 0.5, 1.0]}   # 25 settings, Table 5-like


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def vehicle_side(endpoint: str, ready: Any, done: Any) -> None:
    from server.bus import ZenohOptions, open_session
    from server.vehicle.runtime import start_fleet

    with open_session(ZenohOptions(connect=(endpoint,))) as session:
        fleet = start_fleet(session, [GLIDER], scenario="calm", speed=10.0, seed=0)
        ready.set()
        done.wait()
        fleet.stop()


def cpu_s(pid: int) -> float:
    """CPU time of every thread of process ``pid`` so far, s (``/proc/<pid>/task/*/schedstat``, ns: exact where
    ``getrusage`` ticks are 10 ms)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            total += int((task / "schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):   # a thread that ended meanwhile
            pass
    return total / 1e9


def wait(cond: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if value := cond():
            return value
        time.sleep(0.05)
    raise SystemExit(f"timed out waiting for {what}")


class Baseline:
    """The numerics alone, in this process: one preview (the recommended preset, a learnt θ̂, a 30° turn) and
    the bare ``Autopilot.step`` it repeats, timed between the API requests so that both see the same load."""

    def __init__(self) -> None:
        from control.arx import TABLE4_THETA
        from control.autopilot import Autopilot, AutopilotConfig
        from sim.environment import Environment
        from sim.linearize import trim
        from sim.params import GliderParams
        from sim.plant import SimulatedGlider
        from sim.preview import Candidate, PreviewStart

        params = GliderParams()
        self.cfg = cfg = AutopilotConfig.recommended(theta0=TABLE4_THETA)
        glider = SimulatedGlider(params, Environment(), np.random.default_rng(0), trim(params, 4.9).copy())
        pilot = Autopilot(cfg, 0.0)
        ys, us = [], []
        for ref_deg in (20.0, 0.0):
            pilot.set_reference(math.radians(ref_deg))
            for _ in range(400):
                m = glider.measure()
                u = pilot.step(m.yaw_rad).u_m
                glider.step(u)
                ys.append(m.yaw_rad)
                us.append(u)
        self.theta = pilot.theta
        self.start = PreviewStart(pilot.theta, tuple(ys[-600:]), tuple(us[-600:]), 0.0, pilot.weights)
        self.cand = Candidate(1.0, 0.1, math.radians(30.0))
        self.steps = round(SPAN_S / cfg.dt_s)

    def preview_ms(self, fast: bool = True) -> float:
        from sim.preview import preview

        t0 = time.perf_counter()
        preview(self.cfg, self.start, self.cand, SPAN_S, fast=fast)
        return (time.perf_counter() - t0) * 1e3

    def step_us(self) -> float:
        """The floor: the same autopilot stepped over the span in a closed loop on the same (frozen) θ̂."""
        from control.arx import ArxModel, ArxPlant
        from control.autopilot import Autopilot, AutopilotConfig

        frozen = AutopilotConfig.recommended(theta0=self.theta, adapting=False)
        ap, plant = Autopilot(frozen, math.radians(30.0)), ArxPlant(ArxModel.from_theta(self.theta))
        t0 = time.perf_counter()
        for _ in range(self.steps):
            plant.step(ap.step(plant.yaw_rad).u_m)
        return (time.perf_counter() - t0) / self.steps * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed requests per case")
    ap.add_argument("--cases", default="sweep25,one,one_sixdof",
                    help="comma-separated cases to run (default all; e.g. 'one' while iterating)")
    args = ap.parse_args()
    import httpx2 as httpx

    load0 = os.getloadavg()[0]
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    env = {**os.environ, "GLIDER_TOKEN": TOKEN}
    service = subprocess.Popen([sys.executable, "-m", "server", "serve", "--port", str(port),
                                "--zenoh-listen", endpoint], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    ctx = mp.get_context("spawn")
    ready, done = ctx.Event(), ctx.Event()
    vehicle = ctx.Process(target=vehicle_side, args=(endpoint, ready, done), daemon=True)
    auth = {"Authorization": f"Bearer {TOKEN}", "X-Client": "bench"}
    out: dict[str, Any] = {"bench": "preview", "span_s": SPAN_S, "loadavg_1min": load0}
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60.0) as http:
            wait(lambda: _ok(http, "/api/health"), 30.0, "the service")
            vehicle.start()
            ready.wait(60)
            tel = lambda: (http.get(f"/api/gliders/{GLIDER}").json() or {}).get("telemetry")  # noqa: E731
            wait(lambda: _ok(http, f"/api/gliders/{GLIDER}") and tel(), 60.0, "the glider's telemetry")
            for heading in (20.0, 0.0):   # a manoeuvre to learn from, then a minute of history after it
                http.put(f"/api/gliders/{GLIDER}/reference", json={"heading_deg": heading}, headers=auth)
                seq0 = tel()["seq"]
                wait(lambda s=seq0: tel()["seq"] >= s + 600, 120.0, "a minute of history")
            heading = (math.degrees(tel()["yaw_rad"]) + 30.0) % 360.0
            c0, t0 = cpu_s(service.pid), time.perf_counter()
            time.sleep(2.0)   # the service's own CPU while idle (ingesting 100 records a second): subtracted below
            idle_cores = (cpu_s(service.pid) - c0) / (time.perf_counter() - t0)
            out["service_idle_cores"] = idle_cores
            base = Baseline()
            floors: list[float] = []
            pure: list[float] = []
            pure_slow: list[float] = []
            grid = [{"w1": a, "w2": b} for a in SWEEP["w1"] for b in SWEEP["w2"]]
            cases = {"sweep25": {"candidates": grid}, "one": {"candidates": [{"w1": 1.0, "w2": 0.5}]},
                     "one_sixdof": {"candidates": [{"w1": 1.0, "w2": 0.5}], "sixdof": True}}
            for name, body in [(k, v) for k, v in cases.items() if k in args.cases.split(",")]:
                payload = {**body, "span_s": SPAN_S, "heading_deg": heading}
                http.post(f"/api/gliders/{GLIDER}/preview", json=payload, headers=auth)   # warm-up
                client_ms, server_ms, cpu_ms = [], [], []
                ratios = []
                for _ in range(args.repeats):
                    floor_us = base.step_us()
                    floors.append(floor_us)
                    pure.append(base.preview_ms())
                    pure_slow.append(base.preview_ms(fast=False))
                    c0, t0 = cpu_s(service.pid), time.perf_counter()
                    r = http.post(f"/api/gliders/{GLIDER}/preview", json=payload, headers=auth)
                    client_ms.append((time.perf_counter() - t0) * 1e3)
                    cpu_ms.append((cpu_s(service.pid) - c0) * 1e3 - idle_cores * client_ms[-1])
                    r.raise_for_status()
                    server_ms.append(r.json()["elapsed_ms"])
                    loops_now = len(_solved(r.json()))
                    ratios.append(client_ms[-1] / (loops_now * base.steps * floor_us / 1e3))
                doc = r.json()
                out[f"{name}_over_floor_median"] = float(np.median(ratios))
                out[f"{name}_ms_median"] = float(np.median(client_ms))
                out[f"{name}_ms_min"] = min(client_ms)
                out[f"{name}_compute_ms_median"] = float(np.median(server_ms))
                # the service's CPU per request (all its threads, less its idle rate): robust to the machine's load
                out[f"{name}_service_cpu_ms_median"] = float(np.median(cpu_ms))
                out[f"{name}_settings"] = 1 + len(doc["candidates"])
                solved = _solved(doc)
                out[f"{name}_loops_solved"] = len(solved)   # distinct w2/w1 (the rest share a loop)
                out[f"{name}_steps_solved_min"] = min(solved)
                print(f"{name:8s} median {out[f'{name}_ms_median']:8.1f} ms (compute "
                      f"{out[f'{name}_compute_ms_median']:8.1f} ms, {out[f'{name}_settings']} settings, "
                      f"{out[f'{name}_loops_solved']} closed loops)")
            health = http.get(f"/api/gliders/{GLIDER}/model-health").json()
            out["model_health"] = {k: health[k] for k in ("pred_p_rms_rad", "pred_p_persist_rms_rad",
                                                          "free_run_rms_rad", "free_run_persist_rms_rad")}
    finally:
        done.set()
        vehicle.join(20)
        service.terminate()
        service.wait(20)
    out["autopilot_step_us_median"] = float(np.median(floors))
    out["pure_one_candidate_ms_median"] = float(np.median(pure))
    out["pure_us_per_step"] = out["pure_one_candidate_ms_median"] * 1e3 / base.steps
    out["pure_one_candidate_autopilot_ms_median"] = float(np.median(pure_slow))
    out["pure_speedup_fast_vs_autopilot"] = float(np.median(np.array(pure_slow) / np.array(pure)))
    if "sweep25_ms_median" in out:
        loops = out["sweep25_loops_solved"]
        out["sweep25_api_us_per_step"] = out["sweep25_ms_median"] * 1e3 / (loops * base.steps)
        # what the target would need: the sweep's distinct closed loops of 1200 steps within 250 ms
        out["us_per_step_needed_sweep25"] = 250.0 * 1e3 / (loops * base.steps)
    out["targets"] = {"sweep25_ms": 250.0, "one_ms": 20.0}
    if "sweep25_ms_median" in out:
        out["meets_sweep25"] = out["sweep25_ms_median"] <= 250.0
    if "one_ms_median" in out:
        out["meets_one"] = out["one_ms_median"] <= 20.0
    out["loadavg_1min_end"] = os.getloadavg()[0]
    print(f"numerics: one candidate {out['pure_one_candidate_ms_median']:.1f} ms "
          f"({out['pure_us_per_step']:.1f} us/step; by Autopilot.step "
          f"{out['pure_one_candidate_autopilot_ms_median']:.1f} ms; bare autopilot step "
          f"{out['autopilot_step_us_median']:.1f} us)")
    print(json.dumps(out))


def _solved(doc: dict[str, Any]) -> list[int]:
    """``steps_solved`` of the closed loops a preview computed (a setting with a repeated w2/w1 shares one), on
    either model."""
    rows = [doc["current"], *doc["candidates"]]
    return [t["steps_solved"] for c in rows for t in (c["arx"], c.get("sixdof")) if t and t["steps_solved"]]


def _ok(http: Any, path: str) -> bool:
    try:
        return bool(http.get(path).status_code == 200)
    except Exception:  # not up yet
        return False


if __name__ == "__main__":
    main()
