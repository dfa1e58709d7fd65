"""Benchmark of one autopilot step (RLS update, QP build, QP solve, reports), in microseconds.

All variants run in the same process on the same closed loop: the paper's configuration (ARX(5,5), p = 5,
w1 = 1, w2 = 0.1) started from the exact model, on the exact ZOH discretization of the paper's F(s), tracking a
30° step (rate and position bounds active for the first ~40 s, inactive afterwards). Measured per step with
``time.perf_counter_ns`` around ``Autopilot.step`` (garbage collection paused while timing), each variant on a
fresh autopilot after one untimed warm-up pass of every variant (cvxpy last, see ``main``):

- ``osqp_*``: the default backend (OSQP, warm-started, finished by the certified KKT polish);
- ``daqp_*``: the DAQP backend (dual active set);
- ``cvxpy_*``: the cvxpy backend (Eqs. 30-34 as a DPP problem, Clarabel), fewer steps;
- ``unconstrained_*``: the same RLS update and QP build with the QP replaced by Eq. (43), ``-H⁻¹ f`` (the same
  Cholesky solve, LAPACK ``dposv``, that certifies OSQP's unconstrained answers), clipped, no reports — the floor
  set by the estimator, the QP build and Python.

Each variant is timed in PASSES passes (fresh autopilot each, variants interleaved); a variant's median is the
median of its passes' medians, its p99 that of all its steps. ``step_us_median``/``step_us_p99`` are the default
backend's. The machine is shared: ``loadavg`` is printed so
that a slow run can be recognized. The last line printed is one JSON object.
"""

from __future__ import annotations

import gc
import json
import math
import os
import pathlib
import sys
import time

# Run as ``python bench/control.py``, this file's folder comes first on sys.path and its name would shadow
# the ``control`` package: drop that folder before importing it.
_HERE = pathlib.Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if pathlib.Path(p or ".").resolve() != _HERE]

import numpy as np  # noqa: E402
from scipy.linalg import lapack  # noqa: E402

from control.angles import nearest_equivalent  # noqa: E402
from control.arx import ArxPlant, paper_fs_zoh  # noqa: E402
from control.autopilot import Autopilot, AutopilotConfig  # noqa: E402

N_STEPS = 3000
N_CVXPY = 300
PASSES = 3
WARMUP = 50
STEP_RAD = math.radians(30.0)
TARGET_MEDIAN_US = 30.0
TARGET_SPEEDUP = 50.0
# The plant and the start parameters, computed once: scipy's ZOH (a matrix exponential) wakes OpenBLAS's worker
# threads, which then spin on the other core for ~0.1 s; computed before each timed pass, that spinning would be
# measured as part of the step (+1-2 µs here, more on a loaded machine).
PLANT_MODEL = paper_fs_zoh()
THETA0 = tuple(PLANT_MODEL.theta.tolist())


def _us(ns: list[int]) -> list[float]:
    return [v / 1e3 for v in ns[WARMUP:]]


def _stats(passes: list[list[float]]) -> tuple[float, float, list[float]]:
    """Median of the passes' medians (a pass hit by another engineer's load burst does not decide it), p99 of
    all steps pooled, and the passes' medians."""
    medians = [float(np.median(p)) for p in passes]
    return float(np.median(medians)), float(np.percentile(np.concatenate(passes), 99)), medians


def time_backend(backend: str, n: int) -> tuple[list[float], int]:
    """``Autopilot.step`` times (µs, after the first WARMUP steps) and the number of steps not "solved"."""
    ap = Autopilot(AutopilotConfig.paper(theta0=THETA0, backend=backend), ref_yaw_rad=STEP_RAD)
    plant = ArxPlant(PLANT_MODEL)
    ns: list[int] = []
    bad = 0
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for _ in range(n):
            y = plant.yaw_rad
            t0 = clock()
            s = ap.step(y)
            ns.append(clock() - t0)
            bad += s.mpc.status != "solved"
            plant.step(s.u_m)
    finally:
        gc.enable()
    return _us(ns), bad


