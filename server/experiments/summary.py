"""The metrics of each experiment of Secs. 5-6 (``summary.json``), pure functions of the runs' traces.

Definitions (also in ``docs/results.md``): the tracking error is y - r of the measured yaw; *hold* metrics leave
out the first 15 % of the run's span after each reference step; *settle* is the time until |y - r| stays within
``SETTLE_TOL_RAD``; vibration is the RMS of Δu, the reversals of Δu per minute and the RMS of the yaw rate's
high-frequency part (:mod:`sim.experiments`); work is Eqs. (44)-(46) (:func:`control.energy.inner_mass_work_j`).
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from control.energy import inner_mass_work_j
from sim import experiments as ex
from sim import metrics as mx

PAPER_TABLE4 = {"a": [-0.58, -0.37, -0.18, -0.0095, 0.16], "b": [-0.080, -0.17, -0.17, -0.13, -0.093]}
PAPER_TABLE5 = {0.0: 1.48, 0.1: 0.97, 0.2: 5.8e-4, 0.3: 2.9e-6, 0.4: 5.5e-7}  # J, w1 = 1
PAPER_TABLE6 = {"a": [-0.29, -0.25, -0.20, -0.15, -0.11], "b": [-0.067, -0.067, -0.066, -0.065, -0.064]}
PAPER_CONVERGENCE_S = 40.0  # Sec. 7: "its convergence time is about 40 s"

SETTLE_TOL_RAD = 2.0 * ex.DEG  # a heading is "reached" within 2° (the w2 = 0 limit cycle is about ±1.3°)
TRANSIENT_SHARE = 0.15  # 60 s of a 400 s run after each reference step are excluded from "hold" metrics


def _ab(theta: np.ndarray, order: int) -> dict[str, list[float]]:
    return {"a": [float(-v) for v in theta[:order]], "b": [float(v) for v in theta[order:]]}


def estimator_summary(tr: ex.Trace, t_eval_s: float) -> dict[str, Any]:
    """Sec. 5.1 metrics: final θ (Table 4), convergence times, one-step prediction error (Fig. 9)."""
    late = mx.window(tr, t_eval_s)
    dy = np.r_[0.0, np.diff(tr.yaw_unwrapped_rad)]
    theta_ls, res_ls = mx.offline_fit(tr, tr.order, t_eval_s)
    out: dict[str, Any] = {
        "final": _ab(tr.theta[-1], tr.order),
        "param_convergence_s": mx.param_convergence_s(tr),
        "prediction_convergence_s": mx.prediction_convergence_s(tr),
        "pred_err_rms_rad": mx.rms(tr.err_rad[late]),
        "pred_err_max_rad": float(np.nanmax(np.abs(tr.err_rad[late]))),
        "yaw_increment_rms_rad": mx.rms(dy[late]),
        "pred_err_ratio": mx.rms(tr.err_rad[late]) / mx.rms(dy[late]),
        "yaw_span_rad": float(np.ptp(tr.yaw_unwrapped_rad)),
        "eval_from_s": t_eval_s,
        "offline_ls": {**_ab(theta_ls, tr.order), "residual_rms_rad": res_ls},
    }
    for order, p0 in tr.spec.extra:
        label = ex.extra_label(order, p0)
        err = tr.extra_err[label]
        out[label] = {**_ab(tr.extra_theta[label][-1], order), "p0": p0, "pred_err_rms_rad": mx.rms(err[late]),
                      "pred_err_ratio": mx.rms(err[late]) / mx.rms(dy[late])}
    return out


def closed_loop_summary(tr: ex.Trace, energy: Callable[[np.ndarray], float] | None = None) -> dict[str, Any]:
    """Tracking, input and vibration metrics of an MPC run (Secs. 5.2-5.4, 6)."""
    spec = tr.spec
    active = mx.window(tr, spec.active_from_s)
    err = mx.tracking_error_rad(tr)
    steps = [(t, v) for t, v in spec.reference.steps if t >= spec.active_from_s] or [(spec.active_from_s, 0.0)]
    ends = [t for t, _ in steps[1:]] + [spec.duration_s]
    settle = [mx.settle_time_s(tr.t_s, err, t0, SETTLE_TOL_RAD, t1)
              for (t0, _), t1 in zip(steps, ends, strict=True)]
    hold = active.copy()
    for t0, _ in steps:  # steady holds: the first 15 % of the run's span after a reference step is transient
        hold &= ~mx.window(tr, t0, t0 + TRANSIENT_SHARE * spec.duration_s)
    status = np.array(tr.mpc_status)
    solve = tr.solve_us[np.isfinite(tr.solve_us)]
    out: dict[str, Any] = {
        "order": spec.order, "w1": spec.w1, "w2": spec.w2,
        "tracking_rms_rad": mx.rms(err[active]),
        "tracking_hold_rms_rad": mx.rms(err[hold]),
        "tracking_hold_max_rad": float(np.max(np.abs(err[hold]))) if hold.any() else math.nan,
        "tracking_last_quarter_rms_rad": mx.rms(err[mx.window(tr, 0.75 * spec.duration_s)]),
        "settle_s": settle,
        **mx.input_stats(tr, active),
        "yaw_rate_hf_rms_rad_s": mx.yaw_rate_hf_rms_rad_s(tr, active),
        "mpc_solved": int(np.count_nonzero(status == "solved")),
        "mpc_held": int(np.count_nonzero(status == "held")),
        "solve_us_median": float(np.median(solve)) if solve.size else math.nan,
        "solve_us_p99": float(np.percentile(solve, 99)) if solve.size else math.nan,
        "final": _ab(tr.theta[-1], spec.order),
    }
    if energy is not None:
        out["energy_j"] = float(energy(tr.u_m[active]))
    return out


def buoyancy_summary(tr: ex.Trace) -> list[dict[str, float]]:
    """Per buoyancy step (Fig. 11): how far θ moved within a window after it (up to 50 s of 400, ended early
    by a reference step) and the largest tracking error in that window."""
    err = mx.tracking_error_rad(tr)
    span = 50.0 * tr.spec.duration_s / 400.0
    rows = []
    for t0, delta in tr.spec.env.buoyancy_steps:
        t1 = min([t0 + span, *[t for t, _ in tr.spec.reference.steps if t > t0]])
        k0 = int(np.searchsorted(tr.t_s, t0))
        k1 = min(int(np.searchsorted(tr.t_s, t1)), tr.t_s.size)  # exclusive: the window ends before t1
        if k0 >= tr.t_s.size:
            continue
        before = tr.theta[max(k0 - 1, 0)]
        rows.append({
            "t_s": t0, "delta_n": delta, "window_to_s": t1,
            "theta_change_rel": float(np.linalg.norm(tr.theta[k1 - 1] - before) / np.linalg.norm(before)),
            "tracking_max_after_rad": float(np.max(np.abs(err[k0:k1]))),
        })
    return rows


def disturbance_summary(tr: ex.Trace) -> dict[str, float]:
    """Sec. 5.4: the true heading's largest excursion and the recovery time after the last impulse ends."""
    impulses = tr.spec.env.yaw_impulses
    t_start = min(t for t, _, _ in impulses)
    t_end = max(t + d for t, d, _ in impulses)
    later = [t for t, _ in tr.spec.reference.steps if t > t_end] + [t for t, _ in tr.spec.env.buoyancy_steps
                                                                    if t > t_end]
    t_next = min([*later, tr.spec.duration_s])
    true_err = mx.tracking_error_rad(tr, measured=False)
    meas_err = mx.tracking_error_rad(tr)
    during = mx.window(tr, t_start, t_end + 0.1 * (t_next - t_end))
    return {
        "impulse_rad": float(max(abs(a) for _, _, a in impulses)),
        "disturbance_from_s": t_start, "disturbance_to_s": t_end, "window_to_s": t_next,
        "true_yaw_excursion_max_rad": float(np.max(np.abs(true_err[during]))),
        "recovery_s": mx.settle_time_s(tr.t_s, meas_err, t_end, SETTLE_TOL_RAD, t_next),
        "recovery_tol_rad": SETTLE_TOL_RAD,
    }


