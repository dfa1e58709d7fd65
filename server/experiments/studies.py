"""The studies behind ``docs/findings.md``: the paper's findings that ``docs/results.md`` does not reproduce, each
put to an experiment (issue 15).

Each ``*_study`` function runs its own glider runs (pure: :func:`sim.experiments.run` with a generator per seed
and run) and returns plain numbers (JSON-ready) plus, under the key ``"traces"``, the few traces its figures
draw. The prose and the verdicts are computed from these numbers in :mod:`server.experiments.findings`.

The studies (item numbers of the issue):

1. :func:`order_study`: Sec. 5.3, 2nd- against 5th-order model at w2 = 0 and at w2 = 0.1, seeds 0-3.
2. :func:`convergence_study`: Sec. 5.1's "about 40 s", judged by the free-run prediction error over a held-out
   window, under the factors that could make the difference (noise, excitation, P(0), θ(0), forgetting).
3. :func:`energy_study`: Table 5, the arithmetic of Eqs. (44)-(46) on one row of data and the plausible
   readings (units, the mass ratio, the divisor, a processor-in-loop delay, a schedule without turns).
4. :func:`table6_study`: Table 6's b coefficients against the calibration's excitation.
5. :func:`limit_cycle_study`: the w2 = 0 limit cycle of Sec. 5.2 against the horizon, the rate bound and delay.
6. :func:`equilibrium_study`: the position of the Sec. 2.3 equilibrium (x 321.58 m, z 255.86 m).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from control.arx import TABLE4_THETA, paper_fs_zoh
from control.energy import INNER_MASS_KG, inner_mass_work_j
from server.experiments.summary import PAPER_TABLE5, PAPER_TABLE6, closed_loop_summary
from sim import experiments as ex
from sim import metrics as mx

GLIDER_MASS_KG = 49.193  # Table 2
PAPER_EQUILIBRIUM_XZ_M = (321.58, 255.86)  # Sec. 2.3
PAPER_CONVERGENCE_S = 40.0  # Sec. 7
HELD_OUT_S = 100.0  # the free-run window after the estimator's 400 s (Sec. 5.1's span)
FREE_RUN_SEGMENT_S = 10.0  # free runs of 10 s (100 steps: twenty p = 5 horizons), each restarted from data
FREE_RUN_TOL = 0.5  # "converged": the free-run error is at most half that of "the heading stays"
NOISY_LINK_DEG = 0.2  # yaw noise of a Table 5 reading: a measurement that trembles as a PIL link might
QUANTIZED_LINK_DEG = 0.5  # a link that sends the yaw with few digits (another Table 5 reading)
NO_RATE_BOUND_M = 0.01  # a rate bound of 10 mm per step: never active with |u| <= 5 mm
Progress = Callable[[str], None]


def _f(quick: bool) -> float:
    return 0.25 if quick else 1.0


def _run(spec: ex.RunSpec, seed: int, theta0: np.ndarray | None = None) -> ex.Trace:
    return ex.run(spec, ex.paper_params(), ex.rng_for(seed, spec), theta0)


def _energy(u_m: np.ndarray) -> float:
    return float(inner_mass_work_j(u_m, dt_s=ex.DT_S))


def _loop_row(tr: ex.Trace) -> dict[str, float]:
    s = closed_loop_summary(tr, _energy)
    keys = ("tracking_rms_rad", "tracking_hold_rms_rad", "tracking_hold_max_rad", "yaw_rate_hf_rms_rad_s",
            "du_rms_m", "reversals_per_min", "energy_j", "mpc_held")
    return {k: float(s[k]) for k in keys}


def sec51_starts(seeds: Sequence[int], quick: bool) -> dict[int, ex.Trace]:
    """The Sec. 5.1 run of each seed: its final estimates start the MPC runs (as in ``glider experiment``)."""
    spec = ex.providers(quick)["sec51"]
    return {seed: _run(spec, seed) for seed in seeds}


def _finals(tr: ex.Trace) -> dict[int, np.ndarray]:
    return ex.final_estimates(tr)


def _mpc_base(quick: bool, w2: float) -> ex.RunSpec:
    sweep = {s.w2: s for s in ex.experiments(quick)["weight-sweep"]}
    return sweep[w2]


# --- 1. Sec. 5.3 -------------------------------------------------------------------------------------------------
def order_study(starts: dict[int, ex.Trace], quick: bool, progress: Progress | None = None) -> dict[str, Any]:
    """2nd- and 5th-order runs of Sec. 5.2's schedule at w2 = 0 and w2 = 0.1 for every seed of ``starts``."""
    rows, traces = [], {}
    for w2 in (0.0, 0.1):
        base = _mpc_base(quick, w2)
        for seed, sec51 in starts.items():
            finals = _finals(sec51)
            for order in (5, 2):
                spec = dataclasses.replace(base, key=f"{base.key}-order{order}", order=order)
                tr = _run(spec, seed, finals[order])
                rows.append({"w2": w2, "order": order, "seed": seed, **_loop_row(tr)})
                if seed == min(starts):
                    traces[(w2, order)] = tr
        if progress:
            progress(f"order study, w2 = {w2:g}")
    return {"rows": rows, "traces": traces, "seeds": sorted(starts)}


