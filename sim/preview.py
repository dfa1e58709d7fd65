"""What-if preview of candidate MPC weights: the closed loop simulated forward from a glider's recorded state.

For each candidate (w1, w2 of Eqs. 30-31, optionally a new reference heading) the vehicle's own
:class:`control.autopilot.Autopilot` is stepped in closed loop over a span, on either

* ``"arx"``: the glider's identified model, Eq. (23) with its current θ̂, started from its recorded history
  (what the MPC itself believes; available for every glider), or
* ``"sixdof"``: the six-DOF model of Eqs. (1)-(20) (a simulated glider only), started in the steady motion of
  :func:`sim.linearize.trim` at the glider's net buoyancy and current y_G, on its heading and depth, so that the
  operator sees how far the identified model is from the plant.

Decisions (docs/operator.md, *Preview*):

- **θ̂ frozen.** The preview's estimator starts at θ̂ and does not adapt. On the ARX plant this changes
  nothing: the data fit θ̂ exactly, the RLS prediction error is round-off and Eq. (25) moves θ̂ by round-off
  only (tests/sim/test_preview.py::test_the_estimator_would_not_move_in_a_preview_on_the_arx_model,
  docs/control.md *Frozen law*); on the six-DOF plant and on the real vehicle the estimate goes on learning,
  which is part of the error the honesty test measures.
- **Priming.** The Autopilot has no public way to set its past, so the last ``PRIME_STEPS`` recorded samples
  are replayed through it in manual mode (the recorded command as the manual target): the MPC then starts with
  the glider's Ψ(k) of Eq. (26). The manual slew starts from u = 0, so a history shorter than
  ``u_max/du_max + n`` samples primes the past inputs only approximately (``Prediction.primed`` says so).
- **Fixed point.** On the ARX plant, once the last ``n + 1`` outputs and inputs are constant to ``FIX_TOL_RAD``
  and ``FIX_TOL_M`` the loop sits at its fixed point (the plant, θ̂ and the reference are time-invariant); the
  rest of the span is that point, held, instead of more identical QP solves. The six-DOF run is always stepped
  to the end.
- **Only w2/w1 matters.** Eqs. (30)-(32) scale as a whole when w1 and w2 are scaled together (the terminal
  weight, an option, is relative to w1), so the QP's minimizer, and hence the closed loop, depends on w2/w1
  alone (tested: (1, 0.1) and (2, 0.2) give the same loop to round-off). :func:`preview_many` therefore runs
  each distinct (w2/w1, reference) once; a repeat gets the same prediction with ``steps_solved = 0``.
- **Fast path** (``fast=True``, the default): θ̂ and the weights are constant over a preview, so the
  MPC is a constant law (``control.mpc_law.FrozenLaw``: G, H and Eq. (43)'s gain formed once per candidate
  from ``Mpc.build`` itself) and the loop runs compiled (``sim.preview_kernel``). Where Eq. (43)'s optimum
  satisfies Eqs. (33)-(34) it is the QP's optimum; where a bound binds the QP goes to the MPC's own solver
  (DAQP: its C entry point, called by the kernel, cold-started, ``sim.preview_kernel`` *The constrained steps
  compiled*; OSQP: the backend, warm-started, as ``Mpc.solve`` sends it); the clip, the reference rule, the
  unwrap and the fixed-point rule are the autopilot's. So the loop is ``Autopilot.step``'s to round-off
  (tests/sim/test_preview.py::test_fast_preview_is_the_autopilot_loop: 1e-9 rad, 1e-11 m over saturated 120 s
  spans). It declines (the
  candidate is then stepped by ``Autopilot.step``, ``fast=False``'s path) on a singular or non-finite law (or
  one ``FrozenLaw`` cannot build: order 1, bounds whose shift rounds apart), a
  backend failure or a non-finite or jumping output (a diverging model): the paths where ``Autopilot.step``
  holds or substitutes. The six-DOF preview uses the same law (``sim.preview_kernel.law_step``) on the same
  ``SimulatedGlider``. One priming serves all the candidates of a :func:`preview_many` (it does not depend on
  them), and one MPC per thread (its weights are set per candidate).
- **Concurrent closed loops.** With an ``executor`` (and the DAQP backend, on the ARX plant) :func:`preview_many`
  runs every other distinct loop on it while the calling thread runs the rest: the kernel runs a whole loop,
  its QPs included, without the GIL. Each thread builds its laws on its own MPC (an ``Mpc`` is not
  thread-safe); a law is a function of θ̂ and the weights alone and the kernel's QPs are solved cold
  (``sim.preview_kernel``, *The constrained steps compiled*), so the answer is the serial one bit for bit
  (tests/sim/test_preview.py::test_concurrent_preview_is_the_serial_one_bit_for_bit).
- **Figures** (:class:`Figures`): RMS heading error over the span and after ``transient_s``, settling into
  ±``settle_tol_rad`` for good (``sim.metrics.settle_time_s``), overshoot past the reference, the work of the
  inner mass over the span (Eqs. 44-46, ``control.energy``), and the time at the input or rate limit.

Pure: no clock, no I/O; the six-DOF plant is noise-free (its ``rng`` draws nothing in a calm environment).
"""
from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Literal

