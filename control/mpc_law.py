"""The MPC of ``control.mpc`` with θ̂ and the weights held constant: Eq. (43) as a fixed linear law.

At step k the MPC's data are θ̂(k), the weights and the state ``s(k) = [y(k) … y(k-n+1), u(k-1) … u(k-n+1), r]``
(unwrapped yaw, commands, the reference as tracked). With θ̂ and the weights constant (a what-if preview,
``sim.preview``):

* G and Y_free of Eq. (29) come from θ̂ alone and from s linearly, so the Hessian of Eq. (40) is constant and
  its linear term (Eq. 41) is ``f = F s``; the bounds of Eqs. (33)-(34) shift with ``u(k-1) = s[n]`` only;
* Eq. (43)'s unconstrained optimum is then ``x* = -H⁻¹ F s = L s``, one constant matrix, and the command its
  first planned input, ``u(k) = u_row · s``;
* ``x*`` is *the* QP optimum whenever it satisfies every bound: the QP is strictly convex and its unconstrained
  minimizer is feasible. The test is the feasibility certificate of the OSQP backend
  (``control.mpc_solvers``): violations up to ``FEAS_TOL_MM`` (1e-13 m) count as feasible;
* otherwise the QP ``(H, F s, lo(s), hi(s))`` goes to the MPC's own backend (DAQP by default, exact,
  warm-started), as ``Mpc.solve`` would send it.

``H``, ``F`` and the bounds are not re-derived here: they are read from ``Mpc.build`` itself (one build at
s = 0 and one per unit vector of s, ``Mpc.scaled_qp``), so the law is the same equations evaluated in another
order; it differs from ``Mpc.solve`` by round-off (tests/control/test_mpc_law.py; the closed loop over a turn
with saturation: tests/sim/test_preview.py::test_fast_preview_is_the_autopilot_loop).
"""
from __future__ import annotations

import numpy as np

from control.mpc import X_SCALE_M, FloatArray, Mpc
from control.mpc_solvers import FEAS_TOL_MM

__all__ = ["FrozenLaw"]


class FrozenLaw:
    """Eqs. (39)-(43) of ``mpc`` for the constant ``theta``, as matrices over the state ``s`` (module docstring).

    Parameters
    ----------
    mpc : Mpc
        The MPC (structure, weights, backend); its backend solves the constrained steps.
    theta : array_like
        θ̂ = [-a, b] (Eq. 23), of the MPC's order.

    Raises
    ------
    numpy.linalg.LinAlgError
        If the Hessian is singular (then there is no law to freeze: use ``Mpc.solve``).
    ValueError
        If the data are not finite.
    """

    __slots__ = ("F", "H", "cert", "du_max_m", "hi0", "lo0", "mpc", "order", "shift", "tol", "u_max_m", "u_row",
                 "z0_row", "z0_u")

    def __init__(self, mpc: Mpc, theta: FloatArray) -> None:
        th = np.asarray(theta, dtype=np.float64)
        n = mpc.order
        if th.shape != (2 * n,) or not np.all(np.isfinite(th)):
            raise ValueError(f"theta must be {2 * n} finite numbers")
        self.mpc, self.order = mpc, n
        dim = 2 * n
        H, _, lo0, hi0 = self._build(mpc, th, np.zeros(dim))
        m = H.shape[0]
        # the first planned input of a decision x (solver units): z(k) = X_SCALE (S x)[0] + s0[0] u(k-1)
        self.z0_row = np.array([mpc.inputs(np.eye(m)[i])[0] for i in range(m)]) * X_SCALE_M
        F = np.empty((m, dim))
        shift = np.zeros_like(lo0)
        for j in range(dim):
            e = np.zeros(dim)
            e[j] = 1.0
            _, F[:, j], lo, hi = self._build(mpc, th, e)
            if j == n:                                   # u(k-1): the bounds of Eqs. (33)-(34) shift with it
                shift = lo - lo0
                if not np.allclose(hi - hi0, shift, rtol=0.0, atol=1e-12 * max(1.0, float(np.max(np.abs(shift))))):
                    raise AssertionError("the bounds do not shift alike with u(k-1)")
                self.z0_u = float(mpc.inputs(np.zeros(m))[0])   # s0[0] (0 without blocking)
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(F))):
            raise ValueError("non-finite QP data")
        L = -np.linalg.solve(H, F)                       # Eq. (43): x*(s) = L s, solver units
        self.H, self.F, self.lo0, self.hi0, self.shift = H, F, lo0, hi0, shift
        self.cert = mpc.A_con @ L                        # A x*(s) - shift u(k-1), against [lo0, hi0]
        self.cert[:, n] -= shift
        self.u_row = self.z0_row @ L
        self.u_row[n] += self.z0_u
        self.tol = FEAS_TOL_MM
        self.u_max_m, self.du_max_m = float(mpc.settings.u_max_m), float(mpc.settings.du_max_m)

    @staticmethod
    def _build(mpc: Mpc, theta: FloatArray, s: FloatArray) -> tuple[FloatArray, ...]:
        n = mpc.order
        y_past = np.r_[s[1:n], 0.0]
        u_past = np.r_[s[n:2 * n - 1], 0.0]
        mpc.build(theta, float(s[0]), y_past, u_past, float(s[2 * n - 1]))
        return mpc.scaled_qp()

    def unconstrained_ok(self, s: FloatArray) -> bool:
        """Whether Eq. (43)'s optimum at state ``s`` satisfies every bound (then it is the QP's optimum)."""
        v = self.cert @ s
        return bool(np.all(v >= self.lo0 - self.tol) and np.all(v <= self.hi0 + self.tol))

    def command(self, s: FloatArray) -> float | None:
        """u(k) at state ``s`` as ``Mpc.solve`` gives it (clipped into the bounds as its last guard); None when
        the backend fails (then ``Mpc.solve`` would try its fallback or hold: use it instead)."""
        n = self.order
        u_prev = float(s[n])
        if self.unconstrained_ok(s):
            u = float(self.u_row @ s)
        else:
            u_opt = self.qp_command(s)
            if u_opt is None:
                return None
            u = u_opt
        return self.clip(u, u_prev)

    def qp_command(self, s: FloatArray) -> float | None:
        """The first planned input of the QP at ``s`` solved by the MPC's backend (unclipped), None if it fails."""
        u_prev = float(s[self.order])
        return self.solve_qp(self.F @ s, self.lo0 + self.shift * u_prev, self.hi0 + self.shift * u_prev, u_prev)

    def solve_qp(self, f: FloatArray, lo: FloatArray, hi: FloatArray, u_prev: float) -> float | None:
        """:meth:`qp_command` for its data ``f = F s``, ``lo``, ``hi`` (solver units) already formed."""
        ok, xi, _, _, _ = self.mpc.solve_scaled(self.H, f, lo, hi)
        if not ok or xi is None:
            return None
        return float(self.z0_row @ xi) + self.z0_u * u_prev

    def clip(self, u: float, u_prev: float) -> float:
        """``Mpc.solve``'s last guard: the command into |u| <= u_max and |u - u(k-1)| <= du_max."""
        lo_u = max(-self.u_max_m, u_prev - self.du_max_m)
        hi_u = min(self.u_max_m, u_prev + self.du_max_m)
        return u if lo_u <= u <= hi_u else min(max(u, lo_u), hi_u)
