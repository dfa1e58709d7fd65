"""An exact reference for the MPC problem, written from the paper's Eqs. (29)-(34) alone, KKT-certified.

Nothing here reads ``control.mpc``'s matrices: the prediction is Eq. (29) run step by step (the columns of its
affine map are found by running it on unit inputs), the cost is Eqs. (30)-(32) as a sum of squared residuals
(the first move counted against the last applied command, as Eqs. 36-38), the constraints are Eqs. (33)-(34)
written row by row for every step of the horizon, and ramp move blocking is written as its definition (Δu equal
within a block, zero after the blocks). The QP is solved by a primal active-set method (Nocedal & Wright,
Alg. 16.3) from the feasible point "hold u(k-1)", and the answer is accepted only if it passes a KKT check
(stationarity, feasibility, multiplier signs, complementarity) done here as well.

Used by the tests (tests/control/test_mpc.py) and by bench/control.py (the hold/error sweep).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

MM = 1e-3  # the reference's variables are millimetres (the problem is ill-scaled in metres)


@dataclass(frozen=True)
class Case:
    """One MPC problem of Eqs. (29)-(34).

    ``theta = [-a, b]``; ``y_hist = [y(k) … y(k-n+1)]`` rad; ``u_hist = [u(k-1) … u(k-n)]`` m.
    """

    theta: FloatArray
    y_hist: FloatArray
    u_hist: FloatArray
    ref_rad: float
    w1: float
    w2: float
    horizon: int = 5
    s1_rad: float = 2.0 * np.pi
    s2_m: float = 0.01
    u_max_m: float = 0.005
    du_max_m: float = 1e-4
    blocks: tuple[int, ...] | None = None
    terminal_weight: float = 0.0


@dataclass(frozen=True)
class Answer:
    """The certified optimum: planned inputs ``u(k) … u(k+p-1)`` (m), Eq. (32) at them, and the certificate."""

    u_m: FloatArray
    cost: float
    kkt_residual: float
    active: int


def simulate_eq29(theta: FloatArray, y_hist: FloatArray, u_hist: FloatArray, u_plan_m: FloatArray) -> FloatArray:
    """Eq. (29) step by step: ``y(k+1) … y(k+p)`` for the planned inputs ``u(k) … u(k+p-1)``."""
    n = theta.size // 2
    a, b = -theta[:n], theta[n:]
    ys, us = [float(v) for v in y_hist], [float(v) for v in u_hist]
    out = []
    for u in u_plan_m:
        us = [float(u), *us]
        y = sum(b[j] * us[j] for j in range(n)) - sum(a[j] * ys[j] for j in range(n))
        out.append(y)
        ys = [y, *ys]
    return np.array(out)


def _inputs_map(case: Case) -> tuple[FloatArray, FloatArray]:
    """``u = T d + t0`` (mm) for the decision ``d``: the inputs themselves, or the block increments."""
    p = case.horizon
    u_prev_mm = float(case.u_hist[0]) / MM
    if case.blocks is None:
        return np.eye(p), np.zeros(p)
    du_of_d = np.zeros((p, len(case.blocks)))     # Δu(k+t) = d_j inside block j, 0 after the blocks
    t = 0
    for j, length in enumerate(case.blocks):
        du_of_d[t:t + length, j] = 1.0
        t += length
    return np.cumsum(du_of_d, axis=0), np.full(p, u_prev_mm)


def _residuals(case: Case) -> tuple[FloatArray, FloatArray]:
    """The residual vector of Eqs. (30)-(32) as ``M d - c`` (J = |M d - c|² times a constant)."""
    p = case.horizon
    T, t0 = _inputs_map(case)
    free = simulate_eq29(case.theta, case.y_hist, case.u_hist, t0 * MM)
    G = np.column_stack([simulate_eq29(case.theta, case.y_hist, case.u_hist, (t0 + T[:, j]) * MM) - free
                         for j in range(T.shape[1])])                     # Eq. (29) is affine in u
    big = max(case.w1, case.w2)                 # only their ratio moves the minimizer: keep w1 = 1e-320 in range
    wy, wd = case.w1 / big / case.s1_rad, case.w2 / big / case.s2_m
    wmax = max(wy, wd)
    wy, wd = wy / wmax, wd / wmax
    diff = np.eye(p) - np.eye(p, k=-1)                                    # Δu(k+i) = u(k+i) - u(k+i-1)
    e1 = np.zeros(p)
    e1[0] = float(case.u_hist[0]) / MM
    rows = [wy * G, wd * MM * diff @ T]                                   # Eq. (30), Eq. (31)
    rhs = [wy * (case.ref_rad - free), wd * MM * (e1 - diff @ t0)]
    if case.terminal_weight > 0.0:
        rows.append(case.terminal_weight * wy * G[-1:])
        rhs.append(case.terminal_weight * wy * (case.ref_rad - free[-1:]))
    return np.vstack(rows), np.concatenate(rhs)


def _constraints(case: Case) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eqs. (33)-(34) for every step of the horizon as ``lo <= C d <= hi`` (mm)."""
    p = case.horizon
    T, t0 = _inputs_map(case)
    diff = np.eye(p) - np.eye(p, k=-1)
    e1 = np.zeros(p)
    e1[0] = float(case.u_hist[0]) / MM
    C = np.vstack([T, diff @ T])
    shift = np.concatenate([t0, diff @ t0 - e1])
    u_max, du_max = case.u_max_m / MM, case.du_max_m / MM
    bound = np.concatenate([np.full(p, u_max), np.full(p, du_max)])
    return C, -bound - shift, bound - shift