import numpy as np

from control.angles import nearest_equivalent, unwrap_next, wrap_pi, wrap_pi_array
from control.autopilot import Autopilot, AutopilotConfig
from control.energy import inner_mass_work_j
from control.mpc import Mpc, MpcWeights
from control.mpc_law import FrozenLaw
from sim.environment import Environment
from sim.linearize import trim
from sim.metrics import rms, settle_time_s
from sim.params import FloatArray, GliderParams
from sim.plant import SimulatedGlider
from sim.preview_kernel import COMPILED_QP, DECLINE, DONE, NEEDS_QP, Packed, arx_loop, law_step

__all__ = ["PRIME_STEPS", "Candidate", "Figures", "Prediction", "PreviewStart", "SixDofStart", "figures",
           "preview", "preview_many", "sixdof_state"]

Plant = Literal["arx", "sixdof"]
PRIME_STEPS = 64                  # > u_max/du_max = 50 steps of slew, plus the order
FIX_TOL_RAD = 1e-9                # per-step change of y below which the ARX loop is at its fixed point
FIX_TOL_M = 1e-12                 # ... and of u
LIMIT_REL = 1e-9                  # |u| or |Δu| within this (relative) of its bound counts as "at the limit"
_X, _Y, _Z, _PSI = 0, 1, 2, 8     # indices of the 12-state (sim.dynamics)


@dataclass(frozen=True, slots=True)
class PreviewStart:
    """The glider now: its identified model, recorded past and settings.

    Parameters
    ----------
    theta : tuple of float
        θ̂ = [-a_1 … -a_n, b_1 … b_n] of Eq. (23), its current estimate.
    yaw_rad : tuple of float
        Measured yaw of the last records (wrapped or not), oldest first; the last is y(k), now.
    u_m : tuple of float
        The command of each of those records, m; the last, u(k), is held over [t_k, t_k + dt).
    ref_yaw_rad : float
        The reference in force, rad.
    weights : MpcWeights
        The weights in force (the baseline a preview is compared with).
    """

    theta: tuple[float, ...]
    yaw_rad: tuple[float, ...]
    u_m: tuple[float, ...]
    ref_yaw_rad: float
    weights: MpcWeights

    def __post_init__(self) -> None:
        if len(self.theta) < 2 or len(self.theta) % 2:
            raise ValueError(f"theta must have even length 2n >= 2, got {len(self.theta)}")
        if len(self.yaw_rad) != len(self.u_m) or not self.yaw_rad:
            raise ValueError(f"need as many yaw samples as commands (>= 1), got {len(self.yaw_rad)}, "
                             f"{len(self.u_m)}")
        values = (*self.theta, *self.yaw_rad, *self.u_m, self.ref_yaw_rad)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("theta, history and reference must be finite")

    @property
    def order(self) -> int:
        return len(self.theta) // 2


@dataclass(frozen=True, slots=True)
class SixDofStart:
    """What the six-DOF preview needs beyond :class:`PreviewStart`: net buoyancy (N), depth and position (m)."""

    buoyancy_n: float
    depth_m: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0


