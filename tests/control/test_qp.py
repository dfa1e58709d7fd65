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


# --- the edges of the tolerances, degenerate and scaled problems (survivors of mutmut on control/qp.py) ---------

def test_a_start_exactly_feas_tol_beyond_a_bound_is_feasible() -> None:
    """``lo - feas_tol <= A x0 <= hi + feas_tol`` is inclusive: with feas_tol = 2^-30 both sides are exact."""
    tol = 2.0**-30
    H, f, A = np.eye(1), np.array([0.0]), np.eye(1)
    lo, hi = np.array([-1.0]), np.array([1.0])
    for x0 in (1.0 + tol, -1.0 - tol):
        x = active_set(H, f, A, lo, hi, np.array([x0]), feas_tol=tol)
        assert x is not None
        np.testing.assert_array_equal(x, [0.0])
        assert active_set(H, f, A, lo, hi, np.array([x0 + np.sign(x0) * tol]), feas_tol=tol) is None


def test_kkt_polish_accepts_a_point_exactly_feas_tol_beyond_a_bound() -> None:
    """The unconstrained optimum lies exactly feas_tol = 2^-30 beyond hi (or lo): it is the answer, within the
    documented violation of the oracle's optimum at the bound; from x = 0 no bound is near, so no other guess."""
    tol = 2.0**-30
    H, A = np.eye(1), np.eye(1)
    lo, hi = np.array([-1.0]), np.array([1.0])
    for side in (1.0, -1.0):
        f = np.array([-side * (1.0 + tol)])
        want = brute_force(H, f, A, lo, hi)
        x = kkt_polish(H, f, A, lo, hi, np.zeros(1), feas_tol=tol)
        assert x is not None
        np.testing.assert_allclose(x, want, rtol=0.0, atol=tol)
        assert kkt_polish(H, f, A, lo, hi, np.zeros(1), feas_tol=tol / 2) is None


def test_the_guesses_thresholds_are_inclusive() -> None:
    """guess_tol = 2^-20, so every threshold is exact. A multiplier of exactly guess_tol · max|f| counts as zero
    (x is far, so only the multipliers can give the answer: the free optimum); a distance to a bound of exactly
    guess_tol · (hi - lo) counts as touching it (the optimum is at that bound; no multipliers)."""
    tol = 2.0**-20
    H, A = np.eye(2), np.eye(2)
    lo, hi = np.full(2, -2.0), np.full(2, 2.0)
    f = np.array([1.0, -0.5])                                  # max|f| = 1, the optimum (-1, 0.5) is free
    want = brute_force(H, f, A, lo, hi)
    for sign in (1.0, -1.0):
        x = kkt_polish(H, f, A, lo, hi, np.full(2, 2.0 * sign), np.array([sign * tol, 0.0]), guess_tol=tol)
        assert x is not None
        np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-15)
    lo, hi = np.full(2, -1.0), np.full(2, 1.0)                 # span 2: the distance is 2^-19
    for sign in (1.0, -1.0):
        f = np.array([-3.0 * sign, 0.0])                       # the optimum (±1, 0), at the bound
        near = np.array([sign * (1.0 - 2.0 * tol), 0.0])
        x = kkt_polish(H, f, A, lo, hi, near, guess_tol=tol)
        assert x is not None
        np.testing.assert_allclose(x, brute_force(H, f, A, lo, hi), rtol=0.0, atol=1e-15)


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_the_primal_guess_is_relative_to_each_rows_span(scale: float) -> None:
    """A point 1e-4 of the span inside a bound is free of it and one 1e-7 of the span from it touches it, at
    any scale (guess_tol = 1e-6 of hi - lo, not of 1 or of 1/(hi - lo)): from the optimum itself, the optimum."""
    H, A = np.eye(1), np.eye(1)
    lo, hi = np.array([-scale]), np.array([scale])
    span = 2.0 * scale
    for side in (1.0, -1.0):
        for inside, f in ((1e-4 * span, -side * (scale - 1e-4 * span)), (1e-7 * span, -side * 3.0 * scale)):
            f = np.array([f])
            want = brute_force(H, f, A, lo, hi)
            x = kkt_polish(H, f, A, lo, hi, np.array([side * (scale - inside)]))
            assert x is not None
            np.testing.assert_allclose(x, want, rtol=1e-12, atol=0.0)


