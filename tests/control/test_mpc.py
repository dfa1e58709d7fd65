"""MPC, Eqs. (29)-(43): closed-form prediction and QP matrices, every backend against an exact reference, bounds.

The reference (tests/mpc_reference.py) is the problem written from Eqs. (29)-(34) alone and solved by its own
active-set method, KKT-certified; it never reads the backend's matrices.
"""

from __future__ import annotations

import math

import mpc_reference as reference
import numpy as np
import pytest
from cvxpy_mpc import CvxpyProblem
from hypothesis import given, settings
from hypothesis import strategies as st

from control.arx import TABLE4_THETA, ArxModel, paper_fs_zoh
from control.autopilot import AutopilotConfig
from control.mpc import BACKENDS, Mpc, MpcSettings, MpcSolution, MpcWeights, Predictor

U_MAX, DU_MAX = 0.005, 1e-4


def _simulate_eq29(theta: np.ndarray, y_hist: list[float], u_hist: list[float], z: np.ndarray) -> np.ndarray:
    """Eq. (29) step by step. ``y_hist = [y(k), y(k-1), …]``, ``u_hist = [u(k-1), u(k-2), …]``."""
    n = theta.size // 2
    a, b = -theta[:n], theta[n:]
    ys, us = list(y_hist), list(u_hist)
    out = []
    for zi in z:
        us = [float(zi), *us]
        y = sum(b[j] * us[j] for j in range(n)) - sum(a[j] * ys[j] for j in range(n))
        out.append(y)
        ys = [y, *ys]
    return np.array(out)


def random_case(rng: np.random.Generator, n: int) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    base = paper_fs_zoh().theta if n == 5 else ArxModel(a=(-1.6, 0.64), b=(-0.1, -0.05)).theta
    if n == 5 and rng.random() < 0.3:
        base = np.asarray(TABLE4_THETA)
    theta = base.copy()
    theta[:n] += rng.normal(0, 0.02, n)
    theta[n:] *= 1 + rng.normal(0, 0.3, n)
    y_now = float(rng.normal(0, 1.0))
    y_past = y_now + np.cumsum(rng.normal(0, 0.01, n))
    u_past = np.clip(rng.uniform(-U_MAX, U_MAX) + np.cumsum(rng.normal(0, DU_MAX, n)), -U_MAX, U_MAX)
    return theta, y_now, y_past, u_past


@pytest.mark.parametrize(("n", "p"), [(1, 1), (2, 5), (5, 5), (5, 12), (3, 2)])
def test_prediction_matches_step_by_step_eq29(n: int, p: int) -> None:
    rng = np.random.default_rng(10 * n + p)
    for _ in range(5):
        theta = rng.normal(0, 0.5, 2 * n)
        y_hist = list(rng.normal(size=n))                 # y(k) … y(k-n+1)
        u_hist = list(rng.normal(size=n))                 # u(k-1) … u(k-n)
        past = np.r_[y_hist, u_hist[:n - 1]]
        pr = Predictor(n, p)
        pr.build(theta, past)
        z = rng.normal(size=p)
        np.testing.assert_allclose(pr.G @ z + pr.y_free, _simulate_eq29(theta, y_hist, u_hist, z),
                                   rtol=1e-12, atol=1e-12)


def test_e_matrix_is_minus_step_response() -> None:
    """Eq. (35) with E = -G: E11 = -b1 (the text's 'E11 = a1' swaps a and b), E21 = -(b2 - a1 b1)."""
    m = paper_fs_zoh()
    pr = Predictor(5, 5)
    pr.build(m.theta, np.zeros(9))
    a, b = m.a, m.b
    assert pr.G[0, 0] == pytest.approx(b[0])
    assert pr.G[1, 0] == pytest.approx(b[1] - a[0] * b[0])
    assert np.all(np.triu(pr.G, 1) == 0.0)
    np.testing.assert_allclose(np.diag(pr.G), b[0])       # Toeplitz