@dataclass(frozen=True, slots=True)
class Candidate:
    """One setting to preview: weights of Eqs. (30)-(31) and a reference (rad; None keeps the current one)."""

    w1: float
    w2: float
    ref_yaw_rad: float | None = None

    def __post_init__(self) -> None:
        MpcWeights(self.w1, self.w2)  # the autopilot's own check (negative, non-finite, both zero)
        if self.ref_yaw_rad is not None and not math.isfinite(self.ref_yaw_rad):
            raise ValueError(f"ref_yaw_rad must be finite, got {self.ref_yaw_rad!r}")


@dataclass(frozen=True, slots=True)
class Figures:
    """Figures of one predicted (or measured) span; NaN where undefined (e.g. never settles)."""

    rms_err_rad: float        # RMS of wrap(y - r) over the span
    rms_err_after_rad: float  # the same after the transient
    settle_s: float           # into ±tol for good, from the start
    overshoot_rad: float      # furthest past the reference, against the initial error's sign (>= 0)
    energy_j: float           # Eq. (44) over the span's commands
    limit_s: float            # time at |u| = u_max or |Δu| = du_max


@dataclass(frozen=True, slots=True)
class Prediction:
    """The predicted span: ``t_s[i] = (i + 1) dt`` after now; ``yaw_rad`` unwrapped (continuous from the first
    sample of the priming window), ``u_m`` the command decided at each of those steps; ``ref_yaw_rad`` the
    reference as the controller tracks it, in the same frame (the equivalent angle nearest the current yaw)."""

    candidate: Candidate
    plant: Plant
    ref_yaw_rad: float
    t_s: FloatArray
    yaw_rad: FloatArray
    u_m: FloatArray
    figures: Figures
    steps_solved: int   # closed-loop steps computed (the rest held a fixed point; 0: shared, same w2/w1)
    primed: bool        # the autopilot's past inputs match the record (see the module docstring)


def _window(start: PreviewStart) -> tuple[list[float], tuple[float, ...], tuple[float, ...]]:
    """The priming window: its yaw unwrapped from its first sample (the autopilot's own frame, so that the ARX
    plant and the controller agree), and the recorded yaw and commands of it."""
    k0 = max(0, len(start.yaw_rad) - PRIME_STEPS)
    yaws, us = start.yaw_rad[k0:], start.u_m[k0:]
    out = [float(yaws[0])]
    for v in yaws[1:]:
        out.append(unwrap_next(float(v), out[-1]))
    return out, yaws, us


def _prime(config: AutopilotConfig, start: PreviewStart) -> tuple[Autopilot, bool]:
    """An autopilot with θ̂ frozen and its past replayed (manual mode); True if its last command is the
    record's."""
    cfg = dataclasses.replace(config, order=start.order, theta0=tuple(start.theta), adapting=False,
                              mode="manual", weights=start.weights)
    pilot = Autopilot(cfg, ref_yaw_rad=start.ref_yaw_rad)
    _, yaws, us = _window(start)
    u_lim = cfg.u_max_m
    for y, u in zip(yaws, us, strict=True):
        pilot.set_manual(min(max(u, -u_lim), u_lim))
        pilot.step(y)
    return pilot, abs(pilot.u_m - start.u_m[-1]) <= 1e-12


def _primed_pilot(config: AutopilotConfig, start: PreviewStart, cand: Candidate, ref: float
                  ) -> tuple[Autopilot, bool]:
    """:func:`_prime`, then switched to ``cand`` in auto."""
    pilot, primed = _prime(config, start)
    pilot.set_weights(cand.w1, cand.w2)
    pilot.set_reference(ref)
    pilot.set_mode("auto")
    return pilot, primed