def _weakly_active(rng: np.random.Generator, m: int = 3) -> tuple[np.ndarray, ...]:
    """A random QP whose free optimum x* lies exactly on one bound (a zero multiplier: round-off gives it either
    sign) and strictly inside the others; x* is the optimum."""
    M = rng.normal(size=(m, m))
    H = M @ M.T + 0.1 * np.eye(m)
    A = np.vstack([np.eye(m), np.eye(m) - np.eye(m, k=-1)])
    x = rng.uniform(-0.5, 0.5, m)
    lo = A @ x - rng.uniform(0.1, 1.0, A.shape[0])
    hi = A @ x + rng.uniform(0.1, 1.0, A.shape[0])
    r = int(rng.integers(A.shape[0]))
    if rng.random() < 0.5:
        hi[r] = A[r] @ x
    else:
        lo[r] = A[r] @ x
    return H, -(H @ x), A, lo, hi, x


@pytest.mark.parametrize("scale", [1.0, 1e4])
def test_a_weakly_active_bound_is_certified_whatever_the_sign_of_its_round_off(scale: float) -> None:
    """The multiplier of a bound touched by the free optimum is 0 up to round-off of either sign: a tolerance
    against the cost's scale max|f| accepts it (not one against the multipliers alone, all round-off here, nor
    an absolute one: the problem is also 1e4 times larger)."""
    rng = np.random.default_rng(7)
    for _ in range(30):
        H, f, A, lo, hi, x_star = _weakly_active(rng)
        f, lo, hi, x_star = scale * f, scale * lo, scale * hi, scale * x_star    # x* scales with f and the bounds
        want = brute_force(H, f, A, lo, hi)
        np.testing.assert_allclose(want, x_star, rtol=0.0, atol=1e-9 * scale)
        x = kkt_polish(H, f, A, lo, hi, x_star)                # the primal guess takes the touched bound
        assert x is not None
        np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-9 * scale)


def test_a_weakly_active_bound_beside_a_strong_one_with_no_linear_term() -> None:
    """f = 0: the optimum is set by a bound alone (x_1 >= 1, a multiplier of order 1), and another bound is
    touched with a zero multiplier. The tolerance must use max|λ| when max|f| is 0."""
    rng = np.random.default_rng(11)
    m = 3
    A = np.vstack([np.eye(m), np.eye(m) - np.eye(m, k=-1)])
    for _ in range(30):
        M = rng.normal(size=(m, m))
        H = M @ M.T + 0.1 * np.eye(m)
        x = np.linalg.solve(H, np.eye(m)[0])
        x = x / x[0]                                           # the minimizer of ½xᵀHx on x_1 = 1
        lo, hi = A @ x - rng.uniform(0.1, 1.0, 2 * m), A @ x + rng.uniform(0.1, 1.0, 2 * m)
        lo[0] = 1.0                                            # strongly active
        r = int(rng.integers(1, 2 * m))
        hi[r] = A[r] @ x                                       # touched, zero multiplier
        f = np.zeros(m)
        want = brute_force(H, f, A, lo, hi)
        got = kkt_polish(H, f, A, lo, hi, want)
        assert got is not None
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("scale", [1e-3, 1.0])
def test_a_guess_a_little_wrong_is_refused_at_any_scale(scale: float) -> None:
    """The free optimum is 1e-7 (relative) inside a bound, and both guesses say that bound is active: the
    point on the bound has a multiplier of the wrong sign, 1e-7 of the cost's scale. It is no optimum (1e-10 ·
    scale from the oracle's), so the answer is None, also where 1e-7 of the scale is below 1e-9 in absolute
    terms: the sign test's tolerance is relative to max|f|."""
    H, A = np.eye(1), np.eye(1)
    lo, hi = np.array([-scale]), np.array([scale])
    for side in (1.0, -1.0):
        f = np.array([-side * scale * (1.0 - 1e-7)])
        want = brute_force(H, f, A, lo, hi)
        assert abs(float(want[0]) - side * scale) > 0.5e-7 * scale
        assert kkt_polish(H, f, A, lo, hi, np.array([side * scale]), np.array([side * 1.0])) is None