def _direct_cost(mpc: Mpc, theta: np.ndarray, y_now: float, y_past: np.ndarray, u_past: np.ndarray,
                 ref: float, z: np.ndarray) -> float:
    """Eqs. (30)-(32) evaluated from a step-by-step prediction (the first move against u(k-1))."""
    s, w = mpc.settings, mpc.weights
    n = theta.size // 2
    y = _simulate_eq29(theta, [y_now, *y_past[:n - 1]], list(u_past), z)
    du = np.diff(np.r_[u_past[0], z])
    j = float(np.sum((w.w1 * (ref - y) / s.s1_rad) ** 2) + np.sum((w.w2 * du / s.s2_m) ** 2))
    j += float((w.w1 * s.terminal_weight * (ref - y[-1]) / s.s1_rad) ** 2)
    return j


@pytest.mark.parametrize("blocks", [None, (1, 2, 3)])
@pytest.mark.parametrize("terminal", [0.0, 3.0])
def test_h_and_f_reproduce_the_cost(blocks: tuple[int, ...] | None, terminal: float) -> None:
    """J(z) - J(0-decision) = xᵀHx + 2fᵀx (Eq. 40) with H, f from the closed form."""
    rng = np.random.default_rng(3)
    p = 8
    mpc = Mpc(5, MpcSettings(horizon=p, blocks=blocks, terminal_weight=terminal), MpcWeights(1.3, 0.2))
    for _ in range(5):
        theta, y_now, y_past, u_past = random_case(rng, 5)
        ref = y_now + 0.3
        mpc.build(theta, y_now, y_past, u_past, ref)
        x0 = np.zeros(mpc.settings.n_decisions)
        j0 = _direct_cost(mpc, theta, y_now, y_past, u_past, ref, mpc.inputs(x0))
        for _ in range(3):
            x = rng.normal(0, 1e-3, x0.size)
            j = _direct_cost(mpc, theta, y_now, y_past, u_past, ref, mpc.inputs(x))
            assert j - j0 == pytest.approx(x @ mpc.H @ x + 2 * mpc.f @ x, rel=1e-9, abs=1e-18)
            assert mpc.cost(x) == pytest.approx(j, rel=1e-10)


def test_constraint_matrices_of_eqs_33_34() -> None:
    mpc = Mpc(5, MpcSettings(horizon=4))
    th, y_now, y_past, u_past = random_case(np.random.default_rng(0), 5)
    u_past[0] = 0.002
    mpc.build(th, y_now, y_past, u_past, 0.0)
    F = np.eye(4) - np.eye(4, k=-1)                          # Eq. (37)
    np.testing.assert_array_equal(mpc.A_con, np.vstack([np.eye(4), F]))
    np.testing.assert_allclose(mpc.hi, [U_MAX] * 4 + [0.002 + DU_MAX] + [DU_MAX] * 3, rtol=1e-15)
    np.testing.assert_allclose(mpc.lo, [-U_MAX] * 4 + [0.002 - DU_MAX] + [-DU_MAX] * 3, rtol=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
def test_without_active_constraints_the_solution_is_eq43(backend: str) -> None:
    m = paper_fs_zoh()
    mpc = Mpc(5, MpcSettings(backend=backend), MpcWeights(1.0, 0.1))
    y_past = np.full(5, 0.2)
    u_past = np.zeros(5)
    sol = mpc.solve(m.theta, 0.2, y_past, u_past, 0.2 + 0.01)
    x43 = mpc.unconstrained()                              # Eq. (43)
    assert np.max(np.abs(x43)) < 0.5 * DU_MAX              # nothing active
    assert sol.status == "solved"
    np.testing.assert_allclose(sol.z_m, x43, rtol=0, atol=1e-9 * np.max(np.abs(x43)))


def _rel_err(z: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(z - ref)) / max(float(np.max(np.abs(ref))), DU_MAX))


def _check_bounds(z: np.ndarray, u_prev: float, tol: float = 1e-12) -> None:
    assert np.max(np.abs(z)) <= U_MAX + tol
    assert np.max(np.abs(np.diff(np.r_[u_prev, z]))) <= DU_MAX + tol


