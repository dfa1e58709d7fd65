"""control.qp on its own: ``kkt_polish`` and ``active_set`` judged by a brute-force oracle written here.

For a small strictly convex QP ``min ½xᵀHx + fᵀx, lo <= A x <= hi`` the optimum is the best feasible point among
the minimizers on every choice of active bounds (each row free, at lo or at hi): all 3^rows of them are solved
here by numpy's least squares on the KKT system and compared. Nothing of control.qp is used by the oracle.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from control.qp import active_set, kkt_polish


def brute_force(H: np.ndarray, f: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The optimum by enumeration of the active sets (rows x {free, lo, hi})."""
    m = H.shape[0]
    best, best_j = None, np.inf
    for sides in itertools.product((0, -1, 1), repeat=A.shape[0]):
        act = [r for r, sd in enumerate(sides) if sd]
        if len(act) > m:
            continue
        k = len(act)
        K = np.zeros((m + k, m + k))
        K[:m, :m] = H
        rhs = np.r_[-f, np.zeros(k)]
        for j, r in enumerate(act):
            K[:m, m + j] = A[r]
            K[m + j, :m] = A[r]
            rhs[m + j] = hi[r] if sides[r] > 0 else lo[r]
        sol, *_ = np.linalg.lstsq(K, rhs, rcond=None)
        x = sol[:m]
        if not np.allclose(K @ sol, rhs, atol=1e-9):
            continue                                     # inconsistent (dependent rows at other values)
        ax = A @ x
        if np.any(ax > hi + 1e-9) or np.any(ax < lo - 1e-9):
            continue
        j = 0.5 * x @ H @ x + f @ x
        if j < best_j - 1e-12:
            best, best_j = x, j
    assert best is not None
    return best


def _problem(rng: np.random.Generator, m: int = 3) -> tuple[np.ndarray, ...]:
    """Box and move bounds as the MPC's (rows u_i and u_i - u_{i-1}), a random SPD Hessian and linear term."""
    M = rng.normal(size=(m, m))
    H = M @ M.T + 0.1 * np.eye(m)
    f = rng.normal(0, float(rng.choice([0.2, 3.0])), m)     # a gentle pull (often no bound) or a strong one
    A = np.vstack([np.eye(m), np.eye(m) - np.eye(m, k=-1)])
    u_prev = float(rng.uniform(-0.5, 0.5))
    lo = np.r_[np.full(m, -1.0), u_prev - 0.4, np.full(m - 1, -0.4)]
    hi = np.r_[np.full(m, 1.0), u_prev + 0.4, np.full(m - 1, 0.4)]
    return H, f, A, lo, hi, np.full(m, u_prev)          # the last: "hold u(k-1)", feasible


def _multipliers(H: np.ndarray, f: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 x: np.ndarray) -> np.ndarray:
    """OSQP's convention ``H x + f + Aᵀ y = 0`` on the rows x touches (least squares), 0 elsewhere."""
    ax = A @ x
    act = np.flatnonzero((np.abs(ax - hi) < 1e-9) | (np.abs(ax - lo) < 1e-9))
    y = np.zeros(A.shape[0])
    if act.size:
        y[act] = np.linalg.lstsq(A[act].T, -(H @ x + f), rcond=None)[0]
    return y


def test_the_oracle_finds_bound_and_free_optima() -> None:
    rng = np.random.default_rng(0)
    kinds = set()
    for _ in range(30):
        H, f, A, lo, hi, _ = _problem(rng)
        x = brute_force(H, f, A, lo, hi)
        ax = A @ x
        kinds.add(int(np.sum((np.abs(ax - hi) < 1e-9) | (np.abs(ax - lo) < 1e-9))))
    assert 0 in kinds and max(kinds) >= 2