@pytest.mark.parametrize("scale", [1.0, 1e6])
def test_dependent_active_rows_with_the_rate_row_first(scale: float) -> None:
    """u_1 <= 0.6, u_2 <= 1, u_2 - u_1 <= 0.4, all active at the optimum (0.6, 1) of a pull to (5, 5): three
    rows for two unknowns, the rate row listed first (a norm of √2, not 1), also with every row 1e6 times
    longer. Dropping the dependent row needs an orthonormal basis and a threshold relative to the row."""
    H, f = np.eye(2), -np.array([5.0, 5.0])
    A = scale * np.array([[-1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    lo = scale * np.array([-5.0, -5.0, -5.0])
    hi = scale * np.array([0.4, 0.6, 1.0])
    want = brute_force(H, f, A, lo, hi)
    np.testing.assert_allclose(want, [0.6, 1.0], atol=1e-9)
    for guess in (None, np.array([4.0, 8.4, 0.0]) / scale):
        x = kkt_polish(H, f, A, lo, hi, want, guess)
        assert x is not None
        np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-12)
    x = active_set(H, f, A, lo, hi, np.zeros(2))
    assert x is not None
    np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize(("f", "want"), [([-3.0, 0.5], [1.0, -0.5]), ([-0.5, 0.25], [0.5, -0.25])],
                         ids=["beside-an-active-bound", "alone"])
def test_a_zero_row_with_a_tight_bound_guessed_active_is_dropped(f: list[float], want: list[float]) -> None:
    """A row of zeros with 0 <= 0 <= 0 holds for every x and is always "touched" by the primal guess (its span is
    0). Guessed active beside the active bound u_1 <= 1, or alone (a free optimum), its KKT system is singular:
    it is dropped as dependent and the optimum found."""
    H = np.eye(2)
    A = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    lo, hi = np.array([0.0, -1.0, -1.0]), np.array([0.0, 1.0, 1.0])
    best = brute_force(H, np.array(f), A, lo, hi)
    np.testing.assert_allclose(best, want, atol=1e-12)
    x = kkt_polish(H, np.array(f), A, lo, hi, best)
    assert x is not None
    np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("seed", range(12))
def test_the_order_of_the_rows_does_not_matter(seed: int) -> None:
    """The MPC's problems with their rows shuffled (box and rate rows mixed): both methods give the oracle's."""
    rng = np.random.default_rng(1000 + seed)
    H, f, A, lo, hi, x0 = _problem(rng)
    perm = rng.permutation(A.shape[0])
    A, lo, hi = A[perm], lo[perm], hi[perm]
    want = brute_force(H, f, A, lo, hi)
    x = active_set(H, f, A, lo, hi, x0)
    assert x is not None
    np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-9)
    x = kkt_polish(H, f, A, lo, hi, want + 1e-9)
    assert x is not None
    np.testing.assert_allclose(x, want, rtol=0.0, atol=1e-9)


def test_an_interior_optimum_takes_the_full_step_then_one_check() -> None:
    """Alg. 16.3's step length is α = min(1, ...) (Nocedal & Wright): from a feasible x0 the first
    step goes to the unconstrained minimizer, which the segment from x0 keeps feasible when it is interior, and
    the second iteration confirms it (no bound to drop). So two iterations suffice, one does not; also where a
    step twice as long would cross a bound. By hand: H = I, f = (-1, 0), x* = (1, 0) inside |x_i| <= 1.5."""
    H, f, A = np.eye(2), np.array([-1.0, 0.0]), np.eye(2)
    lo, hi = np.full(2, -1.5), np.full(2, 1.5)
    x0 = np.zeros(2)
    got = active_set(H, f, A, lo, hi, x0, max_iter=2)
    assert got is not None and np.array_equal(got, [1.0, 0.0])
    assert active_set(H, f, A, lo, hi, x0, max_iter=1) is None
    rng, tried = np.random.default_rng(5), 0
    for _ in range(40):
        H, f, A, lo, hi, x0 = _problem(rng)
        want = brute_force(H, f, A, lo, hi)
        ax, a2 = A @ want, A @ (2.0 * want - x0)
        if np.min(np.r_[hi - ax, ax - lo]) < 1e-6 or np.all((a2 <= hi) & (a2 >= lo)):
            continue                                     # on a bound, or a doubled step stays feasible
        got = active_set(H, f, A, lo, hi, x0, max_iter=2)
        assert got is not None
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)
        tried += 1
    assert tried >= 3, tried


