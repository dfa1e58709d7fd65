"""Compiled (numba) closed loop of a preview on the identified model: Eq. (23) with θ̂ and the frozen MPC law;
and :func:`law_step`, one autopilot step of that law for a plant stepped outside (the six-DOF preview).

One step of :func:`arx_loop` is what ``sim.preview`` does with ``Autopilot.step`` on the ARX plant, in auto
mode with θ̂ frozen (``adapting=False``, so the estimator only predicts and nothing it computes reaches the
command):

1. the plant, Eq. (23): ``y(k) = Σ θ_j y(k-j) + Σ θ_{n+j} u(k-j)`` on the plant's own past;
2. the autopilot's unwrap (``control.angles.unwrap_next``: ``y + wrap(y - y_prev)``, exact while the step is
   below π; a larger one, or a non-finite output, ends the kernel's run: the caller declines);
3. the reference rule (``control.angles.nearest_equivalent``);
4. the MPC (``control.mpc_law.FrozenLaw``): the tracking error ``c_y = Y(x=0) - r`` (Eq. 29 over the
   horizon), then Eq. (43)'s optimum if it passes the feasibility certificate
   (``lo0 - tol <= cert_c c_y + cert_u u(k-1) <= hi0 + tol``), else the QP of Eqs. (39)-(42) with the
   bounds of Eqs. (33)-(34): with the DAQP backend (the default) solved here by DAQP's own C entry point
   (:class:`CompiledQp`), otherwise the kernel returns for it (the caller solves it with the MPC's backend and
   resumes with the command); then ``Mpc.solve``'s last guard (the clip into Eqs. 33-34);
5. the fixed-point rule of ``sim.preview`` (the last n + 1 outputs and inputs constant: the rest is held).

**The constrained steps compiled** (:class:`CompiledQp`): a bound binds at about a quarter of a turn's steps,
and solving each of those QPs from Python (the backend's ``daqp.Model.update`` and ``solve``, ~5 µs of
interpreter work around well under 1 µs of DAQP) and re-entering the kernel cost more than the rest of the loop.
The kernel calls ``daqp_quadprog``, the C function that ``daqp.solve`` calls, from the ``daqp`` extension the
backend imports (the same library and version, the backend's tolerances), on the same QP in solver units. It
is solved cold, from an empty working set, where the backend's ``daqp.Model`` starts from its last one: the
optimum is the same, the round-off of its last digits may differ (measured: the loops agree with
``Autopilot.step``'s as closely as before, tests/sim/test_preview.py), and each step's answer depends on its
QP alone, so a candidate's prediction no longer depends on which candidates were simulated before it on the
same MPC (:func:`sim.preview.preview_many` runs them concurrently). Tested bitwise against ``daqp.solve``.

The wrap is written out (numba has no ``math.remainder``): ``d - 2π rint(d / 2π)`` is the IEEE remainder for
|d| < 4π (Sterbenz), which is all a preview meets; -π maps to π as in ``wrap_pi``.
"""
from __future__ import annotations

import math
from importlib.metadata import version

import daqp
import llvmlite.binding as llvm
import numpy as np
from numba import njit, types

from control.mpc_law import FrozenLaw
from control.mpc_solvers import DAQP_SETTINGS
from sim.params import FloatArray

__all__ = ["COMPILED_QP", "DECLINE", "DONE", "NEEDS_QP", "CompiledQp", "Packed", "arx_loop", "law_step",
           "solve_compiled_qp"]

DONE, NEEDS_QP, DECLINE = 0, 1, 2
_TAU = 2.0 * math.pi
# the scalars at the head of a packed law (then θ, cert_c, cert_u, u_c, Q, d, lo0, hi0, shift, z0_row)
_TOL, _UMAX, _DUMAX, _REF, _FIXY, _FIXU, _Z0U, _UU, _QP, _Z0FIRST = range(10)
_HEAD = 10

