"""Metrics of the experiments' runs: pure functions of a :class:`sim.experiments.Trace` (or of its arrays).

Tracking (RMS, settling time), estimator convergence (of θ̂, of the one-step prediction and of the free-run
prediction over a held-out window), input vibration (Δu, reversals, the yaw rate's high-frequency part of
Sec. 5.3) and an offline least-squares fit of Eq. (23) as the reference for the online estimate.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from control.angles import wrap_pi
from control.arx import ArxModel
from sim.experiments import DT_S, Trace
from sim.params import FloatArray


def rms(x: FloatArray) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def window(tr: Trace, t0_s: float, t1_s: float = math.inf) -> np.ndarray:
    """Boolean mask of the steps with t0_s <= t < t1_s."""
    return (tr.t_s >= t0_s) & (tr.t_s < t1_s)


def tracking_error_rad(tr: Trace, measured: bool = True) -> FloatArray:
    """y - r (rad) at each step, of the measured yaw (what the controller sees) or the true 6-DOF yaw."""
    y = tr.yaw_unwrapped_rad if measured else tr.true_yaw_rad
    return np.array([wrap_pi(float(v)) for v in y - tr.ref_yaw_rad])


def settle_time_s(t_s: FloatArray, err: FloatArray, t_from_s: float, tol: float,
                  t_to_s: float = math.inf) -> float:
    """Time after ``t_from_s`` until |err| <= tol for good (up to ``t_to_s``); NaN if it never settles."""
    mask = (t_s >= t_from_s) & (t_s < t_to_s)
    ts, e = t_s[mask], np.abs(err[mask])
    if ts.size == 0 or e[-1] > tol:
        return math.nan
    outside = np.nonzero(e > tol)[0]
    return 0.0 if outside.size == 0 else float(ts[outside[-1]] + DT_S - t_from_s)


def param_convergence_s(tr: Trace, rel_tol: float = 0.1) -> float:
    """Earliest t after which ||θ(t) - θ_final|| <= rel_tol ||θ_final|| for the rest of the run."""
    final = tr.theta[-1]
    dist = np.linalg.norm(tr.theta - final, axis=1) / max(float(np.linalg.norm(final)), 1e-300)
    outside = np.nonzero(dist > rel_tol)[0]
    return 0.0 if outside.size == 0 else float(tr.t_s[min(outside[-1] + 1, tr.t_s.size - 1)])


def prediction_convergence_s(tr: Trace, ratio: float = 1.0, window_s: float = 5.0) -> float:
    """Earliest t after which the one-step prediction error's RMS over every ``window_s`` window stays below
    ``ratio`` times the RMS of the yaw increment Δy in that window (ratio 1: better than "y(k) = y(k-1)")."""
    w = max(1, round(window_s / DT_S))
    e2 = np.nan_to_num(tr.err_rad) ** 2
    dy2 = np.r_[0.0, np.diff(tr.yaw_unwrapped_rad)] ** 2
    ker = np.ones(w) / w
    e_rms = np.sqrt(np.convolve(e2, ker, mode="valid"))
    dy_rms = np.sqrt(np.convolve(dy2, ker, mode="valid"))
    bad = np.nonzero(e_rms > ratio * dy_rms)[0]
    if bad.size == 0:
        return 0.0
    if bad[-1] == e_rms.size - 1:
        return math.nan
    return float(tr.t_s[bad[-1] + w])


def input_stats(tr: Trace, mask: np.ndarray | None = None) -> dict[str, float]:
    """|u| and |Δu| extremes and the vibration measures of the input over ``mask`` (default: all).

    ``du_rms_m``: RMS of Δu(k) = u(k) - u(k-1); ``reversals_per_min``: sign changes of Δu per minute, moves
    under 1 µm ignored (a still mass does not reverse).
    """
    u = tr.u_m if mask is None else tr.u_m[mask]
    du = np.diff(u)
    moving = du[np.abs(du) > 1e-6]
    reversals = int(np.count_nonzero(np.diff(np.sign(moving)) != 0)) if moving.size > 1 else 0
    minutes = max(u.size * DT_S / 60.0, 1e-9)
    return {
        "u_abs_max_m": float(np.max(np.abs(u))) if u.size else math.nan,
        "du_abs_max_m": float(np.max(np.abs(du))) if du.size else 0.0,
        "du_rms_m": rms(du),
        "reversals_per_min": reversals / minutes,
    }


def yaw_rate_hf_rms_rad_s(tr: Trace, mask: np.ndarray | None = None, cutoff_s: float = 5.0) -> float:
    """RMS (rad/s) of the high-frequency part of the true yaw rate: r minus its centred ``cutoff_s`` moving
    mean (periods shorter than about ``cutoff_s`` s): the "trembling" of Sec. 5.3."""
    rate = np.gradient(tr.true_yaw_rad, DT_S)
    w = max(1, round(cutoff_s / DT_S)) | 1
    pad = np.pad(rate, w // 2, mode="edge")
    smooth = np.convolve(pad, np.ones(w) / w, mode="valid")
    hf = rate - smooth
    return rms(hf if mask is None else hf[mask])


def offline_fit(tr: Trace, order: int, t0_s: float) -> tuple[FloatArray, float]:
    """Batch least-squares θ of Eq. (23) on the run's data from ``t0_s`` on, and its residual RMS (rad):
    the best an ARX model of that order can do on the same data (a reference for the online estimate)."""
    y, u = tr.yaw_unwrapped_rad, tr.u_m
    k0 = max(order, round(t0_s / DT_S))
    rows = [np.r_[y[k - 1::-1][:order], u[k - 1::-1][:order]] for k in range(k0, y.size)]
    phi, target = np.array(rows), y[k0:]
    theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
    return theta, rms(target - phi @ theta)


def free_run_yaw(theta: FloatArray, y: FloatArray, u: FloatArray, k0: int, k1: int) -> FloatArray:
    """The yaw that the model θ = [-a, b] predicts for steps k0 … k1-1 *in free run*, Eq. (23) iterated on
    its own outputs: it is given the n measured yaws and inputs before k0 and the inputs u(k0 … k1-2) only,
    never a measured yaw inside the window (unlike the one-step prediction of Eq. 26)."""
    model = ArxModel.from_theta(theta)
    n = model.order
    if not n <= k0 < k1 <= min(y.size, u.size):
        raise ValueError(f"need order <= k0 < k1 <= len: {n}, {k0}, {k1}, {y.size}")
    f64 = np.float64
    return _arx_run(np.array(model.a, f64), np.array(model.b, f64), np.ascontiguousarray(u[k0:k1], f64),
                    np.array(y[k0 - 1::-1][:n], f64), np.array(u[k0 - 1::-1][:n], f64))


@njit(cache=True, nogil=True)
def _arx_run(a: FloatArray, b: FloatArray, u: FloatArray, yp: FloatArray, up: FloatArray) -> FloatArray:
    """``ArxModel.simulate`` compiled (the model health of every preview runs it over a minute of records):
    the same sums in the same order, so equal bit for bit; ``yp``, ``up`` (most recent first) are overwritten.
    An unstable estimate overflows to inf, as there: that is its verdict, not an error."""
    n = a.size
    out = np.empty(u.size)
    for k in range(u.size):
        sb = 0.0
        for i in range(n):
            sb += b[i] * up[i]
        sa = 0.0
        for i in range(n):
            sa += a[i] * yp[i]
        out[k] = sb - sa
        for i in range(n - 1, 0, -1):
            yp[i] = yp[i - 1]
            up[i] = up[i - 1]
        yp[0] = out[k]
        up[0] = u[k]
    return out


def free_run_error_ratio(theta: FloatArray, y: FloatArray, u: FloatArray, k0: int, k1: int,
                         segment: int | None = None) -> float:
    """RMS of the free-run prediction error over [k0, k1) (:func:`free_run_yaw` against the measured y),
    relative to that of "the yaw stays at its last measured value": below 1 the model knows more than that
    the heading persists; 0 is a perfect model. With ``segment`` the window is cut into free runs of that many
    steps, each restarted from the measured samples before it (errors pooled). A non-finite prediction (an
    unstable model) gives inf."""
    seg = k1 - k0 if segment is None else segment
    err2, base2 = 0.0, 0.0
    for s0 in range(k0, k1, seg):
        s1 = min(s0 + seg, k1)
        y_hat = free_run_yaw(theta, y, u, s0, s1)
        if not np.all(np.isfinite(y_hat)):
            return math.inf
        err2 += float(np.sum((y_hat - y[s0:s1]) ** 2))
        base2 += float(np.sum((y[s0:s1] - y[s0 - 1]) ** 2))
    return math.sqrt(err2 / max(base2, 1e-300))


def free_run_curve(tr: Trace, k0: int, k1: int, stride_s: float = 5.0,
                   segment_s: float | None = None) -> tuple[FloatArray, FloatArray]:
    """The free-run error ratio over the held-out window [k0, k1) (in free runs of ``segment_s``, default the
    whole window) of the estimate θ(t) of ``tr`` at every ``stride_s`` before the window (θ(t) has seen only
    data before t: the RLS is causal, so the window is held out from every such estimate). Returns
    (t_s, ratio)."""
    stride = max(1, round(stride_s / DT_S))
    seg = None if segment_s is None else max(1, round(segment_s / DT_S))
    ks = np.arange(stride, k0, stride)
    ratios = [free_run_error_ratio(tr.theta[k], tr.yaw_unwrapped_rad, tr.u_m, k0, k1, seg)
              if np.all(np.isfinite(tr.theta[k])) else math.inf for k in ks]
    return tr.t_s[ks], np.array(ratios)


def first_time_below(t_s: FloatArray, values: FloatArray, tol: float) -> float:
    """Earliest t after which ``values`` stay <= tol to the end; NaN if the last value is above tol."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0 or not v[-1] <= tol:
        return math.nan
    above = np.nonzero(~(v <= tol))[0]
    return float(t_s[0]) if above.size == 0 else float(t_s[above[-1] + 1])
