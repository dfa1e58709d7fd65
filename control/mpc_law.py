"""The MPC of ``control.mpc`` with θ̂ and the weights held constant: Eq. (43) as a fixed linear law.

At step k the MPC's data are θ̂(k), the weights and the state ``s(k) = [y(k) … y(k-n+1), u(k-1) … u(k-n+1), r]``
(unwrapped yaw, commands, the reference as tracked). With θ̂ and the weights constant (a what-if preview,
``sim.preview``):

* G of Eq. (29) and the Hessian H of Eq. (40) depend on θ̂ alone: constant;
* the linear term of Eq. (41) is ``f = Q c_y + d u(k-1)`` (Q = w_y² Gᵀ, d = w_Δu² FᵀF₀, ``Mpc.linear_term``)
  with the tracking error ``c_y = Y(x=0) - r`` (Eq. 35's -E₀): ``Y(x=0)`` is Eq. (29) run over the horizon
  with the decision at zero, i.e. the planned inputs held at ``s₀ u(k-1)`` (u(k-1) with move blocking, 0
  without), a recursion of 2n multiply-adds per step of the horizon; the bounds of Eqs. (33)-(34) shift with
  ``u(k-1) = s[n]`` only;
* Eq. (43)'s unconstrained optimum is then ``x* = K c_y + k_d u(k-1)`` with ``K = -H⁻¹Q``, ``k_d = -H⁻¹d``,
  and the command its first planned input;
* ``x*`` is *the* QP optimum whenever it satisfies every bound: the QP is strictly convex and its unconstrained
  minimizer is feasible. The test is the feasibility certificate of the OSQP backend
  (``control.mpc_solvers``): violations up to ``FEAS_TOL_MM`` (1e-13 m) count as feasible;
* otherwise the QP ``(H, f, lo, hi)`` goes to the MPC's own backend (DAQP by default, exact, warm-started),
  as ``Mpc.solve`` would send it.

Why the recursion and not one matrix over s: ``Y(x=0)`` is linear in s, ``M s``, but at p = 50 on an
integrating plant M's entries reach 1e4 and cancel (measured: 1e-9 rad of error in ``M s`` against 5e-13 in
``Mpc.build``'s triangular solve, which is the same recursion); folding r and Q in as well loses seven digits of
f. ``H``, ``Q``, ``d`` and the bounds are not re-derived here: they are read from ``Mpc.build`` itself (one
build at s = 0, one at u(k-1) = 1 for the bounds' shift; ``Q``, ``d`` checked to reproduce its f there and at
a state with every entry set), so the law is the same equations evaluated in another order, and differs from
``Mpc.solve`` by round-off (tests/control/test_mpc_law.py; the closed loop over a turn with saturation:
tests/sim/test_preview.py::test_fast_preview_is_the_autopilot_loop).
"""
from __future__ import annotations

import numpy as np

from control.mpc import X_SCALE_M, FloatArray, Mpc
from control.mpc_solvers import FEAS_TOL_MM

__all__ = ["FrozenLaw"]