def _case(rng: np.random.Generator, n: int, p: int = 5, blocks: tuple[int, ...] | None = None,
          w_max: float = 1000.0) -> reference.Case:
    """A random feasible problem: θ near the plant's, telemetry-like past, weights uniform in [0, w_max] (w2
    also zero or small), heading errors from 1e-4 rad to 1 rad, u(k-1) anywhere in (or at) the bounds."""
    theta, y_now, y_past, u_past = random_case(rng, n)
    if rng.random() < 0.2:
        u_past[0] = float(rng.choice([-U_MAX, U_MAX]))        # saturated: box and rate bounds meet
    w1 = float(rng.uniform(0.0, w_max))
    w2 = float(rng.choice([0.0, rng.uniform(0.0, 1.0), rng.uniform(0.0, w_max)]))
    if w1 == 0.0 and w2 == 0.0:
        w1 = 1.0
    ref = y_now + float(rng.choice([1e-4, 1e-3, 0.05, 1.0])) * float(rng.choice([-1, 1]))
    return reference.Case(theta, np.r_[y_now, y_past[:n - 1]], u_past, ref, w1, w2, horizon=p, blocks=blocks)


def _solve_with(mpc: Mpc, case: reference.Case) -> MpcSolution:
    mpc.weights = MpcWeights(case.w1, case.w2)
    n = case.theta.size // 2
    return mpc.solve(case.theta, float(case.y_hist[0]), np.r_[case.y_hist[1:], 0.0][:n], case.u_hist,
                     case.ref_rad)


def _assert_matches(sol: MpcSolution, ans: reference.Answer, case: reference.Case, tag: object,
                    tol_m: float = 1e-12) -> None:
    assert sol.status == "solved", (tag, sol.notice)
    z = np.asarray(sol.z_m)
    err = float(np.max(np.abs(z - ans.u_m)))
    assert err <= tol_m, (tag, err)                               # m; measured (docs/control.md, Tolerance)
    _check_bounds(z, float(case.u_hist[0]), tol=1e-13)
    assert sol.cost == pytest.approx(ans.cost, rel=1e-7, abs=1e-18), tag
    assert sol.cost >= 0.0


@pytest.mark.parametrize(("n", "p", "blocks", "count"),
                         [(5, 5, None, 150), (2, 5, None, 80), (5, 10, (1, 2, 4), 60)])
def test_every_backend_matches_the_exact_reference(n: int, p: int, blocks: tuple[int, ...] | None,
                                                   count: int) -> None:
    """Every offered backend, one instance each solving the cases in a row (so an answer may not depend on
    what the instance solved before), against the reference's certified optimum: never a hold, planned
    inputs within 1e-12 m, no bound exceeded by more than 1e-13 m, the cost of Eq. (32)."""
    rng = np.random.default_rng(100 * n + p)
    mpcs = {b: Mpc(n, MpcSettings(horizon=p, blocks=blocks, backend=b)) for b in BACKENDS}
    active = 0
    for i in range(count):
        case = _case(rng, n, p, blocks)
        ans = reference.solve(case)                    # raises unless KKT-certified
        active += ans.active > 0
        for name, mpc in mpcs.items():
            _assert_matches(_solve_with(mpc, case), ans, case, (i, name))
        # the exact fallback (control.qp.active_set from "hold u(k-1)") on the same problem, from scratch
        mpc = mpcs["daqp"]
        x = mpc._fallback()
        assert x is not None, i
        z = mpc.inputs(x * 1e-3)
        assert float(np.max(np.abs(z - ans.u_m))) <= 1e-12, i
    assert count // 4 <= active <= count - 2, active   # both kinds of problem were met


def test_osqp_no_longer_holds_when_more_bounds_are_active_than_inputs() -> None:
    """The case of issue 10: ARX(5,5), u(k-1) = u(k-2) = -5 mm, w1 = 853.27, w2 = 0. OSQP's active set does not
    certify (five bounds active at the optimum, box and rate meeting); the exact fallback solves it."""
    theta = np.r_[-np.array([-2.0350419438171024, 0.5898451760651237, 0.7361565826885266, -0.0990410307850901,
                             -0.19193295176026012]),
                  [-0.07999644181405792, -0.04325534633539942, 0.05679964849951944, 0.08243429655721891,
                   -0.01511780827196312]]
    y_hist = np.array([-0.2871857532141972, -0.2764826073208699, -0.27109649071105063, -0.26420442055857474,
                       -0.2558289200945188])
    u_hist = np.array([-0.005, -0.005, -0.004908840093559476, -0.004845084828287512, -0.004866639037261196])
    case = reference.Case(theta, y_hist, u_hist, -0.34282084236750604, 853.27, 0.0)
    ans = reference.solve(case)
    np.testing.assert_allclose(ans.u_m, [-0.0049, -0.0048, -0.0049, -0.005, -0.005], atol=1e-15)
    for backend in BACKENDS:
        sol = _solve_with(Mpc(5, MpcSettings(backend=backend)), case)
        _assert_matches(sol, ans, case, backend)
    sol = _solve_with(Mpc(5, MpcSettings(backend="osqp")), case)
    assert "exact fallback" in (sol.notice or "")                  # it was the fallback that solved it