# DAQP's C API, resolved by name in the extension module the DAQP backend imports (it exports its C symbols)
llvm.load_library_permanently(daqp.__file__)
_daqp_quadprog = types.ExternalFunction("daqp_quadprog", types.intc(types.voidptr, types.voidptr, types.voidptr))
_daqp_default_settings = types.ExternalFunction("daqp_default_settings", types.intc(types.voidptr))
_EXIT_OPTIMAL = 1
# DAQPResult {double *x, *lam; double fval, soft_slack; int exitflag; ...}: exitflag is the 9th int32
_RES_EXITFLAG = 8
#: The struct layouts of :class:`CompiledQp` are daqp 0.11's (the version pyproject.toml pins; tested bit for bit
#: against ``daqp.solve``): with another version the kernel leaves the QPs to the backend, as with OSQP.
COMPILED_QP = version("daqp").startswith("0.11.")


class CompiledQp:
    """The structs of one call of DAQP's ``daqp_quadprog(DAQPResult*, DAQPProblem*, DAQPSettings*)`` for the QP
    of a :class:`Packed` (``H`` x = -f, ``qp_lo <= A x <= qp_hi``), as ``daqp.solve`` fills them.

    ``prob`` (int64 words): ``DAQPProblem {int n, m, ms; double *H, *f, *A, *bupper, *blower; int *sense,
    *break_points; int nh, problem_type}`` with ``ms = 0`` (every row general, as the backend sets it up);
    ``res``: ``DAQPResult {double *x, *lam; ...}``; ``settings``: ``daqp_default_settings`` then the backend's
    ``primal_tol`` and ``dual_tol`` (the struct's first two doubles). The buffers are larger than the structs
    (zeroed: null pointers, counts 0). The arrays pointed to are kept alive here.
    """

    def __init__(self, H: FloatArray, A: FloatArray, qp_f: FloatArray, qp_lo: FloatArray, qp_hi: FloatArray,
                 primal_tol: float, dual_tol: float) -> None:
        m, rows = H.shape[0], A.shape[0]
        if H.shape != (m, m) or A.shape != (rows, m) or qp_f.size != m or qp_lo.size != rows or qp_hi.size != rows:
            raise ValueError("QP data of inconsistent sizes")
        self.H = np.ascontiguousarray(H, dtype=np.float64)
        self.A = np.ascontiguousarray(A, dtype=np.float64)
        self.x, self.lam = np.zeros(m), np.zeros(rows)
        self.sense = np.zeros(rows, dtype=np.int32)
        self._views = (qp_f, qp_lo, qp_hi)
        self.prob = np.zeros(16, dtype=np.int64)
        words = self.prob.view(np.int32)
        words[0], words[1], words[2] = m, rows, 0
        for k, a in enumerate((self.H, qp_f, self.A, qp_hi, qp_lo, self.sense)):
            if not a.flags.c_contiguous:
                raise ValueError("QP arrays must be contiguous")
            self.prob[2 + k] = a.ctypes.data
        self.res = np.zeros(16, dtype=np.int64)
        self.res[0], self.res[1] = self.x.ctypes.data, self.lam.ctypes.data
        self.settings = np.zeros(64)
        _defaults(self.settings)
        self.settings[0], self.settings[1] = primal_tol, dual_tol


@njit(cache=True, nogil=True)
def _defaults(settings: FloatArray) -> None:
    _daqp_default_settings(settings.ctypes.data)


@njit(cache=True, nogil=True)
def solve_compiled_qp(prob: np.ndarray, res: np.ndarray, settings: FloatArray, sense: np.ndarray) -> bool:
    """Solve the QP of ``prob`` (a :class:`CompiledQp`'s structs) by ``daqp_quadprog``; True if optimal (the
    solution in the ``x`` that ``res`` points to)."""
    for r in range(sense.size):
        sense[r] = 0      # daqp.solve passes a fresh all-inequality sense to every call
    _daqp_quadprog(res.ctypes.data, prob.ctypes.data, settings.ctypes.data)
    return res.view(np.int32)[_RES_EXITFLAG] == _EXIT_OPTIMAL


