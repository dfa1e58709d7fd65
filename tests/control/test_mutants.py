"""Tests written against deliberate bugs that survived the rest of tests/control (docs/testing.md).

Each test targets public behaviour only (no private names), so that it survives a rewrite of the modules:

- the RLS guards reset a non-finite θ̂ to θ(0), and a numerically rank-deficient factor to ``p0 I``;
- the cost an MPC solution reports is Eq. (32) *with* its constant term, evaluated here from a step-by-step
  Eq. (29) prediction written in this file;
- every backend's answer is optimal by the KKT conditions of Eqs. (30)-(34), checked by an oracle written in
  this file (its own prediction, gradient and multipliers by scipy's NNLS), not by the certification code the
  backends themselves use (control.qp).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from mpc_reference import simulate_eq29
from scipy.optimize import nnls
from test_mpc import random_case

from control.arx import paper_fs_zoh
from control.mpc import Mpc, MpcSettings, MpcWeights
from control.rls import RlsEstimator, RlsSettings

U_MAX, DU_MAX = 0.005, 1e-4


# --- RLS guards -----------------------------------------------------------------------------------------------
def test_a_non_finite_estimate_is_reset_to_theta0_and_the_estimator_goes_on() -> None:
    """A finite sample whose gain overflows: |ΔΘ| <= sqrt(p0)/2 · |e| (max over Ψ of |PΨ|/(1 + ΨᵀPΨ)), so with
    p0 = 1e24 and e = 1e300 the update is 5e311 = inf. The guard must put θ̂ back to θ(0) and P to p0 I."""
    theta0 = (0.5, 0.1)
    est = RlsEstimator(RlsSettings(order=1, p0=1e24, theta0=theta0))
    est.update(np.array([1e-12, 0.0]), 1e300)
    assert est.theta_resets == 1 and est.skipped == 0
    assert est.notice == "estimate reset to θ(0): θ̂ was not finite"
    np.testing.assert_array_equal(est.theta, theta0)
    np.testing.assert_array_equal(est.P, 1e24 * np.eye(2))
    est.update(np.array([0.2, 0.01]), 0.3)                     # and it learns on from there
    assert np.all(np.isfinite(est.theta)) and not np.array_equal(est.theta, theta0)
    assert est.pred == pytest.approx(0.5 * 0.2 + 0.1 * 0.01)
    est.update(np.array([1e-12, 0.0]), 1e300)                  # again: counted again
    assert est.theta_resets == 2
    np.testing.assert_array_equal(est.theta, theta0)


@pytest.mark.parametrize("order", [1, 2])
def test_a_rank_deficient_factor_is_reset_to_p0_identity(order: int) -> None:
    """One sample with a huge regressor makes P in its direction p0/(1 + p0|Ψ|²) ≈ 1e-20 next to 1e24, cond(S)
    far above 1e15: numerically singular in one direction (of 2, or of 4: then only the smallest singular value
    shows it). The check (every update here) must reset P to p0 I and say so, with the condition number."""
    est = RlsEstimator(RlsSettings(order=order, p0=1e24, check_every=1))
    psi = np.zeros(2 * order)
    psi[0] = 1e10
    est.update(psi, 0.0)
    assert est.resets == 1
    assert est.notice is not None and "positive definite" in est.notice
    assert float(est.notice.split("cond(S) ")[1].rstrip(")")) > 1e15
    np.testing.assert_array_equal(est.P, 1e24 * np.eye(2 * order))
    if order > 1:
        return
    # the same factor checked only every 100 updates is left alone after one: the reset above is the check's
    late = RlsEstimator(RlsSettings(order=1, p0=1e24, check_every=100))
    late.update(np.array([1e10, 0.0]), 0.0)
    assert late.resets == 0 and late.P[0, 0] < 1.0


def test_a_well_conditioned_factor_is_not_reset_by_the_check() -> None:
    rng = np.random.default_rng(4)
    est = RlsEstimator(RlsSettings(order=2, p0=10.0, check_every=1))
    for _ in range(50):
        est.update(rng.normal(size=4), float(rng.normal()))
    assert est.resets == 0 and est.notice is None


# --- an independent model of Eqs. (29)-(34) (Eq. 29 by the exact reference's step-by-step loop) ---------------
class Problem:
    """One MPC step's QP in the planned inputs z (m): cost Eqs. (30)-(32), bounds Eqs. (33)-(34)."""

    def __init__(self, s: MpcSettings, w: MpcWeights, theta: np.ndarray, y_now: float, y_past: np.ndarray,
                 u_past: np.ndarray, ref: float) -> None:
        n, p = theta.size // 2, s.horizon
        self.s, self.w, self.ref, self.u_prev = s, w, ref, float(u_past[0])
        hist = [y_now, *y_past[: n - 1]]
        self.y_free = simulate_eq29(theta, np.array(hist), u_past, np.zeros(p))
        self.G = np.column_stack([simulate_eq29(theta, np.array(hist), u_past, np.eye(p)[j]) - self.y_free
                                  for j in range(p)])
        self.D = np.eye(p) - np.eye(p, k=-1)                  # Δu = D z - e1 u(k-1)
        self.e1 = np.eye(p)[0]

    def parts(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.ref - (self.y_free + self.G @ z), self.D @ z - self.e1 * self.u_prev

    def cost(self, z: np.ndarray) -> float:
        s, w = self.s, self.w
        e, du = self.parts(z)
        j = (w.w1 / s.s1_rad) ** 2 * float(e @ e) + (w.w2 / s.s2_m) ** 2 * float(du @ du)
        return j + (w.w1 * s.terminal_weight / s.s1_rad) ** 2 * float(e[-1]) ** 2

    def gradient_terms(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """∇J(z) split in its tracking and move parts (their sizes scale the optimality residual)."""
        s, w = self.s, self.w
        e, du = self.parts(z)
        track = -2 * (w.w1 / s.s1_rad) ** 2 * (self.G.T @ e)
        track -= 2 * (w.w1 * s.terminal_weight / s.s1_rad) ** 2 * e[-1] * self.G[-1]
        return track, 2 * (w.w2 / s.s2_m) ** 2 * (self.D.T @ du)

    def kkt_residual(self, z: np.ndarray, active_tol_m: float = 1e-10) -> float:
        """Relative residual of stationarity with the best non-negative multipliers of the bounds that z
        touches (NNLS). Listing a bound that is not binding is harmless (its multiplier may be 0)."""
        lhs = np.vstack([np.eye(z.size), self.D])
        val = np.r_[z, self.D @ z - self.e1 * self.u_prev]
        bound = np.r_[np.full(z.size, self.s.u_max_m), np.full(z.size, self.s.du_max_m)]
        cols = []
        for r in range(lhs.shape[0]):
            if val[r] >= bound[r] - active_tol_m:
                cols.append(lhs[r])
            elif val[r] <= -bound[r] + active_tol_m:
                cols.append(-lhs[r])
        track, move = self.gradient_terms(z)
        g = track + move
        scale = float(np.linalg.norm(track) + np.linalg.norm(move)) or 1.0
        if not cols:
            return float(np.linalg.norm(g)) / scale
        _, res = nnls(np.array(cols).T, -g)
        return float(res) / scale

    def feasible(self, z: np.ndarray, tol_m: float = 1e-12) -> bool:
        du = self.D @ z - self.e1 * self.u_prev
        return bool(np.max(np.abs(z)) <= self.s.u_max_m + tol_m and np.max(np.abs(du)) <= self.s.du_max_m + tol_m)


# --- the reported cost ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["osqp", "daqp"])
@pytest.mark.parametrize("terminal", [0.0, 0.5, 2.0])   # 0.5: its square, not twice it (2 · 2 = 2²)
def test_the_reported_cost_is_eq_32_at_the_plan_including_its_constant(backend: str, terminal: float) -> None:
    """``solution.cost`` is J(z*) of Eqs. (30)-(32), not the QP's objective without the terms that do not
    depend on z (dropping them leaves ``cost`` a number, often negative, and the plan unchanged)."""
    rng = np.random.default_rng(11)
    s = MpcSettings(horizon=6, terminal_weight=terminal, backend=backend)
    for _ in range(20):
        theta, y_now, y_past, u_past = random_case(rng, 5)
        w = MpcWeights(float(rng.choice([0.5, 1.0, 2.0])), float(rng.choice([0.0, 0.1, 1.0])))
        ref = y_now + float(rng.choice([-1.0, -0.01, 0.002, 0.3]))
        sol = Mpc(5, s, w).solve(theta, y_now, y_past, u_past, ref)
        assert sol.status == "solved" and sol.cost is not None
        j = Problem(s, w, theta, y_now, y_past, u_past, ref).cost(np.asarray(sol.z_m))
        assert sol.cost >= 0.0
        assert sol.cost == pytest.approx(j, rel=1e-7, abs=1e-15)


# --- the backends' answers judged by an independent oracle ------------------------------------------------------
@pytest.mark.parametrize(("n", "p", "count", "terminal"), [(5, 5, 60, 0.0), (2, 5, 40, 0.0), (5, 12, 30, 0.0),
                                                        (5, 6, 30, 0.5)])
@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_each_backend_answer_is_a_kkt_point_of_eqs_30_34(backend: str, n: int, p: int, count: int,
                                                         terminal: float) -> None:
    """Convex QP: z* is optimal iff it is feasible and -∇J(z*) is a non-negative combination of the normals of
    the bounds it touches. The gradient comes from this file's Eq. (29); the multipliers from NNLS. One case
    with a terminal weight of 1/2 (its square in the Hessian, not twice it)."""
    rng = np.random.default_rng(1000 * n + p)
    s = MpcSettings(horizon=p, backend=backend, terminal_weight=terminal)
    mpc = Mpc(n, s)
    active = 0
    for i in range(count):
        theta, y_now, y_past, u_past = random_case(rng, n)
        w = MpcWeights(float(rng.choice([1.0, 0.3, 2.0])), float(rng.choice([0.0, 0.01, 0.1, 0.4, 5.0])))
        ref = y_now + float(rng.choice([1e-4, 1e-3, 0.05, 1.0])) * float(rng.choice([-1, 1]))
        mpc.weights = w
        sol = mpc.solve(theta, y_now, y_past, u_past, ref)
        assert sol.status == "solved", (i, sol.notice)
        z = np.asarray(sol.z_m)
        qp = Problem(s, w, theta, y_now, y_past, u_past, ref)
        assert qp.feasible(z), i
        assert qp.kkt_residual(z) < 1e-6, (i, qp.kkt_residual(z))
        active += qp.kkt_residual(z, active_tol_m=-1.0) > 1e-3    # no bound listed: ∇J(z*) is not 0 there
    assert active >= count // 4                                   # bounds were binding in many cases


def test_the_oracle_has_teeth() -> None:
    """A plan moved off the optimum along a feasible direction fails the oracle's KKT test, and costs more."""
    rng = np.random.default_rng(2)
    s, w = MpcSettings(horizon=5), MpcWeights(1.0, 0.1)
    theta, y_now, y_past, u_past = random_case(rng, 5)
    u_past[:] = 0.0
    ref = y_now + 1e-3
    sol = Mpc(5, s, w).solve(theta, y_now, y_past, u_past, ref)
    qp = Problem(s, w, theta, y_now, y_past, u_past, ref)
    z = np.asarray(sol.z_m)
    assert qp.kkt_residual(z) < 1e-6
    worse = z * 0.9
    assert qp.feasible(worse) and qp.cost(worse) > qp.cost(z)
    assert qp.kkt_residual(worse) > 1e-3
    assert math.isfinite(qp.cost(z))


# --- survivors of the mutmut run (docs/testing.md), killed here -----------------------------------------------
def test_observe_predicts_and_reports_the_error_without_learning() -> None:
    est = RlsEstimator(RlsSettings(order=1, theta0=(0.5, 2.0)))
    theta, p = est.theta.copy(), est.P
    est.observe(np.array([0.4, 0.1]), 1.0)
    assert est.pred == pytest.approx(0.4) and est.err == pytest.approx(0.6) and est.notice is None
    np.testing.assert_array_equal(est.theta, theta)
    np.testing.assert_array_equal(est.P, p)
    assert (est.skipped, est.resets) == (0, 0)
    est.observe(np.array([0.4, 0.1]), math.nan)                  # a non-finite output: a prediction, no error
    assert est.pred == pytest.approx(0.4) and est.err is None
    est.observe(np.array([math.inf, 0.1]), 1.0)                  # a non-finite regressor: neither
    assert est.pred is None and est.err is None


def test_a_skipped_sample_keeps_its_finite_prediction() -> None:
    est = RlsEstimator(RlsSettings(order=1, theta0=(0.5, 2.0)))
    est.update(np.array([0.4, 0.1]), math.nan)
    assert est.pred == pytest.approx(0.4) and est.err is None and est.skipped == 1
    assert est.notice == "skipped non-finite sample"
    est.update(np.array([math.nan, 0.1]), 1.0)
    assert est.pred is None and est.err is None and est.skipped == 2


@pytest.mark.parametrize("every", [1, 2, 3, 7])
def test_the_rank_check_runs_exactly_every_check_every_updates(every: int) -> None:
    """Make the factor singular at the first update, then feed Ψ = 0 (which leaves S as it is): the reset
    comes at update ``every`` exactly, and the next one ``every`` updates after a fresh singular factor."""
    est = RlsEstimator(RlsSettings(order=1, p0=1e24, check_every=every))
    resets_at = []
    for k in range(1, 2 * every + 1):
        psi = np.array([1e10, 0.0]) if k in (1, every + 1) else np.zeros(2)
        est.update(psi, 0.0)
        if est.notice and "positive definite" in est.notice:
            resets_at.append(k)
    assert resets_at == [every, 2 * every] and est.resets == 2  # counted, each one


@pytest.mark.parametrize("terminal", [0.5, 1.0, 2.0])
def test_cost_of_a_plan_is_eq_32_with_any_terminal_weight(terminal: float) -> None:
    rng = np.random.default_rng(5)
    s, w = MpcSettings(horizon=6, terminal_weight=terminal), MpcWeights(1.3, 0.2)
    mpc = Mpc(5, s, w)
    theta, y_now, y_past, u_past = random_case(rng, 5)
    ref = y_now + 0.2
    mpc.build(theta, y_now, y_past, u_past, ref)
    qp = Problem(s, w, theta, y_now, y_past, u_past, ref)
    for _ in range(3):
        z = rng.uniform(-U_MAX, U_MAX, 6)
        assert mpc.cost(z) == pytest.approx(qp.cost(z), rel=1e-9)


@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_a_held_step_still_reports_the_solvers_effort(backend: str) -> None:
    """u(k-1) = 5.5 mm makes Eqs. (33)-(34) infeasible: held, with the solver's iterations and time kept."""
    sol = Mpc(5, MpcSettings(backend=backend)).solve(paper_fs_zoh().theta, 0.0, np.zeros(5), np.full(5, 0.0055),
                                                     0.5)
    assert sol.status == "held" and sol.cost is None
    assert sol.iters is not None and sol.iters > 0 and sol.solve_us is not None and sol.solve_us > 0.0


def test_a_trace_exactly_at_the_limit_is_kept_and_one_above_is_reset() -> None:
    """With λ = 1/4 and Ψ = 0, S doubles each update (1/sqrt(λ) = 2, exact in floating point): trace 2 · 4^k.
    At the limit (32, after 2 updates) nothing happens; past it (128), with regressors that excite nothing, P is
    reset to p0 I. (check_every = 1: the regressor window of the wind-up test is one sample, full at once.)"""
    for every in (1,):
        est = RlsEstimator(RlsSettings(order=1, p0=1.0, forgetting=0.25, trace_max=32.0, check_every=every))
        traces, resets = [], []
        for _ in range(3):
            est.update(np.zeros(2), 0.0)
            traces.append(est.cov_trace)
            resets.append(est.resets)
        assert traces[:2] == [8.0, 32.0] and resets == [0, 0, 1], every
        assert traces[2] == 2.0 and est.notice is not None and est.notice.startswith("covariance reset: trace")


def test_a_new_estimator_has_no_prediction_error_or_notice_yet() -> None:
    est = RlsEstimator(RlsSettings(order=2, theta0=(0.1, 0.2, 0.3, 0.4)))
    assert (est.pred, est.err, est.notice, est.skipped, est.resets) == (None, None, None, 0, 0)
    assert est.cov_trace == pytest.approx(4 * 1000.0)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"order": 0}, "order must be an int >= 1"),
    ({"order": 2.0}, "order must be an int >= 1"),
    ({"p0": 0.0}, "p0 must be finite and > 0"),
    ({"p0": -1.0}, "p0 must be finite and > 0"),
    ({"p0": math.inf}, "p0 must be finite and > 0"),
    ({"order": 2, "p0": 10.0, "trace_max": 40.0}, "trace_max must exceed the initial trace 40.0"),  # = 2n p0
    ({"trace_max": math.inf}, "trace_max must exceed"),
    ({"trace_max": math.nan}, "trace_max must exceed"),
    ({"order": 2, "theta0": (0.1, 0.2)}, "theta0 needs 4 values for order 2, got 2"),
    ({"order": 1, "theta0": (0.1, math.nan)}, "theta0 must be finite"),
    ({"excitation_tol": 0.0}, "excitation_tol must lie in (0, 1)"),
    ({"excitation_tol": 1.0}, "excitation_tol must lie in (0, 1)"),
    ({"forgetting": 0.0}, "forgetting factor must lie in (0, 1]"),
    ({"check_every": 0}, "check_every must be an int >= 1"),
])
def test_rls_settings_refuse_bad_values_and_say_which(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match="^" + re.escape(message)):   # the message itself, not inside another
        RlsSettings(**kwargs)
    RlsSettings(order=2, p0=10.0, trace_max=40.0 * (1 + 1e-12))  # just above the initial trace: fine


