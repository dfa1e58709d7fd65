"""The MPC problem written straight from Eqs. (29)-(34) in cvxpy: the readable formulation and the baseline.

It is formulated from the paper's equations, not from ``H`` and ``f``: the predicted outputs are variables
tied by Eq. (29) as equality constraints, the cost is Eqs. (30)-(32) (the first move counted against the last
command, as Eqs. 36-38) and the bounds are Eqs. (33)-(34). Everything that changes per step is a cvxpy
``Parameter`` (a DPP problem compiled once). Inputs are variables in millimetres, for the solver's sake.

It is not a controller backend any more and not an oracle (docs/control.md, *Backends*): Clarabel through cvxpy
holds ("optimal_inaccurate") on most problems with large weights, stops short of the optimum with small ones and
can exceed a bound by ~1e-9 m. The exact reference of the tests is ``mpc_reference`` (an active-set solve
certified by its KKT conditions). This module serves as the readable statement of the problem, checked against
that reference where Clarabel converges (tests/control/test_mpc.py), and as bench/control.py's baseline.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["CvxpyProblem"]

FloatArray = npt.NDArray[np.float64]

CLARABEL_SETTINGS: dict[str, Any] = {
    "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "tol_ktratio": 1e-8,
    "max_iter": 200,
}


class CvxpyProblem:
    """Eqs. (29)-(34) as a parametrized cvxpy problem.

    Parameters
    ----------
    order, horizon : int
        ``n`` and ``p``.
    u_max_m, du_max_m : float
        Bounds of Eqs. (33)-(34), m.
    blocks : tuple of int or None
        Ramp move blocking (equal Δu within each block, Δu = 0 after the blocks), or None (the paper).
    terminal_weight : float
        Extra weight on ``y(k+p)`` as a multiple of ``w1/s1``.
    """

    def __init__(self, order: int, horizon: int, u_max_m: float, du_max_m: float,
                 blocks: tuple[int, ...] | None = None, terminal_weight: float = 0.0) -> None:
        import cvxpy as cp

        n, p = order, horizon
        self.cp = cp
        self.a = cp.Parameter(n)
        self.b = cp.Parameter(n)
        self.y_past = cp.Parameter(n)        # y(k), …, y(k-n+1)
        self.u_past = cp.Parameter(n)        # u(k-1), …, u(k-n)
        self.ref = cp.Parameter(p)
        self.wy = cp.Parameter(nonneg=True)  # w1/s1
        self.wd = cp.Parameter(nonneg=True)  # w2/s2
        u_mm = cp.Variable(p)                # u(k) … u(k+p-1) in mm
        y = cp.Variable(p)                   # y(k+1) … y(k+p)
        yp = cp.Variable(n)                  # copies of the parameters keep the problem DPP
        up = cp.Variable(n)
        rv = cp.Variable(p)
        self.u_mm, self.y = u_mm, y
        u = 1e-3 * u_mm
        cons = [yp == self.y_past, up == self.u_past, rv == self.ref]

        def u_at(t: int) -> Any:             # u(k+t)
            return u[t] if t >= 0 else up[-t - 1]

        def y_at(t: int) -> Any:             # y(k+t)
            return y[t - 1] if t >= 1 else yp[-t]

        for i in range(1, p + 1):            # Eq. (29)
            rhs = sum(self.b[j - 1] * u_at(i - j) for j in range(1, n + 1)) \
                - sum(self.a[j - 1] * y_at(i - j) for j in range(1, n + 1))
            cons.append(y[i - 1] == rhs)
        du = [u_at(i) - u_at(i - 1) for i in range(p)]        # Eq. (36): the first move against u(k-1)
        for i in range(p):
            cons += [cp.abs(u[i]) <= u_max_m, cp.abs(du[i]) <= du_max_m]   # Eqs. (33)-(34)
        if blocks is not None:
            t = 0
            for length in blocks:
                for s in range(t + 1, t + length):
                    cons.append(du[s] == du[t])
                t += length
            cons += [du[s] == 0 for s in range(t, p)]
        j_y = cp.sum_squares(self.wy * (rv - y))              # Eq. (30)
        j_du = cp.sum_squares(self.wd * cp.hstack(du))        # Eq. (31) with Eqs. (36)-(38)
        cost = j_y + j_du                                     # Eq. (32)
        if terminal_weight > 0.0:
            cost = cost + cp.square(terminal_weight * self.wy * (rv[p - 1] - y[p - 1]))
        self.problem = cp.Problem(cp.Minimize(1e4 * cost), cons)   # scaled cost: same minimizer
        if not self.problem.is_dpp():
            raise AssertionError("the MPC problem must be DPP")

    def solve(self, theta: FloatArray, y_past_rad: FloatArray, u_past_m: FloatArray, ref_rad: float,
              wy: float, wd: float) -> tuple[str, FloatArray | None, float | None]:
        """Solve for θ = [-a, b], ``y_past = [y(k) … y(k-n+1)]``, ``u_past = [u(k-1) … u(k-n)]``.

        Returns the status, the planned inputs in m (also for "optimal_inaccurate"; None otherwise) and the
        cost of Eq. (32).
        """
        n = self.a.size
        self.a.value = -np.asarray(theta[:n], dtype=float)
        self.b.value = np.asarray(theta[n:], dtype=float)
        self.y_past.value = np.asarray(y_past_rad, dtype=float)
        self.u_past.value = np.asarray(u_past_m, dtype=float)
        self.ref.value = np.full(self.ref.size, float(ref_rad))
        self.wy.value, self.wd.value = float(wy), float(wd)
        try:
            with warnings.catch_warnings():          # "inaccurate" comes back as the status
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=self.cp.CLARABEL, **CLARABEL_SETTINGS)
        except self.cp.error.SolverError as exc:
            return f"error: {exc}", None, None
        status = str(self.problem.status)
        if status not in (self.cp.OPTIMAL, self.cp.OPTIMAL_INACCURATE) or self.u_mm.value is None:
            return status, None, None
        return status, 1e-3 * np.asarray(self.u_mm.value, dtype=float), float(self.problem.value) * 1e-4
