"""Model predictive controller of the yaw, Eqs. (29)-(43).

Prediction (Eq. 29), cost (Eqs. 30-32), constraints (Eqs. 33-34) and the QP (Eqs. 39-42) at step k:

* Eq. (29) over ``i = 1 … p`` is stacked as ``Tₐ Y = T_b z - A_y y_past + B_u u_past`` with unit lower-triangular
  Toeplitz ``Tₐ``; hence ``Y = G z + Y_free`` with ``G = Tₐ⁻¹ T_b`` (the step-response Toeplitz matrix) and
  ``Y_free`` the free response. In the paper's Eq. (35) notation ``E = -G`` and ``E₀ = R - Y_free``
  (the text's element formulas swap the roles of a and b; these are derived from Eq. 29 and tested against a
  step-by-step run of it).
* Eq. (31) sums Δu over ``i = 1 … p-1``, but Eqs. (36)-(38) penalize ``u(k) - u(k-1)`` too. We follow the
  matrix form (36)-(38): ``p`` moves, the first one against the last applied command; Eq. (34) likewise bounds
  the first move against it.
* ``H = w_y² GᵀG + w_Δu² FᵀF`` and ``f = w_y² Gᵀ(Y_free - R) + w_Δu² FᵀF₀`` (Eqs. 39-41, with
  ``w_y = w1/s1``, ``w_Δu = w2/s2``); without active constraints ``z* = -H⁻¹ f`` (Eq. 43).

Options beyond the paper (off by default): a terminal weight on ``y(k+p)`` and *ramp move blocking* — the
per-step increment Δu is held constant over blocks of steps, so a long prediction horizon costs few decision
variables. Generally ``z = S x + s₀ u(k-1)``; the paper's case is ``S = I``, ``s₀ = 0``.

Solver numerics: inputs are ~1e-4 m, so the QP is solved in millimetres and with the cost divided by
``trace(H)/m``. DAQP (the default) is a dual active-set method, exact to round-off; OSQP finds the active set and
its answer is then solved exactly on it and certified (the KKT conditions, see ``control.mpc_solvers`` and
``control.qp``). A backend that gives up (or raises) is followed by an exact primal active-set solve from the
feasible point "hold u(k-1)" (``control.qp.active_set``), so a hold means the problem could not be solved: no
feasible point (|u(k-1)| beyond the bounds), non-finite data, or the fallback failing too. Then the controller
holds the last command (the paper's rule), reported as "held" with the reason. The applied command is finally
clipped into both bounds (a last guard; it never moves an exact solution by more than round-off). The reported
cost is Eq. (32) summed from its residuals (never the expanded quadratic form, which cancels to a negative
number when the optimum is near zero).

Speed (docs/control.md, *Speed*): at p = 5 a step is ~30 library calls, each costing more than its arithmetic,
so the step path avoids temporaries, calls BLAS/LAPACK through scipy's wrappers with positional arguments, and
calls OSQP's pybind11 solver directly.

cvxpy is not a backend (docs/control.md, *Backends*): its answers are not exact at these scales. The cvxpy
formulation of Eqs. (29)-(34) lives in the tests (tests/cvxpy_mpc.py), the benchmark's baseline.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.linalg import blas

from control.mpc_solvers import FEAS_TOL_MM, OSQP_SETTINGS, DaqpBackend, OsqpBackend, QpShape, SolveResult
from control.qp import active_set

_dgemm = blas.dgemm
_dgemv = blas.dgemv
_ddot = blas.ddot
_dtrsm = blas.dtrsm

__all__ = ["BACKENDS", "OSQP_SETTINGS", "Backend", "Mpc", "MpcSettings", "MpcSolution", "MpcWeights", "Predictor"]

FloatArray = npt.NDArray[np.float64]
Backend = Literal["daqp", "osqp"]
BACKENDS: tuple[Backend, ...] = ("daqp", "osqp")

#: Decision variables are handed to the solvers in millimetres.
X_SCALE_M = 1e-3

# The hot paths call scipy's f2py BLAS/LAPACK wrappers with positional arguments only: keyword parsing
# doubles the cost of a call at these sizes (0.7 µs instead of 0.4 µs for a 10 × 10 dgemv).


@dataclass(frozen=True, slots=True)
class MpcWeights:
    """Tuning weights ``w1`` (tracking, Eq. 30) and ``w2`` (move suppression, Eq. 31), dimensionless.

    Raises
    ------
    ValueError
        If a weight is negative or not finite, or both are zero.
    """

    w1: float = 1.0
    w2: float = 0.1

    def __post_init__(self) -> None:
        for name in ("w1", "w2"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"{name} must be a number, got {v!r}")
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if self.w1 == 0.0 and self.w2 == 0.0:
            raise ValueError("w1 and w2 cannot both be zero")


@dataclass(frozen=True, slots=True)
class MpcSettings:
    """Structure of the MPC problem (fixed for the life of a solver).

    Parameters
    ----------
    horizon : int
        Prediction horizon ``p`` (the paper: 5).
    s1_rad : float
        Output scale factor ``s1`` of Eq. (30), rad (the paper: 2π).
    s2_m : float
        Input scale factor ``s2`` of Eq. (31), m (the paper: 0.01).
    u_max_m : float
        Bound of Eq. (33), m.
    du_max_m : float
        Bound of Eq. (34) per step, m.
    blocks : tuple of int or None
        Ramp move blocking: lengths of the blocks over which Δu is held constant; their sum (the control
        horizon) must not exceed ``horizon``; Δu = 0 afterwards. None is the paper: one free u per step.
    terminal_weight : float
        Extra weight on ``y(k+p)``, a multiple of ``w1/s1`` (0 is the paper).
    backend : {"daqp", "osqp"}
        QP solver (both exact; DAQP is faster here, docs/control.md). "cvxpy" is no longer offered.
    """

    horizon: int = 5
    s1_rad: float = 2.0 * math.pi
    s2_m: float = 0.01
    u_max_m: float = 0.005
    du_max_m: float = 1e-4
    blocks: tuple[int, ...] | None = None
    terminal_weight: float = 0.0
    backend: Backend = "daqp"

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ValueError(f"horizon must be an int >= 1, got {self.horizon!r}")
        for name in ("s1_rad", "s2_m", "u_max_m", "du_max_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if self.blocks is not None:
            if not self.blocks or any((not isinstance(b, int)) or b < 1 for b in self.blocks):
                raise ValueError(f"blocks must be positive ints, got {self.blocks!r}")
            if sum(self.blocks) > self.horizon:
                raise ValueError(f"blocks sum to {sum(self.blocks)} > horizon {self.horizon}")
        if not (math.isfinite(self.terminal_weight) and self.terminal_weight >= 0.0):
            raise ValueError(f"terminal_weight must be finite and >= 0, got {self.terminal_weight}")
        if self.backend == "cvxpy":
            raise ValueError("backend 'cvxpy' is not offered: at these scales its answers are not exact "
                             "(docs/control.md, Backends); use 'daqp' (default) or 'osqp'")
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}: choose one of {BACKENDS}")

    @property
    def n_decisions(self) -> int:
        """Number of QP decision variables."""
        return self.horizon if self.blocks is None else len(self.blocks)


class MpcSolution:
    """Outcome of one MPC step (a light record; the autopilot turns it into an ``MpcReport``).

    ``u_m`` is the command to apply (the last command when held); ``z_m`` and ``y_rad`` are the planned inputs
    ``u(k) … u(k+p-1)`` and predicted outputs ``y(k+1) … y(k+p)`` (unwrapped, rad), empty when held.
    ``solve_us`` is the solver's own timing, ``cost`` the value of Eq. (32).
    """

    __slots__ = ("cost", "iters", "notice", "solve_us", "status", "u_m", "y_rad", "z_m")

    def __init__(self, status: Literal["solved", "held"], u_m: float, z_m: tuple[float, ...],
                 y_rad: tuple[float, ...], iters: int | None, solve_us: float | None, cost: float | None,
                 notice: str | None) -> None:
        self.status, self.u_m, self.z_m, self.y_rad = status, u_m, z_m, y_rad
        self.iters, self.solve_us, self.cost, self.notice = iters, solve_us, cost, notice


class Predictor:
    """Closed-form prediction matrices of Eq. (29): ``Y = G z + Y_free``.

    Parameters
    ----------
    order : int
        ARX order ``n``.
    horizon : int
        ``p``.

    Notes
    -----
    ``build(theta, past)`` takes ``θ = [-a, b]`` and ``past = [y(k) … y(k-n+1), u(k-1) … u(k-n+1)]`` and fills
    ``G`` (p × p) and ``y_free`` (p) in place. Eq. (29) stacked over the horizon is
    ``Tₐ [G | Y_free] = [T_b | Φ past]`` (Tₐ unit lower-triangular Toeplitz in a, T_b lower-triangular Toeplitz
    in b, Φ = [-A_y | B_u]). All three are gathered from θ by one precomputed index map into one Fortran-ordered
    work array ``W = [T_b | Φ past | Tₐ | Φ]``; one matrix-vector product forms ``Φ past`` and one triangular
    solve (BLAS ``dtrsm``, unit diagonal) turns the first block into ``[G | Y_free]`` in place: five calls, no
    allocation. (Not LAPACK ``dtrtrs``: scipy's OpenBLAS runs it multi-threaded even at 5 × 5, a median of 2 µs
    and a p99 of milliseconds on a loaded machine; BLAS ``dtrsm`` has no such tail.)
    """

    __slots__ = ("G", "_W", "_ext", "_ext_a", "_ext_theta", "_gflat", "_idx", "_nb", "_phi", "_rhs", "_ta", "_v",
                 "horizon", "order", "y_free")

    def __init__(self, order: int, horizon: int) -> None:
        n, p = order, horizon
        self.order, self.horizon = n, p
        self._nb = n
        # ext = [0, θ_1 … θ_2n, a_1 … a_n] with θ = [-a, b]; index 0 is a structural zero
        self._ext = np.zeros(1 + 3 * n)
        self._ext_theta, self._ext_a = self._ext[1:1 + 2 * n], self._ext[1 + 2 * n:]
        cols = p + 1 + p + 2 * n - 1
        self._idx = _index_map(n, p)
        self._W = np.zeros((p, cols), order="F")        # column blocks are contiguous: BLAS takes them as is
        W = self._W
        self._rhs = W[:, :p + 1]                        # [T_b | Φ past] → [G | Y_free]
        self._v = W[:, p]
        self._ta = W[:, p + 1:2 * p + 1]
        self._phi = W[:, 2 * p + 1:]
        self.G: FloatArray = W[:, :p]
        self.y_free: FloatArray = W[:, p]
        self._gflat = W.reshape(-1, order="F")[:p * p]  # G column by column (a view): ‖G‖² in one call

    def build(self, theta: FloatArray, past: FloatArray) -> None:
        """Fill ``G`` and ``y_free`` for ``θ`` and the past data (Eq. 29 stacked over the horizon)."""
        self._ext_theta[...] = theta
        np.negative(theta[:self._nb], self._ext_a)
        self._ext.take(self._idx, None, self._W, "clip")   # indices are valid: "clip" only avoids a buffer
        _dgemv(1.0, self._phi, past, 0.0, self._v, 0, 1, 0, 1, 0, 1)      # Φ past, in place (overwrite_y)
        # Tₐ⁻¹ [T_b | Φ past] in place: side left, lower, no transpose, unit diagonal, overwrite_b
        if _dtrsm(1.0, self._ta, self._rhs, 0, 1, 0, 1, 1) is not self._rhs:
            raise AssertionError("dtrsm did not solve in place")


@functools.lru_cache(maxsize=16)
def _index_map(n: int, p: int) -> npt.NDArray[np.intp]:
    """``Predictor``'s map from ``ext`` into ``W`` (its Notes), for order ``n`` and horizon ``p``: a structure,
    the same for every predictor of that shape, so built once (a Python loop over p² entries: 0.3 ms at p = 50,
    paid by every ``Mpc`` before; the preview makes several per request) and shared read-only."""
    cols = p + 1 + p + 2 * n - 1
    idx = np.zeros((p, cols), dtype=np.intp)
    for i in range(1, p + 1):
        for m in range(p):                          # T_b: coefficient b_{i-m} = θ_{n+i-m} of u(k+m)
            if 1 <= i - m <= n:
                idx[i - 1, m] = n + i - m
        for q in range(i - 1):                      # Tₐ below its (unit) diagonal: a_{i-1-q} of y(k+q+1)
            if i - 1 - q <= n:
                idx[i - 1, p + 1 + q] = 2 * n + i - 1 - q
        for q in range(n):                          # -A_y: coefficient -a_{i+q} = θ_{i+q} of y(k-q)
            if i + q <= n:
                idx[i - 1, 2 * p + 1 + q] = i + q
        for q in range(1, n):                       # B_u: coefficient b_{i+q} of u(k-q)
            if i + q <= n:
                idx[i - 1, 2 * p + n + q] = n + i + q
    idx.flags.writeable = False
    return idx


def _parametrization(s: MpcSettings) -> tuple[FloatArray, FloatArray, list[int], list[int]]:
    """``S``, ``s₀`` of ``z = S x + s₀ u(k-1)`` and the rows that carry Eq. (33) and Eq. (34) constraints."""
    p = s.horizon
    if s.blocks is None:
        return np.eye(p), np.zeros(p), list(range(p)), list(range(p))
    S = np.zeros((p, len(s.blocks)))
    t = 0
    box_rows, rate_rows = [], []
    for j, length in enumerate(s.blocks):
        rate_rows.append(t)
        for _ in range(length):
            S[t:, j] += 1.0                 # u(k+i) = u(k-1) + Σ_{t<=i} Δu(t)
            t += 1
        box_rows.append(t - 1)              # u is monotone within a block: its ends bound it
    return S, np.ones(p), box_rows, rate_rows


class Mpc:
    """The MPC of Eqs. (29)-(43) with a solver set up once and updated every step.

    Parameters
    ----------
    order : int
        ARX order ``n`` of the estimates it will receive.
    settings : MpcSettings
        Problem structure and backend.
    weights : MpcWeights
        Initial weights; assign ``mpc.weights`` to change them (applies at the next ``solve``).
    """

    def __init__(self, order: int, settings: MpcSettings | None = None,
                 weights: MpcWeights | None = None) -> None:
        self.settings = s = settings if settings is not None else MpcSettings()
        self.weights = weights if weights is not None else MpcWeights()
        p = s.horizon
        self.predictor = Predictor(order, p)
        S, s0, box_rows, rate_rows = _parametrization(s)
        self._identity = s.blocks is None
        self._S, self._s0 = S, s0
        F = np.eye(p) - np.eye(p, k=-1)                       # Eq. (37)
        e1 = np.zeros(p)
        e1[0] = 1.0
        self._Dx = F @ S                                      # Δu = Dx x + d0 u(k-1)  (Eqs. 36, 38)
        self._d0 = F @ s0 - e1
        self._DtD = np.asfortranarray(self._Dx.T @ self._Dx)
        self._tr_dtd = float(np.trace(self._DtD))
        self._Dtd0 = self._Dx.T @ self._d0
        self.A_con = np.asfortranarray(np.vstack([S[box_rows], self._Dx[rate_rows]]))  # Eqs. (33)-(34)
        lo0 = np.concatenate([np.full(len(box_rows), -s.u_max_m), np.full(len(rate_rows), -s.du_max_m)])
        self._cu = np.concatenate([s0[box_rows], self._d0[rate_rows]])  # bounds shift by -cu·u(k-1)
        m = s.n_decisions
        n_con = self.A_con.shape[0]
        # the QP is held in solver units: ξ = x / X_SCALE_M (mm), cost divided by trace(H)/m (mean diag 1)
        self._lo0s = lo0 / X_SCALE_M
        self._hi0s = -lo0 / X_SCALE_M
        self._cus = self._cu / X_SCALE_M
        self._k = 1.0
        self._w_seen: MpcWeights | None = None
        self._wy2 = self._wd2 = self._wt2 = 0.0
        self._wy2n = self._wd2n = self._w_scale = 1.0
        self._tr = 0.0
        self._Gx = self.predictor.G if self._identity else np.zeros((p, m), order="F")
        self._y0 = self.predictor.y_free if self._identity else np.zeros(p)
        self._cy = np.zeros(p)
        self._Hs = np.zeros((m, m))                          # replaced by a new array at every build
        self._fs = np.zeros(m)
        self._tmp_c = np.zeros(n_con)
        self._los = self._lo0s.copy()
        self._his = self._hi0s.copy()
        # Feasibility certificate in one BLAS call: lo - tol <= A x <= hi + tol  <=>  |A_c x - c_c| <= 1, rows
        # scaled by the half-width plus tolerance (constant: u(k-1) shifts both bounds of a row alike)
        half = 0.5 * (self._hi0s - self._lo0s) + FEAS_TOL_MM
        self._A_cert = np.asfortranarray(self.A_con / half[:, None])
        self._inv_2half = 0.5 / half                       # centres of given bounds in that scaling (solve_scaled)
        self._certifies = s.backend == "osqp"              # the backend that reads the certificate's centres
        self._c_cert = np.zeros(n_con)                     # (lo + hi) / 2 / half = -cu u(k-1) / half
        self._cus_half = self._cus / half
        rows = np.flatnonzero(self._cus)
        self._few_rows = None if rows.size > 4 else [
            (int(r), float(self._lo0s[r]), float(self._hi0s[r]), float(self._cus[r]), float(self._cus_half[r]))
            for r in rows]
        self._u_prev = 0.0
        self._ref = 0.0
        self._u_max, self._du_max = float(s.u_max_m), float(s.du_max_m)
        self._m, self._terminal = m, s.terminal_weight > 0.0
        self._backend = _make_backend(s.backend, QpShape(m, self.A_con, self._A_cert, self._c_cert))
        # past = [y(k) … y(k-n+1), u(k-1) … u(k-n+1)] for the predictor
        self._set_past(order)
        self.last_theta = np.zeros(2 * order)

    def _set_past(self, order: int) -> None:
        self._past = np.zeros(2 * order - 1)
        self._past_y, self._past_u = self._past[1:order], self._past[order:]

    @property
    def H(self) -> FloatArray:
        """Hessian of Eq. (40) at the last ``build``, SI units (a new array)."""
        return self._Hs / self._k

    @property
    def f(self) -> FloatArray:
        """Linear term of Eq. (40) at the last ``build``, SI units (a new array)."""
        return self._fs * (X_SCALE_M / self._k)

    @property
    def lo(self) -> FloatArray:
        """Lower bounds of ``A_con x`` (Eqs. 33-34) at the last ``build``, m (a new array)."""
        return self._los * X_SCALE_M

    @property
    def hi(self) -> FloatArray:
        """Upper bounds of ``A_con x`` (Eqs. 33-34) at the last ``build``, m (a new array)."""
        return self._his * X_SCALE_M

    @property
    def order(self) -> int:
        """ARX order of the predictor."""
        return self.predictor.order

    def set_order(self, order: int) -> None:
        """Use estimates of another ARX order from the next step on (the solver is kept)."""
        self.predictor = Predictor(order, self.settings.horizon)
        if self._identity:
            self._Gx = self.predictor.G
            self._y0 = self.predictor.y_free
        self._set_past(order)
        self.last_theta = np.zeros(2 * order)

    # ------------------------------------------------------------------ QP data
    def build(self, theta: FloatArray, y_now_rad: float, y_past_rad: FloatArray, u_past_m: FloatArray,
              ref_rad: float) -> None:
        """Build ``H``, ``f``, ``lo``, ``hi`` (Eqs. 39-42) for step k.

        Parameters
        ----------
        theta : ndarray
            θ̂(k) = [-a, b].
        y_now_rad : float
            y(k), unwrapped, rad.
        y_past_rad, u_past_m : ndarray
            ``[y(k-1) … y(k-n)]`` and ``[u(k-1) … u(k-n)]`` (Ψ(k) of Eq. 26); ``u(k-1)`` is the last command.
        ref_rad : float
            r(k+i), constant over the horizon, unwrapped, rad.
        """
        n = self.predictor.order
        self._past[0] = y_now_rad
        self._past_y[...] = y_past_rad[:n - 1]
        self._past_u[...] = u_past_m[:n - 1]
        self.last_theta = theta
        self._ref = ref_rad
        u_prev = float(u_past_m[0])
        self._u_prev = u_prev
        pr = self.predictor
        pr.build(theta, self._past)
        w, s = self.weights, self.settings
        if w is not self._w_seen:                             # weights are immutable: cache their squares
            self._w_seen = w
            wy, wd = w.w1 / s.s1_rad, w.w2 / s.s2_m
            self._wy2, self._wd2 = wy * wy, wd * wd           # for the cost, Eq. (32)
            self._wt2 = self._wy2 * s.terminal_weight ** 2
            # the minimizer depends on their ratio only: the QP uses them divided by the larger one, formed so
            # that nothing underflows (w1 = 1e-320 is a valid weight: then the QP is that of w2 = 0)
            big = max(w.w1, w.w2)
            wyn, wdn = w.w1 / big / s.s1_rad, w.w2 / big / s.s2_m
            wmax = max(wyn, wdn)
            self._wy2n, self._wd2n = (wyn / wmax) ** 2, (wdn / wmax) ** 2
            self._w_scale = (big * wmax) ** 2                 # true squares = normalized × this (may underflow)
        wy2, wd2 = self._wy2n, self._wd2n
        Gx, y0, cy = self._Gx, self._y0, self._cy
        if not self._identity:
            np.matmul(pr.G, self._S, out=Gx)
            np.matmul(pr.G, self._s0, out=y0)
            y0 *= u_prev
            y0 += pr.y_free
        np.subtract(y0, ref_rad, out=cy)                      # c_y = Y(x=0) - R = -E₀ (Eq. 35)
        # H = w_y² GᵀG + w_Δu² FᵀF (+ terminal), f = w_y² Gᵀ c_y + w_Δu² FᵀF₀ (Eqs. 39-40), scaled by k;
        # one BLAS call each (dgemm: α GᵀG + β FᵀF; dgemv: α' Gᵀc_y + β' FᵀF₀), new arrays, no temporaries
        gg = _ddot(pr._gflat, pr._gflat) if self._identity else float(np.vdot(Gx, Gx))
        tr = wy2 * gg + wd2 * self._tr_dtd
        wt2 = 0.0
        if self._terminal:
            wt2 = wy2 * s.terminal_weight ** 2                # (normalized like wy2)
            g = np.array(Gx[-1])
            tr += wt2 * float(g @ g)
        k = self._m / tr if tr > 0.0 else math.nan
        ws = self._w_scale                                    # _k: solver units per SI unit of the true cost
        self._k, self._tr = (k / ws if ws > 0.0 else math.inf), tr
        Hs = _dgemm(wy2 * k, Gx, Gx, wd2 * k, self._DtD, 1)                  # trans_a
        fs = _dgemv(wy2 * k / X_SCALE_M, Gx, cy, wd2 * u_prev * k / X_SCALE_M, self._Dtd0, 0, 1, 0, 1, 1)  # Gᵀ
        if wt2 > 0.0:
            Hs += (wt2 * k) * np.multiply.outer(g, g)
            fs += (wt2 * k * float(cy[-1]) / X_SCALE_M) * g
        self._Hs, self._fs = Hs, fs
        # Eqs. (33)-(34): the bounds of rows that involve u(k-1) shift with it (the paper: the first move only)
        if self._few_rows is not None:
            los, his = self._los, self._his
            cc = self._c_cert
            for r, lo0, hi0, cu, cuh in self._few_rows:
                los[r] = lo0 - cu * u_prev
                his[r] = hi0 - cu * u_prev
                cc[r] = -cuh * u_prev
        else:
            np.multiply(self._cus, -u_prev, out=self._tmp_c)
            np.add(self._lo0s, self._tmp_c, out=self._los)
            np.add(self._hi0s, self._tmp_c, out=self._his)
            np.multiply(self._cus_half, -u_prev, out=self._c_cert)

    def cost(self, x: FloatArray) -> float:
        """Value of Eq. (32) (plus the terminal term) for decision ``x`` at the last ``build``."""
        w, s = self.weights, self.settings
        ey = self._Gx @ x + self._cy
        ed = self._Dx @ x + self._d0 * self._u_prev
        j = (w.w1 / s.s1_rad) ** 2 * float(ey @ ey) + (w.w2 / s.s2_m) ** 2 * float(ed @ ed)
        if s.terminal_weight > 0.0:
            j += (w.w1 / s.s1_rad * s.terminal_weight) ** 2 * float(ey[-1]) ** 2
        return j

    def inputs(self, x: FloatArray) -> FloatArray:
        """Planned inputs ``z = S x + s₀ u(k-1)``, m."""
        return x if self._identity else self._S @ x + self._s0 * self._u_prev

    def outputs(self, x: FloatArray) -> FloatArray:
        """Predicted outputs ``y(k+1) … y(k+p)`` for decision ``x``, rad (unwrapped)."""
        return self._Gx @ x + self._y0

    def unconstrained(self) -> FloatArray:
        """Eq. (43): ``x* = -H⁻¹ f`` at the last ``build`` (raises LinAlgError if H is singular)."""
        return -np.linalg.solve(self.H, self.f)

    def scaled_qp(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(H, f, lo, hi)`` of the last ``build`` exactly as the backend receives them (solver units: x in
        mm, cost divided by trace(H)/m), copies; ``control.mpc_law`` derives its constant law from them."""
        return self._Hs.copy(order="K"), self._fs.copy(), self._los.copy(), self._his.copy()

    def linear_term(self) -> tuple[FloatArray, FloatArray]:
        """Eq. (41) of the last ``build`` as a map, ``f = Q (Y(x=0) - R) + d u(k-1)`` in ``scaled_qp``'s units
        (``Y(x=0)`` is ``outputs(0)``): ``(Q, d)``, new arrays."""
        k = self._m / self._tr if self._tr > 0.0 else math.nan
        Q = (self._wy2n * k / X_SCALE_M) * self._Gx.T
        if self._terminal:
            Q[:, -1] += (self._wy2n * self.settings.terminal_weight ** 2 * k / X_SCALE_M) * self._Gx[-1]
        return np.array(Q), (self._wd2n * k / X_SCALE_M) * self._Dtd0

    def solve_scaled(self, H: FloatArray, f: FloatArray, lo: FloatArray, hi: FloatArray) -> SolveResult:
        """One solve of this MPC's own backend (warm-started from its last answer) on a QP in solver units
        (``H`` symmetric, Fortran-ordered, as ``scaled_qp`` gives it); the backend's ``SolveResult``. The
        feasibility certificate's centres (OSQP's) are set from ``lo`` and ``hi``, as ``build`` sets them."""
        if self._certifies:
            np.add(lo, hi, out=self._tmp_c)
            np.multiply(self._tmp_c, self._inv_2half, out=self._c_cert)
        return self._backend.solve(H, f, lo, hi)

    # ------------------------------------------------------------------ solve
    def solve(self, theta: FloatArray, y_now_rad: float, y_past_rad: FloatArray, u_past_m: FloatArray,
              ref_rad: float) -> MpcSolution:
        """Build and solve the QP of step k; see ``build`` for the arguments.

        Returns the command ``u(k)``: the first planned input, clipped into Eqs. (33)-(34) as a last guard; or
        ``u(k-1)`` with status "held" and the reason in ``notice`` when the problem could not be solved
        (non-finite data, no feasible point, the backend and the exact fallback both failing). Never raises:
        an exception inside the step is a hold with a notice naming it.
        """
        try:
            return self._solve(theta, y_now_rad, y_past_rad, u_past_m, ref_rad)
        except Exception as exc:  # the step must hold, whatever went wrong inside it
            try:
                u_prev = float(u_past_m[0])
            except Exception:  # no last command to read: the caller keeps its own (the autopilot does)
                u_prev = math.nan
            return _held(u_prev, f"mpc step failed: {type(exc).__name__}: {exc}")

    def _solve(self, theta: FloatArray, y_now_rad: float, y_past_rad: FloatArray, u_past_m: FloatArray,
               ref_rad: float) -> MpcSolution:
        self.build(theta, y_now_rad, y_past_rad, u_past_m, ref_rad)
        u_prev, fs, tr = self._u_prev, self._fs, self._tr
        if not (math.isfinite(tr) and tr > 0.0 and math.isfinite(_ddot(fs, fs)) and math.isfinite(u_prev)):
            return _held(u_prev, "degenerate QP: zero Hessian" if tr == 0.0 else "non-finite QP data")
        try:
            ok, xi, iters, solve_us, why = self._backend.solve(self._Hs, fs, self._los, self._his)
        except Exception as exc:  # e.g. a solver's own arithmetic on absurd data: try the exact fallback
            ok, xi, iters, solve_us, why = False, None, None, None, f"{self.settings.backend}: {exc!r}"
        if not ok or xi is None:
            xi = self._fallback()
            if xi is None:
                return _held(u_prev, f"{why}; exact fallback: {self._fallback_why()}", iters, solve_us)
            why = f"{why}; solved by the exact fallback"
        if self._identity:
            z = [v * X_SCALE_M for v in xi.tolist()]
        else:
            z = self.inputs(xi * X_SCALE_M).tolist()
        u = z[0]
        u_max, du_max = self._u_max, self._du_max
        lo_u = max(-u_max, u_prev - du_max)
        hi_u = min(u_max, u_prev + du_max)
        notice = why
        if not (lo_u <= u <= hi_u):                          # last guard; exact solutions move by round-off
            clipped = min(max(u, lo_u), hi_u)
            if abs(clipped - u) > 1e-12:
                notice = f"command clipped by {abs(clipped - u):.3g} m"
            u = clipped
        y = _dgemv(X_SCALE_M, self._Gx, xi, 1.0, self._y0)      # G x + Y(x=0), a new array
        ys = y.tolist()
        return MpcSolution("solved", u, tuple(z), tuple(ys), iters, solve_us, self._residual_cost(z, ys), notice)

    def _residual_cost(self, z: list[float], y: list[float]) -> float:
        """Eq. (32) (plus the terminal term) summed from its residuals: ``r - y(k+i)`` and ``Δu(k+i)``."""
        ref, prev = self._ref, self._u_prev
        jy = jd = 0.0
        for yi in y:
            jy += (yi - ref) * (yi - ref)
        for zi in z:
            jd += (zi - prev) * (zi - prev)
            prev = zi
        j = self._wy2 * jy + self._wd2 * jd
        if self._wt2 > 0.0:
            j += self._wt2 * (y[-1] - ref) ** 2
        return j

    def _hold_point(self) -> FloatArray:
        """The decision that holds u(k-1) (clipped into Eq. 33), in solver units: feasible whenever any is."""
        if self._identity:
            return np.full(self._m, min(max(self._u_prev, -self._u_max), self._u_max) / X_SCALE_M)
        return np.zeros(self._m)

    def _fallback(self) -> FloatArray | None:
        """The exact primal active-set solve (``control.qp.active_set``) from ``_hold_point``."""
        return active_set(self._Hs, self._fs, self.A_con, self._los, self._his, self._hold_point(),
                          feas_tol=FEAS_TOL_MM)

    def _fallback_why(self) -> str:
        x0 = self._hold_point()
        ax = self.A_con @ x0
        if np.any(ax > self._his + FEAS_TOL_MM) or np.any(ax < self._los - FEAS_TOL_MM):
            return f"no feasible point (u(k-1) = {self._u_prev:.6g} m, bounds ±{self._u_max:g} m)"
        return "no certified optimum"


def _held(u_prev: float, why: str | None, iters: int | None = None,
          solve_us: float | None = None) -> MpcSolution:
    return MpcSolution("held", u_prev, (), (), iters, solve_us, None, why)


def _make_backend(name: str, shape: QpShape) -> DaqpBackend | OsqpBackend:
    if name == "daqp":
        return DaqpBackend(shape)
    if name == "osqp":
        return OsqpBackend(shape)
    raise ValueError(f"unknown backend {name!r}")