# --- the wind-up guard: when the regressor window is tested, and what it holds (docs/testing.md, run C) -------
# Every case below runs λ = 1/4 with p0 = 1 and regressors of size 2^-30 or 0: 1/sqrt(λ) = 2 exactly, and
# ΨᵀPΨ <= 2^-60 · 4^k is negligible next to λ, so trace(P) is 2n · 4^k after k updates (to round-off) and θ̂
# stays 0 (y = 0). The trace limit is passed from the first update on, so only the window decides a reset.
EPS = 2.0 ** -30


def _windup(order: int, every: int, **kwargs: float) -> RlsEstimator:
    return RlsEstimator(RlsSettings(order=order, p0=1.0, forgetting=0.25, trace_max=4.0 * order,
                                    check_every=every, **kwargs))


def _windup_resets(est: RlsEstimator, regressors: list[np.ndarray]) -> list[int]:
    """The updates (1-based) after which the wind-up guard reset P (checked to be p0 I)."""
    at = []
    for k, psi in enumerate(regressors, start=1):
        before = est.resets
        est.update(psi, 0.0)
        if est.resets > before:
            assert est.notice is not None and "without excitation" in est.notice, est.notice
            np.testing.assert_array_equal(est.P, np.eye(psi.size))
            at.append(k)
    return at


