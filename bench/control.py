"""Benchmark of the MPC: one autopilot step per backend (µs), and the exactness sweep (holds and errors).

**Step times.** All variants run in the same process on the same closed loop: the paper's configuration (ARX(5,5),
p = 5, w1 = 1, w2 = 0.1) started from the exact model, on the exact ZOH discretization of the paper's F(s),
tracking a 30° step (rate and position bounds active for the first ~40 s, inactive afterwards). Measured per step
with ``time.perf_counter_ns`` (garbage collection paused while timing), each variant on a fresh autopilot after
one untimed warm-up pass of every variant (cvxpy last, see ``main``):

- ``daqp_*``: the default backend (DAQP, dual active set, warm-started), ``Autopilot.step``;
- ``osqp_*``: the OSQP backend (warm-started, finished by the certified KKT polish), ``Autopilot.step``;
- ``cvxpy_*``: the baseline: the same estimator update, then Eqs. (29)-(34) written in cvxpy
  (tests/cvxpy_mpc.py, a DPP problem, Clarabel) solved for the step's problem, first move applied (clipped);
  cvxpy is no longer a controller backend (docs/control.md, *Backends*); fewer steps;
- ``unconstrained_*``: the same RLS update and QP build with the QP replaced by Eq. (43), ``-H⁻¹ f`` (LAPACK
  ``dposv``), clipped, no reports — the floor set by the estimator, the QP build and Python.

Each variant is timed in PASSES passes (fresh autopilot each, variants interleaved); a variant's median is the
median of its passes' medians, its p99 that of all its steps. ``step_us_median``/``step_us_p99`` are the default
backend's. The machine is shared: ``loadavg`` is printed so that a slow run can be recognized.

**Sweep.** SWEEP_TELEMETRY states recorded from a closed loop that turns to a new random heading every 20 s (the
estimator adapting from Table 4's θ, so θ̂ wanders as in the real runs), each with random weights w1 uniform in
[0, 1000] and w2 zero, uniform in [0, 1] or in [0, 1000], plus SWEEP_RANDOM random problems (θ around the plant's
and an ARX(2,2), any heading error, u(k-1) anywhere in the bounds or at one). Every problem is feasible. Each is
solved by every backend (one instance per backend and order, solving them all in a row, as a controller would) and
by the cvxpy formulation, and compared with the exact reference (tests/mpc_reference.py: Eqs. 29-34 solved by an
active-set method, KKT-certified). Counted: holds, answers more than 1e-12 m from the optimum, the largest error
and the largest bound violation; for OSQP also the answers the exact fallback gave.

The last line printed is one JSON object.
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
sys.path.append(str(_HERE.parent / "tests"))   # the cvxpy formulation and the exact reference live in tests/

import mpc_reference as reference  # noqa: E402
import numpy as np  # noqa: E402
from cvxpy_mpc import CvxpyProblem  # noqa: E402
from scipy.linalg import lapack  # noqa: E402

from control.angles import nearest_equivalent  # noqa: E402
from control.arx import TABLE4_THETA, ArxModel, ArxPlant, paper_fs_zoh  # noqa: E402
from control.autopilot import Autopilot, AutopilotConfig  # noqa: E402
from control.mpc import BACKENDS, Mpc, MpcSettings, MpcWeights  # noqa: E402

N_STEPS = 3000
N_CVXPY = 300
PASSES = 3
WARMUP = 50
SWEEP_TELEMETRY = 1500
SWEEP_RANDOM = 1500
EXACT_M = 1e-12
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


def time_cvxpy(n: int) -> tuple[list[float], int]:
    """The baseline step: the estimator update, then the cvxpy formulation of the step's problem (µs), and the
    number of steps it did not solve ("optimal"), which hold the last command."""
    ap = Autopilot(AutopilotConfig.paper(theta0=THETA0), ref_yaw_rad=STEP_RAD)
    est, hist = ap._est, ap._hist
    cfg = ap.config
    prob = CvxpyProblem(cfg.order, cfg.horizon, cfg.u_max_m, cfg.du_max_m)
    wy, wd = cfg.weights.w1 / cfg.s1_rad, cfg.weights.w2 / cfg.s2_m
    plant = ArxPlant(PLANT_MODEL)
    ns: list[int] = []
    u_prev, bad = 0.0, 0
    hist.fill([0.0], [0.0])
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for _ in range(n):
            y = plant.yaw_rad
            t0 = clock()
            est.update(hist.psi, y)
            y_hist = np.r_[y, hist.y_past[:-1]]
            status, z, _ = prob.solve(est.theta, y_hist, hist.u_past, nearest_equivalent(STEP_RAD, y), wy, wd)
            if status == "optimal" and z is not None:
                u = min(max(float(z[0]), u_prev - 1e-4, -0.005), u_prev + 1e-4, 0.005)
            else:
                u, bad = u_prev, bad + 1
            hist.push(y, u)
            ns.append(clock() - t0)
            u_prev = u
            plant.step(u)
    finally:
        gc.enable()
    return _us(ns), bad


def telemetry_states(n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
    """``n`` step problems (θ̂(k), [y(k) … y(k-4)], [u(k-1) … u(k-5)], reference) of a closed loop that turns to
    a random heading every 20 s, the estimator adapting from Table 4's θ."""
    ap = Autopilot(AutopilotConfig.paper(theta0=TABLE4_THETA, p0=1e6))
    plant = ArxPlant(PLANT_MODEL)
    hist = ap._hist
    out = []
    stride = 4
    for k in range(n * stride + 4 * stride):
        if k % 200 == 0:
            ap.set_reference(float(rng.uniform(-math.pi, math.pi)))
        y = plant.yaw_rad
        y_past, u_past = hist.y_past.copy(), hist.u_past.copy()
        s = ap.step(y)
        if k % stride == 0 and k > 10:
            yu = ap._yaw if ap._yaw is not None else y
            out.append((ap._est.theta.copy(), np.r_[yu, y_past[:-1]], u_past,
                        nearest_equivalent(ap.ref_yaw_rad, yu)))
        plant.step(s.u_m)
    return out[:n]


