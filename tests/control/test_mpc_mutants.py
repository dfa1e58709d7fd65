"""Tests written against survivors of mutmut on control/mpc.py (docs/testing.md, run D).

Each judges ``Mpc`` by something it does not compute itself: the exact reference of Eqs. (29)-(34)
(tests/mpc_reference.py), a projection worked out by hand, or the documented reason of a hold.
"""

from __future__ import annotations

import math

import mpc_reference as reference
import numpy as np
import pytest

from control.arx import paper_fs_zoh
from control.mpc import X_SCALE_M, Mpc, MpcSettings, MpcWeights

THETA = np.array(paper_fs_zoh().theta)
N = 5


def _u_past(u_prev_m: float) -> np.ndarray:
    return np.r_[u_prev_m, np.zeros(N - 1)]


# --- the reason of a hold: no feasible point, or no certified optimum ------------------------------------------
def _singular_theta() -> np.ndarray:
    """b1 = 0 and only b2 left: y(k+p) does not depend on u(k+p-1), so with w2 = 0 the Hessian has a zero
    row and column exactly (no Cholesky, no LU): OSQP's answer cannot be certified, nor the fallback's."""
    th = THETA.copy()
    th[N] = 0.0
    th[N + 2:] = 0.0
    return th


def test_a_hold_from_a_feasible_point_says_no_certified_optimum() -> None:
    """Holding u(k-1) is feasible here, exactly at the upper bound of Eq. (33) (the hold point touches it): the
    reason is the optimum, not feasibility. (u(k+4) does not enter the cost, so the optimum is not unique: the
    fallback's last working set leaves it free and its final KKT solve is singular.)"""
    mpc = Mpc(N, MpcSettings(backend="osqp"), MpcWeights(1.0, 0.0))
    sol = mpc.solve(_singular_theta(), 0.0, np.zeros(N), _u_past(0.005), 0.3)
    assert sol.status == "held" and sol.u_m == 0.005
    assert sol.notice is not None and sol.notice.endswith("; exact fallback: no certified optimum"), sol.notice


@pytest.mark.parametrize("u_prev", [-0.005, 0.001])
def test_the_fallback_finds_an_optimum_where_one_input_is_free(u_prev: float) -> None:
    """The same singular Hessian from two other hold points: the fallback goes down the zero-curvature
    directions (``control.qp._singular_step``) to a working set that pins u(k+4) too, and certifies an optimum
    there: one of many (u(k+4) is free), of the cost DAQP's reaches. These used to hold like the case above."""
    mpc = Mpc(N, MpcSettings(backend="osqp"), MpcWeights(1.0, 0.0))
    sol = mpc.solve(_singular_theta(), 0.0, np.zeros(N), _u_past(u_prev), 0.3)
    assert sol.status == "solved", sol.notice
    assert sol.notice is not None and sol.notice.endswith("solved by the exact fallback")
    ref = Mpc(N, MpcSettings(backend="daqp"), MpcWeights(1.0, 0.0))
    want = ref.solve(_singular_theta(), 0.0, np.zeros(N), _u_past(u_prev), 0.3)
    assert want.status == "solved" and want.cost is not None and sol.cost is not None
    assert abs(sol.cost - want.cost) <= 1e-14 * want.cost
    np.testing.assert_allclose(sol.z_m[:4], want.z_m[:4], rtol=0, atol=1e-12)


@pytest.mark.parametrize("u_prev", [0.0055, -0.0055])
def test_a_hold_beyond_either_bound_says_no_feasible_point(u_prev: float) -> None:
    """|u(k-1)| = 5.5 mm: Eq. (33) and Eq. (34) cannot both hold for u(k), on the upper side or the lower."""
    mpc = Mpc(N, MpcSettings(backend="osqp"), MpcWeights(1.0, 0.0))
    sol = mpc.solve(_singular_theta(), 0.0, np.zeros(N), _u_past(u_prev), 0.3)
    assert sol.status == "held" and sol.u_m == u_prev
    assert sol.notice is not None
    assert sol.notice.endswith(f"; exact fallback: no feasible point (u(k-1) = {u_prev:.6g} m, bounds ±0.005 m)")