@pytest.mark.parametrize(("every", "resets_at"), [(1, [1, 2, 3, 4, 5, 6]), (2, [3, 6, 9]), (3, [4, 8, 12]),
                                                  (5, [6, 12])])
def test_windup_resets_after_a_full_window_of_unexciting_regressors_and_not_before(every: int,
                                                                                    resets_at: list[int]) -> None:
    """Ψ = 0 excites nothing. Counted from a reset (or the start), the window is tested at updates 1, W + 1,
    2W + 1, ... (W = ``check_every``) and only once it holds W regressors recorded since that reset: so the
    reset comes at update W + 1 (at update 1 for a window of one, full at once), and each reset starts the count
    again. Hand-counted: window 1: every update; 2: updates 3, 6, 9; 3: 4, 8, 12; 5: 6, 12."""
    est = _windup(1, every)
    n = resets_at[-1]
    assert _windup_resets(est, [np.zeros(2)] * n) == resets_at
    assert est.resets == len(resets_at)


@pytest.mark.parametrize(("before", "resets_at"), [(0, [4]), (1, [4]), (2, [7]), (3, [7])])
def test_the_windup_window_holds_only_regressors_seen_with_forgetting(before: int, resets_at: list[int]) -> None:
    """With λ = 1 P cannot wind up and no regressor enters the window. Switched to λ = 1/4 after ``before``
    updates (window of 3), the first reset needs 3 regressors seen with forgetting and comes at the first test
    after them (a test every 3 updates, at updates 1, 4, 7, ...): hand-counted, updates 4, 4, 7, 7."""
    est = RlsEstimator(RlsSettings(order=1, p0=1.0, forgetting=1.0, trace_max=4.0, check_every=3))
    for _ in range(before):
        est.update(np.zeros(2), 0.0)
    assert est.resets == 0 and est.cov_trace == 2.0
    est.set_forgetting(0.25)
    at = _windup_resets(est, [np.zeros(2)] * (resets_at[0] - before))
    assert [before + k for k in at] == resets_at