class FrozenLaw:
    """Eqs. (39)-(43) of ``mpc`` for the constant ``theta``, as matrices over the state ``s`` (module docstring).

    Attributes (solver units: x in mm, cost scaled as ``Mpc.scaled_qp``): ``theta``, ``horizon``; ``H``; ``Q``,
    ``d`` of ``f = Q c_y + d u(k-1)`` (``c_y``: :meth:`tracking_error`); ``lo0``, ``hi0``, ``shift`` of the
    bounds ``lo0 + shift u(k-1)``; ``cert_c``, ``cert_u`` of ``A x* - shift u(k-1) = cert_c c_y + cert_u
    u(k-1)``, to lie in ``[lo0 - tol, hi0 + tol]``; ``u_c``, ``u_u`` of Eq. (43)'s command ``u_c · c_y + u_u
    u(k-1)``; ``z0_row``, ``z0_u`` of the first planned input of any decision, ``z0_row · x + z0_u u(k-1)`` (m;
    ``z0_u = s₀``, also the factor of u(k-1) that the inputs hold at x = 0); ``z0_first``: that input is
    ``x[0]`` scaled (``z0_row`` is zero but its first entry).

    Parameters
    ----------
    mpc : Mpc
        The MPC (structure, weights, backend); its backend solves the constrained steps.
    theta : array_like
        θ̂ = [-a, b] (Eq. 23), of the MPC's order.

    Raises
    ------
    numpy.linalg.LinAlgError
        If the Hessian is singular.
    ValueError
        If θ is not 2n finite numbers, the QP data are not finite (no input effect and w2 = 0: zero Hessian), the
        order is 1, or the bounds' shift with u(k-1) is not the same in floating point for the lower and the
        upper bounds: the law declines and a caller steps ``Mpc.solve`` itself (``sim.preview`` falls back).
    """

    __slots__ = ("H", "Q", "_z0_scale", "cert_c", "cert_u", "d", "du_max_m", "hi0", "horizon", "lo0",
                 "mpc", "order", "shift", "theta", "tol", "u_c", "u_max_m", "u_u", "z0_first", "z0_row", "z0_u")

    def __init__(self, mpc: Mpc, theta: FloatArray) -> None:
        th = np.asarray(theta, dtype=np.float64)
        n = mpc.order
        if th.shape != (2 * n,) or not np.all(np.isfinite(th)):
            raise ValueError(f"theta must be {2 * n} finite numbers")
        if n < 2:  # s(k) holds u(k-1) (s[n], which the bounds of Eqs. (33)-(34) shift with) from order 2 on only
            raise ValueError(f"the frozen law needs order >= 2, got {n}: at order 1 its state has no u(k-1)")
        self.mpc, self.order, self.theta, self.horizon = mpc, n, th, mpc.settings.horizon
        dim = 2 * n
        with np.errstate(all="ignore"):
            H, _, lo0, hi0 = self._build(mpc, th, np.zeros(dim))
            Q, d = mpc.linear_term()
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(Q)) and np.all(np.isfinite(d))):
            raise ValueError("non-finite QP data (no input effect and w2 = 0?)")
        m = H.shape[0]
        # the first planned input of a decision x (solver units): z(k) = X_SCALE (S x)[0] + s0[0] u(k-1)
        self.z0_row = np.array([mpc.inputs(np.eye(m)[i])[0] for i in range(m)]) * X_SCALE_M
        self.z0_first = bool(np.count_nonzero(self.z0_row) == 1 and self.z0_row[0] != 0.0)
        self._z0_scale = float(self.z0_row[0])
        # u(k-1) alone: the bounds of Eqs. (33)-(34) shift with it, and the inputs at x = 0 hold s0 u(k-1)
        e_u = np.zeros(dim)
        e_u[n] = 1.0
        _, f, lo, hi = self._build(mpc, th, e_u)
        shift = lo - lo0
        # the same shift for both in floating point: not so for bounds of centimetres (measured from 0.024 m)
        if not np.array_equal(hi - hi0, shift):
            raise ValueError("the bounds do not shift alike with u(k-1) in floating point at these bounds")
        self.z0_u = float(mpc.inputs(np.zeros(m))[0])   # s0 (1 with move blocking, 0 without)
        # Q, d reproduce the built f there and at a state with every entry set (round-off of unit responses)
        for state in (e_u, np.linspace(0.5, 1.5, dim) * np.r_[[1.0] * n, [1e-3] * (n - 1), 1.0]):
            if state is not e_u:
                _, f, _, _ = self._build(mpc, th, state)
            y0 = mpc.outputs(np.zeros(m))
            if not _close(Q @ (y0 - state[-1]) + d * state[n], f):
                raise AssertionError("Mpc.linear_term does not reproduce Mpc.build's f")
        K = -np.linalg.solve(H, np.c_[Q, d])             # Eq. (43): x* = K c_y + k_d u(k-1)
        A = mpc.A_con
        self.H, self.Q, self.d = H, Q, d
        self.lo0, self.hi0, self.shift = lo0, hi0, shift
        self.cert_c, self.cert_u = A @ K[:, :-1], A @ K[:, -1] - shift
        self.u_c, self.u_u = self.z0_row @ K[:, :-1], float(self.z0_row @ K[:, -1]) + self.z0_u
        self.tol = FEAS_TOL_MM
        self.u_max_m, self.du_max_m = float(mpc.settings.u_max_m), float(mpc.settings.du_max_m)

    @staticmethod
    def _build(mpc: Mpc, theta: FloatArray, s: FloatArray) -> tuple[FloatArray, ...]:
        n = mpc.order
        mpc.build(theta, float(s[0]), np.r_[s[1:n], 0.0], np.r_[s[n:2 * n - 1], 0.0], float(s[2 * n - 1]))
        return mpc.scaled_qp()

    def tracking_error(self, s: FloatArray) -> FloatArray:
        """``c_y = Y(x=0) - r`` (Eq. 35's -E₀) at state ``s``, rad: Eq. (29) over the horizon with the planned
        inputs held at ``z0_u u(k-1)``."""
        n, th = self.order, self.theta
        yh = s[:n].tolist()                               # y(k) … y(k-n+1)
        held = self.z0_u * float(s[n])
        uh = [held, *s[n:2 * n - 1].tolist()]             # u(k) … u(k-n+1)
        a, b = th[:n].tolist(), th[n:].tolist()
        out = []
        for _ in range(self.horizon):
            y = 0.0
            for j in range(n):
                y += a[j] * yh[j] + b[j] * uh[j]
            out.append(y)
            yh = [y, *yh[:-1]]
            uh = [held, *uh[:-1]]
        return np.array(out) - s[2 * n - 1]

    def unconstrained_ok(self, s: FloatArray) -> bool:
        """Whether Eq. (43)'s optimum at state ``s`` satisfies every bound (then it is the QP's optimum)."""
        v = self.cert_c @ self.tracking_error(s) + self.cert_u * s[self.order]
        return bool(np.all(v >= self.lo0 - self.tol) and np.all(v <= self.hi0 + self.tol))

    def command(self, s: FloatArray) -> float | None:
        """u(k) at state ``s`` as ``Mpc.solve`` gives it (clipped into the bounds as its last guard); None when
        the backend fails (then ``Mpc.solve`` would try its fallback or hold: use it instead)."""
        u_prev = float(s[self.order])
        if self.unconstrained_ok(s):
            return self.clip(float(self.u_c @ self.tracking_error(s)) + self.u_u * u_prev, u_prev)
        cy = self.tracking_error(s)
        u = self.solve_qp(self.Q @ cy + self.d * u_prev, self.lo0 + self.shift * u_prev,
                          self.hi0 + self.shift * u_prev, u_prev)
        return None if u is None else self.clip(u, u_prev)

    def solve_qp(self, f: FloatArray, lo: FloatArray, hi: FloatArray, u_prev: float) -> float | None:
        """The first planned input (unclipped) of the QP ``(H, f, lo, hi)`` solved by the MPC's backend; None if
        it fails."""
        ok, xi, _, _, _ = self.mpc.solve_scaled(self.H, f, lo, hi)
        if not ok or xi is None:
            return None
        if self.z0_first:                               # S's first row is e₁ (both structures): one scalar
            return float(xi[0]) * self._z0_scale + self.z0_u * u_prev
        return float(self.z0_row @ xi) + self.z0_u * u_prev

    def clip(self, u: float, u_prev: float) -> float:
        """``Mpc.solve``'s last guard: the command into |u| <= u_max and |u - u(k-1)| <= du_max."""
        lo_u = max(-self.u_max_m, u_prev - self.du_max_m)
        hi_u = min(self.u_max_m, u_prev + self.du_max_m)
        return u if lo_u <= u <= hi_u else min(max(u, lo_u), hi_u)


def _close(a: FloatArray, b: FloatArray) -> bool:
    return bool(np.max(np.abs(a - b), initial=0.0) <= 1e-9 * max(float(np.max(np.abs(b), initial=0.0)), 1e-300))
