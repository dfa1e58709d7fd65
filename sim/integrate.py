"""Fixed-step RK4 over zero-order-hold control intervals (Sec. 5.1: "fourth-order Runge-Kutta").

y_G and B are held constant over each control interval (0.1 s in the paper, Fig. 5); the interval is split
into ``n_sub`` equal RK4 substeps. The default internal step ``DEFAULT_STEP_S`` was chosen by the
convergence study in ``docs/physics.md`` (pinned by ``tests/sim/test_integrate.py``): halving it changes a
200 s excited trajectory by far less than the sensor resolution while the fastest mode (≈ -10 1/s at the
paper's equilibrium, up to ≈ -13 1/s at B = 8.7 N) stays deep inside RK4's stability region.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sim import kernel
from sim.dynamics import state_derivative
from sim.params import FloatArray, GliderParams

DEFAULT_STEP_S = 0.025  # RK4 internal step (s): 4 substeps per 0.1 s interval; see docs/physics.md
STATE_NAMES = ("x", "y", "z", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")


class NonFiniteStateError(FloatingPointError):
    """The integrated state became NaN or infinite; the message names the time and the state."""

    def __init__(self, t_s: float, state: FloatArray, detail: str = "", state0: FloatArray | None = None) -> None:
        self.t_s = float(t_s)
        self.state = np.array(state, dtype=np.float64, copy=True)
        self.state0 = None if state0 is None else np.array(state0, dtype=np.float64, copy=True)
        extra = f" ({detail})" if detail else ""
        start = "" if self.state0 is None else f"; it started from [{_pairs(self.state0)}]"
        where = f"non-finite state in the interval starting at t_s={self.t_s:.6g}{extra}"
        super().__init__(f"{where}: [{_pairs(self.state)}]{start}")


def _pairs(state: FloatArray) -> str:
    return ", ".join(f"{n}={x:.6g}" for n, x in zip(STATE_NAMES, state, strict=True))


def substeps(dt_s: float, max_step_s: float = DEFAULT_STEP_S) -> int:
    """Number of equal RK4 substeps so that each is at most ``max_step_s`` (s)."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    if not (math.isfinite(max_step_s) and max_step_s > 0.0):
        raise ValueError(f"max_step_s must be finite and > 0, got {max_step_s!r}")
    return max(1, math.ceil(dt_s / max_step_s - 1e-9))


def _check_inputs(y_g_m: float, buoyancy_n: float) -> None:
    if not math.isfinite(y_g_m):
        raise ValueError(f"y_g_m must be finite, got {y_g_m!r}")
    if not math.isfinite(buoyancy_n):
        raise ValueError(f"buoyancy_n must be finite, got {buoyancy_n!r}")


def rk4_interval(
    state: FloatArray,
    y_g_m: float,
    buoyancy_n: float,
    params: GliderParams,
    dt_s: float = 0.1,
    t_s: float = 0.0,
    max_step_s: float = DEFAULT_STEP_S,
) -> FloatArray:
    """Advance one glider over one ZOH interval of ``dt_s`` (s) with y_G and B held.

    Parameters
    ----------
    state : (12,) array
        State at the interval start, ``[x, y, z, u, v, w, phi, theta, psi, p, q, r]``.
    y_g_m, buoyancy_n : float
        Held inputs (m, N).
    params : GliderParams
    dt_s : float
        Interval length (s).
    t_s : float
        Time at the interval start (s); only used to name the time in an error.
    max_step_s : float
        Largest RK4 substep (s).

    Returns
    -------
    (12,) array
        State at ``t_s + dt_s``.

    Raises
    ------
    NonFiniteStateError
        If the state is non-finite at the start or at the end of the interval.
    """
    s0 = np.ascontiguousarray(state, dtype=np.float64)
    if s0.shape != (12,):
        raise ValueError(f"state must have shape (12,), got {s0.shape}")
    if not np.all(np.isfinite(s0)):
        raise NonFiniteStateError(t_s, s0, "initial state")
    _check_inputs(y_g_m, buoyancy_n)
    out = np.empty(12)
    if not kernel.rk4_interval(s0, float(y_g_m), float(buoyancy_n), params.vector, float(dt_s),
                               substeps(dt_s, max_step_s), out):
        raise NonFiniteStateError(t_s, out, f"y_g_m={y_g_m:.6g}, buoyancy_n={buoyancy_n:.6g}", state0=s0)
    return out