def _e(i: int, m: int, size: float = EPS) -> np.ndarray:
    v = np.zeros(m)
    v[i] = size
    return v


def test_the_windup_window_is_the_last_check_every_regressors() -> None:
    """Window of 3, order 1 (2 directions), tested after update 4 on updates 2-4. A second direction seen at
    update 2 keeps P; the same seen at update 1 only (out of the window by then) does not."""
    m = 2
    assert _windup_resets(_windup(1, 3), [_e(0, m), _e(1, m), _e(0, m), _e(0, m)]) == []
    assert _windup_resets(_windup(1, 3), [_e(1, m), _e(0, m), _e(0, m), _e(0, m)]) == [4]


def test_every_direction_must_be_excited_not_just_most() -> None:
    """Order 2 (4 directions), window of 4 tested after update 5 on updates 2-5: three directions of four
    (singular values sqrt(2)ε, ε, ε, 0) are not enough; all four are."""
    m = 4
    three = [_e(0, m), _e(0, m), _e(1, m), _e(2, m), _e(2, m)]
    four = [_e(3, m), _e(0, m), _e(1, m), _e(2, m), _e(3, m)]
    assert _windup_resets(_windup(2, 4), three) == [5]
    assert _windup_resets(_windup(2, 4), four) == []


@pytest.mark.parametrize(("small", "reset"), [(0.5, False), (0.5 * (1 - 2.0 ** -20), True), (0.25, True)])
def test_the_excitation_bound_is_inclusive_and_its_ratio_reported(small: float, reset: bool) -> None:
    """Window of 2 with singular values exactly ε and ``small`` · ε (diagonal rows; ε = 2^-30, so the ratio is
    exact), excitation_tol = 1/2: a ratio of exactly 1/2 is excited; just below it is not, and the notice
    reports the ratio σ_min/σ_max itself."""
    est = _windup(1, 2, excitation_tol=0.5)
    assert _windup_resets(est, [np.zeros(2), _e(1, 2, small * EPS), _e(0, 2)]) == ([3] if reset else [])
    if reset:
        assert est.notice is not None
        assert est.notice.endswith(f"(regressor σ_min/σ_max {small:.2g})")
        assert est.notice.startswith("covariance reset: trace 128 > 4 without excitation")


