"""The QP backends of ``control.mpc.Mpc``: DAQP (the default) and OSQP, set up once and updated every step.

A backend knows nothing of the controller: it is built from a ``QpShape`` (the number of decision variables,
the constant constraint matrix and its scaled copy for the feasibility certificate) and receives the problem of
each step in solver units (decision variables in mm, cost divided by trace(H)/m, ``H`` Fortran-ordered and
symmetric) as ``solve(H, f, lo, hi)`` for ``min ½xᵀHx + fᵀx, lo <= A x <= hi``. It returns
``(ok, x, iterations, solve_us, reason)``. An answer it calls ok is exact: DAQP's by construction (a dual
active-set method, exact to round-off), OSQP's by certification on the active set it finds (here and
``control.qp``). When a backend gives up, ``Mpc`` tries ``control.qp.active_set`` before it holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import osqp
from scipy import sparse
from scipy.linalg import blas, lapack

from control.qp import kkt_polish

__all__ = ["DAQP_SETTINGS", "FEAS_TOL_MM", "GUESS_TOL", "OSQP_CORE_API", "OSQP_SETTINGS", "DaqpBackend",
           "OsqpBackend", "QpShape", "SolveResult"]

FloatArray = npt.NDArray[np.float64]

# scipy's f2py BLAS/LAPACK wrappers are called with positional arguments only: keyword parsing doubles the
# cost of a call at these sizes.
_dgemv = blas.dgemv
_ddot = blas.ddot
_dscal = blas.dscal
_idamax = blas.idamax
_dposv = lapack.dposv

#: Allowed bound violation of a certified solution, mm (1e-13 m).
FEAS_TOL_MM = 1e-10
#: A multiplier below this fraction of max|f| counts as inactive when the active set is guessed from it.
GUESS_TOL = 1e-6

#: DAQP's tolerances (the rest its defaults); also those of the preview's compiled QP (sim.preview_kernel).
DAQP_SETTINGS: dict[str, float] = {"primal_tol": 1e-12, "dual_tol": 1e-12}
#: OSQP settings for the scaled problem (mm, mean diag H = 1).
OSQP_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-5,      # OSQP only has to find the active set: the answer is then solved exactly and certified
    "eps_rel": 1e-5,      # (control.qp); tighter tolerances here cost iterations and certified no more often
    "eps_prim_inf": 1e-10,
    "eps_dual_inf": 1e-10,
    "polishing": False,   # osqp#785: prints on every unconstrained solve; we polish ourselves (control.qp)
    "max_iter": 20000,
    "warm_starting": True,
    "verbose": False,
    "scaling": 0,         # the problem is already scaled (mm, mean diag H = 1); Ruiz rescaling on every P update
                          # cost ~2 µs and bought nothing here
    "check_termination": 5,
}

#: The methods and attributes of OSQP's pybind11 solver object (``osqp.OSQP()._solver``, osqp 1.1) that the
#: backend calls directly; ``_osqp_core`` checks them at set-up and fails loudly if osqp changes them.
OSQP_CORE_API = ("update_data_vec", "update_data_mat", "solve", "info", "solution")

#: ``(ok, x, iterations, solve_us, reason)``: x in solver units (None unless ok), reason None unless not ok.
SolveResult = tuple[bool, FloatArray | None, int | None, float | None, str | None]


@dataclass(frozen=True, slots=True)
class QpShape:
    """What a backend needs to know of the QP ``min ½xᵀHx + fᵀx, lo <= A x <= hi`` before the first step.

    Parameters
    ----------
    n_decisions : int
        Number of decision variables ``m``.
    A : ndarray
        Constraint matrix (rows × m, Fortran-ordered), constant for the life of the solver.
    A_cert : ndarray
        ``A`` with each row divided by the half-width of its bounds plus ``FEAS_TOL_MM`` (constant).
    c_cert : ndarray
        The bounds' centres in the same scaling: a buffer the owner refills before every ``solve`` (so that
        ``|A_cert x - c_cert|∞ <= 1`` is the feasibility certificate, one BLAS call).
    """

    n_decisions: int
    A: FloatArray
    A_cert: FloatArray
    c_cert: FloatArray


class OsqpBackend:
    """OSQP, set up once with the constant constraint matrix; P, q, l, u are updated each step (warm start).

    Set-up goes through the public ``osqp.OSQP.setup``; the per-step calls go straight to the pybind11 solver
    object it wraps (``OSQP._solver``, osqp 1.1): its ``update_data_vec``, ``update_data_mat`` and ``solve``.
    The public ``update``/``solve`` add ~40 µs per step for what this problem does not need (clipping finite
    bounds to ±OSQP_INFTY, a derivative cache, an info namespace rebuilt from every field, copies of x, y and
    both certificates). The coupling is pinned (``osqp==1.1.*`` in pyproject.toml), checked at set-up
    (``_osqp_core``) and tested (tests/control/test_mpc.py::test_osqp_core_api_is_what_the_backend_uses).
    The arrays passed are contiguous float64 (the binding takes their buffers without a copy; a converted
    temporary would not outlive the call).

    OSQP's answer is finished by ``control.qp.kkt_polish`` (an exact, certified active-set solve); if that
    fails, OSQP is re-run once with tighter tolerances and polished again; an uncertified answer is a failure.
    """

    def __init__(self, shape: QpShape) -> None:
        m = shape.n_decisions
        rows, cols = np.triu_indices(m)
        order = np.lexsort((rows, cols))                      # CSC: column-major upper triangle
        rows, cols = rows[order], cols[order]
        self._flat = (cols * m + rows).astype(np.intp)        # into H's column-major (Fortran) buffer
        P_init = sparse.csc_matrix((np.where(rows == cols, 1.0, 1e-300), (rows, cols)), shape=(m, m))
        if P_init.nnz != rows.size or not np.array_equal(P_init.indices, rows):
            raise AssertionError("unexpected CSC layout of P")
        self._px = np.zeros(rows.size)
        self._A = shape.A
        n_con = shape.A.shape[0]
        self._wrapper = osqp.OSQP()
        self._wrapper.setup(P_init, np.zeros(m), sparse.csc_matrix(shape.A), -np.ones(n_con),
                            np.ones(n_con), **OSQP_SETTINGS)
        self._core = _osqp_core(self._wrapper)
        # the binding hands out the same info and solution objects every time (views of the C workspace)
        self._info, self._solution = self._core.info, self._core.solution
        self._A_cert, self._c_cert = shape.A_cert, shape.c_cert      # c_cert: refilled by the owner each step

    def _run(self) -> tuple[int, int, float, FloatArray]:
        """One OSQP run: its status, iterations, run time (OSQP's own, s) and multipliers y."""
        self._core.solve()
        info = self._info
        return info.status_val, info.iter, info.run_time, self._solution.y      # ints from the binding

    def _finish(self, H: FloatArray, f: FloatArray, lo: FloatArray, hi: FloatArray,
                y: FloatArray) -> tuple[FloatArray | None, bool]:
        """The exact optimum on OSQP's active set, certified (None if no guess certifies); True if no bound is
        active.

        Most steps have no active bound: then OSQP's multipliers are all (relatively) zero, the candidate is
        Eq. (43), ``-H⁻¹f``, by Cholesky (LAPACK ``dposv``, which reads H's upper triangle), and its certificate
        is feasibility alone, checked as ``|A_c x - c_c|∞ <= 1`` (rows scaled so that 1 is the bound plus
        ``FEAS_TOL_MM``): four BLAS/LAPACK calls. Otherwise ``control.qp.kkt_polish`` solves the KKT system of
        the active set the multipliers (then the primal distances) indicate and tests every KKT condition.
        """
        thr = GUESS_TOL * abs(f[_idamax(f)])
        if abs(y[_idamax(y)]) <= thr:
            _, x, info = _dposv(H, f)
            if info == 0:
                _dscal(-1.0, x)
                d = _dgemv(1.0, self._A_cert, x, -1.0, self._c_cert)
                if abs(d[_idamax(d)]) <= 1.0 and math.isfinite(_ddot(d, d)):
                    return x, True
        x = kkt_polish(H, f, self._A, lo, hi, self._solution.x, y, feas_tol=FEAS_TOL_MM,
                       guess_tol=GUESS_TOL)
        return x, False

    def solve(self, H: FloatArray, f: FloatArray, lo: FloatArray, hi: FloatArray) -> SolveResult:
        H.T.ravel().take(self._flat, None, self._px, "clip")  # H is Fortran-ordered: Hᵀ.ravel() is a view
        core = self._core
        if core.update_data_vec(f, lo, hi) or core.update_data_mat(self._px, None, None, None):
            return False, None, None, None, "osqp: data update rejected"
        accepted = (1, 2, 7)                                  # solved, solved inaccurate, max iterations
        status, iters, run_s, y = self._run()
        solved = status in accepted
        x = None
        if solved:
            x, _ = self._finish(H, f, lo, hi, y)
            if x is None:                                     # retry tighter from this point, once
                self._wrapper.update_settings(eps_abs=1e-11, eps_rel=1e-11)
                status2, iters2, run_s2, y = self._run()
                self._wrapper.update_settings(eps_abs=OSQP_SETTINGS["eps_abs"], eps_rel=OSQP_SETTINGS["eps_rel"])
                run_s += run_s2
                iters += iters2
                if status2 in accepted:
                    x, _ = self._finish(H, f, lo, hi, y)
        us = run_s * 1e6                                      # the runs' seconds, in µs once
        if x is not None:
            return True, x, iters, us, None
        why = ", no certified active set" if solved else ""
        return False, None, iters, us, f"osqp: {_osqp_status(status)}{why}"


def _osqp_core(wrapper: Any) -> Any:
    """The pybind11 solver inside a set-up ``osqp.OSQP`` (osqp 1.1), checked to offer ``OSQP_CORE_API``."""
    core = getattr(wrapper, "_solver", None)
    missing = [name for name in OSQP_CORE_API if core is None or not hasattr(core, name)]
    if missing or not hasattr(core.info, "status_val") or not hasattr(core.solution, "y"):
        raise RuntimeError(f"osqp {getattr(osqp, '__version__', '?')}: the internal solver API this backend "
                           f"calls has changed (missing: {missing or 'info/solution fields'}); see "
                           "control/mpc_solvers.py::OsqpBackend")
    return core


def _osqp_status(status_val: int) -> str:
    try:
        return osqp.SolverStatus(status_val).name
    except ValueError:
        return f"status {status_val}"


class DaqpBackend:
    """DAQP, a dual active-set solver (exact to round-off), warm-started from the last active set."""

    def __init__(self, shape: QpShape) -> None:
        import daqp  # imported only when selected

        m = shape.n_decisions
        self._A = np.ascontiguousarray(shape.A)
        self._model = daqp.Model()
        n_con = self._A.shape[0]
        flag, _ = self._model.setup(np.eye(m), np.zeros(m), self._A, np.ones(n_con), -np.ones(n_con),
                                    np.zeros(n_con, dtype=np.int32))
        if flag < 0:
            raise RuntimeError(f"daqp setup failed ({flag})")
        self._model.settings = dict(DAQP_SETTINGS)

    def solve(self, H: FloatArray, f: FloatArray, lo: FloatArray, hi: FloatArray) -> SolveResult:
        md = self._model
        flag = md.update(H=H, f=f, bupper=hi, blower=lo)
        if flag < 0:
            return False, None, None, None, f"daqp: update failed ({flag})"
        x, _, exitflag, info = md.solve()
        us = float(info["solve_time"]) * 1e6
        if exitflag != 1:
            return False, None, int(info["iterations"]), us, f"daqp: exit flag {exitflag}"
        return True, x, int(info["iterations"]), us, None