def test_cvxpy_is_not_offered_as_a_backend() -> None:
    with pytest.raises(ValueError, match="'cvxpy' is not offered"):
        MpcSettings(backend="cvxpy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'cvxpy' is not offered"):
        AutopilotConfig(backend="cvxpy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="choose one of"):
        MpcSettings(backend="proxsuite")  # type: ignore[arg-type]
    assert MpcSettings().backend == "daqp" and AutopilotConfig().backend == "daqp"


def test_cvxpy_formulation_states_the_same_problem() -> None:
    """The readable cvxpy formulation (the benchmark's baseline) is the same problem: at the paper's weights,
    where Clarabel reports "optimal", its plan is within 2 % of the certified optimum (it is not exact: see
    docs/control.md) and never cheaper by Eq. (32) evaluated directly."""
    rng = np.random.default_rng(11)
    prob = CvxpyProblem(5, 5, U_MAX, DU_MAX)
    optimal = 0
    for _ in range(30):
        case = _case(rng, 5, w_max=1.0)
        case = reference.Case(case.theta, case.y_hist, case.u_hist, case.ref_rad, 1.0, 0.1)
        ans = reference.solve(case)
        status, z, _ = prob.solve(case.theta, case.y_hist, case.u_hist, case.ref_rad, 1.0 / (2 * math.pi), 10.0)
        if status != "optimal" or z is None:
            continue
        optimal += 1
        assert float(np.max(np.abs(z - ans.u_m))) <= 0.02 * max(float(np.max(np.abs(ans.u_m))), DU_MAX)
        zc = np.clip(z, -U_MAX, U_MAX)
        assert reference.cost_eq32(case, zc) >= ans.cost * (1 - 1e-9)
    assert optimal >= 10, optimal


def test_cost_is_never_negative_and_is_eq32() -> None:
    """Near the optimum of a nearly settled problem Eq. (32) is ~1e-12; the expanded quadratic form
    xᵀHx + 2fᵀx + c₀ cancelled to negative values there. The reported cost is summed from the residuals."""
    rng = np.random.default_rng(5)
    plant = paper_fs_zoh()
    mpcs = {b: Mpc(5, MpcSettings(backend=b)) for b in BACKENDS}
    for i in range(200):
        y = float(rng.normal(0, 1.0))
        u = float(rng.uniform(-1e-6, 1e-6))
        case = reference.Case(plant.theta, np.full(5, y), np.full(5, u), y + float(rng.normal(0, 1e-6)),
                              float(rng.uniform(1e-3, 1.0)), float(rng.choice([0.0, 1e-3])))
        ans = reference.solve(case)
        for name, mpc in mpcs.items():
            sol = _solve_with(mpc, case)
            assert sol.status == "solved" and sol.cost is not None, (i, name)
            assert sol.cost >= 0.0, (i, name, sol.cost)
            # (the residuals are ~1e-8 rad: y's own round-off, ~1e-16 rad, is the limit of any evaluation)
            assert sol.cost == pytest.approx(reference.cost_eq32(case, np.asarray(sol.z_m)), rel=1e-7, abs=1e-22)
            assert sol.cost <= ans.cost * (1 + 1e-6) + 1e-30, (i, name)


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_exception_inside_the_step_is_a_hold_with_a_notice(backend: str) -> None:
    """Absurd data (θ of Table 4 × 1e40) and malformed data (an empty history) hold u(k-1) with the reason;
    the next good step solves again."""
    mpc = Mpc(5, MpcSettings(backend=backend))
    th = np.asarray(TABLE4_THETA) * 1e40
    u_past = np.full(5, 1e-3)
    sol = mpc.solve(th, 0.1, np.zeros(5), u_past, 0.5)
    assert sol.status == "held" and sol.u_m == 1e-3 and sol.notice
    sol = mpc.solve(np.asarray(TABLE4_THETA), 0.1, np.zeros(5), np.zeros(0), 0.5)
    assert sol.status == "held" and "mpc step failed" in (sol.notice or "")
    sol = mpc.solve(np.asarray(TABLE4_THETA), 0.1, np.zeros(5), u_past, 0.5)
    assert sol.status == "solved"


@pytest.mark.parametrize("backend", BACKENDS)
def test_solver_failure_holds_the_last_command(backend: str) -> None:
    """u(k-1) = 5.5 mm: Eq. (33) needs u(k) <= 5 mm, Eq. (34) u(k) >= 5.4 mm — infeasible. Hold u(k-1)."""
    m = paper_fs_zoh()
    mpc = Mpc(5, MpcSettings(backend=backend))
    u_past = np.full(5, 0.0055)
    sol = mpc.solve(m.theta, 0.0, np.zeros(5), u_past, 0.5)
    assert sol.status == "held"
    assert sol.u_m == 0.0055
    assert "no feasible point" in (sol.notice or "")
    assert sol.z_m == () and sol.y_rad == ()
    # non-finite data: held without calling the solver
    th = m.theta.copy()
    th[0] = math.nan
    sol = mpc.solve(th, 0.0, np.zeros(5), np.zeros(5), 0.5)
    assert sol.status == "held" and sol.u_m == 0.0 and "non-finite" in (sol.notice or "")
    # and it recovers at the next good step
    sol = mpc.solve(m.theta, 0.0, np.zeros(5), np.zeros(5), 0.5)
    assert sol.status == "solved"


@pytest.mark.parametrize("bad", [(-1.0, 0.1), (1.0, -0.1), (math.nan, 0.1), (1.0, math.inf), (0.0, 0.0)])
def test_weights_validation(bad: tuple[float, float]) -> None:
    with pytest.raises(ValueError):
        MpcWeights(*bad)


def test_weights_are_dimensionless_and_zero_w2_allowed() -> None:
    assert MpcWeights(1.0, 0.0).w2 == 0.0
    assert MpcWeights(0.0, 1.0).w1 == 0.0


_MPCS = {(n, blocks, b): Mpc(n, MpcSettings(horizon=8 if blocks else 5, blocks=blocks, backend=b))
         for n in (2, 5) for blocks in (None, (1, 3)) for b in BACKENDS}   # shared: each solves many in a row


@settings(max_examples=120, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.sampled_from([2, 5]),
    blocks=st.sampled_from([None, (1, 3)]),
    w1=st.floats(0.0, 1000.0), w2=st.one_of(st.just(0.0), st.floats(0.0, 1.0), st.floats(0.0, 1000.0)),
    ref_off=st.floats(-3.0, 3.0),
    u_prev_mm=st.one_of(st.floats(-5.0, 5.0), st.sampled_from([-5.0, 5.0])),
)
def test_property_every_backend_is_exact_on_feasible_problems(
        seed: int, n: int, blocks: tuple[int, ...] | None, w1: float, w2: float, ref_off: float,
        u_prev_mm: float) -> None:
    """Random feasible problems through every offered backend: solved (a hold on a feasible problem is a
    defect), equal to the reference's KKT-certified optimum, inside both bounds, cost of Eq. (32) >= 0."""
    if w1 == 0.0 and w2 == 0.0:
        w1 = 1.0
    rng = np.random.default_rng(seed)
    theta, y_now, y_past, u_past = random_case(rng, n)
    u_past[0] = u_prev_mm * 1e-3
    case = reference.Case(theta, np.r_[y_now, y_past[:n - 1]], u_past, y_now + ref_off, w1, w2,
                          horizon=8 if blocks else 5, blocks=blocks)
    ans = reference.solve(case)
    for b in BACKENDS:   # 1e-10 m: warm-started instances on ill-conditioned problems (docs/control.md, Tolerance)
        _assert_matches(_solve_with(_MPCS[(n, blocks, b)], case), ans, case, b, tol_m=1e-10)


def test_osqp_core_api_is_what_the_backend_uses() -> None:
    """The OSQP backend calls osqp 1.1's pybind11 solver (``OSQP._solver``) directly. Pin that coupling: the
    pinned version, the methods it calls, and that they give the same answer as the public API."""
    import osqp
    from scipy import sparse

    from control.mpc_solvers import OSQP_CORE_API, OSQP_SETTINGS, _osqp_core

    assert osqp.__version__.startswith("1.1."), osqp.__version__      # pyproject pins osqp==1.1.*
    P = sparse.csc_matrix(np.array([[2.0, 0.5], [0.0, 1.0]]))
    A = sparse.csc_matrix(np.eye(2))
    q, lo, hi = np.array([1.0, -3.0]), np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    public, direct = osqp.OSQP(), osqp.OSQP()
    for s in (public, direct):
        s.setup(P, q, A, lo, hi, **OSQP_SETTINGS)
    core = _osqp_core(direct)
    assert all(hasattr(core, name) for name in OSQP_CORE_API)
    q2, hi2 = np.array([0.5, -2.0]), np.array([1.0, 0.8])
    px2 = np.array([3.0, 0.2, 1.5])                                   # upper triangle, CSC order
    public.update(q=q2, l=lo, u=hi2, Px=px2)
    res = public.solve(raise_error=False)
    assert core.update_data_vec(q2, lo, hi2) == 0
    assert core.update_data_mat(px2, None, None, None) == 0
    assert core.solve() == 0
    assert core.info.status_val == res.info.status_val == 1
    np.testing.assert_array_equal(core.solution.x, res.x)
    np.testing.assert_array_equal(core.solution.y, res.y)
    assert core.info.iter == res.info.iter and core.info.run_time > 0.0
    assert core.info is core.info and core.solution is core.solution      # the backend caches both
    # something else in its place is refused loudly, not used blindly
    with pytest.raises(RuntimeError, match="internal solver API"):
        _osqp_core(object())


def test_the_fallback_solves_a_saturated_turn_whose_hessian_is_singular_to_working_precision() -> None:
    """Found by the sweep of docs/control.md (*The exact fallback*): the paper's p = 5 with w2 = 0 (Sec. 5.2) in
    the six-DOF sim, 90 s after a 180° heading step, u(k-1) at -5 mm, b̂1 = -8.3e-4 against b̂2 = -0.088. H = GᵀG
    in solver units has cond 2e21 and LAPACK meets an exactly zero pivot in the fallback's first KKT solve (H
    alone, from the saturated hold point). The fallback used to give up there (None: a hold, had the backend
    failed too); it now goes down the direction of zero curvature to the bounds. The optimum is every input at
    -5 mm: there the gradient is positive in every input, so no feasible move lowers the cost (the KKT conditions
    with the lower box bounds active; the reference's own active-set solve meets the singular H too)."""
    theta = np.array([0.7228749374746017, 0.4413226072875011, 0.18180883638160827, -0.0560654358539076,
                      -0.2907046218920899, -0.0008314428593799984, -0.08775325918212885, -0.08458937260958874,
                      -0.04134394893511862, -0.001022710755917304])
    y_hist = np.array([1.0856072998039734, 1.0845736818150826, 1.0835400644167281, 1.082506447615025,
                       1.081472831416152])
    u_hist = np.array([-0.004999999999979536, -0.004999999999988668, -0.0049999999999819356, -0.005, -0.005])
    want = np.full(5, -0.005)
    for backend in BACKENDS:
        mpc = Mpc(5, MpcSettings(backend=backend), MpcWeights(1.0, 0.0))
        sol = mpc.solve(theta, float(y_hist[0]), np.r_[y_hist[1:], 0.0], u_hist, math.pi)
        assert sol.status == "solved", (backend, sol.notice)
        assert float(np.max(np.abs(np.asarray(sol.z_m) - want))) <= 1e-12, backend
        H, f, _, _ = mpc.scaled_qp()
        assert np.linalg.cond(H) > 1e19                            # singular to working precision
        assert np.all(H @ (want / 1e-3) + f > 0.0)                 # the optimality of the vertex
        x = mpc._fallback()
        assert x is not None, backend
        assert float(np.max(np.abs(mpc.inputs(x * 1e-3) - want))) <= 1e-12, backend