def cost_eq32(case: Case, u_plan_m: FloatArray) -> float:
    """Eq. (32) (plus the optional terminal term) evaluated directly from a step-by-step prediction."""
    y = simulate_eq29(case.theta, case.y_hist, case.u_hist, u_plan_m)
    du = np.diff(np.r_[case.u_hist[0], u_plan_m])
    j = float(np.sum((case.w1 * (case.ref_rad - y) / case.s1_rad) ** 2)
              + np.sum((case.w2 * du / case.s2_m) ** 2))
    return j + float((case.w1 * case.terminal_weight * (case.ref_rad - y[-1]) / case.s1_rad) ** 2)


def solve(case: Case, max_iter: int = 500) -> Answer:
    """The exact optimum of ``case`` (|u(k-1)| <= u_max: then holding u(k-1) is feasible), certified.

    Raises
    ------
    ArithmeticError
        If the active-set method does not converge or its answer fails the KKT check.
    """
    if abs(float(case.u_hist[0])) > case.u_max_m:
        raise ValueError("the reference starts from 'hold u(k-1)', which needs |u(k-1)| <= u_max")
    M, c = _residuals(case)
    scale = max(float(np.max(np.abs(M))), 1e-300)
    M, c = M / scale, c / scale                          # same minimizer; J = scale² |M d - c|²
    H, g0 = M.T @ M, -(M.T @ c)                          # ½ dᵀ H d + g0ᵀ d is J / (2 scale²) up to a constant
    C, lo, hi = _constraints(case)
    m = H.shape[0]
    T, t0 = _inputs_map(case)
    d = np.zeros(m) if case.blocks is not None else np.full(m, float(case.u_hist[0]) / MM)   # hold u(k-1)
    work: dict[int, int] = {}                            # row -> +1 (at hi) / -1 (at lo)
    at_min = False                                       # d minimizes on the working set (a full step was taken)
    for _ in range(max_iter):
        rows = list(work)
        g = H @ d + g0
        step, mu = _eqp(H, g, C[rows])
        if at_min or np.max(np.abs(step)) <= 1e-14 * max(1.0, float(np.max(np.abs(d)))):
            at_min = False
            signed = np.array([mu[i] * work[r] for i, r in enumerate(rows)])   # >= 0 at the optimum
            if not rows or float(np.min(signed)) >= -1e-14 * max(1.0, float(np.max(np.abs(g0)))):
                return _certify(case, H, g0, C, lo, hi, work, T, t0)
            del work[rows[int(np.argmin(signed))]]
            continue
        alpha, block = 1.0, None
        cs = C @ step
        cd = C @ d
        tiny = 1e-12 * float(np.max(np.abs(step))) * np.max(np.abs(C), axis=1)   # round-off of a row's C p
        for r in range(C.shape[0]):
            if r in work:
                continue
            if cs[r] > tiny[r] and (hi[r] - cd[r]) / cs[r] < alpha:
                alpha, block = max((hi[r] - cd[r]) / cs[r], 0.0), (r, 1)
            elif cs[r] < -tiny[r] and (lo[r] - cd[r]) / cs[r] < alpha:
                alpha, block = max((lo[r] - cd[r]) / cs[r], 0.0), (r, -1)
        d = d + alpha * step
        at_min = block is None
        if block is not None:
            work[block[0]] = block[1]
            if np.linalg.matrix_rank(C[list(work)]) < len(work):   # a dependent row "blocks" a round-off step:
                del work[block[0]]                                 # d already minimizes on the working set
                at_min = True
    raise ArithmeticError("active-set reference did not converge")