# --- active_set's round-off thresholds at their edges, each path worked out by hand (Nocedal & Wright, Alg. 16.3):
# exact binary data, so that a step, a multiplier or a row's A p lands exactly on the documented threshold; each
# iteration is one KKT solve, so ``max_iter`` shows which path was taken ------------------------------------------

@pytest.mark.parametrize("x0_1", [0.0, 2.0])
def test_a_step_of_at_most_1e_14_max_x_counts_as_zero(x0_1: float) -> None:
    """H = I, |x_i| <= 4, from x0 = (x0_1, 0) (max|x0| = 1 or 2). The first step is x* - x0 = (0, s): with s
    exactly 1e-14 · max(1, max|x0|) it counts as zero, so the first iteration checks (no bound in the working set)
    and returns x* = -f itself; one ulp more is a real step, taken in full, and the check comes second."""
    H, A = np.eye(2), np.eye(2)
    lo, hi = np.full(2, -4.0), np.full(2, 4.0)
    x0 = np.array([x0_1, 0.0])
    thr = 1e-14 * max(1.0, x0_1)
    for s, iters in ((thr, 1), (np.nextafter(thr, 1.0), 2)):
        f = -(x0 + np.array([0.0, s]))
        want = np.array([x0_1, s])
        assert active_set(H, f, A, lo, hi, x0, max_iter=iters - 1) is None
        got = active_set(H, f, A, lo, hi, x0, max_iter=iters)
        assert got is not None and np.array_equal(got, want)