def _weights(rng: np.random.Generator) -> tuple[float, float]:
    w1 = float(rng.uniform(0.0, 1000.0))
    w2 = float(rng.choice([0.0, rng.uniform(0.0, 1.0), rng.uniform(0.0, 1000.0)]))
    return (w1, w2) if (w1 > 0.0 or w2 > 0.0) else (1.0, w2)


def random_case(rng: np.random.Generator) -> reference.Case:
    """A random feasible problem (as tests/control/test_mpc.py draws them)."""
    n = int(rng.choice([2, 5]))
    base = PLANT_MODEL.theta if n == 5 else ArxModel(a=(-1.6, 0.64), b=(-0.1, -0.05)).theta
    theta = base.copy()
    theta[:n] += rng.normal(0, 0.02, n)
    theta[n:] *= 1 + rng.normal(0, 0.3, n)
    y_now = float(rng.normal(0, 1.0))
    y_hist = np.r_[y_now, y_now + np.cumsum(rng.normal(0, 0.01, n - 1))]
    u_hist = np.clip(rng.uniform(-0.005, 0.005) + np.cumsum(rng.normal(0, 1e-4, n)), -0.005, 0.005)
    if rng.random() < 0.2:
        u_hist[0] = float(rng.choice([-0.005, 0.005]))
    ref = y_now + float(rng.choice([1e-4, 1e-3, 0.05, 1.0, 3.0])) * float(rng.choice([-1, 1]))
    return reference.Case(theta, y_hist, u_hist, ref, *_weights(rng))


