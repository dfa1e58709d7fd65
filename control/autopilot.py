"""The autopilot: estimator (Eqs. 25-28), MPC (Eqs. 29-43), mode, reference and weights in one object.

``Autopilot.step(yaw_rad)`` is called once per control interval with the yaw measured at ``t_k`` and returns the
command ``u(k)`` to hold over ``[t_k, t_k + dt)`` plus a report. Per step, in this order:

1. unwrap the sample against the previous one (the controller works on unwrapped yaw);
2. the estimator processes ``y(k)`` with ``Ψ(k)`` (it runs in every mode: the paper's calibration phase is the
   estimator with the MPC off);
3. by mode: ``auto`` solves the MPC with θ̂(k) toward the reference taken as the equivalent angle nearest to
   the current yaw (``control.angles.nearest_equivalent``); ``manual`` slews toward the manual command at the
   rate limit; ``off`` holds the last command;
4. ``u(k)`` enters the history for ``Ψ(k+1)``.

Every setter takes effect at the next ``step``; none rebuilds the QP solver. A non-finite yaw sample holds the
command (status "held"), is replaced in the history by the estimator's prediction so that the MPC can go on,
and the estimator skips the updates whose regressors contain the substitute. ``step`` never raises: an exception
anywhere inside it holds the last command with status "held" and the exception named in the notice (the MPC
and the estimator have their own guards first: ``control.mpc``, ``control.rls``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from control.angles import nearest_equivalent, unwrap_next, wrap_pi
from control.arx import TABLE4_THETA, ArxHistory
from control.mpc import Backend, Mpc, MpcSettings, MpcSolution, MpcWeights
from control.rls import RlsEstimator, RlsSettings

__all__ = ["Autopilot", "AutopilotConfig", "EstimateReport", "Mode", "MpcReport", "PilotStep"]

Mode = Literal["auto", "manual", "off"]
_MODES = ("auto", "manual", "off")
_TAU = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """Configuration of an ``Autopilot`` (defaults are the paper's, Secs. 3-5).

    Parameters
    ----------
    order : int
        ARX order ``n`` (Eq. 23 is 5, Eq. 24 is 2).
    horizon : int
        Prediction horizon ``p``.
    dt_s : float
        Control interval, s (the estimator and MPC are discrete; the vehicle loop uses it).
    weights : MpcWeights
        ``w1``, ``w2`` of Eqs. (30)-(31).
    s1_rad, s2_m : float
        Scale factors of Eqs. (30)-(31): 2π rad and 0.01 m.
    u_max_m, du_max_m : float
        Bounds of Eqs. (33)-(34), m.
    forgetting : float
        RLS forgetting factor λ ∈ (0, 1].
    p0 : float
        ``P(0) = p0 I``.
    theta0 : tuple of float or None
        Initial θ = [-a, b] (e.g. ``control.arx.TABLE4_THETA``); None is zero.
    adapting : bool
        Whether the estimator updates θ̂.
    backend : {"daqp", "osqp"}
        QP solver (both exact; DAQP, the default, is faster here).
    mode : {"auto", "manual", "off"}
        Initial mode.
    blocks : tuple of int or None
        Ramp move blocking of the MPC (None: the paper's one input per step).
    terminal_weight : float
        Extra weight on the last predicted output (0: the paper).
    """

    order: int = 5
    horizon: int = 5
    dt_s: float = 0.1
    weights: MpcWeights = field(default_factory=MpcWeights)
    s1_rad: float = 2.0 * math.pi
    s2_m: float = 0.01
    u_max_m: float = 0.005
    du_max_m: float = 1e-4
    forgetting: float = 1.0
    p0: float = 1000.0
    theta0: tuple[float, ...] | None = None
    adapting: bool = True
    backend: Backend = "daqp"
    mode: Mode = "auto"
    blocks: tuple[int, ...] | None = None
    terminal_weight: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt_s) and self.dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {self.dt_s}")
        if self.mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {self.mode!r}")
        if not isinstance(self.weights, MpcWeights):
            raise ValueError("weights must be an MpcWeights")
        self.mpc_settings()   # validate eagerly
        self.rls_settings()

    def mpc_settings(self) -> MpcSettings:
        """The ``MpcSettings`` this configuration implies."""
        return MpcSettings(horizon=self.horizon, s1_rad=self.s1_rad, s2_m=self.s2_m, u_max_m=self.u_max_m,
                           du_max_m=self.du_max_m, blocks=self.blocks, terminal_weight=self.terminal_weight,
                           backend=self.backend)

    def rls_settings(self, order: int | None = None) -> RlsSettings:
        """The ``RlsSettings`` for ``order`` (default: the configured one; ``theta0`` applies to that only)."""
        n = self.order if order is None else order
        return RlsSettings(order=n, p0=self.p0, theta0=self.theta0 if n == self.order else None,
                           forgetting=self.forgetting)

    @classmethod
    def paper(cls, **overrides: object) -> AutopilotConfig:
        """The paper's configuration: ARX(5,5), p = 5, w1 = 1, w2 = 0.1, s1 = 2π rad, s2 = 0.01 m,
        |u| <= 5 mm, |Δu| <= 0.1 mm, λ = 1, P(0) = 1000 I, θ(0) = 0 (pass ``theta0=TABLE4_THETA`` for the
        Sec. 5.2 start), DAQP (the paper names no solver). Keyword arguments override fields."""
        return dataclasses.replace(cls(), **overrides)  # type: ignore[arg-type]

    @classmethod
    def recommended(cls, **overrides: object) -> AutopilotConfig:
        """The paper's model, cost and bounds with a horizon that can see a turn through, and a prior for SI.

        * prediction horizon 5 s (p = 50) with ramp move blocking: Δu constant over blocks of 1, 2, 4, 8 and
          15 steps (the first 3 s), held at zero after — five decision variables;
        * P(0) = 1e9 I instead of 1000 I: with u in metres (~1e-3) the paper's prior keeps the b coefficients
          near θ(0) for minutes.

        In the six-DOF simulator (30° step after a calibration, docs/control.md) the horizon alone, with the
        paper's P(0) in both, cuts the overshoot from 3.9° to 1.1° and the settling into ±1° from 89 s to 43 s;
        the preset as a whole (P(0) = 1e9) reaches 0.36° and 35.6 s. Keyword arguments override fields."""
        base = cls(horizon=50, blocks=(1, 2, 4, 8, 15), p0=1e9)
        return dataclasses.replace(base, **overrides)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class EstimateReport:
    """The estimator after step k: θ̂ as a and b, the a-priori prediction of y(k) (wrapped, rad), its error
    ``y(k) - ŷ(k)`` (rad), trace(P), whether adapting, skipped samples, covariance resets, a notice, and the
    automatic resets of a non-finite θ̂ to θ(0) (running counts of the current estimator, like ``skipped``)."""

    order: int
    a: tuple[float, ...]
    b: tuple[float, ...]
    pred_yaw_rad: float | None
    err_rad: float | None
    cov_trace: float
    adapting: bool
    skipped: int
    resets: int
    notice: str | None
    theta_resets: int = 0

    # The generated frozen __init__ costs one object.__setattr__ lookup and call per field; these reports are
    # built three per step, so each class fills its slots through the slot descriptors instead (0.4 µs less
    # for ten fields). Same objects (tests/control/test_autopilot.py::test_reports_are_frozen_dataclasses).
    def __init__(self, order: int, a: tuple[float, ...], b: tuple[float, ...], pred_yaw_rad: float | None,
                 err_rad: float | None, cov_trace: float, adapting: bool, skipped: int, resets: int,
                 notice: str | None, theta_resets: int = 0) -> None:
        s = _ESTIMATE_SLOTS
        s[0](self, order), s[1](self, a), s[2](self, b), s[3](self, pred_yaw_rad), s[4](self, err_rad)
        s[5](self, cov_trace), s[6](self, adapting), s[7](self, skipped), s[8](self, resets), s[9](self, notice)
        s[10](self, theta_resets)


@dataclass(frozen=True, slots=True)
class MpcReport:
    """The MPC at step k. ``horizon_u_m``: planned ``u(k) … u(k+p-1)``; ``horizon_yaw_rad``: predicted
    ``y(k+1) … y(k+p)``, wrapped; both empty unless solved. ``solve_us`` is the solver's own timing."""

    status: Literal["solved", "held", "off"]
    solve_us: float | None
    iters: int | None
    cost: float | None
    horizon_u_m: tuple[float, ...]
    horizon_yaw_rad: tuple[float, ...]
    notice: str | None

    def __init__(self, status: Literal["solved", "held", "off"], solve_us: float | None, iters: int | None,
                 cost: float | None, horizon_u_m: tuple[float, ...], horizon_yaw_rad: tuple[float, ...],
                 notice: str | None) -> None:
        s = _MPC_SLOTS
        s[0](self, status), s[1](self, solve_us), s[2](self, iters), s[3](self, cost)
        s[4](self, horizon_u_m), s[5](self, horizon_yaw_rad), s[6](self, notice)


@dataclass(frozen=True, slots=True)
class PilotStep:
    """One step: the command ``u_m`` (m) to hold until the next step, the mode, the reference (wrapped), and
    the two reports."""

    u_m: float
    mode: Mode
    ref_yaw_rad: float
    estimate: EstimateReport
    mpc: MpcReport

    def __init__(self, u_m: float, mode: Mode, ref_yaw_rad: float, estimate: EstimateReport,
                 mpc: MpcReport) -> None:
        s = _STEP_SLOTS
        s[0](self, u_m), s[1](self, mode), s[2](self, ref_yaw_rad), s[3](self, estimate), s[4](self, mpc)


def _slot_setters(cls: type) -> tuple[Callable[[object, object], None], ...]:
    """The slot descriptors' setters of a slots dataclass, in field order (they bypass the frozen guard)."""
    return tuple(getattr(cls, f.name).__set__ for f in dataclasses.fields(cls))


_ESTIMATE_SLOTS = _slot_setters(EstimateReport)
_MPC_SLOTS = _slot_setters(MpcReport)
_STEP_SLOTS = _slot_setters(PilotStep)
_OFF = MpcReport("off", None, None, None, (), (), None)


class Autopilot:
    """Estimator + MPC + mode + reference; ``step`` is the only method that advances time.

    Parameters
    ----------
    config : AutopilotConfig, optional
        Defaults to ``AutopilotConfig()`` (the paper's settings).
    ref_yaw_rad : float
        Initial reference heading, rad (wrapped or not).
    """

    def __init__(self, config: AutopilotConfig | None = None, ref_yaw_rad: float = 0.0) -> None:
        self._config = cfg = config if config is not None else AutopilotConfig()
        self._ref = self._check_ref(ref_yaw_rad)
        self._mode: Mode = cfg.mode
        self._manual = 0.0
        self._u = 0.0
        self._est = RlsEstimator(cfg.rls_settings(), adapting=cfg.adapting)
        self._hist = ArxHistory(cfg.order)
        self._mpc = Mpc(cfg.order, cfg.mpc_settings(), cfg.weights)
        self._yaw: float | None = None      # last finite unwrapped yaw
        self._seen = 0                      # samples seen since start or order change
        self._tainted = 0                   # coming updates whose Ψ holds a substituted sample
        self._pushed = False                # this step's (y, u) is in the history

    # ------------------------------------------------------------------ properties
    @property
    def config(self) -> AutopilotConfig:
        """The configuration it was built with."""
        return self._config

    @property
    def weights(self) -> MpcWeights:
        """Current weights."""
        return self._mpc.weights

    @property
    def ref_yaw_rad(self) -> float:
        """Reference heading, wrapped to (-π, π]."""
        return self._ref

    @property
    def mode(self) -> Mode:
        """Current mode."""
        return self._mode

    @property
    def manual_u_m(self) -> float:
        """Target of manual mode, m."""
        return self._manual

    @property
    def order(self) -> int:
        """Current ARX order."""
        return self._est.order

    @property
    def forgetting(self) -> float:
        """Current forgetting factor λ."""
        return self._est.forgetting

    @property
    def adapting(self) -> bool:
        """Whether the estimator adapts."""
        return self._est.adapting

    @property
    def u_m(self) -> float:
        """Last command, m."""
        return self._u

    @property
    def dt_s(self) -> float:
        """Control interval, s."""
        return self._config.dt_s

    @property
    def theta(self) -> tuple[float, ...]:
        """Current estimate θ̂ = [-a, b]."""
        return tuple(self._est.theta.tolist())

    @property
    def past(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The history the next step regresses on, Ψ of Eq. (26): ``([y(k) … y(k-n+1)], [u(k) … u(k-n+1)])``
        after step k (unwrapped yaw, rad; commands, m; newest first)."""
        h = self._hist
        return tuple(h.y_past.tolist()), tuple(h.u_past.tolist())

    # ------------------------------------------------------------------ setters (apply at the next step)
    def set_weights(self, w1: float, w2: float) -> None:
        """Set ``w1``, ``w2`` (ValueError on negative, non-finite or both zero)."""
        self._mpc.weights = MpcWeights(w1, w2)

    def set_reference(self, yaw_rad: float) -> None:
        """Set the reference heading, rad (any finite angle; stored wrapped)."""
        self._ref = self._check_ref(yaw_rad)

    def set_mode(self, mode: Mode) -> None:
        """Switch to "auto", "manual" or "off"."""
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {mode!r}")
        self._mode = mode

    def set_manual(self, u_m: float) -> None:
        """Set the manual command (|u| <= u_max, m) and switch to manual mode."""
        if isinstance(u_m, bool) or not isinstance(u_m, int | float) or not math.isfinite(u_m) \
                or abs(u_m) > self._config.u_max_m:
            raise ValueError(f"manual command must satisfy |u| <= {self._config.u_max_m} m, got {u_m!r}")
        self._manual = float(u_m)
        self._mode = "manual"

    def configure_estimator(self, *, reset: bool = False, order: int | None = None,
                            forgetting: float | None = None, adapting: bool | None = None) -> None:
        """Reset or reconfigure the estimator (all arguments are validated before anything changes).

        A new ``order`` starts a fresh estimator of that order (θ(0) of the configuration if it is the
        configured order, else zero); the MPC follows at the next step without a new solver.
        """
        if order is not None and not (isinstance(order, int) and not isinstance(order, bool) and order >= 1):
            raise ValueError(f"order must be an int >= 1, got {order!r}")
        if order is not None and order > 10:
            raise ValueError(f"order must be <= 10, got {order}")
        if forgetting is not None and not (isinstance(forgetting, int | float) and 0.0 < forgetting <= 1.0):
            raise ValueError(f"forgetting factor must lie in (0, 1], got {forgetting!r}")
        if order is not None and order != self._est.order:
            est = RlsEstimator(self._config.rls_settings(order), adapting=self._est.adapting)
            est.set_forgetting(self._est.forgetting)
            hist = ArxHistory(order)
            hist.fill(self._hist.y_past, self._hist.u_past)
            self._est, self._hist = est, hist
            self._mpc.set_order(order)
            self._tainted = order if self._seen > 0 else 0
        if forgetting is not None:
            self._est.set_forgetting(float(forgetting))
        if adapting is not None:
            self._est.adapting = bool(adapting)
        if reset:
            self._est.reset()

    # ------------------------------------------------------------------ the step
    def step(self, yaw_rad: float) -> PilotStep:
        """Advance one control interval; never raises (an exception inside the step holds the command).

        Parameters
        ----------
        yaw_rad : float
            Yaw measured at ``t_k``, rad, wrapped or not (non-finite: the command is held).

        Returns
        -------
        PilotStep
            ``u_m`` is ``u(k)``, to hold over ``[t_k, t_k + dt)``. If anything inside the step raised, it is
            ``u(k-1)`` with ``mpc.status == "held"`` and the exception named in ``mpc.notice``.
        """
        self._pushed = False
        try:
            return self._step(yaw_rad)
        except Exception as exc:  # a control step must hold the command, whatever went wrong inside it
            return self._failed_step(exc)

    def _failed_step(self, exc: Exception) -> PilotStep:
        """Hold u(k-1), keep the history in step, and do not learn until it is clean again."""
        est, hist, u = self._est, self._hist, self._u
        if not self._pushed:
            hist.push(self._yaw if self._yaw is not None else 0.0, u)
        self._tainted = est.order
        mrep = MpcReport("held", None, None, None, (), (), f"control step failed: {type(exc).__name__}: {exc}")
        return PilotStep(u, self._mode, self._ref, self._estimate_report(), mrep)

    def _estimate_report(self) -> EstimateReport:
        est = self._est
        th = est.theta.tolist()
        n = len(th) // 2
        pred = est.pred
        return EstimateReport(
            n, tuple([-v for v in th[:n]]), tuple(th[n:]), None if pred is None else wrap_pi(pred), est.err,
            est.cov_trace, est.adapting, est.skipped, est.resets, est.notice, est.theta_resets)

    def _step(self, yaw_rad: float) -> PilotStep:
        est, hist = self._est, self._hist
        try:
            yv = float(yaw_rad)                      # numpy scalars of any width are fine
        except (TypeError, ValueError):
            yv = math.nan                            # not a number: treated as a missing sample
        finite = math.isfinite(yv)
        if finite:
            y = yv if self._yaw is None else unwrap_next(yv, self._yaw)
            if self._seen == 0:
                hist.fill([y], [self._u])           # assume rest before the first sample ...
                self._tainted = est.order           # ... but do not learn from that assumption
            self._yaw = y
            self._seen += 1
            if self._tainted > 0:
                self._tainted -= 1
                est.observe(hist.psi, y)            # Ψ(k) holds a substitute: predict, do not learn
            else:
                est.update(hist.psi, y)
        else:
            est.update(hist.psi, math.nan)
            pred = est.pred
            y = pred if pred is not None else (self._yaw if self._yaw is not None else 0.0)
            self._tainted = est.order

        mode = self._mode
        u_prev = self._u
        if mode == "auto":
            if not finite or self._yaw is None:
                sol = MpcSolution("held", u_prev, (), (), None, None, None, "non-finite yaw sample")
            else:
                ref_u = nearest_equivalent(self._ref, y)
                sol = self._mpc.solve(est.theta, y, hist.y_past, hist.u_past, ref_u)
            u = sol.u_m if sol.status == "solved" else u_prev    # a hold is u(k-1), whatever else happened
            # wrap_pi, inlined for speed: remainder is in [-π, π]; -π maps to π
            yw = tuple([w if (w := math.remainder(v, _TAU)) > -math.pi else math.pi for v in sol.y_rad])
            mrep = MpcReport(sol.status, sol.solve_us, sol.iters, sol.cost, sol.z_m, yw, sol.notice)
        elif mode == "manual":
            du = self._config.du_max_m
            u = u_prev + min(max(self._manual - u_prev, -du), du)
            mrep = _OFF
        else:
            u = u_prev
            mrep = _OFF
        self._u = u
        hist.push(y, u)
        self._pushed = True
        return PilotStep(u, mode, self._ref, self._estimate_report(), mrep)

    @staticmethod
    def _check_ref(yaw_rad: float) -> float:
        if isinstance(yaw_rad, bool) or not isinstance(yaw_rad, int | float) or not math.isfinite(yaw_rad):
            raise ValueError(f"reference must be a finite angle in rad, got {yaw_rad!r}")
        return wrap_pi(float(yaw_rad))


def paper_sec52_config(**overrides: object) -> AutopilotConfig:
    """The paper's Sec. 5.2 start: ``AutopilotConfig.paper`` with θ(0) from Table 4."""
    return AutopilotConfig.paper(theta0=TABLE4_THETA, **overrides)