def _vertex_pull(eps: float, big: float, side: float) -> tuple[np.ndarray, ...]:
    """H = [[1, -1/2], [-1/2, 1]], bounds x_i <= 0 (side +1) or x_i >= 0 (side -1), f = side · (eps, -big), from
    the vertex x0 = 0. By hand: the free step -H⁻¹f points out of both bounds; x_1's blocks first (α = 0), then
    the step along x_1 = 0 (p_2 = side · big) is blocked by x_2's (α = 0); at the vertex the step is 0 and the
    multipliers are -f, so x_1's is side · (-eps): of the wrong sign by eps. The optimum is (-side · eps, 0)."""
    H = np.array([[1.0, -0.5], [-0.5, 1.0]])
    f = side * np.array([eps, -big])
    lo, hi = (np.full(2, -8.0), np.zeros(2)) if side > 0 else (np.zeros(2), np.full(2, 8.0))
    return H, f, np.eye(2), lo, hi, np.zeros(2)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_multiplier_wrong_by_at_most_1e_12_max_f_keeps_its_bound(side: float) -> None:
    """At the threshold (eps = 1e-12 · max|f|, max|f| = 2: exact) the check at the vertex accepts it: the
    vertex is the answer in 3 iterations (the KKT test allows 1e-9 of the scale). Beyond it (one ulp more, at
    max|f| = 1, and 1.5e-12 at max|f| = 1) x_1's bound is dropped: a step to (-side · eps, 0) and a check,
    5 iterations, and there the optimum itself."""
    H, f, A, lo, hi, x0 = _vertex_pull(1e-12 * 2.0, 2.0, side)
    assert active_set(H, f, A, lo, hi, x0, max_iter=2) is None
    got = active_set(H, f, A, lo, hi, x0, max_iter=3)
    assert got is not None and np.array_equal(got, [0.0, 0.0])
    for eps in (np.nextafter(1e-12, 1.0), 1.5e-12):
        H, f, A, lo, hi, x0 = _vertex_pull(eps, 1.0, side)
        assert active_set(H, f, A, lo, hi, x0, max_iter=4) is None
        got = active_set(H, f, A, lo, hi, x0, max_iter=5)
        assert got is not None and np.array_equal(got, [-side * eps, 0.0])


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_row_with_a_p_at_most_1e_12_max_p_max_a_does_not_block(side: float) -> None:
    """H = I, from x0 = 0, on the bound of the row (2, 0) · x <= 0 (side +1) or >= 0 (side -1); f = (-side · d,
    -2), so the free step is p = (side · d, 2) and that row's A p = side · 2d, against 1e-12 · max|p| · max|A_i|
    = 4e-12 (exact). With 2d exactly 4e-12 the row does not block: the step is taken in full, crossing the bound
    by 4e-12 (within feas_tol), and the check returns x* = -f in 2 iterations. One ulp more and it blocks (α = 0):
    a step along it and a check, 3 iterations, ending on the bound."""
    H, A = np.eye(2), np.array([[2.0, 0.0], [0.0, 1.0]])
    lo, hi = (np.array([-8.0, -4.0]), np.array([0.0, 4.0])) if side > 0 else (np.array([0.0, -4.0]),
                                                                             np.array([8.0, 4.0]))
    d = 1e-12 * 2.0 * 2.0 / 2.0
    f = np.array([-side * d, -2.0])
    assert active_set(H, f, A, lo, hi, np.zeros(2), max_iter=1) is None
    got = active_set(H, f, A, lo, hi, np.zeros(2), max_iter=2)
    assert got is not None and np.array_equal(got, [side * d, 2.0])
    f = np.array([-side * np.nextafter(d, 1.0), -2.0])
    assert active_set(H, f, A, lo, hi, np.zeros(2), max_iter=2) is None
    got = active_set(H, f, A, lo, hi, np.zeros(2), max_iter=3)
    assert got is not None and np.array_equal(got, [0.0, 2.0])


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_of_rows_blocking_at_the_same_step_the_first_enters(side: float) -> None:
    """H = I, x0 = 0, x* = side · (2, 2); the rows x_1 + x_2 <= 2 and x_1 <= 1 (side -1: >= -2, >= -1) both
    block the first step at α = 1/2, at side · (1, 1), which is the optimum. With the diagonal row first it
    enters; the step on it is 0 and the check ends: 2 iterations. With the box row first, it enters instead: a
    step along x_1 = ±1 is blocked at once by the diagonal row, then the check (the box row's multiplier is 0):
    3 iterations."""
    H = np.eye(2)
    f = -side * np.array([2.0, 2.0])
    diagonal_first = ([[1.0, 1.0], [1.0, 0.0]], [2.0, 1.0], 2)
    box_first = ([[1.0, 0.0], [1.0, 1.0]], [1.0, 2.0], 3)
    for rows, bounds, iters in (diagonal_first, box_first):
        A, b = np.array(rows), side * np.array(bounds)
        lo, hi = (np.full(2, -10.0), b) if side > 0 else (b, np.full(2, 10.0))
        assert active_set(H, f, A, lo, hi, np.zeros(2), max_iter=iters - 1) is None
        got = active_set(H, f, A, lo, hi, np.zeros(2), max_iter=iters)
        assert got is not None and np.array_equal(got, side * np.array([1.0, 1.0]))