class Packed:
    """The arguments of :func:`arx_loop` and :func:`law_step` for one law, packed into three arrays: a
    call with many arguments costs numba ~0.1 µs each to dispatch, and a preview makes one per constrained step.

    ``law`` (read-only): the scalars ``tol, u_max, du_max, ref, fix_tol_y, fix_tol_u, z0_u, u_u``, whether the
    constrained steps are solved in the kernel (``qp``: a :class:`CompiledQp` given) and whether the first planned
    input is ``x[0]`` scaled (``FrozenLaw.z0_first``), and the arrays ``θ, cert_c, cert_u, u_c, Q, d,
    lo0, hi0, shift, z0_row`` of a ``control.mpc_law.FrozenLaw``; ``dims`` =
    ``[n, p, m, rows]``; ``st``: the loop's state ``py, pu, ay, au`` (n each), ``s`` (2n), ``cy`` (p), work
    space (2n) and the QP's data ``qp_f`` (m), ``qp_lo``, ``qp_hi`` (rows each), of which ``s``, ``qp_f``,
    ``qp_lo``, ``qp_hi`` are views here.
    """

    def __init__(self, law: FrozenLaw, ref: float, fix_tol_y: float, fix_tol_u: float, y_past: FloatArray,
                 u_past: FloatArray, plant_y: FloatArray | None = None, plant_u: FloatArray | None = None,
                 compiled_qp: bool = False) -> None:
        L = law
        n, p, m, rows = L.order, L.horizon, L.H.shape[0], L.lo0.size
        head = [L.tol, L.u_max_m, L.du_max_m, ref, fix_tol_y, fix_tol_u, L.z0_u, L.u_u, float(compiled_qp),
                float(L.z0_first)]
        self.law = np.concatenate([np.array(head, dtype=np.float64)] + [
            np.ascontiguousarray(a, dtype=np.float64).ravel()
            for a in (L.theta, L.cert_c, L.cert_u, L.u_c, L.Q, L.d, L.lo0, L.hi0, L.shift, L.z0_row)])
        self.dims = np.array([n, p, m, rows], dtype=np.int64)
        self.st = np.zeros(4 * n + 2 * n + p + 2 * n + m + 2 * rows)
        self.st[0:n] = y_past if plant_y is None else plant_y
        self.st[n:2 * n] = u_past if plant_u is None else plant_u
        self.st[2 * n:3 * n], self.st[3 * n:4 * n] = y_past, u_past
        self.s = self.st[4 * n:6 * n]
        o = 6 * n + p + 2 * n
        self.qp_f, self.qp_lo, self.qp_hi = self.st[o:o + m], self.st[o + m:o + m + rows], self.st[o + m + rows:]
        # the constrained steps' QP by DAQP in the kernel (the backend's tolerances), or a dummy of the same types
        if compiled_qp and not COMPILED_QP:
            raise ValueError(f"the compiled QP is written for daqp 0.11, not {version('daqp')}")
        self.qp = (CompiledQp(L.H, L.mpc.A_con, self.qp_f, self.qp_lo, self.qp_hi, DAQP_SETTINGS["primal_tol"],
                              DAQP_SETTINGS["dual_tol"])
                   if compiled_qp else _NO_QP)


class _NoQp:
    """The arguments of :func:`arx_loop` when the kernel does not solve the QP (never read)."""

    def __init__(self) -> None:
        self.prob, self.res = np.zeros(16, dtype=np.int64), np.zeros(16, dtype=np.int64)
        self.settings, self.x, self.sense = np.zeros(64), np.zeros(1), np.zeros(1, dtype=np.int32)


_NO_QP = _NoQp()


