"""Measure a 30° heading step in the six-DOF simulator: the paper's configuration against the remedy.

Procedure (the paper's, Secs. 5.1-5.2): (1) calibration — the estimator alone, MPC off, under the Sec. 5.1
excitation (uniform ±1.5 mm per step) for 400 s from the Sec. 5.1 initial state; (2) a fresh glider from the
same state, the autopilot started from the calibrated θ, holding 0° until ``T_STEP_S`` and then commanded to
30°. Reported per configuration: overshoot, settling time into ±1°, and over the last 100 s the peak-to-peak
yaw error, its RMS and the number of error zero crossings (sustained oscillation shows as many crossings with
a non-decaying peak-to-peak), plus the inner-mass work of Eqs. (44)-(46).

Run: ``.venv/bin/python bench/heading_step.py [--linear]`` (``--linear``: the exact ZOH of F(s) as plant).
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

# Run as ``python bench/heading_step.py``, this folder comes first on sys.path and bench/control.py and
# bench/sim.py would shadow the packages: drop it before importing them.
_HERE = pathlib.Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if pathlib.Path(p or ".").resolve() != _HERE]

import numpy as np  # noqa: E402

from control.angles import unwrap_next  # noqa: E402
from control.arx import ArxHistory, ArxPlant, paper_fs_zoh  # noqa: E402
from control.autopilot import Autopilot, AutopilotConfig  # noqa: E402
from control.energy import inner_mass_work_j  # noqa: E402
from control.rls import RlsEstimator, RlsSettings  # noqa: E402

T_CAL_S = 400.0
T_STEP_S = 100.0
T_END_S = 400.0
STEP_DEG = 30.0
DT_S = 0.1


class LinearPlant(ArxPlant):
    """The exact ZOH discretization of the paper's F(s) as a plant, with the SimPlant interface."""

    def __init__(self) -> None:
        super().__init__(paper_fs_zoh(DT_S))

    def measure_yaw(self) -> float:
        return self.yaw_rad


class SimPlant:
    """``sim.plant.SimulatedGlider`` behind the same two methods (yaw is measured wrapped)."""

    def __init__(self, seed: int) -> None:
        from sim.environment import calm
        from sim.params import GliderParams
        from sim.plant import SimulatedGlider

        self.g = SimulatedGlider(GliderParams(), calm(), np.random.default_rng(seed))

    def measure_yaw(self) -> float:
        return self.g.measure().yaw_rad

    def step(self, u: float) -> None:
        self.g.step(u)


def make_plant(linear: bool, seed: int) -> LinearPlant | SimPlant:
    return LinearPlant() if linear else SimPlant(seed)


def calibrate(linear: bool, p0: float, seed: int = 1) -> tuple[tuple[float, ...], float]:
    """Sec. 5.1: the estimator alone under the excitation; returns θ and the RMS prediction error of the
    last 100 s (rad)."""
    plant = make_plant(linear, seed)
    rng = np.random.default_rng(seed)
    est = RlsEstimator(RlsSettings(order=5, p0=p0))
    hist = ArxHistory(5)
    n = round(T_CAL_S / DT_S)
    u_exc = rng.uniform(-1.5e-3, 1.5e-3, n)
    prev = None
    errs = []
    for k in range(n):
        yaw = plant.measure_yaw()
        y = yaw if prev is None else unwrap_next(yaw, prev)
        prev = y
        if k == 0:
            hist.fill([y], [0.0])
        else:
            est.update(hist.psi, y)
            errs.append(est.err if est.err is not None else math.nan)
        plant.step(float(u_exc[k]))
        hist.push(y, float(u_exc[k]))
    tail = np.asarray(errs[-1000:])
    return tuple(est.theta.tolist()), float(np.sqrt(np.mean(tail**2)))


def step_run(cfg: AutopilotConfig, linear: bool, seed: int = 2) -> dict[str, float]:
    """Hold 0° until T_STEP_S, then 30°; metrics of the response."""
    plant = make_plant(linear, seed)
    ap = Autopilot(cfg, ref_yaw_rad=0.0)
    n = round(T_END_S / DT_S)
    k_step = round(T_STEP_S / DT_S)
    ys, us, held = [], [], 0
    wall = []
    prev = None
    for k in range(n):
        if k == k_step:
            ap.set_reference(math.radians(STEP_DEG))
        yaw = plant.measure_yaw()
        t0 = time.perf_counter()
        st = ap.step(yaw)
        wall.append(time.perf_counter() - t0)
        held += st.mpc.status == "held"
        y = yaw if prev is None else unwrap_next(yaw, prev)
        prev = y
        ys.append(y)
        us.append(st.u_m)
        plant.step(st.u_m)
    y = np.degrees(np.asarray(ys))
    u = np.asarray(us)
    y0 = float(np.mean(y[k_step - 50:k_step]))       # heading held before the step
    target = STEP_DEG
    after = y[k_step:] - y0
    err = after - target
    t_after = np.arange(err.size) * DT_S
    outside = np.flatnonzero(np.abs(err) > 1.0)
    settle = float(t_after[outside[-1]] + DT_S) if outside.size else 0.0
    tail = err[-1000:]
    crossings = int(np.count_nonzero(np.diff(np.sign(tail)) != 0))
    du = np.diff(np.r_[0.0, u])
    return {
        "overshoot_deg": float(max(0.0, np.max(after) - target)),
        "settle_1deg_s": settle if settle < t_after[-1] else math.inf,
        "tail_p2p_deg": float(np.ptp(tail)),
        "tail_rms_deg": float(np.sqrt(np.mean(tail**2))),
        "tail_crossings": crossings,
        "max_abs_u_mm": float(np.max(np.abs(u)) * 1e3),
        "max_abs_du_mm": float(np.max(np.abs(du)) * 1e3),
        "work_j": inner_mass_work_j(u),
        "held_steps": held,
        "step_wall_us_median": float(np.median(wall) * 1e6),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--linear", action="store_true", help="plant: exact ZOH of the paper's F(s)")
    args = ap.parse_args()
    out: dict[str, object] = {"plant": "linear F(s) ZOH" if args.linear else "sim.plant.SimulatedGlider"}
    for p0 in (1000.0, 1e9):
        theta, rms_err = calibrate(args.linear, p0)
        out[f"calibration_p0_{p0:g}_pred_rms_rad"] = rms_err
        presets = {
            "paper": AutopilotConfig.paper(theta0=theta, p0=p0),
            "paper_terminal10": AutopilotConfig.paper(theta0=theta, p0=p0, terminal_weight=10.0),
            "recommended": AutopilotConfig.recommended(theta0=theta, p0=p0),
            "p200_blocked": AutopilotConfig.recommended(theta0=theta, p0=p0, horizon=200,
                                                        blocks=(1, 2, 4, 8, 15, 20, 25, 25)),
        }
        for name, cfg in presets.items():
            res = step_run(cfg, args.linear)
            out[f"{name}_p0_{p0:g}"] = res
            print(name, f"p0={p0:g}", json.dumps(res))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