def _arc(n_vertices: int, centre: np.ndarray) -> tuple[np.ndarray, ...]:
    """Edges 0 ... n of a polygon around the unit circle (tangent lines, normals 0.5° apart from -90°) moved to
    ``centre``, H = I, x* = centre + 4 · (normal of edge n), from x0 = the tangent point of edge 0."""
    th = np.deg2rad(-90.0 + 0.5 * np.arange(n_vertices + 1))
    A = np.c_[np.cos(th), np.sin(th)]
    hi = 1.0 + A @ centre
    return np.eye(2), -(centre + 4.0 * A[-1]), A, hi - 100.0, hi, centre + A[0], centre + A[-1]


def test_the_search_stops_after_max_iter_iterations_200_by_default() -> None:
    """A path of exactly 201 iterations, by hand: x* is outside edge 0 at x0, which blocks at once (α = 0, 1
    iteration); each of the 99 vertices then takes two (a step along the edge, blocked by the next at the vertex;
    a zero step there whose check drops the edge behind); on the last edge the step to its tangent point and the
    check (2). The arc is centred 1024 from the origin so that the vertices' steps, round-off of edges 0.5° apart
    (about 1e-13), are below the zero-step threshold 1e-14 · max|x| (1e-11). 201 iterations find the optimum,
    200 do not, and neither does the default."""
    H, f, A, lo, hi, x0, want = _arc(99, np.array([1024.0, 0.0]))
    got = active_set(H, f, A, lo, hi, x0, max_iter=201)
    assert got is not None
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)
    assert active_set(H, f, A, lo, hi, x0, max_iter=200) is None
    assert active_set(H, f, A, lo, hi, x0) is None
    H, f, A, lo, hi, x0, want = _arc(98, np.array([1024.0, 0.0]))    # 199 iterations: within the default
    got = active_set(H, f, A, lo, hi, x0)
    assert got is not None and active_set(H, f, A, lo, hi, x0, max_iter=198) is None
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)


def test_a_dependent_row_that_blocks_a_round_off_step_is_put_back() -> None:
    """u(k-1) = 0.6 with a move bound of 0.4: the box row u_1 <= 1 and the first move row u_1 - u(k-1) <= 0.4
    are the same bound. Pulled hard, the search reaches the vertex of the box row and a second row with the
    working set full (two rows, two variables), where the step is 0 but for round-off: for these problems above
    1e-14, so it is taken, and the coincident move row, dependent on the working set, "blocks" it (found when
    this was written: H = [[3, -1], [-1, 3]], f = -100 · (3, -1) gives a step of 1.7e-14). The row must be put
    back: a dependent working set makes the KKT system singular. Each is the oracle's optimum."""
    m = 2
    A = np.vstack([np.eye(m), np.eye(m) - np.eye(m, k=-1)])
    lo = np.r_[np.full(m, -1.0), 0.6 - 0.4, np.full(m - 1, -0.4)]
    hi = np.r_[np.full(m, 1.0), 0.6 + 0.4, np.full(m - 1, 0.4)]
    H = np.array([[3.0, -1.0], [-1.0, 3.0]])
    for scale, pull in ((100.0, (3.0, -1.0)), (1e3, (1.0, 0.5)), (1e3, (7.0, -1.0)), (1e4, (3.0, 1.0)),
                        (1e4, (0.5, 0.5)), (3e3, (0.5, 3.0))):
        f = -scale * np.array(pull)
        want = brute_force(H, f, A, lo, hi)
        got = active_set(H, f, A, lo, hi, np.full(m, 0.6))
        assert got is not None
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


# --- kkt_polish at its edges ------------------------------------------------------------------------------------