def sweep() -> dict[str, object]:
    """Holds and errors of every backend and of the cvxpy formulation against the exact reference."""
    rng = np.random.default_rng(2026)
    cases = [reference.Case(th, yh, uh, ref, *_weights(rng)) for th, yh, uh, ref in telemetry_states(
        SWEEP_TELEMETRY, rng)]
    cases += [random_case(rng) for _ in range(SWEEP_RANDOM)]
    names = [*BACKENDS, "cvxpy"]
    holds = dict.fromkeys(names, 0)
    inexact = dict.fromkeys(names, 0)
    err = dict.fromkeys(names, 0.0)
    viol = dict.fromkeys(names, 0.0)
    fallback = 0
    mpcs: dict[tuple[str, int], Mpc] = {}
    probs: dict[int, CvxpyProblem] = {}
    for case in cases:
        n = case.theta.size // 2
        ans = reference.solve(case)                     # raises unless certified
        u_prev = float(case.u_hist[0])
        plans: dict[str, np.ndarray | None] = {}
        for b in BACKENDS:
            mpc = mpcs.setdefault((b, n), Mpc(n, MpcSettings(backend=b)))
            mpc.weights = MpcWeights(case.w1, case.w2)
            sol = mpc.solve(case.theta, float(case.y_hist[0]), np.r_[case.y_hist[1:], 0.0], case.u_hist,
                            case.ref_rad)
            plans[b] = np.asarray(sol.z_m) if sol.status == "solved" else None
            fallback += b == "osqp" and "exact fallback" in (sol.notice or "")
        prob = probs.setdefault(n, CvxpyProblem(n, 5, 0.005, 1e-4))
        status, z, _ = prob.solve(case.theta, case.y_hist, case.u_hist, case.ref_rad, case.w1 / (2 * math.pi),
                                  case.w2 / 0.01)
        plans["cvxpy"] = z if status == "optimal" and z is not None else None
        for name, z in plans.items():
            if z is None:
                holds[name] += 1
                continue
            e = float(np.max(np.abs(z - ans.u_m)))
            err[name] = max(err[name], e)
            inexact[name] += e > EXACT_M
            v = max(float(np.max(np.abs(z))) - 0.005, float(np.max(np.abs(np.diff(np.r_[u_prev, z])))) - 1e-4, 0.0)
            viol[name] = max(viol[name], v)
    out: dict[str, object] = {"sweep_cases": len(cases), "sweep_exact_m": EXACT_M,
                              "sweep_osqp_fallback_used": fallback}
    for name in names:
        out.update({f"sweep_{name}_holds": holds[name], f"sweep_{name}_hold_rate": holds[name] / len(cases),
                    f"sweep_{name}_inexact": inexact[name], f"sweep_{name}_max_err_m": err[name],
                    f"sweep_{name}_max_violation_m": viol[name]})
    return out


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
    for name in BACKENDS:
        time_backend(name, N_STEPS)
    time_unconstrained(N_STEPS)
    runs: dict[str, list[list[float]]] = {name: [] for name in (*BACKENDS, "unconstrained", "cvxpy")}
    bad = dict.fromkeys((*BACKENDS, "cvxpy"), 0)
    for _ in range(PASSES):
        for name in BACKENDS:
            us, b = time_backend(name, N_STEPS)
            runs[name].append(us)
            bad[name] += b
        runs["unconstrained"].append(time_unconstrained(N_STEPS))
    time_cvxpy(N_CVXPY // 3)
    for _ in range(PASSES):
        us, b = time_cvxpy(N_CVXPY)
        runs["cvxpy"].append(us)
        bad["cvxpy"] += b
    stats = {k: _stats(v) for k, v in runs.items()}
    default = AutopilotConfig().backend
    cvx_med = stats["cvxpy"][0]
    out.update({"passes": PASSES, "backend": default,
                "step_us_median": stats[default][0], "step_us_p99": stats[default][1]})
    for name in (*BACKENDS, "unconstrained", "cvxpy"):
        med, p99, passes = stats[name]
        out.update({f"{name}_us_median": med, f"{name}_us_p99": p99, f"{name}_pass_medians": passes})
        if name in bad:
            out[f"{name}_not_solved"] = bad[name]
    for name in BACKENDS:
        out[f"speedup_vs_cvxpy_{name}"] = cvx_med / stats[name][0]
    out.update({
        "speedup_vs_cvxpy": cvx_med / stats[default][0],
        "target_median_us": TARGET_MEDIAN_US, "target_speedup": TARGET_SPEEDUP,
        "meets_targets": stats[default][0] <= TARGET_MEDIAN_US and cvx_med / stats[default][0] >= TARGET_SPEEDUP,
    })
    for key in (*BACKENDS, "unconstrained", "cvxpy"):
        print(f"{key:14s} median {out[f'{key}_us_median']:9.1f} us   p99 {out[f'{key}_us_p99']:9.1f} us")
    t0 = time.perf_counter()
    out.update(sweep())
    out["sweep_s"] = round(time.perf_counter() - t0, 1)
    for name in (*BACKENDS, "cvxpy"):
        print(f"sweep {name:6s} holds {out[f'sweep_{name}_holds']:5d} / {out['sweep_cases']}   inexact "
              f"{out[f'sweep_{name}_inexact']:5d}   max err {out[f'sweep_{name}_max_err_m']:.2g} m   "
              f"max violation {out[f'sweep_{name}_max_violation_m']:.2g} m")
    out["loadavg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