def rk4_interval_batch(
    states: FloatArray,
    y_g_m: FloatArray,
    buoyancy_n: FloatArray,
    params: GliderParams | Sequence[GliderParams],
    dt_s: float = 0.1,
    t_s: float = 0.0,
    max_step_s: float = DEFAULT_STEP_S,
) -> FloatArray:
    """Advance N gliders over one ZOH interval together; the batch form of :func:`rk4_interval`.

    Parameters
    ----------
    states : (N, 12) array
    y_g_m, buoyancy_n : (N,) arrays, or scalars broadcast to N
        Held inputs per glider (m, N).
    params : GliderParams or sequence of N GliderParams
        One set for a fleet of identical gliders, or one per glider (parameter sweeps).
    dt_s, t_s, max_step_s
        As :func:`rk4_interval`.

    Returns
    -------
    (N, 12) array
        Identical, row by row, to :func:`rk4_interval` (same arithmetic).

    Raises
    ------
    NonFiniteStateError
        Naming the first glider (row) whose state became non-finite.
    """
    s0 = np.ascontiguousarray(states, dtype=np.float64)
    if s0.ndim != 2 or s0.shape[1] != 12:
        raise ValueError(f"states must have shape (N, 12), got {s0.shape}")
    n = s0.shape[0]
    yg = np.ascontiguousarray(np.broadcast_to(np.asarray(y_g_m, dtype=np.float64), (n,)))
    bn = np.ascontiguousarray(np.broadcast_to(np.asarray(buoyancy_n, dtype=np.float64), (n,)))
    for name, arr in (("states", s0), ("y_g_m", yg), ("buoyancy_n", bn)):
        if not np.all(np.isfinite(arr)):
            row = int(np.argmax((~np.isfinite(arr.reshape(n, -1))).any(axis=1)))
            if name == "states":
                raise NonFiniteStateError(t_s, s0[row], f"initial state of glider {row}")
            raise ValueError(f"{name}[{row}] must be finite, got {arr[row]!r}")
    if isinstance(params, GliderParams):
        pv = np.broadcast_to(params.vector, (n, params.vector.size))  # a view: no copy per glider
    else:
        if len(params) != n:
            raise ValueError(f"params must be one GliderParams or {n} of them, got {len(params)}")
        pv = np.array([p.vector for p in params], dtype=np.float64).reshape(n, -1)
    out = np.empty((n, 12))
    bad = kernel.rk4_interval_batch(s0, yg, bn, pv, float(dt_s), substeps(dt_s, max_step_s), out)
    if bad >= 0:
        raise NonFiniteStateError(t_s, out[bad], f"glider {bad}, y_g_m={yg[bad]:.6g}, buoyancy_n={bn[bad]:.6g}",
                                  state0=s0[bad])
    return out


def rk4_interval_reference(
    state: FloatArray,
    y_g_m: float,
    buoyancy_n: float,
    params: GliderParams,
    dt_s: float = 0.1,
    max_step_s: float = DEFAULT_STEP_S,
) -> FloatArray:
    """The same RK4 over the numpy reference :func:`sim.dynamics.state_derivative` (slow; for tests)."""
    n_sub = substeps(dt_s, max_step_s)
    h = dt_s / n_sub
    s = np.array(state, dtype=np.float64)
    for _ in range(n_sub):
        k1 = state_derivative(s, y_g_m, buoyancy_n, params)
        k2 = state_derivative(s + 0.5 * h * k1, y_g_m, buoyancy_n, params)
        k3 = state_derivative(s + 0.5 * h * k2, y_g_m, buoyancy_n, params)
        k4 = state_derivative(s + h * k3, y_g_m, buoyancy_n, params)
        s = s + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return s