@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_multiplier_wrong_by_exactly_1e_9_of_the_scale_is_accepted(side: float) -> None:
    """H = I, the bound x_1 <= 0 (side -1: >= 0) guessed active by the multipliers, f = (side · e, -1): the
    multiplier is -side · e and the scale max(max|f|, max|λ|) is 1. With e = 1e-9 exactly the point (0, 1) on
    the bound is accepted (1e-9 from the optimum (-side · e, 1)); one ulp more it is refused, and the primal
    guess from (0, 1) guesses the same bound: None."""
    H, A = np.eye(2), np.eye(2)
    lo, hi = (np.full(2, -4.0), np.array([0.0, 4.0])) if side > 0 else (np.array([0.0, -4.0]), np.full(2, 4.0))
    y = np.array([side, 0.0])
    got = kkt_polish(H, np.array([side * 1e-9, -1.0]), A, lo, hi, np.array([0.0, 1.0]), y)
    assert got is not None and np.array_equal(got, [0.0, 1.0])
    f = np.array([side * np.nextafter(1e-9, 1.0), -1.0])
    assert kkt_polish(H, f, A, lo, hi, np.array([0.0, 1.0]), y) is None


def test_nearly_parallel_active_rows_that_lapack_solves_give_their_vertex() -> None:
    """x_1 <= 0 and x_1 + 2^-31 x_2 <= 0: dependent within 1e-9 for the retry's test, yet the KKT system with
    both (H = I/2) is solved exactly. The optimum is their vertex 0 (multipliers 4 and 4 for f = -(8, 2^-29)), and
    a first solve that certifies is the answer: not the retry without the second row, whose point (0, 2^-28) is
    3.7e-9 away."""
    d = 2.0**-31
    H, A = 0.5 * np.eye(2), np.array([[1.0, 0.0], [1.0, d]])
    f = -np.array([8.0, 4.0 * d])
    lo, hi = np.full(2, -8.0), np.zeros(2)
    for guess in (np.array([4.0, 4.0]), None):
        got = kkt_polish(H, f, A, lo, hi, np.zeros(2), guess)
        assert got is not None and np.array_equal(got, [0.0, 0.0])


def test_a_singular_kkt_system_is_stepped_along_its_ray_of_descent() -> None:
    """H = diag(1, 0) (semidefinite: the MPC's H = GᵀG with w2 = 0 is so to working precision when b1 is small,
    test_mpc.py::test_the_fallback_solves_a_saturated_turn_whose_hessian_is_singular_to_working_precision). From
    x0 = 0 the first KKT system is H alone, exactly singular; the cost falls linearly along x_2 (f_2 = -1), so the
    method goes down that ray to x_2 = 1 and then to the optimum (1/2, 1), the oracle's. Where the cost is flat
    along the null direction too (f_2 = 0: no unique minimizer) it still gives up, and without a bound across the
    ray (x_2 free) the problem is unbounded: None."""
    H = np.diag([1.0, 0.0])
    A, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    f = np.array([-0.5, -1.0])
    np.testing.assert_allclose(brute_force(H, f, A, lo, hi), [0.5, 1.0], atol=1e-12)
    x = active_set(H, f, A, lo, hi, np.zeros(2))
    assert x is not None and np.array_equal(x, [0.5, 1.0])
    assert active_set(H, np.array([-0.5, 0.0]), A, lo, hi, np.zeros(2)) is None
    assert active_set(H, f, A[:1], lo[:1], hi[:1], np.zeros(2)) is None


