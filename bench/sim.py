"""Benchmark of the six-DOF simulator: simulated seconds per wall second (real-time factor, RTF).

Measured in the same run:
- ``rtf_one``: one glider, ``sim.integrate.rk4_interval`` (compiled RK4, default step 0.025 s) per 0.1 s ZOH
  interval, called from Python as the vehicle loop does;
- ``rtf_plant``: the same through ``SimulatedGlider.step`` + ``measure`` (environment and sensors included);
- ``rtf_baseline``: ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-6, atol 1e-9) on the numpy reference
  ``sim.dynamics.state_derivative``, restarted each 0.1 s interval (the ZOH), i.e. the same model;
- ``rtf_baseline_compiled_rhs``: solve_ivp as above on the compiled derivative (isolates the integrator);
- ``rtf_batch100``: 100 gliders advanced together by ``rk4_interval_batch`` (fleet seconds per wall second).

The last line printed is one JSON object. Targets: rtf_one >= 5000, rtf_batch100 >= 100.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time

# Run as ``python bench/sim.py``, this file's folder comes first on sys.path and its name would shadow the
# ``sim`` package: drop that folder before importing it.
_HERE = pathlib.Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if pathlib.Path(p or ".").resolve() != _HERE]

import numpy as np  # noqa: E402
import scipy.integrate  # noqa: E402

from sim import kernel  # noqa: E402
from sim.dynamics import state_derivative  # noqa: E402
from sim.environment import excitation  # noqa: E402
from sim.integrate import DEFAULT_STEP_S, rk4_interval, rk4_interval_batch  # noqa: E402
from sim.linearize import trim  # noqa: E402
from sim.params import GliderParams  # noqa: E402
from sim.plant import SimulatedGlider  # noqa: E402

DT_S = 0.1


def _best_of(fn: object, repeats: int = 3) -> float:
    """Smallest wall time (s) of ``repeats`` calls: the machine is shared, the minimum is the least noisy."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        best = min(best, time.perf_counter() - t0)
    return best


def bench_one(params: GliderParams, u: np.ndarray) -> float:
    s0 = trim(params, 4.9)

    def run() -> None:
        s = s0
        for k in range(u.size):
            s = rk4_interval(s, u[k], 4.9, params, DT_S, DT_S * k)

    return u.size * DT_S / _best_of(run)


def bench_plant(params: GliderParams, u: np.ndarray) -> float:
    def run() -> None:
        g = SimulatedGlider(params)
        for k in range(u.size):
            g.measure()
            g.step(u[k])

    return u.size * DT_S / _best_of(run)


def bench_baseline(params: GliderParams, u: np.ndarray, compiled_rhs: bool) -> float:
    s0 = trim(params, 4.9)
    pv = params.vector

    def run() -> None:
        s = s0
        for k in range(u.size):
            if compiled_rhs:
                def f(_t: float, x: np.ndarray, yg: float = float(u[k])) -> np.ndarray:
                    return kernel.derivative_alloc(x, yg, 4.9, pv)
            else:
                def f(_t: float, x: np.ndarray, yg: float = float(u[k])) -> np.ndarray:
                    return state_derivative(x, yg, 4.9, params)
            s = scipy.integrate.solve_ivp(f, (0.0, DT_S), s, method="RK45", rtol=1e-6, atol=1e-9).y[:, -1]

    return u.size * DT_S / _best_of(run, repeats=2)


def bench_batch(params: GliderParams, n_gliders: int, n_steps: int, rng: np.random.Generator) -> float:
    s0 = np.tile(trim(params, 4.9), (n_gliders, 1))
    u = rng.uniform(-0.0015, 0.0015, (n_steps, n_gliders))
    buoy = np.full(n_gliders, 4.9)

    def run() -> None:
        s = s0
        for k in range(n_steps):
            s = rk4_interval_batch(s, u[k], buoy, params, DT_S, DT_S * k)

    return n_steps * DT_S / _best_of(run)


def main() -> None:
    params = GliderParams()
    rng = np.random.default_rng(0)
    u = excitation(rng, 5000)
    # warm-up: compile (or load the cache of) the kernels outside the timed region
    rk4_interval(trim(params, 4.9), 0.0, 4.9, params)
    rk4_interval_batch(np.tile(trim(params, 4.9), (2, 1)), np.zeros(2), np.full(2, 4.9), params)
    kernel.derivative_alloc(trim(params, 4.9), 0.0, 4.9, params.vector)

    rtf_one = bench_one(params, u)
    rtf_plant = bench_plant(params, u[:2000])
    rtf_baseline = bench_baseline(params, u[:100], compiled_rhs=False)
    rtf_baseline_c = bench_baseline(params, u[:200], compiled_rhs=True)
    rtf_batch = bench_batch(params, 100, 200, rng)
    result = {
        "rtf_one": round(rtf_one, 1),
        "us_per_interval_one": round(1e6 * DT_S / rtf_one, 2),
        "rtf_plant": round(rtf_plant, 1),
        "rtf_baseline": round(rtf_baseline, 2),
        "rtf_baseline_compiled_rhs": round(rtf_baseline_c, 2),
        "rtf_batch100": round(rtf_batch, 1),
        "speedup_one_vs_baseline": round(rtf_one / rtf_baseline, 1),
        "rk4_step_s": DEFAULT_STEP_S,
        "dt_s": DT_S,
    }
    print(f"one glider (rk4_interval): {rtf_one:,.0f}x real time, {result['us_per_interval_one']} us per 0.1 s")
    print(f"one glider (SimulatedGlider.step+measure): {rtf_plant:,.0f}x real time")
    print(f"solve_ivp RK45 baseline (numpy rhs): {rtf_baseline:,.1f}x; (compiled rhs): {rtf_baseline_c:,.1f}x")
    print(f"100 gliders (rk4_interval_batch): {rtf_batch:,.0f}x real time")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