@pytest.mark.parametrize("u_prev", [0.005100000000099999, -0.005100000000099999])
def test_a_hold_point_exactly_the_tolerance_beyond_the_first_move_bound_is_feasible(u_prev: float) -> None:
    """Feasible means within ``FEAS_TOL_MM`` of every bound, inclusive (as the certificates and the fallback
    read it). These u(k-1) (found by stepping one ulp at a time from 5.1000000001 mm) put the hold point, u
    clipped to ±5 mm, exactly FEAS_TOL_MM beyond the first move's bound, u(k-1) ∓ 0.1 mm, in floating point:
    still feasible, so the fallback starts from it. From +5 mm it holds for the reason of the optimum (not
    unique: ``test_a_hold_from_a_feasible_point_says_no_certified_optimum``); from -5 mm it solves the step
    (``test_the_fallback_finds_an_optimum_where_one_input_is_free``), which it could not from an infeasible
    start."""
    from control.mpc_solvers import FEAS_TOL_MM

    mpc = Mpc(N, MpcSettings(backend="osqp"), MpcWeights(1.0, 0.0))
    sol = mpc.solve(_singular_theta(), 0.0, np.zeros(N), _u_past(u_prev), 0.3)
    first_move = mpc.A_con.shape[0] // 2                      # rows: 5 of Eq. (33), then 5 of Eq. (34)
    hold_mm = mpc.A_con[first_move] @ np.full(N, math.copysign(5.0, u_prev))
    beyond = mpc._los[first_move] - FEAS_TOL_MM if u_prev > 0 else mpc._his[first_move] + FEAS_TOL_MM
    assert hold_mm == beyond                                   # the case: exactly at the tolerance
    assert sol.notice is not None
    if u_prev > 0:
        assert sol.status == "held" and sol.u_m == u_prev
        assert sol.notice.endswith("; exact fallback: no certified optimum"), sol.notice
    else:
        assert sol.status == "solved" and sol.notice.endswith("solved by the exact fallback"), sol.notice


# --- Eq. (32) of an absurd plan -------------------------------------------------------------------------------
def test_the_cost_of_a_plan_whose_residuals_overflow_is_infinite() -> None:
    """Without a terminal weight the cost is the two sums of Eq. (32): +inf when they overflow, not an error
    and not NaN."""
    mpc = Mpc(N, MpcSettings(), MpcWeights(1.0, 0.1))
    mpc.build(THETA, 0.0, np.zeros(N), np.zeros(N), 0.1)
    with np.errstate(over="ignore"):
        assert mpc.cost(np.full(5, 1e300)) == math.inf


