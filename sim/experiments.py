"""The paper's processor-in-loop and lake experiments (Secs. 5-6) as pure runs that return arrays.

A :class:`RunSpec` is one glider over one span: its environment, how the moving mass is driven (an open-loop
excitation, the calibration command of Sec. 6 step 1, or the adaptive MPC), the estimator's order and start,
the weights and the reference schedule. :func:`run` executes it and returns a :class:`Trace`. The named
experiments of the paper are lists of runs (:func:`experiments`); runs shared by several experiments (the
Sec. 5.2 run is also the w2 = 0 run of the sweep and the 5th-order run of Sec. 5.3) are the same spec, so a
caller can execute each once. The metrics computed on traces are :mod:`sim.metrics`.

The MPC runs step the vehicle's own :class:`control.autopilot.Autopilot`. The open-loop runs drive an
:class:`control.rls.RlsEstimator` directly: the paper's Sec. 5.1 excitation jumps by up to 3 mm per step,
which the autopilot's manual mode (slewed at the servo's rate limit) would not pass through.

Choices where the paper is silent (documented in ``docs/results.md``):

- reference headings of the MPC runs (Secs. 5.2-5.4): 0 until 10 s, +10° from 10 s, -10° from 230 s, so
  the buoyancy steps (200 s, 350 s) and the disturbance (110-125 s) fall on constant references;
- run lengths: 400 s for Secs. 5.1-5.4 (Eq. 44 sums 3998 terms: 4000 samples at 0.1 s); 200 s for each lake
  step (the 800 ml tank fills in 200 s at 4 ml/s);
- start parameters: Sec. 5.2-5.4 runs start from *our* Sec. 5.1 estimate (the paper's procedure: "the
  initial parameters ... are achieved in Table 4 in Section 5.1"), the lake run from our calibration run
  (Table 6's role); the printed Tables 4 and 6 are the alternative ``start="table4"`` / ``"table6"``;
- the lake calibration command (Fig. 23, not given numerically): random levels in ±1.5 mm held 4-12 s,
  moved at the servo's rate limit of 0.1 mm per step;
- beyond the paper, the Sec. 5.2 run is repeated with ``AutopilotConfig.recommended`` (``pilot``).
"""
from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from control.angles import nearest_equivalent, unwrap_next, wrap_pi
from control.arx import TABLE4_THETA, TABLE6_THETA, ArxHistory
from control.autopilot import Autopilot, AutopilotConfig
from control.mpc import MpcWeights
from control.rls import RlsEstimator, RlsSettings
from sim.environment import Environment, buoyancy_steps, calm, disturbance, excitation, lake
from sim.params import FloatArray, GliderParams
from sim.plant import SimulatedGlider

DT_S = 0.1  # control interval (s), Sec. 5.1
DEG = math.pi / 180.0
DU_MAX_M = 0.0001  # Eq. (34)
HORIZON = 5  # p, Sec. 4
PROGRESS_STEPS = 200  # steps between two progress calls of run()
PAPER_P0 = 1000.0  # P(0) = 1000 I, Sec. 3
DIAGNOSTIC_P0 = 1e9  # a P(0) under which the prior no longer dominates the b-coefficients (u is ~1e-3 m)

Drive = Literal["excitation", "calibration", "mpc"]
Start = Literal["zero", "sec51", "calibration", "table4", "table6"]