def test_singular_kkt_systems_more_ways() -> None:
    """The ray of descent blocked by row 0 (the same problem as above, rows swapped: the block's index 0 is a
    block); H = 0 (every direction has zero curvature: the ray is -g, then the second coordinate's ray) gives the
    vertex (1, 1); H = [[1, 1], [1, 1]] with f = -(3, 3): the cost is flat along (1, -1), the least-squares step
    (3/2, 3/2) is blocked at (1, 1), the optimum (x_1 + x_2 = 3 is out of reach); with f = -(1, 1) the valley
    x_1 + x_2 = 1 is reached unblocked and is all optimal: not unique, None."""
    H, f = np.diag([1.0, 0.0]), np.array([-0.5, -1.0])
    A, lo, hi = np.array([[0.0, 1.0], [1.0, 0.0]]), -np.ones(2), np.ones(2)
    x = active_set(H, f, A, lo, hi, np.zeros(2))
    assert x is not None and np.array_equal(x, [0.5, 1.0])
    for H, f, want in ((np.zeros((2, 2)), -np.ones(2), [1.0, 1.0]), (np.ones((2, 2)), -3.0 * np.ones(2), [1, 1])):
        np.testing.assert_allclose(brute_force(H, f, np.eye(2), lo, hi), want, atol=1e-12)
        x = active_set(H, f, np.eye(2), lo, hi, np.zeros(2))
        assert x is not None and np.array_equal(x, want)
    assert active_set(np.ones((2, 2)), -np.ones(2), np.eye(2), lo, hi, np.zeros(2)) is None


@pytest.mark.parametrize("scale", [1.0, 1e-9])
def test_the_ray_is_the_part_of_minus_g_in_the_null_directions_only(scale: float) -> None:
    """H = s·diag(1, 0), f = -s·(1, 1), 0 <= x <= (2, 5), from x0 = 0 (s scales the cost, not the optimum (1, 5),
    the oracle's). K = H: its null eigenvalue is 0, the other s; the ray is -g's part along x_2 only, (0, s), to
    x_2 = 5, then the step to x_1 = 1, then the check: 3 iterations. Counting every eigenvalue as null (a
    threshold n/eps·max|w|, or n·eps/max|w|, which exceeds s = 1e-9 = max|w|) makes the ray -g itself, s·(1, 1),
    which x_1 = 2 blocks; the method then needs 5 iterations or more."""
    H, f = scale * np.diag([1.0, 0.0]), -scale * np.ones(2)
    A, lo, hi = np.eye(2), np.zeros(2), np.array([2.0, 5.0])
    np.testing.assert_allclose(brute_force(H, f, A, lo, hi), [1.0, 5.0], atol=1e-12)
    x = active_set(H, f, A, lo, hi, np.zeros(2), max_iter=3)
    assert x is not None and np.array_equal(x, [1.0, 5.0])
    assert active_set(H, f, A, lo, hi, np.zeros(2), max_iter=2) is None


def test_a_ray_of_exactly_1e_12_max_g_is_round_off() -> None:
    """H = c·diag(1, 0), f = -c·(1, 1e-12) with c = 1e3 (the oracle's comparison of costs is absolute, 1e-12: c
    lets it see the pull along x_2), rows x_1, x_2 (within ±10) and x_1 + x_2 <= 2, from x0 = 0: K = H, the ray's
    part d = (0, c·1e-12) is exactly 1e-12·max|g| (eigh's eigenvectors of a diagonal K are exact), which counts as
    round-off: the least-squares step (1, 0); there g = (0, -c·1e-12), a ray along x_2 beyond round-off, blocked by
    x_1 + x_2 <= 2 at (1, 1); the step on that row to the optimum (1 - 1e-12, 1 + 1e-12), the oracle's; the check:
    4 iterations. Were the first d a ray, the method would go to (0, 2), step, check: 3."""
    H, f = 1e3 * np.diag([1.0, 0.0]), -1e3 * np.array([1.0, 1e-12])
    A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    lo, hi = np.full(3, -10.0), np.array([10.0, 10.0, 2.0])
    want = brute_force(H, f, A, lo, hi)
    np.testing.assert_allclose(want, [1.0 - 1e-12, 1.0 + 1e-12], rtol=0, atol=1e-15)
    x = active_set(H, f, A, lo, hi, np.zeros(2), max_iter=4)
    assert x is not None
    np.testing.assert_allclose(x, want, rtol=0, atol=1e-15)
    assert active_set(H, f, A, lo, hi, np.zeros(2), max_iter=3) is None