# --- 2. Sec. 5.1 convergence -------------------------------------------------------------------------------------
def convergence_variants(quick: bool) -> dict[str, tuple[ex.RunSpec, np.ndarray | None]]:
    """The Sec. 5.1 run lengthened by the held-out window, and one change of it per candidate factor."""
    f = _f(quick)
    base = dataclasses.replace(ex.providers(quick=False)["sec51"], key="conv-paper", extra=(),
                               duration_s=400.0 + HELD_OUT_S)
    noisy_env = dataclasses.replace(base.env, yaw_noise_std_rad=0.3 * ex.DEG)
    v: dict[str, tuple[ex.RunSpec, np.ndarray | None]] = {
        "paper": (base, None),
        "yaw noise 0.3°": (dataclasses.replace(base, key="conv-noise", env=noisy_env), None),
        "excitation ±5 mm": (dataclasses.replace(base, key="conv-amp5", amplitude_m=0.005), None),
        "P(0) = 1e6 I": (dataclasses.replace(base, key="conv-p1e6", p0=1e6), None),
        "P(0) = 1e9 I": (dataclasses.replace(base, key="conv-p1e9", p0=1e9), None),
        "θ(0) = Table 4": (dataclasses.replace(base, key="conv-t4"), np.array(TABLE4_THETA)),
        "θ(0) = ZOH of F(s)": (dataclasses.replace(base, key="conv-fz"), paper_fs_zoh().theta),
        "λ = 0.995": (dataclasses.replace(base, key="conv-l995", forgetting=0.995), None),
        "λ = 0.99": (dataclasses.replace(base, key="conv-l99", forgetting=0.99), None),
        "excitation ±5 mm and λ = 0.995": (dataclasses.replace(base, key="conv-amp5-l995", amplitude_m=0.005,
                                                               forgetting=0.995), None),
    }
    return {k: (ex.scaled(s, f), th) for k, (s, th) in v.items()}


def convergence_row(tr: ex.Trace) -> dict[str, Any]:
    """Convergence of one run: of θ (10 % of its value at the window start) and of the free-run prediction."""
    k0 = int(np.searchsorted(tr.t_s, tr.spec.duration_s - HELD_OUT_S * tr.spec.duration_s / 500.0))
    k1 = tr.t_s.size
    f = tr.spec.duration_s / 500.0
    t, ratio = mx.free_run_curve(tr, k0, k1, stride_s=5.0 * f, segment_s=FREE_RUN_SEGMENT_S * f)
    trained = dataclasses.replace(tr, theta=tr.theta[:k0], t_s=tr.t_s[:k0])  # θ before the window only
    dy = np.r_[0.0, np.diff(tr.yaw_unwrapped_rad)]
    late = mx.window(tr, 0.75 * tr.t_s[k0], tr.t_s[k0])
    at40 = float(np.interp(PAPER_CONVERGENCE_S * tr.spec.duration_s / 500.0, t, ratio))
    return {
        "param_convergence_s": mx.param_convergence_s(trained),
        "free_run_convergence_s": mx.first_time_below(t, ratio, FREE_RUN_TOL),
        "free_run_ratio_at_40s": at40,
        "free_run_ratio_final": float(ratio[-1]),
        "one_step_ratio": mx.rms(tr.err_rad[late]) / mx.rms(dy[late]),
        "window_s": [float(tr.t_s[k0]), float(tr.t_s[-1] + ex.DT_S)],
        "final": {"a": [float(-x) for x in tr.theta[k0 - 1, :5]], "b": [float(x) for x in tr.theta[k0 - 1, 5:]]},
        "curve_t_s": [float(x) for x in t], "curve_ratio": [float(x) for x in ratio],
    }