@njit(cache=True, nogil=True)
def _law_views(law: FloatArray, dims: np.ndarray) -> tuple[FloatArray, ...]:
    n, p, m, rows = dims[0], dims[1], dims[2], dims[3]
    o = _HEAD
    theta = law[o:o + 2 * n]
    o += 2 * n
    cert_c = law[o:o + rows * p].reshape((rows, p))
    o += rows * p
    cert_u = law[o:o + rows]
    o += rows
    u_c = law[o:o + p]
    o += p
    Q = law[o:o + m * p].reshape((m, p))
    o += m * p
    d = law[o:o + m]
    o += m
    return (theta, cert_c, cert_u, u_c, Q, d, law[o:o + rows], law[o + rows:o + 2 * rows],
            law[o + 2 * rows:o + 3 * rows], law[o + 3 * rows:o + 3 * rows + m])


@njit(cache=True, nogil=True)
def _state_views(st: FloatArray, dims: np.ndarray) -> tuple[FloatArray, ...]:
    n, p, m, rows = dims[0], dims[1], dims[2], dims[3]
    o = 6 * n + p
    return (st[0:n], st[n:2 * n], st[2 * n:3 * n], st[3 * n:4 * n], st[4 * n:6 * n], st[6 * n:o],
            st[o:o + n], st[o + n:o + 2 * n], st[o + 2 * n:o + 2 * n + m], st[o + 2 * n + m:o + 2 * n + m + rows],
            st[o + 2 * n + m + rows:])


@njit(cache=True, nogil=True)
def _wrap(d: float) -> float:
    r = d - _TAU * np.rint(d / _TAU)
    return math.pi if r <= -math.pi else r


@njit(cache=True, nogil=True)
def _command(theta: FloatArray, z0_u: float, cert_c: FloatArray, cert_u: FloatArray, u_c: FloatArray,
             u_u: float, Q: FloatArray, d: FloatArray, lo0: FloatArray, hi0: FloatArray, shift: FloatArray,
             tol: float, u_max: float, du_max: float, ref: float, ay: FloatArray, au: FloatArray, s: FloatArray,
             cy: FloatArray, ty: FloatArray, tu: FloatArray, qp_f: FloatArray, qp_lo: FloatArray,
             qp_hi: FloatArray, yu: float) -> tuple[int, float]:
    """Steps 3-4 for the unwrapped yaw ``yu``: fills ``s``; ``(DONE, u)``, ``(NEEDS_QP, nan)`` with the QP's
    data in ``qp_f``, ``qp_lo``, ``qp_hi``, or ``(DECLINE, nan)``."""
    n = ay.size
    s[0] = yu
    for j in range(n - 1):
        s[1 + j] = ay[j]
        s[n + j] = au[j]
    r = yu + _wrap(ref - yu)
    s[2 * n - 1] = r
    u_prev = au[0]
    _tracking_error(theta, z0_u * u_prev, s, r, ty, tu, cy)
    for row in range(cert_c.shape[0]):
        v = cert_u[row] * u_prev
        for k in range(cy.size):
            v += cert_c[row, k] * cy[k]
        if v < lo0[row] - tol or v > hi0[row] + tol:
            _qp_data(Q, d, lo0, hi0, shift, cy, u_prev, qp_f, qp_lo, qp_hi)
            return NEEDS_QP, math.nan
    u = u_u * u_prev
    for k in range(cy.size):
        u += u_c[k] * cy[k]
    if not math.isfinite(u):
        return DECLINE, math.nan
    return DONE, _clip(u, u_prev, u_max, du_max)


@njit(cache=True, nogil=True)
def _clip(u: float, u_prev: float, u_max: float, du_max: float) -> float:
    """``FrozenLaw.clip``: ``Mpc.solve``'s last guard, the command into Eqs. (33)-(34)."""
    lo_u = max(-u_max, u_prev - du_max)
    hi_u = min(u_max, u_prev + du_max)
    return u if lo_u <= u <= hi_u else min(max(u, lo_u), hi_u)


