"""MPC, Eqs. (29)-(43): closed-form prediction and QP matrices, solvers against the cvxpy oracle, bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.arx import TABLE4_THETA, ArxModel, paper_fs_zoh
from control.mpc import Mpc, MpcSettings, MpcWeights, Predictor
from control.mpc_cvxpy import CvxpyProblem
from control.qp import kkt_polish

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


def _random_case(rng: np.random.Generator, n: int) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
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
        theta, y_now, y_past, u_past = _random_case(rng, 5)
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
    th, y_now, y_past, u_past = _random_case(np.random.default_rng(0), 5)
    u_past[0] = 0.002
    mpc.build(th, y_now, y_past, u_past, 0.0)
    F = np.eye(4) - np.eye(4, k=-1)                          # Eq. (37)
    np.testing.assert_array_equal(mpc.A_con, np.vstack([np.eye(4), F]))
    np.testing.assert_allclose(mpc.hi, [U_MAX] * 4 + [0.002 + DU_MAX] + [DU_MAX] * 3, rtol=1e-15)
    np.testing.assert_allclose(mpc.lo, [-U_MAX] * 4 + [0.002 - DU_MAX] + [-DU_MAX] * 3, rtol=1e-15)


@pytest.mark.parametrize("backend", ["osqp", "daqp", "cvxpy"])
def test_without_active_constraints_the_solution_is_eq43(backend: str) -> None:
    m = paper_fs_zoh()
    mpc = Mpc(5, MpcSettings(backend=backend), MpcWeights(1.0, 0.1))
    y_past = np.full(5, 0.2)
    u_past = np.zeros(5)
    sol = mpc.solve(m.theta, 0.2, y_past, u_past, 0.2 + 0.01)
    x43 = mpc.unconstrained()                              # Eq. (43)
    assert np.max(np.abs(x43)) < 0.5 * DU_MAX              # nothing active
    assert sol.status == "solved"
    tol = 1e-9 if backend != "cvxpy" else 1e-6
    np.testing.assert_allclose(sol.z_m, x43, rtol=0, atol=tol * np.max(np.abs(x43)))


def _rel_err(z: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(z - ref)) / max(float(np.max(np.abs(ref))), DU_MAX))


def _check_bounds(z: np.ndarray, u_prev: float, tol: float = 1e-12) -> None:
    assert np.max(np.abs(z)) <= U_MAX + tol
    assert np.max(np.abs(np.diff(np.r_[u_prev, z]))) <= DU_MAX + tol


@pytest.mark.parametrize(("n", "p", "blocks", "count"),
                         [(5, 5, None, 160), (2, 5, None, 80), (5, 10, (1, 2, 4), 60)])
def test_qp_matches_cvxpy_oracle(n: int, p: int, blocks: tuple[int, ...] | None, count: int) -> None:
    """OSQP and DAQP against the cvxpy formulation of Eqs. (30)-(34), on random instances with constraints
    active and inactive. The oracle's answer is made exact by a certified KKT solve; the solvers must match
    it to 1e-9 relative and exceed no bound by more than 1e-12 m."""
    rng = np.random.default_rng(100 * n + p)
    oracle = CvxpyProblem(n, p, U_MAX, DU_MAX, blocks)
    mpcs = {b: Mpc(n, MpcSettings(horizon=p, blocks=blocks, backend=b)) for b in ("osqp", "daqp")}
    active = inactive = uncertain = 0
    for i in range(count):
        theta, y_now, y_past, u_past = _random_case(rng, n)
        # (with blocking and w2 <= 0.01 the Hessian in block increments is so ill-conditioned that the
        # interior-point oracle mostly stalls; those instances are left to the property test below)
        w2_choices = [0.0, 0.01, 0.1, 0.4, 5.0] if blocks is None else [0.1, 0.4, 5.0]
        w = MpcWeights(float(rng.choice([1.0, 0.3, 2.0])), float(rng.choice(w2_choices)))
        ref = y_now + float(rng.choice([1e-4, 1e-3, 0.05, 1.0])) * float(rng.choice([-1, 1]))
        status, z_orc, _ = oracle.solve(theta, np.r_[y_now, y_past[:n - 1]], u_past, ref,
                                        w.w1 / (2 * math.pi), w.w2 / 0.01)
        assert status in ("optimal", "optimal_inaccurate"), (i, status)   # certified below either way
        sols = {}
        for name, mpc in mpcs.items():
            mpc.weights = w
            sols[name] = mpc.solve(theta, y_now, y_past, u_past, ref)
            assert sols[name].status == "solved", (i, name, sols[name].notice)
        mpc = mpcs["daqp"]
        # exact reference: certified KKT point from the oracle's active set (in mpc's scaled units)
        x_orc = z_orc if blocks is None else np.linalg.lstsq(mpc._S, z_orc - mpc._s0 * u_past[0], rcond=None)[0]
        x_ref = kkt_polish(mpc._Hs, mpc._fs, mpc.A_con, mpc._los, mpc._his, x_orc / 1e-3, guess_tol=1e-5)
        if status == "optimal" and x_ref is not None:
            z_ref = mpc.inputs(x_ref * 1e-3)
            assert _rel_err(np.asarray(z_orc), z_ref) < 1e-4      # the oracle is the same problem
        else:
            # The interior-point oracle can stall on badly scaled instances (w2 = 0, a large heading error):
            # then certify DAQP's answer by its own KKT conditions and check, by the cost of Eqs. (30)-(32)
            # evaluated directly, that the oracle's point is no better.
            uncertain += 1
            x_ref = kkt_polish(mpc._Hs, mpc._fs, mpc.A_con, mpc._los, mpc._his,
                               np.asarray(sols["daqp"].z_m if blocks is None else
                                          np.linalg.lstsq(mpc._S, np.asarray(sols["daqp"].z_m)
                                                          - mpc._s0 * u_past[0], rcond=None)[0]) / 1e-3)
            assert x_ref is not None, i
            z_ref = mpc.inputs(x_ref * 1e-3)
            zo = np.asarray(z_orc)
            feasible = np.max(np.abs(zo)) <= U_MAX and np.max(np.abs(np.diff(np.r_[u_past[0], zo]))) <= DU_MAX
            if feasible:                      # (an inaccurate oracle point may also violate a bound)
                j_ref = _direct_cost(mpc, theta, y_now, y_past, u_past, ref, z_ref)
                j_orc = _direct_cost(mpc, theta, y_now, y_past, u_past, ref, zo)
                assert j_ref <= j_orc * (1 + 1e-12), i
        for name, sol in sols.items():
            z = np.asarray(sol.z_m)
            assert _rel_err(z, z_ref) < 1e-9, (i, name, _rel_err(z, z_ref))
            _check_bounds(z, float(u_past[0]))
        ax = mpc.A_con @ x_ref
        if np.any(np.abs(ax - mpc._los) < 1e-9) or np.any(np.abs(ax - mpc._his) < 1e-9):
            active += 1
        else:
            inactive += 1
    assert active >= count // 4 and inactive >= count // 10, (active, inactive)
    # Clarabel stalls ("optimal_inaccurate") on some instances, more often with blocking; each of those is
    # still checked through DAQP's KKT certificate and the direct cost (docs/control.md)
    assert uncertain <= (count // 10 if blocks is None else count // 4), uncertain


@pytest.mark.parametrize("backend", ["osqp", "daqp", "cvxpy"])
def test_solver_failure_holds_the_last_command(backend: str) -> None:
    """u(k-1) = 5.5 mm: Eq. (33) needs u(k) <= 5 mm, Eq. (34) u(k) >= 5.4 mm — infeasible. Hold u(k-1)."""
    m = paper_fs_zoh()
    mpc = Mpc(5, MpcSettings(backend=backend))
    u_past = np.full(5, 0.0055)
    sol = mpc.solve(m.theta, 0.0, np.zeros(5), u_past, 0.5)
    assert sol.status == "held"
    assert sol.u_m == 0.0055
    assert sol.notice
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


_MPCS = {b: Mpc(5, MpcSettings(backend=b)) for b in ("osqp", "daqp")}


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    w1=st.floats(0.0, 10.0), w2=st.floats(0.0, 10.0),
    ref_off=st.floats(-3.0, 3.0),
    u_prev_mm=st.floats(-5.0, 5.0),
)
def test_mpc_output_respects_bounds(seed: int, w1: float, w2: float, ref_off: float, u_prev_mm: float) -> None:
    if w1 == 0.0 and w2 == 0.0:
        w1 = 1.0
    rng = np.random.default_rng(seed)
    theta, y_now, y_past, u_past = _random_case(rng, 5)
    u_past[0] = u_prev_mm * 1e-3
    for mpc in _MPCS.values():
        mpc.weights = MpcWeights(w1, w2)
        sol = mpc.solve(theta, y_now, y_past, u_past, y_now + ref_off)
        assert abs(sol.u_m) <= U_MAX
        assert abs(sol.u_m - u_past[0]) <= DU_MAX + 1e-15
        if sol.status == "solved":
            _check_bounds(np.asarray(sol.z_m), float(u_past[0]))


def test_osqp_core_api_is_what_the_backend_uses() -> None:
    """The OSQP backend calls osqp 1.1's pybind11 solver (``OSQP._solver``) directly. Pin that coupling: the
    pinned version, the methods it calls, and that they give the same answer as the public API."""
    import osqp
    from scipy import sparse

    from control.mpc import OSQP_CORE_API, OSQP_SETTINGS, _osqp_core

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