def _energy(u_m: np.ndarray) -> float:
    return float(inner_mass_work_j(u_m, dt_s=ex.DT_S))  # Eqs. (44)-(46)


def summarize(name: str, own: Sequence[ex.Trace], providing: dict[str, ex.Trace]) -> dict[str, Any]:
    """The metrics of experiment ``name`` from its traces (``providing``: the runs that gave start θ)."""
    if name == "estimator":
        tr = own[0]
        return {"experiment": name, "section": "5.1", "paper_table4": PAPER_TABLE4,
                "paper_convergence_s": PAPER_CONVERGENCE_S,
                **estimator_summary(tr, t_eval_s=0.25 * tr.spec.duration_s)}
    if name == "lake":
        calib, lake = own
        return {"experiment": name, "section": "6", "paper_table6": PAPER_TABLE6,
                "calibration": estimator_summary(calib, t_eval_s=calib.spec.active_from_s + 0.1
                                                    * calib.spec.duration_s),
                "lake": {**closed_loop_summary(lake, _energy), "start": _ab(lake.theta0, lake.order),
                         "depth_max_m": float(np.max(lake.depth_m)),
                         "roll_abs_max_rad": float(np.max(np.abs(lake.roll_rad))),
                         "buoyancy_range_n": [float(lake.buoyancy_n.min()), float(lake.buoyancy_n.max())]}}
    runs = {tr.spec.key: {**closed_loop_summary(tr, _energy), "start": _ab(tr.theta0, tr.order)} for tr in own}
    out: dict[str, Any] = {"experiment": name, "section": {"buoyancy-steps": "5.2", "weight-sweep": "5.2",
                                                           "order": "5.3", "disturbance": "5.4"}[name]}
    if name == "buoyancy-steps":
        out.update(run=runs[own[0].spec.key], buoyancy_steps=buoyancy_summary(own[0]))
        if len(own) > 1:  # the same run with AutopilotConfig.recommended (beyond the paper)
            out.update(recommended=runs[own[1].spec.key])
    elif name == "weight-sweep":
        rows = [{"w2": tr.spec.w2, **runs[tr.spec.key], "paper_energy_j": PAPER_TABLE5.get(tr.spec.w2)}
                for tr in own]
        energies = [float(r["energy_j"]) for r in rows]
        out.update(by_w2=rows, energy_falls_with_w2=all(b <= a for a, b in itertools.pairwise(energies)))
    elif name == "order":
        out.update(by_order={str(tr.spec.order): runs[tr.spec.key] for tr in own},
                   vibration_window_s=list(vibration_window(own)))
    else:
        out.update(run=runs[own[0].spec.key], disturbance=disturbance_summary(own[0]))
    return out


def vibration_window(traces: Sequence[ex.Trace], width_s: float | None = None) -> tuple[float, float]:
    """The window (s) where the lowest-order run's high-frequency yaw rate is largest (Fig. 20's zoom)."""
    tr = min(traces, key=lambda t: t.spec.order)
    width_s = width_s if width_s is not None else 0.1 * tr.spec.duration_s
    w = max(1, round(width_s / ex.DT_S))
    rate = np.gradient(tr.true_yaw_rad, ex.DT_S)
    hf = rate - np.convolve(np.pad(rate, 25, mode="edge"), np.ones(51) / 51, mode="valid")
    energy = np.convolve(hf * hf * (tr.t_s >= tr.spec.active_from_s), np.ones(w), mode="valid")
    k = int(np.argmax(energy))
    return float(tr.t_s[k]), float(tr.t_s[k] + width_s)