@njit(cache=True, nogil=True)
def _first_input(x: FloatArray, z0_row: FloatArray, z0_first: bool, z0_u: float, u_prev: float) -> float:
    """``FrozenLaw.solve_qp``'s command from the QP's solution (solver units): the first planned input."""
    if z0_first:
        return x[0] * z0_row[0] + z0_u * u_prev
    v = 0.0
    for j in range(x.size):
        v += z0_row[j] * x[j]
    return v + z0_u * u_prev


@njit(cache=True, nogil=True)
def law_step(law: FloatArray, dims: np.ndarray, st: FloatArray, y: float, pending_u: float) -> tuple[int, float]:
    """One autopilot step of the frozen law on a measured yaw ``y`` (any plant; the six-DOF preview): steps 2-4
    and the history push, on the arrays of a :class:`Packed`. With a finite ``pending_u`` the step left by
    ``NEEDS_QP`` is finished with it. Returns ``(DONE, u)``, ``(NEEDS_QP, nan)`` (nothing pushed) or
    ``(DECLINE, nan)`` (a non-finite yaw)."""
    theta, cert_c, cert_u, u_c, Q, d, lo0, hi0, shift, _ = _law_views(law, dims)
    _, _, ay, au, s, cy, ty, tu, qp_f, qp_lo, qp_hi = _state_views(st, dims)
    n = ay.size
    if math.isfinite(pending_u):
        yu, u = s[0], pending_u
    else:
        if not math.isfinite(y):
            return DECLINE, math.nan
        yu = ay[0] + _wrap(y - ay[0])
        code, u = _command(theta, law[_Z0U], cert_c, cert_u, u_c, law[_UU], Q, d, lo0, hi0, shift, law[_TOL],
                           law[_UMAX], law[_DUMAX], law[_REF], ay, au, s, cy, ty, tu, qp_f, qp_lo, qp_hi, yu)
        if code != DONE:
            return code, u
    for j in range(n - 1, 0, -1):
        ay[j], au[j] = ay[j - 1], au[j - 1]
    ay[0], au[0] = yu, u
    return DONE, u