def _eqp(H: FloatArray, g: FloatArray, Cw: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The step of the equality-constrained subproblem ``min ½pᵀHp + gᵀp, Cw p = 0`` and its multipliers."""
    m, k = H.shape[0], Cw.shape[0]
    K = np.zeros((m + k, m + k))
    K[:m, :m], K[:m, m:], K[m:, :m] = H, Cw.T, Cw
    sol = np.linalg.solve(K, np.r_[-g, np.zeros(k)])
    return sol[:m], sol[m:]                      # H p + g + Cwᵀ μ = 0: μ >= 0 at an upper, <= 0 at a lower bound


def _certify(case: Case, H: FloatArray, g0: FloatArray, C: FloatArray, lo: FloatArray, hi: FloatArray,
             work: dict[int, int], T: FloatArray, t0: FloatArray) -> Answer:
    """Re-solve exactly on the final working set, then check every KKT condition; raise if one fails.

    (The working set, not the rows found active afterwards: when more bounds are active than there are inputs,
    only some independent subsets carry multipliers of the right signs, and the method has found one.)
    """
    keep = list(work)
    up = np.zeros(C.shape[0], dtype=bool)
    up[[r for r, side in work.items() if side > 0]] = True
    m, k = H.shape[0], len(keep)
    K = np.zeros((m + k, m + k))
    K[:m, :m], K[:m, m:], K[m:, :m] = H, C[keep].T, C[keep]
    target = np.where(up[keep], hi[keep], lo[keep]) if k else np.zeros(0)
    sol = np.linalg.solve(K, np.r_[-g0, target])
    d, y = sol[:m], sol[m:]                                # H d + g0 + C_wᵀ y = 0; y >= 0 at hi, <= 0 at lo
    cd = C @ d
    gscale = max(float(np.max(np.abs(g0))), float(np.max(np.abs(H @ d))), 1e-300)
    stat = float(np.max(np.abs(H @ d + g0 + C[keep].T @ y))) / gscale
    feas = float(max(np.max(cd - hi), np.max(lo - cd), 0.0))
    sign_ok = all((y[i] >= -1e-12 * gscale) if up[r] else (y[i] <= 1e-12 * gscale) for i, r in enumerate(keep))
    if not (stat <= 1e-12 and feas <= 1e-10 and sign_ok):   # 1e-10 mm = 1e-13 m; complementarity by construction
        raise ArithmeticError(f"reference failed its KKT check: stationarity {stat:.3g}, feasibility {feas:.3g}, "
                              f"multiplier signs {sign_ok}")
    u_m = (T @ d + t0) * MM
    return Answer(u_m, cost_eq32(case, u_m), stat, k)