# --- Eq. (41) as a map (Mpc.linear_term) with a small Hessian ---------------------------------------------------
def test_the_linear_term_map_gives_eq_43_also_when_the_hessian_trace_is_below_one() -> None:
    """b halved and w2 = 0: trace(H) is below 1 in the normalized weights. ``x* = -H⁻¹ (Q c_y + d u(k-1))``
    from ``scaled_qp`` and ``linear_term`` (c_y = ``outputs(0)`` - r) is the exact reference's optimum of a
    step where no bound binds."""
    th = THETA.copy()
    th[N:] *= 0.5
    y_hist, u_prev, ref = np.full(N, 0.2), 1e-6, 0.2 + 1e-7
    case = reference.Case(th, y_hist, _u_past(u_prev), ref, 1.0, 0.0)
    ans = reference.solve(case)
    assert ans.active == 0
    mpc = Mpc(N, MpcSettings(), MpcWeights(1.0, 0.0))
    mpc.build(th, 0.2, y_hist[1:], _u_past(u_prev), ref)
    H, f, _, _ = mpc.scaled_qp()
    Q, d = mpc.linear_term()
    x = -np.linalg.solve(H, Q @ (mpc.outputs(np.zeros(N)) - ref) + d * u_prev)
    np.testing.assert_allclose(x * X_SCALE_M, ans.u_m, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(Q @ (mpc.outputs(np.zeros(N)) - ref) + d * u_prev, f, rtol=1e-12)


# --- OSQP's feasibility certificate (Mpc.solve_scaled): an answer just outside a bound is never returned --------
def _bounds_mm(u_prev_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (33)-(34) of the paper's structure (p = 5, no blocking) in solver units (mm), written out: five box
    rows |u(k+i)| <= 5, the first move against u(k-1), then four moves |u(k+i) - u(k+i-1)| <= 0.1."""
    lo = np.r_[np.full(5, -5.0), -0.1 + u_prev_mm, np.full(4, -0.1)]
    hi = np.r_[np.full(5, 5.0), 0.1 + u_prev_mm, np.full(4, 0.1)]
    return lo, hi


def _rows_mm(x: np.ndarray) -> np.ndarray:
    """The rows of Eqs. (33)-(34) at x, as ``_bounds_mm`` bounds them."""
    return np.r_[x, x[0], np.diff(x)]


EPS_MM = 1e-8       # a violation far above the certificate's tolerance (1e-10 mm), far below OSQP's own (1e-5)


def _projection_cases() -> list[tuple[str, float, np.ndarray, np.ndarray]]:
    """(name, u(k-1) mm, target t, the projection of t onto the bounds by hand). With H = I and f = -t the QP
    is the Euclidean projection of t; each t violates one bound by EPS_MM and leaves every other slack, so the
    answer moves t onto that bound along the row's normal: a box row sets its entry to the bound; a move row
    x_i - x_{i-1} <= 0.1 takes EPS/2 off x_i and puts EPS/2 on x_{i-1}."""
    e = EPS_MM
    cases = []
    t = np.array([3.1 + e, 3.1 + e, 3.1 + e, 3.1 + e, 3.1 + e])           # first move, above u(k-1) + 0.1
    cases.append(("first move up", 3.0, t, np.r_[3.1, t[1:]]))
    t = np.array([2.9 - e, 2.9 - e, 2.9 - e, 2.9 - e, 2.9 - e])           # first move, below u(k-1) - 0.1
    cases.append(("first move down", 3.0, t, np.r_[2.9, t[1:]]))
    t = np.array([4.9, 5.0 + e, 5.0, 4.95, 4.9])                          # a box row above 5
    cases.append(("box up", 4.9, t, np.array([4.9, 5.0, 5.0, 4.95, 4.9])))
    t = np.array([-4.9, -4.95, -5.0 - e, -4.95, -4.9])                    # a box row below -5
    cases.append(("box down", -4.9, t, np.array([-4.9, -4.95, -5.0, -4.95, -4.9])))
    t = np.array([1.0, 1.05, 1.15 + e, 1.2, 1.25])                        # a later move above 0.1
    cases.append(("move up", 1.0, t, np.array([1.0, 1.05 + e / 2, 1.15 + e / 2, 1.2, 1.25])))
    t = np.array([-1.0, -1.05, -1.15 - e, -1.2, -1.25])                   # a later move below -0.1
    cases.append(("move down", -1.0, t, np.array([-1.0, -1.05 - e / 2, -1.15 - e / 2, -1.2, -1.25])))
    # the first move near u(k-1) = 0, where a centre of the wrong size (or none) still lies near the right one
    for u_prev, bound, sign in ((0.05, -0.05, -1), (-0.05, 0.05, 1), (0.05, 0.15, 1), (-0.05, -0.15, -1),
                                (0.15, 0.05, -1)):          # the last: every input small, |t| < 0.05
        t = np.full(5, bound + sign * e)
        cases.append((f"first move {'up' if sign > 0 else 'down'} to {bound} from {u_prev}", u_prev, t,
                      np.r_[bound, t[1:]]))
    return cases


@pytest.mark.parametrize(("name", "u_prev_mm", "t", "want"), _projection_cases(), ids=lambda v: v
                         if isinstance(v, str) else "")
def test_osqp_never_returns_a_point_just_outside_a_bound(name: str, u_prev_mm: float, t: np.ndarray,
                                                         want: np.ndarray) -> None:
    """OSQP stops at 1e-5 with multipliers too small to show the bound: its unconstrained candidate lies
    EPS_MM outside, and only the feasibility certificate (``|A_c x - c_c| <= 1``, rows scaled by their
    half-width plus the tolerance) can refuse it. The answer must be the exact projection, on the bound."""
    mpc = Mpc(N, MpcSettings(backend="osqp"))
    mpc.build(THETA, 0.0, np.zeros(N), _u_past(u_prev_mm * X_SCALE_M), 0.1)   # the certificate's centres
    lo, hi = _bounds_mm(u_prev_mm)
    ok, x, _, _, why = mpc.solve_scaled(np.asfortranarray(np.eye(5)), -t, lo, hi)
    assert ok and x is not None, why
    np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-12)
    rows = _rows_mm(x)
    assert np.all(rows <= hi + 1e-10) and np.all(rows >= lo - 1e-10)



@pytest.mark.parametrize(("u_prev_mm", "side", "scale", "moves"), [
    (0.15, -1.0, 10.0, (0.0, 0.0, 0.0, 0.0)),       # down to 0.05 mm: every input small
    (-0.15, 1.0, 0.1, (0.0, 0.0, 0.0, 0.0)),        # up to -0.05 mm
    (0.05, 1.0, 10.0, (0.04, 0.01, 0.01, -0.04)),   # up to 0.15 mm from 0.05 mm, then a few moves
])
def test_osqp_never_returns_a_point_just_outside_the_first_move_bound_near_zero(
        u_prev_mm: float, side: float, scale: float, moves: tuple[float, ...]) -> None:
    """The first move's bound near u(k-1) ≈ 0, where a certificate with the centres or the half-widths of the
    wrong size still accepts the point: the target t lies EPS_MM beyond u(k-1) ± 0.1 mm (the later moves and
    |u| <= 5 slack), and H = scale · I, f = -scale · t is the projection of t scaled. OSQP's multipliers are
    within its absolute tolerance, so the scale decides whether they look zero beside max|f| (the fast path,
    where only feasibility certifies). The answer is the projection by hand: t with its first entry on the
    bound."""
    bound = u_prev_mm + side * 0.1
    t = np.r_[0.0, np.cumsum(moves)] + bound + side * EPS_MM
    mpc = Mpc(N, MpcSettings(backend="osqp"))
    mpc.build(THETA, 0.0, np.zeros(N), _u_past(u_prev_mm * X_SCALE_M), 0.1)
    lo, hi = _bounds_mm(u_prev_mm)
    ok, x, _, _, why = mpc.solve_scaled(np.asfortranarray(scale * np.eye(5)), -scale * t, lo, hi)
    assert ok and x is not None, why
    np.testing.assert_allclose(x, np.r_[bound, t[1:]], rtol=0.0, atol=1e-12)


def test_osqp_certifies_against_the_bounds_it_is_given_not_the_last_ones() -> None:
    """``solve_scaled`` after a build and a solve at u(k-1) = 3.05 mm, then at 3 mm: a target EPS_MM above the
    first move's bound at 3 mm lies inside the bounds at 3.05 mm. Certified against the bounds of the call,
    the answer is on the bound; against the earlier ones it would be the target itself."""
    mpc = Mpc(N, MpcSettings(backend="osqp"))
    mpc.build(THETA, 0.0, np.zeros(N), _u_past(3.05e-3), 0.1)
    H, t = np.asfortranarray(np.eye(5)), np.full(5, 3.1 + EPS_MM)
    ok, x, _, _, _ = mpc.solve_scaled(H, -t, *_bounds_mm(3.05))
    assert ok and x is not None
    np.testing.assert_allclose(x, t, rtol=0.0, atol=1e-12)                  # inside: the target
    ok, x, _, _, _ = mpc.solve_scaled(H, -t, *_bounds_mm(3.0))
    assert ok and x is not None
    np.testing.assert_allclose(x, np.r_[3.1, t[1:]], rtol=0.0, atol=1e-12)  # outside: on the bound


@pytest.mark.parametrize("blocks", [None, (1, 2, 2), (1, 1, 1, 1, 1)])
@pytest.mark.parametrize("direction", [1.0, -1.0])
@pytest.mark.parametrize("u_prev", [0.0, 5e-5, -5e-5, 4.95e-3, -4.95e-3])
@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_a_step_whose_unconstrained_optimum_is_just_outside_a_bound_gives_the_exact_optimum(
        backend: str, blocks: tuple[int, ...] | None, u_prev: float, direction: float) -> None:
    """The reference r (above or below y(k)) is chosen so that Eq. (43)'s optimum (affine in r) crosses the
    first bound it meets by 1e-11 m (1e-8 mm): OSQP's multipliers do not show that bound, so the certificate
    must refuse the unconstrained point; the plan is then the exact reference's, inside Eqs. (33)-(34), the
    command is not clipped, and no notice comes with it (the backend solved it, not the fallback). For OSQP the
    bounds' centres are those ``build`` sets from u(k-1) (with move blocking every box row shifts with it,
    without it the first move only; five shifted rows are updated as one vector); u(k-1) = ±0.05 mm puts the
    point inside the bounds of u(k-1) = 0 or of -u(k-1), and ±4.95 mm makes a box bound the first one met."""
    y_hist = np.zeros(N)
    mpc = Mpc(N, MpcSettings(blocks=blocks, backend=backend), MpcWeights(1.0, 0.1))

    def margins(ref: float) -> np.ndarray:          # A x* - hi and lo - A x*, m: positive means outside
        mpc.build(THETA, 0.0, y_hist[1:], _u_past(u_prev), ref)
        ax = mpc.A_con @ mpc.unconstrained()
        return np.r_[ax - mpc.hi, mpc.lo - ax]

    v0, v1 = margins(0.0), margins(direction * 1e-3)
    slope = (v1 - v0) / 1e-3                        # per unit of |r|
    first = np.where(slope > 0, -v0 / np.where(slope > 0, slope, 1.0), np.inf)
    i = int(np.argmin(first))
    ref = direction * float(first[i] + 1e-11 / slope[i])
    assert margins(ref)[i] == pytest.approx(1e-11, rel=1e-3)           # outside by 1e-11 m, one bound only
    assert np.sum(margins(ref) > -1e-9) == 1
    case = reference.Case(THETA, y_hist, _u_past(u_prev), ref, 1.0, 0.1, blocks=blocks)
    ans = reference.solve(case)
    sol = mpc.solve(THETA, 0.0, y_hist[1:], _u_past(u_prev), ref)
    assert sol.status == "solved" and sol.notice is None, sol.notice
    np.testing.assert_allclose(sol.z_m, ans.u_m, rtol=0.0, atol=1e-13)
    z = np.asarray(sol.z_m)
    assert np.max(np.abs(z)) <= 0.005 + 1e-15
    assert np.max(np.abs(np.diff(np.r_[u_prev, z]))) <= 1e-4 + 1e-15


# --- the scale of the QP: it changes no answer ------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_without_input_effect_move_suppression_alone_holds_the_input_and_is_solved(backend: str) -> None:
    """b = 0: no input moves y, the terminal row of G is zero, and only Eq. (31) depends on the plan. With
    w2 > 0 (and a terminal weight) the Hessian is w_Δu² FᵀF, not zero: solved, every planned input u(k-1),
    as the exact reference says."""
    th = np.r_[THETA[:N], np.zeros(N)]
    u_prev, ref = 1.5e-3, 0.4
    mpc = Mpc(N, MpcSettings(terminal_weight=2.0, backend=backend), MpcWeights(1.0, 0.1))
    sol = mpc.solve(th, 0.1, np.full(N - 1, 0.1), _u_past(u_prev), ref)
    assert sol.status == "solved", sol.notice
    ans = reference.solve(reference.Case(th, np.full(N, 0.1), _u_past(u_prev), ref, 1.0, 0.1,
                                         terminal_weight=2.0))
    np.testing.assert_allclose(ans.u_m, u_prev, rtol=1e-12)
    np.testing.assert_allclose(sol.z_m, ans.u_m, rtol=0.0, atol=1e-15)
    assert sol.cost == pytest.approx(ans.cost, rel=1e-12)


@pytest.mark.parametrize("weights", [(1.0, 0.001), (0.01, 0.0), (1e-3, 1e-4)])
def test_h_and_f_give_eq_43_whatever_the_size_of_the_weights(weights: tuple[float, float]) -> None:
    """``Mpc.H`` and ``Mpc.f`` (SI units) are Eq. (40) for the true weights, also when the weights are small
    (the solver works with them normalized): ``unconstrained()`` = -H⁻¹f is the exact reference's optimum of a
    step where no bound binds."""
    y_hist, u_prev, ref = np.full(N, 0.2), 1e-6, 0.2 + 1e-7
    case = reference.Case(THETA, y_hist, _u_past(u_prev), ref, *weights)
    ans = reference.solve(case)
    assert ans.active == 0
    mpc = Mpc(N, MpcSettings(), MpcWeights(*weights))
    mpc.build(THETA, 0.2, y_hist[1:], _u_past(u_prev), ref)
    np.testing.assert_allclose(mpc.unconstrained(), ans.u_m, rtol=0.0, atol=1e-13)   # m
    z = np.asarray(ans.u_m)
    # Eq. (40): J(z) = zᵀHz + 2fᵀz + const (SI): the cost's change from z to 2z, by the reference's Eq. (32)
    dj = reference.cost_eq32(case, 2 * z) - reference.cost_eq32(case, z)
    assert float(3 * z @ mpc.H @ z + 2 * mpc.f @ z) == pytest.approx(dj, rel=1e-7)


# --- a backend that raises: the exact fallback, not a hold ------------------------------------------------------
class _RaisesOnce:
    """The MPC's own backend object, unchanged, except that its next ``solve`` raises (as a solver's own
    arithmetic on absurd data might): a fault injected around the real backend, not a stand-in for it."""

    def __init__(self, backend: object) -> None:
        self._backend, self.raised = backend, False

    def solve(self, *args: np.ndarray) -> tuple:
        if not self.raised:
            self.raised = True
            raise FloatingPointError("injected")
        return self._backend.solve(*args)                     # type: ignore[attr-defined, no-any-return]


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_a_backend_that_raises_is_followed_by_the_exact_fallback(backend: str) -> None:
    """A backend that gives up or raises is followed by the exact active-set solve (the module's docstring): the
    step is solved, with the exception named in the notice, and its plan is the exact reference's; the next step
    is the backend's own again."""
    mpc = Mpc(N, MpcSettings(backend=backend), MpcWeights(1.0, 0.1))
    u_prev, ref = 4.95e-3, 0.4                                  # the plan runs into the bound: active rows
    mpc._backend = _RaisesOnce(mpc._backend)
    want = reference.solve(reference.Case(THETA, np.full(N, 0.1), _u_past(u_prev), ref, 1.0, 0.1))
    for notice in (f"{backend}: FloatingPointError('injected'); solved by the exact fallback", None):
        sol = mpc.solve(THETA, 0.1, np.full(N - 1, 0.1), _u_past(u_prev), ref)
        assert (sol.status, sol.notice) == ("solved", notice)
        np.testing.assert_allclose(sol.z_m, want.u_m, rtol=0.0, atol=1e-15)
        assert sol.cost == pytest.approx(want.cost, rel=1e-9)


# --- Eq. (32) of a solved step whose prediction overflows it ------------------------------------------------
@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_a_solved_step_whose_residuals_overflow_reports_an_infinite_cost(backend: str) -> None:
    """b = 0 (θ = [-a₁, b₁] = [1, 0]): no input moves y, G = 0, and the QP (move suppression alone) is solved,
    holding u(k-1); the prediction is y(k) = 1e155 rad all along, whose squared residual overflows. The step is
    solved and its cost, Eq. (32) summed from its residuals, is +inf: not an error, not a hold."""
    mpc = Mpc(1, MpcSettings(backend=backend), MpcWeights(1.0, 0.1))
    sol = mpc.solve(np.array([1.0, 0.0]), 1e155, np.zeros(1), np.zeros(1), 0.0)
    assert (sol.status, sol.notice, sol.u_m, sol.cost) == ("solved", None, 0.0, math.inf)
    assert sol.y_rad == (1e155,) * 5