def preview(config: AutopilotConfig, start: PreviewStart, cand: Candidate, span_s: float, *,
            plant: Plant = "arx", sixdof: SixDofStart | None = None, params: GliderParams | None = None,
            transient_s: float = 30.0, settle_tol_rad: float = math.radians(1.0),
            state0: FloatArray | None = None, fast: bool = True) -> Prediction:
    """Simulate the closed loop for one candidate over ``span_s`` (s) from ``start``.

    Parameters
    ----------
    config : AutopilotConfig
        The vehicle's autopilot configuration (horizon, bounds, blocking, backend); θ(0), order, mode and
        adaptation are taken from ``start`` and the rules of the module docstring.
    start : PreviewStart
        The glider now.
    cand : Candidate
        The setting to preview.
    span_s : float
        How far ahead, s (> 0).
    plant : {"arx", "sixdof"}
        The identified model, or the six-DOF model (needs ``sixdof``).
    sixdof : SixDofStart, optional
        Buoyancy, depth and position for the six-DOF start.
    params : GliderParams, optional
        Six-DOF parameters (the paper's by default).
    transient_s, settle_tol_rad : float
        Start of the "after the transient" RMS, s; the settling band, rad.
    state0 : (12,) array, optional
        The six-DOF start, if already solved (:func:`sixdof_state`); solved here otherwise.
    fast : bool
        The frozen-law fast path (module docstring, *Fast path*); False steps ``Autopilot.step`` itself (the
        reference the fast path is tested against).

    Raises
    ------
    ValueError
        On bad arguments, or when the six-DOF model has no steady motion at the start (``sim.linearize.trim``).
    sim.integrate.NonFiniteStateError
        If the six-DOF run diverged.
    """
    return _preview(config, start, cand, span_s, _Primer(config, start), plant=plant, sixdof=sixdof,
                    params=params, transient_s=transient_s, settle_tol_rad=settle_tol_rad, state0=state0,
                    fast=fast)


class _Primer:
    """What every candidate of one start shares: the priming (it does not depend on them; call :meth:`past`
    once before threads share it) and, per thread, one MPC for the fast path (its weights are set per
    candidate)."""

    def __init__(self, config: AutopilotConfig, start: PreviewStart) -> None:
        self._config, self._start = config, start
        self._done: tuple[tuple[float, ...], tuple[float, ...], bool] | None = None
        self._local = threading.local()   # an Mpc is not thread-safe: one per thread

    def past(self) -> tuple[tuple[float, ...], tuple[float, ...], bool]:
        """The primed autopilot's Ψ (``Autopilot.past``) and whether its last command is the record's."""
        if self._done is None:
            pilot, primed = _prime(self._config, self._start)
            self._done = (*pilot.past, primed)
        return self._done

    def mpc(self, cand: Candidate) -> Mpc:
        """The shared MPC (the configuration's structure, the start's order) with ``cand``'s weights."""
        mpc: Mpc | None = getattr(self._local, "mpc", None)
        if mpc is None:
            mpc = self._local.mpc = Mpc(self._start.order, self._config.mpc_settings())
        mpc.weights = MpcWeights(cand.w1, cand.w2)
        return mpc


def _preview(config: AutopilotConfig, start: PreviewStart, cand: Candidate, span_s: float, primer: _Primer, *,
             plant: Plant = "arx", sixdof: SixDofStart | None = None, params: GliderParams | None = None,
             transient_s: float = 30.0, settle_tol_rad: float = math.radians(1.0),
             state0: FloatArray | None = None, fast: bool = True) -> Prediction:
    if not (math.isfinite(span_s) and span_s > 0.0):
        raise ValueError(f"span_s must be finite and > 0, got {span_s!r}")
    if plant not in ("arx", "sixdof"):
        raise ValueError(f"plant must be 'arx' or 'sixdof', got {plant!r}")
    if plant == "sixdof" and sixdof is None:
        raise ValueError("the six-DOF preview needs a SixDofStart")
    dt = config.dt_s
    steps = max(1, round(span_s / dt))
    ref = wrap_pi(start.ref_yaw_rad if cand.ref_yaw_rad is None else cand.ref_yaw_rad)
    yaw_hist = _window(start)[0]
    run = None
    if plant == "arx":
        if fast:
            y_past, u_past, primed = primer.past()
            run = _run_arx_fast(primer.mpc(cand), start, ref, yaw_hist, steps, y_past, u_past)
        if run is None:   # not asked for, or declined: the autopilot itself
            pilot, primed = _primed_pilot(config, start, cand, ref)
            run = _run_arx(pilot, start, yaw_hist, steps)
        yaw, u, solved = run
    else:
        assert sixdof is not None
        p = params or GliderParams()
        s0 = sixdof_state(sixdof, start, p) if state0 is None else state0
        six = None
        if fast:
            y_past, u_past, primed = primer.past()
            six = _run_sixdof_fast(primer.mpc(cand), start, ref, sixdof, p, s0, steps, dt, y_past, u_past)
        if six is None:
            pilot, primed = _primed_pilot(config, start, cand, ref)
            six = _run_sixdof(pilot, start, sixdof, p, s0, steps, dt)
        yaw, u = six
        solved = steps
    t: FloatArray = np.arange(1, steps + 1, dtype=np.float64) * dt
    ref_u = nearest_equivalent(ref, yaw_hist[-1])   # the reference as the controller tracks it
    figs = figures(t, yaw, u, ref_u, yaw_hist[-1], start.u_m[-1], config, transient_s, settle_tol_rad)
    return Prediction(cand, plant, ref_u, t, yaw, u, figs, solved, primed)


