"""Exact finishing of a small QP from an approximate solution: active-set KKT solve with a certificate.

For ``min ½ xᵀHx + fᵀx  s.t.  lo <= A x <= hi`` with H positive definite, a point that satisfies the KKT
conditions (stationarity, primal feasibility, multipliers of the right sign, complementarity) is *the* optimum.
``kkt_polish`` guesses the active set from an approximate primal-dual pair (OSQP's), solves the equality-
constrained KKT system exactly, and returns the result only if it passes that test. It replaces OSQP's own
polishing, which prints on every unconstrained solve (osqp#785) and can accept a wrong polished point (osqp#790).

``active_set`` is the exact fallback of every backend: a primal active-set method (Nocedal & Wright, Alg. 16.3)
from a feasible point, finished by the same certificate. It is slower (numpy, a KKT solve per iteration) but
needs no heuristic to succeed, so the controller holds only when no feasible point is known (docs/control.md).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack

__all__ = ["active_set", "kkt_polish"]

FloatArray = npt.NDArray[np.float64]

_dgesv = lapack.dgesv


def kkt_polish(H: FloatArray, f: FloatArray, A: FloatArray, lo: FloatArray, hi: FloatArray,
               x: FloatArray, y: FloatArray | None = None, *, feas_tol: float = 1e-10,
               guess_tol: float = 1e-6) -> FloatArray | None:
    """Exact KKT point near ``(x, y)``, or None if no guessed active set certifies.

    Parameters
    ----------
    H, f : ndarray
        Positive definite Hessian (m × m) and linear term (m).
    A, lo, hi : ndarray
        Constraints ``lo <= A x <= hi`` (rows × m).
    x : ndarray
        Approximate primal solution.
    y : ndarray, optional
        Approximate multipliers in OSQP's convention (``H x + f + Aᵀ y = 0``; ``y > 0`` at an upper bound,
        ``y < 0`` at a lower one).
    feas_tol : float
        Allowed violation of a bound by the returned point, in the units of ``A x``.
    guess_tol : float
        Relative size below which a multiplier or a distance to a bound counts as zero in the guesses.

    Returns
    -------
    ndarray or None
        The certified optimum: within ``feas_tol`` of every bound, and each multiplier of its active set of the
        right sign within ``1e-9 * max(max|f|, max|λ|)`` (round-off of a weakly active bound's zero).
    """
    if y is not None:
        # multipliers are gradients: compare them with the cost's own scale, not with each other
        thr = guess_tol * max(float(np.max(np.abs(f))), 1e-300)
        z = _solve_active(H, f, A, lo, hi, y > thr, y < -thr, feas_tol)
        if z is not None:
            return z
    ax = A @ x                                  # second guess (only when needed): the primal distances
    span = np.maximum(hi - lo, 1e-300)
    near_hi = (hi - ax) <= guess_tol * span
    near_lo = (ax - lo) <= guess_tol * span
    return _solve_active(H, f, A, lo, hi, near_hi, near_lo & ~near_hi, feas_tol)


def active_set(H: FloatArray, f: FloatArray, A: FloatArray, lo: FloatArray, hi: FloatArray, x0: FloatArray,
               *, feas_tol: float = 1e-10, max_iter: int = 200) -> FloatArray | None:
    """The certified optimum by a primal active-set method from the feasible point ``x0`` (None if it fails).

    Parameters are those of ``kkt_polish``; ``x0`` must satisfy ``lo <= A x0 <= hi`` (within ``feas_tol``).
    None also when the search has not ended within ``max_iter`` iterations (an iteration is one KKT solve, then a
    step, blocked or not, or a check of the multipliers that drops a bound or ends). ``H`` may be semidefinite
    (the MPC's is, to working precision, with w2 = 0): a singular KKT system is stepped along a direction of zero
    curvature in which the cost falls, to the first bound across it, or, if the cost is flat in every such
    direction, by its least-squares solution (``_singular_step``). None then if no bound blocks the ray
    (unbounded), or if the final re-solve on the working set is singular (the optimum is not unique).
    The working set is kept linearly independent, so degenerate vertices (more active bounds than variables,
    box and rate bounds meeting) are handled; the final point is re-solved on its working set and certified.
    Round-off, at the problem's own scale: a step p of at most ``1e-14 * max(1, max|x|)`` counts as zero (x
    minimizes on its working set); a multiplier of the wrong sign by at most ``1e-12 * max(1, max|f|)`` counts
    as of the right one; a row with ``|A_i p|`` at most ``1e-12 * max|p| * max|A_i|`` is parallel to the step (it
    does not block; the step may cross its bound by that much). Of rows that block at the same step length, the
    first in row order enters the working set.
    """
    m = H.shape[0]
    x = np.array(x0, dtype=float)
    ax = A @ x
    if np.any(ax > hi + feas_tol) or np.any(ax < lo - feas_tol):
        return None
    side = np.zeros(A.shape[0], dtype=np.int8)          # +1 at hi, -1 at lo, 0 free (the working set)
    at_min = False
    for _ in range(max_iter):
        work = np.flatnonzero(side)
        k = work.size
        K = np.zeros((m + k, m + k))
        K[:m, :m] = H
        K[:m, m:] = A[work].T
        K[m:, :m] = A[work]
        rhs = np.zeros(m + k)
        rhs[:m] = -(H @ x + f)
        _, _, sol, info = _dgesv(K, rhs)
        ray = False
        if info != 0:                                    # H singular on the working set's null space
            sol, ray = _singular_step(K, rhs, m)
        step, mu = sol[:m], sol[m:]                      # H p + g + A_wᵀ μ = 0: μ >= 0 at hi, <= 0 at lo
        if not ray and (at_min or float(np.max(np.abs(step))) <= 1e-14 * max(1.0, float(np.max(np.abs(x))))):
            at_min = False
            signed = mu * side[work]
            if k == 0 or float(np.min(signed)) >= -1e-12 * max(1.0, float(np.max(np.abs(f)))):
                return _kkt_point(H, f, A, lo, hi, side > 0, side < 0, feas_tol)
            side[work[int(np.argmin(signed))]] = 0      # the most wrongly signed bound leaves
            continue
        ap = A @ step
        ax = A @ x
        alpha, block, block_side = (math.inf if ray else 1.0), -1, 0
        tiny = 1e-12 * float(np.max(np.abs(step))) * np.max(np.abs(A), axis=1)   # round-off of a row's A p
        for r in np.flatnonzero(side == 0):
            if ap[r] > tiny[r] and (hi[r] - ax[r]) < alpha * ap[r]:
                alpha, block, block_side = max((hi[r] - ax[r]) / ap[r], 0.0), int(r), 1
            elif ap[r] < -tiny[r] and (lo[r] - ax[r]) > alpha * ap[r]:
                alpha, block, block_side = max((lo[r] - ax[r]) / ap[r], 0.0), int(r), -1
        if block < 0 and ray:
            return None                                   # unbounded below (never with Eq. 33's box rows)
        x = x + alpha * step
        at_min = block < 0
        if block >= 0:
            side[block] = block_side
            if np.linalg.matrix_rank(A[side != 0]) < int(np.count_nonzero(side)):
                side[block] = 0                           # a dependent row "blocks" only a round-off step:
                at_min = True                             # x already minimizes on the working set
    return None


def _singular_step(K: FloatArray, rhs: FloatArray, m: int) -> tuple[FloatArray, bool]:
    """The step of a singular KKT system ``K = [[H, A_wᵀ], [A_w, 0]]`` (``A_w`` independent, ``H`` semidefinite),
    and whether it is a ray.

    ``K`` is singular exactly when some ``d != 0`` has ``H d = 0`` and ``A_w d = 0``: along such a direction the
    cost is linear, ``gᵀd``. If ``-g`` (``rhs[:m]``) has a part in those directions beyond round-off, that part is
    a ray the cost falls along until a bound blocks it: returned as ``(d, 0)`` with True. Otherwise the system is
    consistent and its least-squares (minimum-norm) solution is a minimizer on the working set, with the working
    set's unique multipliers: returned with False. Reached with w2 = 0: ``H = GᵀG`` is then singular to working
    precision when b1 is small against the later coefficients (docs/control.md, *Semidefinite H*).
    """
    w, V = np.linalg.eigh(K)
    null = np.abs(w) <= K.shape[0] * np.finfo(float).eps * float(np.max(np.abs(w)))
    D = V[:m, null]
    d = D @ (D.T @ rhs[:m])
    if float(np.max(np.abs(d), initial=0.0)) > 1e-12 * float(np.max(np.abs(rhs[:m]))):
        return np.concatenate([d, np.zeros(K.shape[0] - m)]), True
    return np.linalg.lstsq(K, rhs, rcond=None)[0], False


def _solve_active(H: FloatArray, f: FloatArray, A: FloatArray, lo: FloatArray, hi: FloatArray,
                  up: npt.NDArray[np.bool_], down: npt.NDArray[np.bool_], feas_tol: float) -> FloatArray | None:
    x = _kkt_point(H, f, A, lo, hi, up, down, feas_tol)
    if x is None and bool(np.any(up | down)):
        keep = _independent(A, up | down)      # dependent active rows (box and rate bounds meeting, a zero row)
        x = _kkt_point(H, f, A, lo, hi, up & keep, down & keep, feas_tol)
    return x


def _kkt_point(H: FloatArray, f: FloatArray, A: FloatArray, lo: FloatArray, hi: FloatArray,
               up: npt.NDArray[np.bool_], down: npt.NDArray[np.bool_], feas_tol: float) -> FloatArray | None:
    """Solve the equality-constrained KKT system of the active set and test the KKT conditions."""
    m = H.shape[0]
    act = up | down
    k = int(np.count_nonzero(act))
    if k > m:
        return None
    if k == 0:
        _, _, x, info = _dgesv(H, f)               # LU with partial pivoting (LAPACK), as numpy's solve
        if info != 0:
            return None
        x = -x
        lam = np.zeros(0)
    else:
        Aw = A[act]
        K = np.zeros((m + k, m + k))
        K[:m, :m] = H
        K[:m, m:] = Aw.T
        K[m:, :m] = Aw
        rhs = np.empty(m + k)
        rhs[:m] = -f
        rhs[m:] = np.where(up[act], hi[act], lo[act])
        _, _, sol, info = _dgesv(K, rhs)
        if info != 0:                            # exactly singular
            return None
        x, lam = sol[:m], sol[m:]
    if not np.all(np.isfinite(x)):
        return None
    ax = A @ x
    if np.any(ax > hi + feas_tol) or np.any(ax < lo - feas_tol):
        return None
    if k:
        scale = max(float(np.max(np.abs(f))), float(np.max(np.abs(lam))), 1e-300)
        if np.any(lam[up[act]] < -1e-9 * scale) or np.any(lam[down[act]] > 1e-9 * scale):
            return None
    return x


def _independent(A: FloatArray, act: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """A maximal linearly independent subset of the active rows (greedy, in row order)."""
    keep = np.zeros_like(act)
    basis: list[FloatArray] = []
    for i in np.flatnonzero(act):
        v = A[i].astype(float).copy()
        for q in basis:
            v -= (q @ v) * q
        nv = float(np.linalg.norm(v))
        if nv > 1e-9 * float(np.linalg.norm(A[i])):
            basis.append(v / nv)
            keep[i] = True
    return keep