@njit(cache=True, nogil=True)
def arx_loop(law: FloatArray, dims: np.ndarray, st: FloatArray, yaw: FloatArray, u_out: FloatArray,
             calm: np.ndarray, i0: int, pending_u: float, qp_prob: np.ndarray, qp_res: np.ndarray,
             qp_settings: FloatArray, qp_x: FloatArray, qp_sense: np.ndarray) -> tuple[int, int]:
    """Run the closed loop from step ``i0`` until the span ends, the fixed point, or a step that needs the QP
    (only without a compiled QP: ``qp_*``, the structs of a :class:`CompiledQp`, or dummies).

    ``law``, ``dims``, ``st``: a :class:`Packed` (the law's matrices are ``control.mpc_law.FrozenLaw``'s, same
    names; in ``st``: ``py``, ``pu``, the plant's past outputs and inputs, newest first; ``ay``, ``au``, the
    autopilot's, unwrapped yaw and its own commands; ``s``, ``cy``, the law's state and tracking error of the
    current step); ``calm[0]``: the fixed-point counter; all updated in place. With a finite ``pending_u`` step
    ``i0`` is finished with it (the QP's command for the state left in ``s`` and ``yaw[i0]``).

    Returns ``(DONE, steps computed)``, ``(NEEDS_QP, i)`` (``s`` and ``yaw[i]`` set, the QP's data in solver
    units in ``qp_f``, ``qp_lo``, ``qp_hi``, nothing pushed) or ``(DECLINE, i)`` (also when the compiled QP
    fails: the backend's failure, on which the preview declines).
    """
    theta, cert_c, cert_u, u_c, Q, d, lo0, hi0, shift, z0_row = _law_views(law, dims)
    py, pu, ay, au, s, cy, ty, tu, qp_f, qp_lo, qp_hi = _state_views(st, dims)
    fix_tol_y, fix_tol_u = law[_FIXY], law[_FIXU]
    n = py.size
    steps = yaw.size
    for i in range(i0, steps):
        if i == i0 and math.isfinite(pending_u):
            y, u = yaw[i], pending_u
            yu = s[0]
        else:
            y = 0.0
            for j in range(n):
                y += theta[j] * py[j] + theta[n + j] * pu[j]
            if not math.isfinite(y) or abs(y - ay[0]) >= math.pi:
                return DECLINE, i
            yu = ay[0] + (y - ay[0])
            yaw[i] = y
            code, u = _command(theta, law[_Z0U], cert_c, cert_u, u_c, law[_UU], Q, d, lo0, hi0, shift,
                               law[_TOL], law[_UMAX], law[_DUMAX], law[_REF], ay, au, s, cy, ty, tu, qp_f, qp_lo,
                               qp_hi, yu)
            if code == NEEDS_QP and law[_QP] != 0.0:   # a bound binds: the QP, by DAQP, here
                if not solve_compiled_qp(qp_prob, qp_res, qp_settings, qp_sense):
                    return DECLINE, i
                u = _first_input(qp_x, z0_row, law[_Z0FIRST] != 0.0, law[_Z0U], au[0])
                u = _clip(u, au[0], law[_UMAX], law[_DUMAX])
            elif code != DONE:
                return code, i
        if abs(y - py[0]) <= fix_tol_y and abs(u - pu[0]) <= fix_tol_u:
            calm[0] += 1
        else:
            calm[0] = 0
        for j in range(n - 1, 0, -1):
            py[j], pu[j], ay[j], au[j] = py[j - 1], pu[j - 1], ay[j - 1], au[j - 1]
        py[0], pu[0], ay[0], au[0] = y, u, yu, u
        u_out[i] = u
        if calm[0] > n and i + 1 < steps:     # the last n + 1 steps constant: the loop repeats itself
            for k in range(i + 1, steps):
                yaw[k], u_out[k] = y, u
            return DONE, i + 1
    return DONE, steps


@njit(cache=True, nogil=True)
def _tracking_error(theta: FloatArray, held: float, s: FloatArray, r: float, ty: FloatArray, tu: FloatArray,
                    cy: FloatArray) -> None:
    """``FrozenLaw.tracking_error``: Eq. (29) over the horizon with the inputs held at ``held``, minus r."""
    n = ty.size
    for j in range(n):
        ty[j] = s[j]
    tu[0] = held
    for j in range(1, n):
        tu[j] = s[n + j - 1]
    for i in range(cy.size):
        y = 0.0
        for j in range(n):
            y += theta[j] * ty[j] + theta[n + j] * tu[j]
        cy[i] = y - r
        for j in range(n - 1, 0, -1):
            ty[j], tu[j] = ty[j - 1], tu[j - 1]
        ty[0], tu[0] = y, held


@njit(cache=True, nogil=True)
def _qp_data(Q: FloatArray, d: FloatArray, lo0: FloatArray, hi0: FloatArray, shift: FloatArray, cy: FloatArray,
             u_prev: float, qp_f: FloatArray, qp_lo: FloatArray, qp_hi: FloatArray) -> None:
    """The QP of ``FrozenLaw.command``: ``f = Q c_y + d u(k-1)``, the bounds shifted by u(k-1)."""
    for r in range(Q.shape[0]):
        v = d[r] * u_prev
        for k in range(cy.size):
            v += Q[r, k] * cy[k]
        qp_f[r] = v
    for r in range(lo0.size):
        qp_lo[r] = lo0[r] + shift[r] * u_prev
        qp_hi[r] = hi0[r] + shift[r] * u_prev