def preview_many(config: AutopilotConfig, start: PreviewStart, candidates: Sequence[Candidate], span_s: float,
                 executor: Executor | None = None, **kwargs: object) -> list[Prediction]:
    """:func:`preview` for each candidate, in order (keyword arguments as there): each distinct (w2/w1,
    reference) is simulated once, and the six-DOF start is solved once for all. With ``executor`` the distinct
    loops on the ARX plant run concurrently, half of them on it (module docstring, *Concurrent closed loops*);
    the answer is the same."""
    if kwargs.get("plant") == "sixdof" and kwargs.get("state0") is None and isinstance(kwargs.get("sixdof"),
                                                                                        SixDofStart):
        params = kwargs.get("params")
        kwargs["state0"] = sixdof_state(kwargs["sixdof"], start,  # type: ignore[arg-type]
                                        params if isinstance(params, GliderParams) else GliderParams())
    keys = [(math.inf if c.w1 == 0.0 else float(f"{c.w2 / c.w1:.12g}"), c.ref_yaw_rad) for c in candidates]
    distinct: dict[tuple[float, float | None], Candidate] = {}
    for key, c in zip(keys, candidates, strict=True):
        distinct.setdefault(key, c)
    firsts = list(distinct.items())
    primer = _Primer(config, start)

    def run(jobs: list[tuple[tuple[float, float | None], Candidate]]) -> list[Prediction]:
        return [_preview(config, start, c, span_s, primer, **kwargs) for _, c in jobs]  # type: ignore[arg-type]

    concurrent = (executor is not None and len(firsts) > 1 and kwargs.get("plant", "arx") == "arx"
                  and kwargs.get("fast", True) and _kernel_solves_qp(config.backend))
    if concurrent:
        assert executor is not None
        primer.past()                               # primed once, before both threads read it
        theirs = executor.submit(run, firsts[1::2])
        mine = run(firsts[0::2])
        preds = [p for pair in zip(mine, theirs.result(), strict=False) for p in pair] + mine[len(firsts) // 2:]
    else:
        preds = run(firsts)
    done = {k: p for (k, _), p in zip(firsts, preds, strict=True)}
    out, seen = [], set()
    for c, key in zip(candidates, keys, strict=True):
        # a repeat of an earlier loop (module docstring): shared, nothing solved for it
        out.append(dataclasses.replace(done[key], candidate=c, steps_solved=0) if key in seen else done[key])
        seen.add(key)
    return out


def sixdof_state(s6: SixDofStart, start: PreviewStart, params: GliderParams) -> FloatArray:
    """The six-DOF start: the steady motion at the glider's buoyancy and current y_G (``sim.linearize.trim``),
    on its current heading (the record's last yaw, in the preview's unwrapped frame), depth and position."""
    state = trim(params, s6.buoyancy_n, start.u_m[-1]).copy()
    state[_X], state[_Y], state[_Z], state[_PSI] = s6.x_m, s6.y_m, s6.depth_m, _window(start)[0][-1]
    return state


def _run_arx(pilot: Autopilot, start: PreviewStart, yaw_hist: list[float], steps: int
             ) -> tuple[FloatArray, FloatArray, int]:
    """Closed loop on Eq. (23) with θ̂; stops early at the fixed point (module docstring)."""
    n = start.order
    th = start.theta
    a_neg, b = th[:n], th[n:]
    yp, up = _plant_past(start, yaw_hist)
    yaw, u = np.empty(steps), np.empty(steps)
    calm = 0
    for i in range(steps):
        y = sum(a_neg[j] * yp[j] for j in range(n)) + sum(b[j] * up[j] for j in range(n))  # Eq. (23)
        ui = pilot.step(y).u_m
        calm = calm + 1 if abs(y - yp[0]) <= FIX_TOL_RAD and abs(ui - up[0]) <= FIX_TOL_M else 0
        yp = [y, *yp[:-1]]
        up = [ui, *up[:-1]]
        yaw[i], u[i] = y, ui
        if calm > n and i + 1 < steps:   # Ψ constant over n + 1 steps: the loop repeats itself
            yaw[i + 1:], u[i + 1:] = y, ui
            return yaw, u, i + 1
    return yaw, u, steps


def _plant_past(start: PreviewStart, yaw_hist: list[float]) -> tuple[list[float], list[float]]:
    """Ψ(k+1) = [y(k) … y(k-n+1), u(k) … u(k-n+1)] of the ARX plant; a short record is padded with its oldest
    value (rest)."""
    n = start.order
    yp = list(reversed(yaw_hist[-n:])) + [yaw_hist[0]] * max(0, n - len(yaw_hist))
    up = list(reversed(start.u_m[-n:])) + [start.u_m[0]] * max(0, n - len(start.u_m))
    return yp, up


def _kernel_solves_qp(backend: str) -> bool:
    """Whether the kernel solves the constrained steps itself: DAQP, of the version its structs are written for."""
    return COMPILED_QP and backend == "daqp"


def _frozen_law(mpc: Mpc, start: PreviewStart) -> FrozenLaw | None:
    """The frozen law of ``mpc`` on θ̂; None if there is none (module docstring, *Fast path*)."""
    try:
        return FrozenLaw(mpc, np.asarray(start.theta, dtype=np.float64))
    except (np.linalg.LinAlgError, ValueError):
        return None


def _run_arx_fast(mpc: Mpc, start: PreviewStart, ref: float, yaw_hist: list[float], steps: int,
                  y_past: tuple[float, ...], u_past: tuple[float, ...]
                  ) -> tuple[FloatArray, FloatArray, int] | None:
    """:func:`_run_arx` by the frozen law of ``mpc`` (module docstring, *Fast path*); None where it declines."""
    law = _frozen_law(mpc, start)
    if law is None:
        return None
    yp, up = _plant_past(start, yaw_hist)
    pk = Packed(law, wrap_pi(ref), FIX_TOL_RAD, FIX_TOL_M, np.array(y_past), np.array(u_past), np.array(yp),
                np.array(up), compiled_qp=_kernel_solves_qp(mpc.settings.backend))
    n = start.order
    yaw, u = np.empty(steps), np.empty(steps)
    calm = np.zeros(1, dtype=np.int64)
    pl, dims, st, s, qp_f, qp_lo, qp_hi = pk.law, pk.dims, pk.st, pk.s, pk.qp_f, pk.qp_lo, pk.qp_hi
    q = pk.qp
    solve_qp, clip = law.solve_qp, law.clip
    i, pending = 0, math.nan
    while True:   # with DAQP one call: the kernel solves the constrained steps itself
        code, i = arx_loop(pl, dims, st, yaw, u, calm, i, pending, q.prob, q.res, q.settings, q.x, q.sense)
        if code == DONE:
            return yaw, u, i
        if code == DECLINE:
            return None
        u_prev = float(s[n])
        uq = solve_qp(qp_f, qp_lo, qp_hi, u_prev)   # a bound binds: the QP, by the MPC's own backend
        if uq is None:
            return None
        pending = clip(uq, u_prev)


def _run_sixdof_fast(mpc: Mpc, start: PreviewStart, ref: float, s6: SixDofStart, params: GliderParams,
                     state0: FloatArray, steps: int, dt: float, y_past: tuple[float, ...],
                     u_past: tuple[float, ...]) -> tuple[FloatArray, FloatArray] | None:
    """:func:`_run_sixdof` with the frozen law in place of ``Autopilot.step`` (the plant is the same
    ``SimulatedGlider``); None where the law declines."""
    law = _frozen_law(mpc, start)
    if law is None:
        return None
    pk = Packed(law, wrap_pi(ref), FIX_TOL_RAD, FIX_TOL_M, np.array(y_past), np.array(u_past))
    pl, dims, st, s = pk.law, pk.dims, pk.st, pk.s
    n = start.order
    glider = SimulatedGlider(params, Environment(buoyancy0_n=s6.buoyancy_n), np.random.default_rng(0),
                             np.array(state0, dtype=np.float64), dt_s=dt)
    glider.step(start.u_m[-1])   # u(k) is held over the interval that ends at the first predicted sample
    yaw, u = np.empty(steps), np.empty(steps)
    prev = float(state0[_PSI])
    for i in range(steps):
        y = unwrap_next(glider.measure().yaw_rad, prev)
        code, ui = law_step(pl, dims, st, y, math.nan)
        if code == NEEDS_QP:      # a bound binds: the QP, by the MPC's own backend
            u_prev = float(s[n])
            uq = law.solve_qp(pk.qp_f, pk.qp_lo, pk.qp_hi, u_prev)
            if uq is None:
                return None
            code, ui = law_step(pl, dims, st, y, law.clip(uq, u_prev))
        if code != DONE:
            return None
        glider.step(ui)
        yaw[i], u[i], prev = y, ui, y
    return yaw, u


def _run_sixdof(pilot: Autopilot, start: PreviewStart, s6: SixDofStart, params: GliderParams, state0: FloatArray,
                steps: int, dt: float) -> tuple[FloatArray, FloatArray]:
    """Closed loop on the six-DOF model from ``state0`` (:func:`sixdof_state`)."""
    u0 = start.u_m[-1]
    glider = SimulatedGlider(params, Environment(buoyancy0_n=s6.buoyancy_n), np.random.default_rng(0),
                             np.array(state0, dtype=np.float64), dt_s=dt)
    glider.step(u0)   # u(k) is held over the interval that ends at the first predicted sample
    yaw, u = np.empty(steps), np.empty(steps)
    prev = float(state0[_PSI])
    for i in range(steps):
        y = unwrap_next(glider.measure().yaw_rad, prev)
        ui = pilot.step(y).u_m
        glider.step(ui)
        yaw[i], u[i], prev = y, ui, y
    return yaw, u


def figures(t_s: FloatArray, yaw_rad: FloatArray, u_m: FloatArray, ref_yaw_rad: float, yaw0_rad: float,
            u0_m: float, config: AutopilotConfig, transient_s: float = 30.0,
            settle_tol_rad: float = math.radians(1.0)) -> Figures:
    """Figures of a span (predicted or measured) after a start at ``yaw0_rad`` with command ``u0_m``.

    ``yaw_rad`` unwrapped, ``ref_yaw_rad`` the reference as tracked (near ``yaw0_rad``); ``t_s`` from the
    start (s). The energy (Eqs. 44-46) is that of ``[u0, u(1), …]``; the limits are ``config``'s.
    """
    err = wrap_pi_array(yaw_rad - ref_yaw_rad)
    e0 = wrap_pi(yaw0_rad - ref_yaw_rad)
    after = t_s >= min(transient_s, 0.5 * float(t_s[-1]))
    sign = -1.0 if e0 > 0 else 1.0   # the step's direction: past the reference means err of the other sign
    overshoot = max(0.0, float(np.max(sign * err))) if abs(e0) > settle_tol_rad else 0.0
    uu = np.r_[u0_m, u_m]
    du = np.diff(uu)
    lim = 1.0 - LIMIT_REL
    at_limit = (np.abs(u_m) >= config.u_max_m * lim) | (np.abs(du) >= config.du_max_m * lim)
    return Figures(
        rms_err_rad=rms(err),
        rms_err_after_rad=rms(err[after]),
        settle_s=settle_time_s(t_s, err, 0.0, settle_tol_rad),
        overshoot_rad=overshoot,
        energy_j=inner_mass_work_j(uu, dt_s=config.dt_s),
        limit_s=float(np.count_nonzero(at_limit)) * config.dt_s,
    )