@dataclass(frozen=True, slots=True)
class Schedule:
    """A piecewise-constant signal: ``initial`` until the first step, then each ``(t_s, value)`` from t_s on."""

    initial: float
    steps: tuple[tuple[float, float], ...] = ()

    def at(self, t_s: float) -> float:
        value = self.initial
        for t0, v in self.steps:
            if t_s >= t0:
                value = v
        return value

    def scaled(self, factor: float) -> Schedule:
        return Schedule(self.initial, tuple((t * factor, v) for t, v in self.steps))


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One glider over one span of ``duration_s`` (s), stepped every ``DT_S``.

    ``drive``: ``"excitation"`` (Sec. 5.1, uniform ±``amplitude_m`` each step, MPC off), ``"calibration"``
    (Sec. 6 step 1, held random levels, controller off) or ``"mpc"`` (the adaptive MPC of Sec. 4).
    Before ``active_from_s`` the estimator does not adapt and the MPC is off (y_G = 0): Sec. 6's first 25 s.
    ``start`` names where θ(0) comes from (``"zero"`` is the paper's Sec. 3 zero vector; ``"sec51"`` and
    ``"calibration"`` are the final estimates of the runs that precede this one, supplied by the caller).
    ``pilot`` (MPC runs) picks ``AutopilotConfig.paper`` (p = 5, the paper) or ``.recommended`` (p = 50 with
    move blocking: beyond the paper, to show what the short horizon costs).
    ``extra`` (open-loop runs only) are further estimators (order, P(0) scale p0) fed the same data: order 2
    for Sec. 5.3's start, and a large p0 to show what the paper's P(0) = 1000 I does to the estimate.

    The remaining fields default to the paper and exist for the studies of ``docs/findings.md``: the main
    estimator's ``p0`` and ``forgetting`` λ (with ``pilot="recommended"`` the preset's own P(0) is kept); the
    MPC's ``horizon`` p, ramp move ``blocks``, QP ``backend`` (None: the preset's) and rate bound ``du_max_m``
    (Eq. 34); and two models of a processor-in-loop link: ``delay_steps``, the command computed at step k
    reaches the plant only at step k + delay_steps (the plant holds the previous command meanwhile; the
    estimator still pairs y with the command it computed), and ``yaw_quantum_rad`` > 0, the yaw the controller
    receives is rounded to that step (a link that sends it with few digits).
    """

    key: str
    glider: str
    duration_s: float
    env: Environment
    drive: Drive
    order: int = 5
    w1: float = 1.0
    w2: float = 0.0
    reference: Schedule = Schedule(0.0)
    active_from_s: float = 0.0
    start: Start = "zero"
    amplitude_m: float = 0.0015
    extra: tuple[tuple[int, float], ...] = ()
    pilot: Literal["paper", "recommended"] = "paper"
    p0: float = PAPER_P0
    forgetting: float = 1.0
    horizon: int = HORIZON
    du_max_m: float = DU_MAX_M
    delay_steps: int = 0
    blocks: tuple[int, ...] | None = None
    backend: Literal["daqp", "osqp"] | None = None
    yaw_quantum_rad: float = 0.0

    @property
    def steps(self) -> int:
        return round(self.duration_s / DT_S)

    def seed_key(self) -> int:
        """A stable integer of the run's key (not Python's salted ``hash``), to derive its random stream."""
        return zlib.crc32(self.key.encode())


@dataclass
class Trace:
    """Everything a run produced, one row per control step k (t = k · DT_S, before the step's input)."""

    spec: RunSpec
    t_s: FloatArray
    yaw_rad: FloatArray  # measured, wrapped (disturbance, waves, noise included)
    yaw_unwrapped_rad: FloatArray  # measured, unwrapped (what the estimator and MPC see)
    true_yaw_rad: FloatArray  # the 6-DOF state's psi, unwrapped
    roll_rad: FloatArray
    pitch_rad: FloatArray
    depth_m: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    speed_m_s: FloatArray
    buoyancy_n: FloatArray
    yaw_disturbance_rad: FloatArray
    ref_yaw_rad: FloatArray  # unwrapped reference the MPC tracks
    u_m: FloatArray  # y_G applied during [t_k, t_k+1)
    mode: list[str]
    theta: FloatArray  # (N, 2n) estimate after the update at k
    pred_yaw_rad: FloatArray  # a-priori one-step prediction of Eq. (26), NaN when none
    err_rad: FloatArray
    cov_trace: FloatArray
    mpc_status: list[str]
    solve_us: FloatArray
    iters: FloatArray
    cost: FloatArray
    horizon_u_m: FloatArray  # (N, p), NaN when the MPC is off
    horizon_yaw_rad: FloatArray
    theta0: FloatArray
    extra_theta: dict[str, FloatArray] = field(default_factory=dict)  # label -> (N, 2n) of extra estimators
    extra_err: dict[str, FloatArray] = field(default_factory=dict)  # label -> (N,) one-step prediction errors

    @property
    def order(self) -> int:
        return self.spec.order

    @property
    def a(self) -> FloatArray:
        return -self.theta[:, : self.order]

    @property
    def b(self) -> FloatArray:
        return self.theta[:, self.order:]


# --- the experiments ------------------------------------------------------------------------------------------
MPC_REFERENCE = Schedule(0.0, ((10.0, 10 * DEG), (230.0, -10 * DEG)))
LAKE_REFERENCE = Schedule(0.0, ((25.0, 10 * DEG), (110.0, -10 * DEG)))
SWEEP_W2 = (0.0, 0.1, 0.2, 0.3, 0.4)
LAKE_ACTIVE_S = 25.0
NAMES = ("estimator", "buoyancy-steps", "weight-sweep", "order", "disturbance", "lake")


def _scaled_env(env: Environment, f: float) -> Environment:
    return dataclasses.replace(
        env,
        buoyancy_steps=tuple((t * f, d) for t, d in env.buoyancy_steps),
        yaw_impulses=tuple((t * f, d * f, a) for t, d, a in env.yaw_impulses),
        ramp_start_s=env.ramp_start_s * f,
        buoyancy_rate_n_s=env.buoyancy_rate_n_s / f,
    )


def scaled(spec: RunSpec, f: float) -> RunSpec:
    """The run with every time multiplied by ``f`` (durations, schedules, ramps): ``--quick`` is f = 0.25."""
    if f == 1.0:
        return spec
    return dataclasses.replace(spec, duration_s=spec.duration_s * f, env=_scaled_env(spec.env, f),
                               reference=spec.reference.scaled(f), active_from_s=spec.active_from_s * f)


def _w2_id(w2: float) -> str:
    return f"{w2:.1f}".replace(".", "p")


def experiments(quick: bool = False, paper_start: bool = False) -> dict[str, tuple[RunSpec, ...]]:
    """The named experiments of Secs. 5-6: each one's own runs (its figures and telemetry).

    Runs that only supply start parameters (the Sec. 5.1 estimate for Secs. 5.2-5.4) are not listed here but
    in :func:`providers`. ``quick`` divides every time by 4 (durations, schedules, ramps): for tests.
    ``paper_start`` starts the 5th-order MPC runs from the printed Tables 4 and 6 instead of our own
    estimates (the 2nd-order run, which has no printed start, keeps ours); their keys end in ``-paper-start``.
    """
    f = 0.25 if quick else 1.0
    pre = providers(quick=False)
    steps_env = buoyancy_steps()
    sweep = tuple(
        RunSpec(f"sec52-mpc-o5-w2-{_w2_id(w2)}", f"w2-{_w2_id(w2)}", 400.0, steps_env, "mpc", w2=w2,
                reference=MPC_REFERENCE, start="sec51")
        for w2 in SWEEP_W2
    )
    sec52 = sweep[0]
    longer = dataclasses.replace(sec52, key="sec52-recommended-w2-0p0", glider="recommended", pilot="recommended")
    second = dataclasses.replace(sec52, key="sec53-mpc-o2-w2-0p0", glider="order-2", order=2)
    dist_env = dataclasses.replace(steps_env, yaw_impulses=disturbance().yaw_impulses)
    sec54 = dataclasses.replace(sec52, key="sec54-disturbance", glider="disturbance", env=dist_env)
    lake_run = RunSpec("sec6-lake", "lake", 200.0, lake(), "mpc", w2=0.1, reference=LAKE_REFERENCE,
                       active_from_s=LAKE_ACTIVE_S, start="calibration")
    table = {
        "estimator": (pre["sec51"],),
        "buoyancy-steps": (sec52, longer),
        "weight-sweep": sweep,
        "order": (sec52, second),
        "disturbance": (sec54,),
        "lake": (pre["calibration"], lake_run),
    }
    if paper_start:
        table = {name: tuple(_paper_start(s) for s in runs) for name, runs in table.items()}
    return {name: tuple(scaled(s, f) for s in runs) for name, runs in table.items()}


def _paper_start(spec: RunSpec) -> RunSpec:
    printed = {"sec51": "table4", "calibration": "table6"}
    if spec.drive != "mpc" or spec.order != 5 or spec.start not in printed:
        return spec
    return dataclasses.replace(spec, key=f"{spec.key}-paper-start", start=printed[spec.start])  # type: ignore[arg-type]


def providers(quick: bool = False) -> dict[str, RunSpec]:
    """The runs whose final estimates start others, by the ``start`` name they provide."""
    f = 0.25 if quick else 1.0
    sec51 = RunSpec("sec51-estimator", "sec51", 400.0, calm(), "excitation",
                    extra=((2, PAPER_P0), (5, DIAGNOSTIC_P0)))
    calib_env = dataclasses.replace(lake(), buoyancy_rate_n_s=0.0)
    calib = RunSpec("sec6-calibration", "lake-calibration", 200.0, calib_env, "calibration",
                    active_from_s=LAKE_ACTIVE_S)
    return {"sec51": scaled(sec51, f), "calibration": scaled(calib, f)}


def final_estimates(tr: Trace) -> dict[int, FloatArray]:
    """The final θ of a run by order: its main estimator and the extra ones with the paper's P(0)."""
    out = {tr.order: tr.theta[-1].copy()}
    for order, p0 in tr.spec.extra:
        if p0 == PAPER_P0 and order not in out:
            out[order] = tr.extra_theta[extra_label(order, p0)][-1].copy()
    return out


def start_theta(spec: RunSpec, finals: dict[str, dict[int, FloatArray]]) -> FloatArray | None:
    """θ(0) of a run: ``finals`` maps a preceding run's key prefix ("sec51", "calibration") to its final θ
    by order. ``None`` means the paper's zero vector."""
    n = spec.order
    if spec.start == "zero":
        return None
    if spec.start == "table4":
        return np.array(TABLE4_THETA) if n == 5 else None
    if spec.start == "table6":
        return np.array(TABLE6_THETA) if n == 5 else None
    source = finals.get(spec.start)
    if source is None or n not in source:
        raise ValueError(f"run {spec.key!r} starts from the {spec.start!r} estimate of order {n}: run that first")
    return np.asarray(source[n], dtype=np.float64)


def calibration_command(rng: np.random.Generator, n: int, amplitude_m: float = 0.0015) -> FloatArray:
    """Sec. 6 step 1 command (Fig. 23, our choice): random levels in ±amplitude_m held 4-12 s, slewed at
    the rate limit of Eq. (34)."""
    u = np.empty(n)
    level, hold, current = 0.0, 0, 0.0
    for k in range(n):
        if hold == 0:
            level = float(rng.uniform(-amplitude_m, amplitude_m))
            hold = int(rng.integers(40, 121))
        hold -= 1
        current += float(np.clip(level - current, -DU_MAX_M, DU_MAX_M))
        u[k] = current
    return u


# --- running ----------------------------------------------------------------------------------------------
def run(spec: RunSpec, params: GliderParams, rng: np.random.Generator, theta0: FloatArray | None = None,
        progress: Callable[[int], None] | None = None) -> Trace:
    """Execute one run.

    Parameters
    ----------
    spec
        What to run.
    params
        Glider parameters (the paper's Sec. 5 values: ``GliderParams()``).
    rng
        The run's only source of randomness (excitation, calibration command, sensor noise).
    theta0
        Initial θ = [-a, b] of the estimator (length 2·order); ``None`` is the zero vector.
    progress
        Called with the number of steps done since the last call (every ``PROGRESS_STEPS`` steps and at the end).
    """
    n = spec.steps
    if spec.drive == "mpc":
        return _mpc_loop(spec, params, rng, theta0, progress)
    drive = (excitation(rng, n, spec.amplitude_m) if spec.drive == "excitation"
             else calibration_command(rng, n, spec.amplitude_m))
    return _open_loop(spec, params, rng, theta0, drive, progress)


def _as_tuple(theta0: FloatArray | None) -> tuple[float, ...] | None:
    """θ(0) as the settings take it (a tuple of floats), None kept."""
    return None if theta0 is None else tuple(float(v) for v in theta0)


def _empty(spec: RunSpec, n: int, theta0: FloatArray | None) -> Trace:
    nan = np.full(n, np.nan)
    m = 2 * spec.order
    return Trace(
        spec=spec, t_s=np.arange(n, dtype=np.float64) * DT_S, yaw_rad=nan.copy(), yaw_unwrapped_rad=nan.copy(),
        true_yaw_rad=nan.copy(), roll_rad=nan.copy(), pitch_rad=nan.copy(), depth_m=nan.copy(), x_m=nan.copy(),
        y_m=nan.copy(), speed_m_s=nan.copy(), buoyancy_n=nan.copy(), yaw_disturbance_rad=nan.copy(),
        ref_yaw_rad=nan.copy(), u_m=nan.copy(), mode=["off"] * n, theta=np.full((n, m), np.nan),
        pred_yaw_rad=nan.copy(), err_rad=nan.copy(), cov_trace=nan.copy(), mpc_status=["off"] * n,
        solve_us=nan.copy(), iters=nan.copy(), cost=nan.copy(), horizon_u_m=np.full((n, HORIZON), np.nan),
        horizon_yaw_rad=np.full((n, HORIZON), np.nan),
        theta0=np.zeros(m) if theta0 is None else np.asarray(theta0, dtype=np.float64).copy(),
    )


def record_measurement(tr: Trace, k: int, plant: SimulatedGlider, prev_unwrapped: float | None) -> float:
    """Store the plant's measurement at step k in the trace; return the unwrapped measured yaw."""
    m = plant.measure()
    y = m.yaw_rad if prev_unwrapped is None else unwrap_next(m.yaw_rad, prev_unwrapped)
    tr.yaw_rad[k], tr.yaw_unwrapped_rad[k], tr.true_yaw_rad[k] = m.yaw_rad, y, plant.state[8]
    tr.roll_rad[k], tr.pitch_rad[k], tr.depth_m[k] = m.roll_rad, m.pitch_rad, m.depth_m
    tr.x_m[k], tr.y_m[k], tr.speed_m_s[k], tr.buoyancy_n[k] = m.x_m, m.y_m, m.speed_m_s, m.buoyancy_n
    tr.yaw_disturbance_rad[k] = plant.env.yaw_disturbance_rad(m.t_s)
    return y


def _open_loop(spec: RunSpec, params: GliderParams, rng: np.random.Generator, theta0: FloatArray | None,
               drive: FloatArray, progress: Callable[[int], None] | None) -> Trace:
    """Secs. 5.1 and 6 step 1: the input is given, the RLS of Eqs. (25)-(28) runs beside it (MPC off).

    The extra estimators of ``spec.extra`` (order, P(0) scale) see the same data; they start from zero."""
    n = spec.steps
    tr = _empty(spec, n, theta0)
    plant = SimulatedGlider(params, spec.env, rng, dt_s=DT_S)
    main = RlsEstimator(RlsSettings(order=spec.order, theta0=_as_tuple(theta0), p0=spec.p0,
                                    forgetting=spec.forgetting, trace_max=max(1e10, 1e3 * spec.p0)))
    hist = ArxHistory(spec.order)
    extras = [(extra_label(o, p0), RlsEstimator(RlsSettings(order=o, p0=p0, trace_max=max(1e10, 1e3 * p0))),
               ArxHistory(o)) for o, p0 in spec.extra]
    theta_x = {label: np.full((n, 2 * e.order), np.nan) for label, e, _ in extras}
    err_x = {label: np.full(n, np.nan) for label, _, _ in extras}
    y_prev: float | None = None
    for k in range(n):
        y = record_measurement(tr, k, plant, y_prev)
        y_prev = y
        active = tr.t_s[k] >= spec.active_from_s
        main.adapting = active
        main.update(hist.psi, y)
        tr.theta[k] = main.theta
        tr.pred_yaw_rad[k] = np.nan if main.pred is None else main.pred
        tr.err_rad[k] = np.nan if main.err is None else main.err
        tr.cov_trace[k] = main.cov_trace
        u = float(drive[k])
        for label, est, h in extras:
            est.adapting = active
            est.update(h.psi, y)
            theta_x[label][k] = est.theta
            err_x[label][k] = np.nan if est.err is None else est.err
            h.push(y, u)
        tr.u_m[k] = u
        tr.mode[k] = "manual"
        tr.ref_yaw_rad[k] = spec.reference.at(float(tr.t_s[k]))
        hist.push(y, u)
        plant.step(u)
        _tick(progress, k, n)
    tr.extra_theta, tr.extra_err = theta_x, err_x
    return tr


def _tick(progress: Callable[[int], None] | None, k: int, n: int) -> None:
    """Report step k of n to ``progress``: every ``PROGRESS_STEPS`` steps and, with the remainder, at the last."""
    if progress is None:
        return
    done = k + 1
    if done % PROGRESS_STEPS == 0:
        progress(PROGRESS_STEPS)
    elif done == n:
        progress(done % PROGRESS_STEPS)


def extra_label(order: int, p0: float) -> str:
    """Name of an extra estimator of a run: ``order2_p0_1000``."""
    return f"order{order}_p0_{p0:g}"


def paper_params() -> GliderParams:
    """The glider of Secs. 5-6: Tables 1-3 with x_G = 0.0013 m and z_G = 0.005 m (B comes from the run's
    environment: 4.9 N in Sec. 5.1)."""
    return GliderParams(x_g_m=0.0013, z_g_m=0.005)


def rng_for(seed: int, spec: RunSpec) -> np.random.Generator:
    """The run's generator: a child of ``seed`` keyed by the run, so runs are reproducible in any order."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(spec.seed_key(),)))


def wrapped(values: FloatArray) -> FloatArray:
    """Wrap each angle to (-π, π] with :func:`control.angles.wrap_pi` (NaN stays NaN)."""
    return np.array([wrap_pi(v) for v in np.asarray(values, dtype=np.float64).tolist()])


def _mpc_loop(spec: RunSpec, params: GliderParams, rng: np.random.Generator, theta0: FloatArray | None,
              progress: Callable[[int], None] | None) -> Trace:
    """Secs. 5.2-5.4 and 6 step 2 with the vehicle's :class:`control.autopilot.Autopilot`: each step it
    unwraps y(k), updates θ̂ (Eqs. 25-28) and solves the MPC QP (Eqs. 29-42) with θ̂(k); u(k) is applied."""
    n = spec.steps
    tr = _empty(spec, n, theta0)
    plant = SimulatedGlider(params, spec.env, rng, dt_s=DT_S)
    common = {"order": spec.order, "weights": MpcWeights(w1=spec.w1, w2=spec.w2),
              "theta0": _as_tuple(theta0), "forgetting": spec.forgetting, "du_max_m": spec.du_max_m}
    solver = {} if spec.backend is None else {"backend": spec.backend}  # None: the configuration's default
    cfg = (AutopilotConfig.paper(horizon=spec.horizon, p0=spec.p0, blocks=spec.blocks, **solver, **common)
           if spec.pilot == "paper"
           else AutopilotConfig.recommended(**common))
    pilot = Autopilot(cfg, ref_yaw_rad=spec.reference.at(0.0))
    y_prev: float | None = None
    in_flight = [0.0] * spec.delay_steps  # commands computed but not yet at the plant (oldest first)
    for k in range(n):
        t = float(tr.t_s[k])
        y = record_measurement(tr, k, plant, y_prev)
        y_prev = y
        active = t >= spec.active_from_s
        if pilot.adapting != active:
            pilot.configure_estimator(adapting=active)
        pilot.set_mode("auto" if active else "off")
        pilot.set_reference(spec.reference.at(t))
        q = spec.yaw_quantum_rad
        st = pilot.step(tr.yaw_rad[k] if q <= 0.0 else q * round(float(tr.yaw_rad[k]) / q))
        est, mpc = st.estimate, st.mpc
        tr.theta[k, : spec.order] = np.negative(est.a)
        tr.theta[k, spec.order:] = est.b
        tr.pred_yaw_rad[k] = np.nan if est.pred_yaw_rad is None else nearest_equivalent(est.pred_yaw_rad, y)
        tr.err_rad[k] = np.nan if est.err_rad is None else est.err_rad
        tr.cov_trace[k] = est.cov_trace
        tr.ref_yaw_rad[k] = nearest_equivalent(st.ref_yaw_rad, y)
        tr.mode[k], tr.mpc_status[k] = st.mode, mpc.status
        tr.solve_us[k] = np.nan if mpc.solve_us is None else mpc.solve_us
        tr.iters[k] = np.nan if mpc.iters is None else mpc.iters
        tr.cost[k] = np.nan if mpc.cost is None else mpc.cost
        if mpc.horizon_u_m:
            tr.horizon_u_m[k] = mpc.horizon_u_m[:HORIZON]  # a longer horizon keeps its first p steps
            tr.horizon_yaw_rad[k] = [nearest_equivalent(v, y) for v in mpc.horizon_yaw_rad[:HORIZON]]
        in_flight.append(st.u_m)
        tr.u_m[k] = in_flight.pop(0)  # what the plant holds over [t_k, t_k+1)
        plant.step(tr.u_m[k])
        _tick(progress, k, n)
    return tr