def test_an_unexcited_window_of_zeros_reports_a_ratio_of_zero() -> None:
    est = _windup(1, 1)
    est.update(np.zeros(2), 0.0)
    assert est.notice == "covariance reset: trace 8 > 4 without excitation (regressor σ_min/σ_max 0)"


def test_an_overflowing_covariance_is_reset_counted_and_reported() -> None:
    """λ = 1e-300 multiplies S by 1e150 per update: after two, S = 1e300 I is finite but trace(P) = ‖S‖²_F
    overflows. P goes back to p0 I, counted as a reset, with its own notice; θ̂ (finite) is kept."""
    est = RlsEstimator(RlsSettings(order=1, p0=1.0, theta0=(0.5, 0.25), forgetting=1e-300))
    est.update(np.zeros(2), 0.0)
    assert est.resets == 0 and est.cov_trace == pytest.approx(2e300)
    est.update(np.zeros(2), 0.0)
    assert est.resets == 1 and est.theta_resets == 0
    assert est.notice == "covariance reset: non-finite"
    np.testing.assert_array_equal(est.P, np.eye(2))
    np.testing.assert_array_equal(est.theta, (0.5, 0.25))


# --- MPC settings and weights refuse bad values with their own message (docs/testing.md, run C) ---------------
@pytest.mark.parametrize(("kwargs", "message"), [
    ({"horizon": 0}, "horizon must be an int >= 1, got 0"),
    ({"horizon": 2.0}, "horizon must be an int >= 1, got 2.0"),
    ({"s1_rad": 0.0}, "s1_rad must be finite and > 0, got 0.0"),
    ({"s2_m": math.inf}, "s2_m must be finite and > 0, got inf"),
    ({"u_max_m": -1.0}, "u_max_m must be finite and > 0, got -1.0"),
    ({"du_max_m": math.nan}, "du_max_m must be finite and > 0, got nan"),
    ({"blocks": ()}, "blocks must be positive ints, got ()"),
    ({"blocks": (2, 0)}, "blocks must be positive ints, got (2, 0)"),
    ({"blocks": (2, 1.0)}, "blocks must be positive ints, got (2, 1.0)"),
    ({"horizon": 5, "blocks": (3, 3)}, "blocks sum to 6 > horizon 5"),
    ({"terminal_weight": -0.5}, "terminal_weight must be finite and >= 0, got -0.5"),
    ({"terminal_weight": math.inf}, "terminal_weight must be finite and >= 0, got inf"),
    ({"backend": "cvxpy"}, "backend 'cvxpy' is not offered: at these scales its answers are not exact "
                           "(docs/control.md, Backends); use 'daqp' (default) or 'osqp'"),
])
def test_mpc_settings_refuse_bad_values_and_say_which(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        MpcSettings(**kwargs)


def test_mpc_settings_accept_their_smallest_values() -> None:
    """Each bound is inclusive where the message says >= (a horizon of 1, blocks that fill it, no terminal)."""
    assert MpcSettings(horizon=1).n_decisions == 1
    assert MpcSettings(horizon=5, blocks=(2, 3)).n_decisions == 2
    assert MpcSettings(horizon=5, blocks=(1,)).n_decisions == 1
    assert MpcSettings(terminal_weight=0.0).terminal_weight == 0.0
    tiny = MpcSettings(s1_rad=1e-300, s2_m=1e-300, u_max_m=1e-300, du_max_m=1e-300)
    assert tiny.u_max_m == 1e-300


@pytest.mark.parametrize(("w1", "w2", "message"), [
    (True, 0.1, "w1 must be a number, got True"),
    (1.0, "0.1", "w2 must be a number, got '0.1'"),
    (-1.0, 0.1, "w1 must be finite and >= 0, got -1.0"),
    (1.0, math.nan, "w2 must be finite and >= 0, got nan"),
    (0.0, 0.0, "w1 and w2 cannot both be zero"),
])
def test_mpc_weights_refuse_bad_values_and_say_which(w1: object, w2: object, message: str) -> None:
    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        MpcWeights(w1, w2)  # type: ignore[arg-type]
    assert MpcWeights(0.0, 0.1) == MpcWeights(0.0, 0.1) and MpcWeights(2, 0).w1 == 2


def test_blocked_moves_ramp_within_each_block_from_the_last_input() -> None:
    """Move blocking (blocks 2 and 3 of a horizon of 5): decision x_j is the step of u in block j, so
    u(k+i) = u(k-1) + [a, 2a, 2a + b, 2a + 2b, 2a + 3b] for x = (a, b), by hand."""
    mpc = Mpc(5, MpcSettings(horizon=5, blocks=(2, 3)))
    u_past = np.array([0.001, 0.0, 0.0, 0.0, 0.0])               # u(k-1) = 1 mm
    mpc.build(paper_fs_zoh().theta, 0.0, np.zeros(5), u_past, 0.1)
    a, b = 1e-4, -2e-5
    np.testing.assert_allclose(mpc.inputs(np.array([a, b])),
                               0.001 + np.array([a, 2 * a, 2 * a + b, 2 * a + 2 * b, 2 * a + 3 * b]), rtol=1e-12)


def test_an_exception_inside_a_step_holds_the_last_input_and_names_it() -> None:
    """A θ of the wrong length makes the build raise: the step holds u(k-1) (the first of ``u_past``) and the
    notice names the exception; without a readable u(k-1) it holds NaN (the autopilot keeps its own)."""
    mpc = Mpc(5, MpcSettings())
    u_past = np.array([0.0012, 0.0011, 0.0, 0.0, 0.0])
    sol = mpc.solve(np.zeros(3), 0.0, np.zeros(5), u_past, 0.5)
    assert sol.status == "held" and sol.u_m == 0.0012 and type(sol.u_m) is float
    assert sol.notice is not None and sol.notice.startswith("mpc step failed: ValueError: ")
    sol = mpc.solve(np.zeros(3), 0.0, np.zeros(5), np.array([]), 0.5)
    assert sol.status == "held" and math.isnan(sol.u_m)
    assert sol.notice is not None and sol.notice.startswith("mpc step failed: ")


def test_an_mpc_without_settings_or_weights_takes_the_defaults() -> None:
    mpc = Mpc(5)
    assert mpc.settings == MpcSettings() and mpc.weights == MpcWeights()
    sol = mpc.solve(paper_fs_zoh().theta, 0.0, np.zeros(5), np.zeros(5), 0.01)
    assert sol.status == "solved"


def test_a_degenerate_or_non_finite_qp_holds_the_last_input_and_says_which() -> None:
    """θ = 0 with w2 = 0: no input moves the cost, the Hessian is zero; a NaN in θ: non-finite data. Both hold
    u(k-1) with their own notice (neither reaches a solver)."""
    u_past = np.array([0.0007, 0.0, 0.0, 0.0, 0.0])
    sol = Mpc(5, MpcSettings(), MpcWeights(1.0, 0.0)).solve(np.zeros(10), 0.0, np.zeros(5), u_past, 0.3)
    assert (sol.status, sol.u_m, sol.notice) == ("held", 0.0007, "degenerate QP: zero Hessian")
    theta = paper_fs_zoh().theta.copy()
    theta[7] = math.nan
    sol = Mpc(5, MpcSettings()).solve(theta, 0.0, np.zeros(5), u_past, 0.3)
    assert (sol.status, sol.u_m, sol.notice) == ("held", 0.0007, "non-finite QP data")