def time_unconstrained(n: int) -> list[float]:
    """The same step with the QP solved as Eq. (43) and the command clipped (no reports)."""
    ap = Autopilot(AutopilotConfig.paper(theta0=THETA0, backend="daqp"), ref_yaw_rad=STEP_RAD)
    est, hist, mpc = ap._est, ap._hist, ap._mpc          # the autopilot's own parts, driven by hand
    plant = ArxPlant(PLANT_MODEL)
    ns: list[int] = []
    u_prev = 0.0
    hist.fill([0.0], [0.0])
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for _ in range(n):
            y = plant.yaw_rad
            t0 = clock()
            est.update(hist.psi, y)
            mpc.build(est.theta, y, hist.y_past, hist.u_past, nearest_equivalent(STEP_RAD, y))
            x = lapack.dposv(mpc._Hs, mpc._fs)[1]              # H x = f; Eq. (43) is -x
            u = min(max(-float(x[0]) * 1e-3, u_prev - 1e-4, -0.005), u_prev + 1e-4, 0.005)
            hist.push(y, u)
            ns.append(clock() - t0)
            u_prev = u
            plant.step(u)
    finally:
        gc.enable()
    return _us(ns)


def main() -> None:
    out: dict[str, object] = {"loadavg_1min": os.getloadavg()[0], "steps": N_STEPS}
    time.sleep(0.5)        # let the OpenBLAS workers woken by PLANT_MODEL's ZOH go back to sleep
    # One untimed pass of each variant first (imports, caches, CPU clock ramp-up), then PASSES timed passes with
    # the variants interleaved, so that a burst of load from elsewhere hits one pass of one variant. cvxpy comes
    # last: its solver's larger BLAS calls wake OpenBLAS worker threads, which then spin on the second core for
    # a while and slow whatever runs next (measured: +8-10 µs on the next OSQP pass).
    time_backend("osqp", N_STEPS)
    time_backend("daqp", N_STEPS)
    time_unconstrained(N_STEPS)
    runs: dict[str, list[list[float]]] = {"osqp": [], "daqp": [], "unconstrained": [], "cvxpy": []}
    bad = {"osqp": 0, "daqp": 0, "cvxpy": 0}
    for _ in range(PASSES):
        for name in ("osqp", "daqp"):
            us, b = time_backend(name, N_STEPS)
            runs[name].append(us)
            bad[name] += b
        runs["unconstrained"].append(time_unconstrained(N_STEPS))
    time_backend("cvxpy", N_CVXPY // 3)
    for _ in range(PASSES):
        us, b = time_backend("cvxpy", N_CVXPY)
        runs["cvxpy"].append(us)
        bad["cvxpy"] += b
    (osqp_med, osqp_p99, osqp_runs), (daqp_med, daqp_p99, daqp_runs), (unc_med, unc_p99, _), \
        (cvx_med, cvx_p99, _) = (_stats(runs[k]) for k in ("osqp", "daqp", "unconstrained", "cvxpy"))
    osqp_bad, daqp_bad, cvx_bad = bad["osqp"], bad["daqp"], bad["cvxpy"]
    out.update({"passes": PASSES, "osqp_pass_medians": osqp_runs, "daqp_pass_medians": daqp_runs})
    out.update({
        "step_us_median": osqp_med, "step_us_p99": osqp_p99, "backend": "osqp",
        "osqp_us_median": osqp_med, "osqp_us_p99": osqp_p99, "osqp_not_solved": osqp_bad,
        "daqp_us_median": daqp_med, "daqp_us_p99": daqp_p99, "daqp_not_solved": daqp_bad,
        "cvxpy_us_median": cvx_med, "cvxpy_us_p99": cvx_p99, "cvxpy_not_solved": cvx_bad,
        "unconstrained_us_median": unc_med, "unconstrained_us_p99": unc_p99,
        "speedup_vs_cvxpy": cvx_med / osqp_med,
        "speedup_vs_cvxpy_osqp": cvx_med / osqp_med, "speedup_vs_cvxpy_daqp": cvx_med / daqp_med,
        "target_median_us": TARGET_MEDIAN_US, "target_speedup": TARGET_SPEEDUP,
        "osqp_meets_targets": osqp_med <= TARGET_MEDIAN_US and cvx_med / osqp_med >= TARGET_SPEEDUP,
        "daqp_meets_targets": daqp_med <= TARGET_MEDIAN_US and cvx_med / daqp_med >= TARGET_SPEEDUP,
        "loadavg_1min_end": os.getloadavg()[0],
    })
    for key in ("osqp", "daqp", "unconstrained", "cvxpy"):
        print(f"{key:14s} median {out[f'{key}_us_median']:9.1f} us   p99 {out[f'{key}_us_p99']:9.1f} us")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
