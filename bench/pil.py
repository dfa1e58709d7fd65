"""Processor-in-loop study: the Sec. 5.2-5.3 closed loop through the serial bridge, against the run in-process.

The paper ran Secs. 5.2-5.3 processor-in-loop (the controller on the board's processor, the plant elsewhere).
Here the plant is ``glider board``'s :class:`~server.vehicle.board.Board` and the controller ``glider bridge``'s
vehicle (``start_vehicle`` on a :class:`~server.vehicle.serial_plant.SerialPlant`, a Zenoh session on loopback),
joined only by the null-modem pair of real ptys of ``tests/nullmodem.py``. Each run is the in-process run's
:class:`sim.experiments.RunSpec` (the weight-sweep spec at that w2, the Sec. 5.3 order): the board simulates
that spec's glider (``paper_params``), environment (the buoyancy steps) and sensor-noise stream
(``rng_for(seed, spec)``), the host's autopilot is the spec's p = 5 configuration started from the seed's
Sec. 5.1 estimate, and the host follows the spec's reference schedule on the board's clock. So the only
difference from ``sim.experiments.run`` is the link: the command computed from sample k acts from tick k + 1
(or later when a step runs late), the yaw is sent in 0.001° and y_G in 1 µm, and the board's servo slews at
1 mm/s (Eq. 34's bound, so it follows the MPC exactly).

Speed: the board and the host run ``--speed`` times faster than real time (2 by default, as
``tests/server/test_bridge_loop.py``); the null modem then delivers at ``--baud`` x speed, so that the line
rate *in board time* is ``--baud`` (115200) and the transmission delay has its real share of a tick.

Metrics per run (``server.experiments.summary.closed_loop_summary`` with ``control.energy``, as findings items
1 and 5): hold RMS/max of the measured tracking error, reversals of the input per minute, the high-frequency
yaw rate (of the board's true yaw), the work of Eq. 44; and the link: the dead time (ticks) of each command,
steps the host held (no fresh sample), the records missing from the bus. In-process rows at delay 0 and at
the whole-step delay model of ``delay_steps = 1`` are computed for the same span and seed.

    .venv/bin/python bench/pil.py [--seconds 400] [--seed 0] [--speed 2] [--runs o5-w2-0,o5-w2-0p1,o2-w2-0p1]

The last line printed is one JSON object.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]  # bench/sim.py shadows sim/
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from nullmodem import NullModem  # noqa: E402
from support import free_port  # noqa: E402

from control.angles import nearest_equivalent, unwrap_next, wrap_pi  # noqa: E402
from control.autopilot import AutopilotConfig  # noqa: E402
from control.mpc import MpcWeights  # noqa: E402
from server import bus, schema  # noqa: E402
from server.experiments import studies as st  # noqa: E402
from server.experiments.summary import PAPER_TABLE5  # noqa: E402
from server.vehicle import nmea  # noqa: E402
from server.vehicle.board import Board  # noqa: E402
from server.vehicle.plant import PlantSample  # noqa: E402
from server.vehicle.runtime import start_vehicle  # noqa: E402
from server.vehicle.serial_plant import SerialPlant  # noqa: E402
from sim import experiments as ex  # noqa: E402
from sim.plant import SimulatedGlider  # noqa: E402

RUNS = {"o5-w2-0": (5, 0.0), "o5-w2-0p1": (5, 0.1), "o2-w2-0p1": (2, 0.1)}
BAUD = 115200
METRICS = ("tracking_hold_rms_rad", "tracking_hold_max_rad", "reversals_per_min", "energy_j",
           "yaw_rate_hf_rms_rad_s", "mpc_held")


class SpecPlant:
    """The board's simulator: the in-process run's glider, environment and noise stream (``_mpc_loop``'s)."""

    def __init__(self, spec: ex.RunSpec, seed: int) -> None:
        self.glider = SimulatedGlider(ex.paper_params(), spec.env, ex.rng_for(seed, spec), dt_s=ex.DT_S)
        self.yaw_rad: list[float] = []       # per tick, the measurement sent (wrapped)
        self.true_yaw_rad: list[float] = []  # per tick, the 6-DOF psi (unwrapped)
        self.y_g_m: list[float] = []         # per tick, where the board's servo held the mass

    def measure(self) -> PlantSample:
        m = self.glider.measure()
        self.yaw_rad.append(m.yaw_rad)
        self.true_yaw_rad.append(float(self.glider.state[8]))
        return PlantSample(yaw_rad=m.yaw_rad, roll_rad=m.roll_rad, pitch_rad=m.pitch_rad, depth_m=m.depth_m,
                           buoyancy_n=m.buoyancy_n)

    def apply(self, u_m: float) -> None:
        self.y_g_m.append(u_m)
        self.glider.step(u_m)

    def restart_dive(self) -> None:  # the in-process run is one glide; the board's depth limit is set out of reach
        pass

    def close(self) -> None:
        pass


class PilPlant(SerialPlant):
    """The bridge's serial plant, also following the run's reference schedule on the board's clock (set just
    before the autopilot's step, in the vehicle's thread) and logging the link's timing like the loop test."""

    def __init__(self, *args: Any, schedule: ex.Schedule, **kwargs: Any) -> None:
        self.schedule = schedule
        self.pilot: Any = None  # the vehicle's autopilot, set once the vehicle exists
        self.status: dict[int, int] = {}     # board tick -> command seq in force
        self.sample_of: dict[int, int] = {}  # command seq -> the board tick of the sample it was computed from
        super().__init__(*args, **kwargs)

    def _on_message(self, msg: nmea.Message, arrival_s: float) -> None:
        if isinstance(msg, nmea.Status):
            self.status[msg.seq] = msg.cmd_seq
        super()._on_message(msg, arrival_s)

    def measure(self) -> PlantSample | None:
        sample = super().measure()
        if sample is not None and self.pilot is not None and self._board_t_ms is not None:
            self.pilot.set_reference(self.schedule.at(self._board_t_ms / 1000.0))
        return sample

    def apply(self, u_m: float) -> None:
        fresh, used = self._fresh, self._used_seq
        super().apply(u_m)
        if fresh and used is not None:
            self.sample_of[self._cmd_seq] = used


def spec_for(order: int, w2: float, seconds: float) -> ex.RunSpec:
    """The weight-sweep run at ``w2`` with the Sec. 5.3 ``order``, its times scaled to ``seconds``."""
    base = {s.w2: s for s in ex.experiments(False)["weight-sweep"]}[w2]
    spec = dataclasses.replace(base, key=f"{base.key}-order{order}", order=order)
    return ex.scaled(spec, seconds / base.duration_s)


def pilot_for(spec: ex.RunSpec, theta0: np.ndarray) -> AutopilotConfig:
    """``_mpc_loop``'s autopilot configuration of ``spec`` (the paper's p = 5 preset)."""
    return AutopilotConfig.paper(horizon=spec.horizon, p0=spec.p0, blocks=spec.blocks, order=spec.order,
                                 weights=MpcWeights(w1=spec.w1, w2=spec.w2), forgetting=spec.forgetting,
                                 theta0=tuple(float(v) for v in theta0), du_max_m=spec.du_max_m)


def run_pil(spec: ex.RunSpec, seed: int, theta0: np.ndarray, *, speed: float = 2.0, baud: int = BAUD,
            folder: Path | None = None) -> tuple[ex.Trace, dict[str, Any]]:
    """``spec`` through a real board and bridge joined by the null modem; the trace (from the bus records and
    the board's true yaw) and the link's figures."""
    n = spec.steps
    records: dict[int, schema.Telemetry] = {}
    lock = threading.Lock()

    def on_record(sample: Any) -> None:
        rec = schema.Telemetry.model_validate_json(bus.payload_bytes(sample))
        if rec.link is not None and rec.link.board_t_s is not None:
            with lock:
                records[round(rec.link.board_t_s / ex.DT_S)] = rec

    with tempfile.TemporaryDirectory() as tmp:
        modem = NullModem(Path(folder or tmp), baud=round(baud * speed))
        board = Board(modem.board_path, baud=baud, speed=speed, max_depth_m=1e6)
        board.plant = SpecPlant(spec, seed)
        t0 = time.monotonic()
        try:
            with bus.open_session(bus.ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as session:
                sub = session.declare_subscriber(schema.telemetry_key("pil"), on_record)
                plant = PilPlant(modem.host_path, baud=baud, time_scale=speed, connect_timeout_s=5.0,
                                 schedule=spec.reference)
                fleet = start_vehicle(session, "pil", plant, pilot=pilot_for(spec, theta0),
                                      ref_yaw_rad=spec.reference.at(0.0), speed=speed)
                plant.pilot = fleet.vehicles[0].pilot
                board.start()  # after the vehicle: its steps hold until the board's tick 0
                try:
                    deadline = time.monotonic() + n * ex.DT_S / speed + 60.0
                    while time.monotonic() < deadline and not (max(records, default=-1) >= n - 1
                                                               and len(plant.status) >= n):
                        time.sleep(0.05)
                finally:
                    fleet.stop()
                    sub.undeclare()
        finally:
            board.stop()
            modem.close()
        wall_s = time.monotonic() - t0
    return _trace(spec, records, board.plant, theta0), _link_figures(plant, records, n, wall_s, spec.reference)


def _trace(spec: ex.RunSpec, records: dict[int, schema.Telemetry], board: SpecPlant,
           theta0: np.ndarray) -> ex.Trace:
    """The run's :class:`sim.experiments.Trace`, per board tick: the yaw measured and the true yaw, and as
    ``u_m`` where the board's servo held the mass over the tick (what moved, as ``u_m`` is in-process, where the
    plant holds it); the reference of the schedule at the tick; the MPC's status and estimate from the bus record
    of the host's step on that tick's sample (a sample the host skipped keeps the previous record's)."""
    n = spec.steps
    if len(board.y_g_m) < n or not records:
        raise RuntimeError(f"the board ran {len(board.y_g_m)} of {n} ticks, {len(records)} records came")
    tr = ex._empty(spec, n, theta0)
    prev, y_prev = records[min(records)], None
    for k in range(n):
        rec = prev = records.get(k, prev)
        y = board.yaw_rad[k] if y_prev is None else unwrap_next(board.yaw_rad[k], y_prev)
        y_prev = y
        tr.yaw_rad[k], tr.yaw_unwrapped_rad[k] = board.yaw_rad[k], y
        tr.true_yaw_rad[k], tr.u_m[k] = board.true_yaw_rad[k], board.y_g_m[k]
        tr.ref_yaw_rad[k] = nearest_equivalent(spec.reference.at(float(tr.t_s[k])), y)
        tr.mode[k], tr.mpc_status[k] = rec.mode, rec.mpc.status
        tr.solve_us[k] = np.nan if rec.mpc.solve_us is None else rec.mpc.solve_us
        tr.theta[k] = [-a for a in rec.estimate.a] + list(rec.estimate.b)
    return tr


def _link_figures(plant: PilPlant, records: dict[int, schema.Telemetry], n: int, wall_s: float,
                  schedule: ex.Schedule) -> dict[str, Any]:
    in_force = {k: c for k, c in plant.status.items() if k < n}
    first_tick: dict[int, int] = {}
    for k, c in sorted(in_force.items(), reverse=True):
        first_tick[c] = k
    dead = Counter(first_tick[c] - plant.sample_of[c] for c in first_tick if c in plant.sample_of)
    total = sum(dead.values())
    last = records[max(records)].link if records else None
    missing = [k for k in range(n) if k not in records]  # the host skipped that sample (a late step)
    return {
        "dead_ticks": {str(k): v for k, v in sorted(dead.items())},
        "dead_1_share": round(dead[1] / total, 4) if total else None,
        "missing_records": len(missing),
        "ref_mismatches": sum(1 for k, r in records.items() if k < n and abs(r.ref_yaw_rad - wrap_pi(
            schedule.at(k * ex.DT_S))) > 1e-9),  # host steps whose reference was not the schedule's at the tick
        "missing_first": missing[:10],
        "stale_holds": plant.stale_holds,
        "timeouts": last.timeouts if last else None, "bad_checksums": last.bad_checksums if last else None,
        "wall_s": round(wall_s, 1),
    }


def row(tr: ex.Trace) -> dict[str, float]:
    """Findings' loop metrics (``studies._loop_row``) of a trace, in degrees where angles."""
    r = st._loop_row(tr)
    return {"hold_rms_deg": math.degrees(r["tracking_hold_rms_rad"]),
            "hold_max_deg": math.degrees(r["tracking_hold_max_rad"]),
            "reversals_per_min": r["reversals_per_min"], "work_j": r["energy_j"],
            "yaw_rate_hf_rms_deg_s": math.degrees(r["yaw_rate_hf_rms_rad_s"]), "mpc_held": r["mpc_held"]}


def study(names: list[str], seconds: float, seed: int, speed: float,
          progress: bool = True) -> dict[str, Any]:
    """Each named run in-process (delay 0 and the 1-step model) and through the bridge, one after another."""
    start = st._run(ex.providers(False)["sec51"], seed)  # the full 400 s Sec. 5.1 run, as findings uses
    finals = ex.final_estimates(start)
    out: dict[str, Any] = {}
    for name in names:
        order, w2 = RUNS[name]
        spec = spec_for(order, w2, seconds)
        theta0 = finals[order]
        inproc = row(st._run(spec, seed, theta0))
        delay1 = row(st._run(dataclasses.replace(spec, delay_steps=1), seed, theta0))
        tr, link = run_pil(spec, seed, theta0, speed=speed)
        out[name] = {"order": order, "w2": w2, "in_process": _rounded(inproc), "delay_1_step": _rounded(delay1),
                     "pil": _rounded(row(tr)), "link": link, "loadavg_1min": round(os.getloadavg()[0], 2)}
        if progress:
            print(json.dumps({name: out[name]}), flush=True)
    return out


CONTRAST = 1.5  # findings item 1's threshold of a 2nd-order input that trembles


def verdicts(runs: dict[str, Any]) -> dict[str, str]:
    """Per finding, whether the bridge's run is closer to the paper's figure than the in-process run of the same
    span and seed ("closer", "further" or "unchanged", within 5 %); for Sec. 5.3, whether the 2nd/5th-order
    contrast (findings item 1: at least ``CONTRAST`` times in reversals and work) is kept and whether it is
    stronger or weaker through the link. Computed from :func:`study`'s result."""

    def way(ours: float, pil: float, paper_above: bool) -> str:
        if abs(pil - ours) <= 0.05 * abs(ours):
            return "unchanged"
        return "closer" if (pil > ours) == paper_above else "further"

    out: dict[str, str] = {}
    if "o5-w2-0" in runs:  # Fig. 16: output ~ reference, i.e. a smaller limit cycle is closer
        r = runs["o5-w2-0"]
        out["sec52_limit_cycle"] = way(r["in_process"]["hold_max_deg"], r["pil"]["hold_max_deg"], False)
    for name, w2 in (("o5-w2-0", 0.0), ("o5-w2-0p1", 0.1)):  # Table 5: ours is below the paper's at both
        if name in runs:
            r = runs[name]
            out[f"table5_work_w2_{w2:g}"] = way(r["in_process"]["work_j"], r["pil"]["work_j"],
                                                 PAPER_TABLE5[w2] > r["in_process"]["work_j"])
    if {"o5-w2-0p1", "o2-w2-0p1"} <= set(runs):  # Figs. 19-20: the 2nd order trembles, the 5th does not
        five, two = runs["o5-w2-0p1"], runs["o2-w2-0p1"]
        for key in ("reversals_per_min", "work_j"):
            ours = two["in_process"][key] / five["in_process"][key]
            pil = two["pil"][key] / five["pil"][key]
            change = {"closer": "stronger", "further": "weaker"}.get(way(ours, pil, True), "unchanged")
            kept = "kept" if pil >= CONTRAST else "lost"
            out[f"sec53_contrast_{key}"] = f"{kept}, {change} ({ours:.2f}x in-process, {pil:.2f}x PIL)"
    return out


def _rounded(r: dict[str, float]) -> dict[str, float]:
    return {k: float(f"{v:.4g}") for k, v in r.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=400.0, help="simulated span per run (default 400 s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speed", type=float, default=2.0, help="board and host speed factor (default 2)")
    ap.add_argument("--runs", default=",".join(RUNS), help=f"comma-separated of {', '.join(RUNS)}")
    args = ap.parse_args()
    names = [s.strip() for s in args.runs.split(",") if s.strip()]
    bad = [s for s in names if s not in RUNS]
    if bad:
        ap.error(f"unknown runs {bad}")
    t0 = time.perf_counter()
    res = study(names, args.seconds, args.seed, args.speed)
    print(json.dumps({"bench": "pil", "seconds": args.seconds, "seed": args.seed, "speed": args.speed,
                      "baud": BAUD, "wall_s": round(time.perf_counter() - t0, 1),
                      "loadavg_1min": round(os.getloadavg()[0], 2), "verdicts": verdicts(res), "runs": res}))


if __name__ == "__main__":
    main()