@pytest.mark.parametrize("seed", range(40))
def test_active_set_from_a_feasible_point_is_the_optimum(seed: int) -> None:
    H, f, A, lo, hi, x0 = _problem(np.random.default_rng(seed))
    x = active_set(H, f, A, lo, hi, x0)
    assert x is not None
    np.testing.assert_allclose(x, brute_force(H, f, A, lo, hi), rtol=0.0, atol=1e-9)
    ax = A @ x
    assert np.all(ax <= hi + 1e-10) and np.all(ax >= lo - 1e-10)


@pytest.mark.parametrize("seed", range(40))
def test_kkt_polish_finds_the_optimum_from_near_it(seed: int) -> None:
    """From the optimum moved by 1e-7 with its multipliers (an OSQP-like answer), and from the point alone
    (the primal guess), the exact optimum."""
    H, f, A, lo, hi, _ = _problem(np.random.default_rng(seed))
    want = brute_force(H, f, A, lo, hi)
    y = _multipliers(H, f, A, lo, hi, want)
    near = want + 1e-7 * np.random.default_rng(seed + 100).normal(size=want.size)
    for got in (kkt_polish(H, f, A, lo, hi, near, y), kkt_polish(H, f, A, lo, hi, near)):
        assert got is not None
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


def test_an_infeasible_start_or_an_unfinished_search_gives_none() -> None:
    H, f, A, lo, hi, x0 = _problem(np.random.default_rng(1))
    assert active_set(H, f, A, lo, hi, x0 + 0.9) is None            # beyond a move bound
    assert active_set(H, f, A, lo, hi, x0 - 0.9) is None
    assert active_set(H, f, A, lo, hi, np.array([1.0 + 1e-9, 0.9, 0.8]), feas_tol=1e-10) is None
    # one iteration cannot reach a bound optimum from the hold point
    rng = np.random.default_rng(2)
    for _ in range(20):
        H, f, A, lo, hi, x0 = _problem(rng)
        want = brute_force(H, f, A, lo, hi)
        if np.any(np.abs(A @ want - hi) < 1e-9) or np.any(np.abs(A @ want - lo) < 1e-9):
            assert active_set(H, f, A, lo, hi, x0, max_iter=1) is None
            assert active_set(H, f, A, lo, hi, x0, max_iter=200) is not None
            return
    pytest.fail("no case with a bound optimum")


def test_a_start_on_a_bound_within_the_tolerance_is_feasible() -> None:
    """lo - tol <= A x0 <= hi + tol is what ``active_set`` needs, inclusive, on either side."""
    H, f = np.eye(1), np.array([0.0])
    A, lo, hi = np.eye(1), np.array([-1.0]), np.array([1.0])
    for x0 in (1.0 + 5e-11, -1.0 - 5e-11, 1.0, -1.0):
        x = active_set(H, f, A, lo, hi, np.array([x0]))
        assert x is not None and abs(float(x[0])) <= 1e-12


def test_dependent_active_rows_box_and_move_meeting() -> None:
    """u(k-1) at the box bound and an optimum pulled beyond it: u_1 <= 1 and u_1 - u(k-1) <= 0.4 are both
    active at u_1 = 1 only if u(k-1) = 0.6; with the first move's row equal to the first box row (the same
    normal), the two active rows are dependent. Both methods must give the optimum (1, 1, 1)."""
    m = 3
    H = np.eye(m)
    f = -np.full(m, 5.0)                                     # pulled to +5
    A = np.vstack([np.eye(m), np.eye(m) - np.eye(m, k=-1)])
    lo = np.r_[np.full(m, -1.0), 0.6 - 0.4, np.full(m - 1, -0.4)]
    hi = np.r_[np.full(m, 1.0), 0.6 + 0.4, np.full(m - 1, 0.4)]
    want = np.ones(m)
    np.testing.assert_allclose(brute_force(H, f, A, lo, hi), want, atol=1e-12)
    x = active_set(H, f, A, lo, hi, np.full(m, 0.6))
    assert x is not None
    np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-12)
    y = _multipliers(H, f, A, lo, hi, want)
    for guess in (y, None):
        x = kkt_polish(H, f, A, lo, hi, want + 1e-9, guess)
        assert x is not None
        np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-12)