def convergence_study(seeds: Sequence[int], quick: bool, progress: Progress | None = None) -> dict[str, Any]:
    """Every variant of :func:`convergence_variants` for every seed."""
    rows = []
    for label, (spec, theta0) in convergence_variants(quick).items():
        for seed in seeds:
            rows.append({"variant": label, "seed": seed, **convergence_row(_run(spec, seed, theta0))})
        if progress:
            progress(f"convergence study, {label}")
    return {"rows": rows, "seeds": list(seeds), "held_out_s": HELD_OUT_S * _f(quick), "tol": FREE_RUN_TOL,
            "segment_s": FREE_RUN_SEGMENT_S * _f(quick)}


# --- 3. Table 5 --------------------------------------------------------------------------------------------------
def _work_terms(u: np.ndarray, ratio: float, dt_s: float = ex.DT_S, m_l: float = INNER_MASS_KG,
                scale_f: float = 1.0, scale_du: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """F_i (Eq. 45) and Δu_i (Eq. 46) with the factor ``ratio`` in place of m/m_l and the unit scales given."""
    force = ratio * m_l * scale_f * (u[2:] - 2.0 * u[1:-1] + u[:-2]) / dt_s**2
    disp = ratio * scale_du * (u[1:-1] - u[:-2])
    return force, disp


m_over_ml = GLIDER_MASS_KG / INNER_MASS_KG
READINGS: dict[str, Callable[[np.ndarray], float]] = {
    "ours: SI, m/m_l, 0.01 = Ts²": lambda u: float(np.sum(np.abs(np.multiply(*_work_terms(u, m_over_ml))))),
    "Δu_i in mm": lambda u: float(np.sum(np.abs(np.multiply(*_work_terms(u, m_over_ml, scale_du=1e3))))),
    "u in mm in both": lambda u: float(np.sum(np.abs(np.multiply(*_work_terms(u, m_over_ml, scale_f=1e3,
                                                                              scale_du=1e3))))),
    "m_l/m for m/m_l": lambda u: float(np.sum(np.abs(np.multiply(*_work_terms(u, 1.0 / m_over_ml))))),
    "no mass ratio": lambda u: float(np.sum(np.abs(np.multiply(*_work_terms(u, 1.0))))),
    "divisor Ts = 0.1, not Ts²": lambda u: float(np.sum(np.abs(np.multiply(*_work_terms(u, m_over_ml))))) * 0.1,
}


def work_arithmetic(u: np.ndarray) -> dict[str, Any]:
    """Eqs. (44)-(46) laid out on one row of data: the largest term of ``u`` and the total."""
    force, disp = _work_terms(u, m_over_ml)
    terms = np.abs(force * disp)
    i = int(np.argmax(terms))
    du = np.diff(u)
    moving = du[np.abs(du) > 1e-6]
    top = np.sort(terms)[::-1]
    return {
        "i": i, "u_m": [float(x) for x in u[i:i + 3]],
        "second_difference_m": float(u[i + 2] - 2 * u[i + 1] + u[i]),
        "force_n": float(force[i]), "disp_m": float(disp[i]), "term_j": float(terms[i]),
        "terms": int(terms.size), "total_j": float(terms.sum()),
        "top_decile_share": float(top[: max(1, terms.size // 10)].sum() / max(terms.sum(), 1e-300)),
        "reversals": int(np.count_nonzero(np.diff(np.sign(moving)) != 0)),
        "reversal_at_bound_j": float(m_over_ml * INNER_MASS_KG * 2 * ex.DU_MAX_M / ex.DT_S**2 * m_over_ml
                                     * ex.DU_MAX_M),
        "needed_per_step_j": PAPER_TABLE5[0.0] / max(terms.size, 1),
    }


def energy_study(seed: int, start: ex.Trace, quick: bool, progress: Progress | None = None) -> dict[str, Any]:
    """The w2 sweep as run (delay 0), with a PIL delay of 1 and 2 steps, and without reference turns; every
    run's u under every reading of :data:`READINGS`."""
    finals = _finals(start)
    dynamics: dict[str, Callable[[ex.RunSpec], ex.RunSpec]] = {
        "as run": lambda s: s,
        "PIL delay 1 step": lambda s: dataclasses.replace(s, delay_steps=1),
        "PIL delay 2 steps": lambda s: dataclasses.replace(s, delay_steps=2),
        f"yaw noise {NOISY_LINK_DEG:g}°": lambda s: dataclasses.replace(
            s, env=dataclasses.replace(s.env, yaw_noise_std_rad=NOISY_LINK_DEG * ex.DEG)),
        f"yaw sent in steps of {QUANTIZED_LINK_DEG:g}°": lambda s: dataclasses.replace(
            s, yaw_quantum_rad=QUANTIZED_LINK_DEG * ex.DEG),
        "no reference turns": lambda s: dataclasses.replace(s, reference=ex.Schedule(0.0)),
    }
    runs: dict[str, dict[float, dict[str, float]]] = {}
    arithmetic: dict[str, Any] = {}
    for label, change in dynamics.items():
        runs[label] = {}
        for w2 in ex.SWEEP_W2:
            base = _mpc_base(quick, w2)
            spec = change(dataclasses.replace(base, key=f"{base.key}-{label}"))
            tr = _run(spec, seed, finals[5])
            active = tr.u_m[mx.window(tr, spec.active_from_s)]
            runs[label][w2] = {"readings": {r: fn(active) for r, fn in READINGS.items()}, **_loop_row(tr)}
            if label == "as run" and w2 == 0.0:
                arithmetic = work_arithmetic(active)
        if progress:
            progress(f"energy study, {label}")
    return {"runs": runs, "arithmetic": arithmetic, "paper": {str(k): v for k, v in PAPER_TABLE5.items()}}


def reading_fit(works: dict[float, float]) -> dict[str, float]:
    """How a column of works matches Table 5: the largest |log10(ours/paper)|, the constant factor that
    would fit best (geometric mean of the ratios) and what is left after it, and the 0.1 → 0.2 cliff."""
    if min(works.values()) <= 0.0:  # an input that never moves: no factor can fit
        return {"max_abs_log10": math.inf, "best_factor": math.nan, "max_abs_log10_after_factor": math.inf,
                "cliff": math.nan, "paper_cliff": PAPER_TABLE5[0.1] / PAPER_TABLE5[0.2]}
    logs = np.array([math.log10(works[w] / p) for w, p in PAPER_TABLE5.items()])
    resid = logs - logs.mean()
    return {"max_abs_log10": float(np.max(np.abs(logs))), "best_factor": float(10 ** -logs.mean()),
            "max_abs_log10_after_factor": float(np.max(np.abs(resid))),
            "cliff": works[0.1] / works[0.2], "paper_cliff": PAPER_TABLE5[0.1] / PAPER_TABLE5[0.2]}


# --- 4. Table 6 --------------------------------------------------------------------------------------------------
def table6_study(seeds: Sequence[int], quick: bool, progress: Progress | None = None) -> dict[str, Any]:
    """The Sec. 6 calibration (held levels in ±A at B = 1 N) for several A, with uniform per-step excitation,
    without waves and noise, and with P(0) = 1e9 I: the mean b_i of each against Table 6's."""
    base = ex.providers(quick)["calibration"]
    calm_env = dataclasses.replace(base.env, wave_yaw_rms_rad=0.0, wave_roll_rms_rad=0.0, yaw_noise_std_rad=0.0,
                                   attitude_noise_std_rad=0.0, depth_noise_std_m=0.0)
    variants = {f"held levels ±{a * 1e3:g} mm": dataclasses.replace(base, key=f"t6-amp{a}", amplitude_m=a)
                for a in (0.0005, 0.001, 0.0015, 0.003, 0.005)}
    variants["uniform per step ±1.5 mm"] = dataclasses.replace(base, key="t6-uniform", drive="excitation")
    variants["held ±1.5 mm, no waves or noise"] = dataclasses.replace(base, key="t6-calm", env=calm_env)
    variants["held ±1.5 mm, P(0) = 1e9 I"] = dataclasses.replace(base, key="t6-p1e9", p0=1e9)
    rows = []
    for label, spec in variants.items():
        for seed in seeds:
            tr = _run(spec, seed)
            late = mx.window(tr, spec.active_from_s + 0.1 * spec.duration_s)
            rows.append({"variant": label, "seed": seed, "amplitude_m": spec.amplitude_m,
                         "b_mean": float(np.mean(tr.b[-1])), "a": [float(x) for x in tr.a[-1]],
                         "b": [float(x) for x in tr.b[-1]], "u_rms_m": mx.rms(tr.u_m[late]),
                         "yaw_span_rad": float(np.ptp(tr.yaw_unwrapped_rad[late]))})
        if progress:
            progress(f"table 6 study, {label}")
    return {"rows": rows, "paper_b_mean": float(np.mean(PAPER_TABLE6["b"])), "seeds": list(seeds)}


# --- 5. Sec. 5.2 limit cycle -------------------------------------------------------------------------------------
def limit_cycle_variants(quick: bool) -> dict[str, dict[str, Any]]:
    """Changes of the Sec. 5.2 w2 = 0 run, by label."""
    return {
        "paper (p = 5, |Δu| ≤ 0.1 mm)": {},
        "p = 10": {"horizon": 10},
        "p = 20": {"horizon": 20},
        "no rate bound": {"du_max_m": NO_RATE_BOUND_M},
        "p = 20, no rate bound": {"horizon": 20, "du_max_m": NO_RATE_BOUND_M},
        "start from the P(0) = 1e9 I estimate": {"start_p0": ex.DIAGNOSTIC_P0},
        "PIL delay 1 step": {"delay_steps": 1},
        "PIL delay 2 steps": {"delay_steps": 2},
    }


def limit_cycle_study(starts: dict[int, ex.Trace], quick: bool,
                      progress: Progress | None = None) -> dict[str, Any]:
    """Every variant of :func:`limit_cycle_variants` for every seed of ``starts``."""
    base = _mpc_base(quick, 0.0)
    rows, traces = [], {}
    for label, change in limit_cycle_variants(quick).items():
        change = dict(change)
        start_p0 = change.pop("start_p0", None)
        spec = dataclasses.replace(base, key=f"{base.key}-{label}", **change)
        for seed, sec51 in starts.items():
            theta0 = (_finals(sec51)[5] if start_p0 is None
                      else sec51.extra_theta[ex.extra_label(5, start_p0)][-1].copy())
            tr = _run(spec, seed, theta0)
            rows.append({"variant": label, "seed": seed, **_loop_row(tr)})
            if seed == min(starts):
                traces[label] = tr
        if progress:
            progress(f"limit-cycle study, {label}")
    return {"rows": rows, "traces": traces, "seeds": sorted(starts)}


# --- 6. Sec. 2.3 position ----------------------------------------------------------------------------------------
def _glide_to(params: Any, state0: np.ndarray | None, x_m: float) -> dict[str, float]:
    """Glide (y_G = 0, B = 4.9 N) until x passes ``x_m``: z and t there (interpolated), the position at 500 s."""
    from sim.environment import Environment
    from sim.plant import SimulatedGlider

    g = SimulatedGlider(params, Environment(), state0=state0)
    xs, zs, ts = [g.state[0]], [g.state[2]], [0.0]
    at500 = (math.nan, math.nan)
    while g.state[0] < x_m or g.t_s < 500.0:
        g.step(0.0)
        xs.append(g.state[0])
        zs.append(g.state[2])
        ts.append(g.t_s)
        if abs(g.t_s - 500.0) < 1e-9:
            at500 = (float(g.state[0]), float(g.state[2]))
        if g.t_s > 5000.0:
            break
    return {"z_at_x_m": float(np.interp(x_m, xs, zs)), "t_at_x_s": float(np.interp(x_m, xs, ts)),
            "x_at_500s_m": at500[0], "z_at_500s_m": at500[1]}


def _path_slope(state: np.ndarray) -> float:
    """dz/dx of a straight glide at ``state`` (Eq. 10 with ψ = φ = 0)."""
    u, w, th = state[3], state[5], state[7]
    return float((-u * math.sin(th) + w * math.cos(th)) / (u * math.cos(th) + w * math.sin(th)))


def equilibrium_study() -> dict[str, Any]:
    """Where the paper's listed equilibrium could come from: straight glides at the listed state and at our trim,
    and glides from the Sec. 5.1 start, from rest and from the listed state, at the Sec. 2.3 x_G = 0.0023 m."""
    from sim.linearize import trim
    from sim.params import GliderParams

    x_p, z_p = PAPER_EQUILIBRIUM_XZ_M
    params = GliderParams(x_g_m=0.0023, z_g_m=0.005)
    listed = np.array([0, 0, 0, 0.83, 0, 0.011, 0, -0.65, 0, 0, 0, 0], dtype=np.float64)
    ours = trim(params, 4.9)
    listed_dx = 0.83 * math.cos(-0.65) + 0.011 * math.sin(-0.65)
    return {
        "paper_xz_m": [x_p, z_p], "paper_slope": z_p / x_p,
        "listed_state_slope": _path_slope(listed), "listed_state_z_at_x_m": x_p * _path_slope(listed),
        "listed_state_t_at_x_s": x_p / listed_dx,
        "trim": {"u": float(ours[3]), "w": float(ours[5]), "theta": float(ours[7])},
        "trim_slope": _path_slope(ours), "trim_z_at_x_m": x_p * _path_slope(ours),
        "from_sec51": _glide_to(params, None, x_p),
        "from_rest": _glide_to(params, np.zeros(12), x_p),
        "from_listed_state": _glide_to(params, listed, x_p),
    }