def test_a_wrong_guess_that_certifies_nothing_gives_none() -> None:
    """Multipliers and a point that both point at a bound the optimum does not touch: no certified answer."""
    H, f = np.eye(2), np.array([0.0, 0.0])                   # optimum (0, 0), nothing active
    A, lo, hi = np.eye(2), np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    assert kkt_polish(H, f, A, lo, hi, np.array([1.0, 1.0]), np.array([1.0, 1.0])) is None
    np.testing.assert_allclose(kkt_polish(H, f, A, lo, hi, np.array([0.3, 0.0]), np.zeros(2)), [0.0, 0.0])


def test_kkt_polish_trusts_good_multipliers_when_the_point_is_far() -> None:
    """The multipliers alone name the active set: from x = 0, far from the optimum (1, 0.5, 0.5) at the box
    bound of u_1, OSQP-like multipliers give the exact optimum (the primal guess from x = 0 could not). Also
    for a problem a thousand times smaller, where the multiplier (5e-7) is far below 1e-6 in absolute terms but
    not against max|f|: the threshold is relative to the cost's own scale."""
    m = 3
    A = np.vstack([np.eye(m), np.eye(m) - np.eye(m, k=-1)])
    for scale in (1.0, 1e-3):
        H = np.eye(m)
        f = -scale * np.array([1.0 + 5e-4, 0.5, 0.5])          # the unconstrained u_1 is 5e-4 beyond its bound
        lo = scale * np.r_[np.full(m, -1.0), -5.0, np.full(m - 1, -5.0)]
        hi = scale * np.r_[np.full(m, 1.0), 5.0, np.full(m - 1, 5.0)]
        want = brute_force(H, f, A, lo, hi)
        np.testing.assert_allclose(want, scale * np.array([1.0, 0.5, 0.5]), atol=1e-12)
        y = _multipliers(H, f, A, lo, hi, want)
        assert y[0] == pytest.approx(5e-4 * scale)
        assert kkt_polish(H, f, A, lo, hi, np.zeros(m)) is None           # the primal guess alone fails
        x = kkt_polish(H, f, A, lo, hi, np.zeros(m), y)
        assert x is not None
        np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-12 * scale)


def test_kkt_polish_refuses_a_guess_whose_point_breaks_a_bound() -> None:
    """Multipliers that say "nothing active" while the unconstrained point is 0.5 beyond a bound: that point is
    refused (by more than the 1e-10 tolerance), and the primal guess from the optimum gives the optimum."""
    H, f = np.eye(2), np.array([-1.5, 0.0])
    A, lo, hi = np.eye(2), np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    x = kkt_polish(H, f, A, lo, hi, np.array([1.0, 0.0]), np.zeros(2))
    assert x is not None
    np.testing.assert_allclose(x, [1.0, 0.0], rtol=0.0, atol=1e-15)


def test_exactly_two_dependent_active_rows() -> None:
    """u(k-1) = 0.6: u_1 <= 1 and u_1 - u(k-1) <= 0.4 are the same bound, both active at the optimum
    (1, 0.8, 0.8) and no other: the KKT system with both is singular; one of them must be dropped."""
    m = 3
    H, f = np.eye(m), -np.array([5.0, 0.8, 0.8])
    A = np.vstack([np.eye(m), np.eye(m) - np.eye(m, k=-1)])
    lo = np.r_[np.full(m, -1.0), 0.6 - 0.4, np.full(m - 1, -0.4)]
    hi = np.r_[np.full(m, 1.0), 0.6 + 0.4, np.full(m - 1, 0.4)]
    want = np.array([1.0, 0.8, 0.8])
    np.testing.assert_allclose(brute_force(H, f, A, lo, hi), want, atol=1e-12)
    y = np.zeros(2 * m)
    y[0] = y[m] = 2.0                                          # split between the two rows: H x + f + Aᵀy = 0
    for guess in (y, None):
        x = kkt_polish(H, f, A, lo, hi, want, guess)
        assert x is not None
        np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-12)
