"""Steady glide (trim), linearization to the SISO y_G -> ψ transfer function, and its ZOH discretization.

Sec. 2.3: linearize Eq. (12) at an equilibrium, take y_G as input and ψ as output (Eq. 21), reduce to the
minimal order (the positions and the longitudinal states are uncontrollable or unobservable from y_G -> ψ
at a symmetric glide), and discretize with a zero-order hold at Ts = 0.1 s (Eq. 22) into the ARX
coefficients of Eq. (23): ``y(k) = Σ b_i u(k-i) - Σ a_i y(k-i)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.optimize
import scipy.signal

from control.arx import FS_DEN, FS_NUM
from sim.dynamics import state_derivative
from sim.integrate import NonFiniteStateError, rk4_interval
from sim.params import FloatArray, GliderParams

ComplexArray = npt.NDArray[np.complex128]

# Sec. 2.3: the listed state, with R_G = [0.0023, 0, 0.005] m and B = 4.9 N.
PAPER_EQUILIBRIUM: FloatArray = np.array(
    [321.58, 0.0, 255.86, 0.83, 0.0, 0.011, 0.0, -0.65, 0.0, 0.0, 0.0, 0.0]
)
PAPER_EQUILIBRIUM.setflags(write=False)
PAPER_BUOYANCY_N = 4.9

PSI = 8  # index of ψ in the state
# Unknowns of a steady motion: u, v, w, φ, θ, p, q, r; equations: ν̇ = 0 (6), φ̇ = 0, θ̇ = 0. At y_G = 0 the
# straight glide keeps v = φ = p = r = 0 exactly by symmetry, leaving u, w, θ (q = 0) and u̇ = ẇ = q̇ = 0.
_TURN_VARS, _TURN_EQS = (3, 4, 5, 6, 7, 9, 10, 11), (3, 4, 5, 9, 10, 11, 6, 7)
_GLIDE_VARS, _GLIDE_EQS = (3, 5, 7), (3, 5, 10)
_ZERO_RTOL = 1e-10  # polynomial coefficients and poles below this (relative) are exact zeros: the integrator


@dataclass(frozen=True, slots=True)
class TransferFunction:
    """Polynomial coefficients, highest power first; ``den`` is monic."""

    num: FloatArray
    den: FloatArray


@dataclass(frozen=True, slots=True)
class Linearization:
    """The y_G -> ψ model at one operating point.

    Attributes
    ----------
    state, buoyancy_n, y_g_m, dt_s
        The operating point (12-state, N, m) and the sample time (s).
    residual : (12,) array
        ẋ at the state: ~0 in the velocity/attitude rows at a true equilibrium (the paper's listed state is
        not one exactly; see docs/physics.md).
    a_full, b_full : (12, 12), (12,) arrays
        Jacobians of Eqs. (6)-(11) with respect to the state and to y_G (central differences).
    a_min, b_min, c_min : arrays
        A minimal realization of y_G -> ψ (``order`` states).
    tf_s : TransferFunction
        F(s) of Eq. (21), ψ/y_G in rad/m.
    poles_s, zeros_s : complex arrays
        Its poles and zeros (1/s).
    gain_s : float
        The zpk gain k of F(s) = k Π(s - z_i) / Π(s - p_i) (the leading numerator coefficient).
    rate_gain_rad_s_per_m : float
        lim_{s->0} s F(s): the steady yaw rate per metre of y_G (rad/s/m); F(s) has an integrator.
    tf_z : TransferFunction
        F(z) of Eq. (22), the exact ZOH discretization at ``dt_s``.
    arx_a, arx_b : arrays
        a_1..a_n and b_1..b_n of Eq. (23).
    """

    state: FloatArray
    buoyancy_n: float
    y_g_m: float
    dt_s: float
    residual: FloatArray
    a_full: FloatArray
    b_full: FloatArray
    a_min: FloatArray
    b_min: FloatArray
    c_min: FloatArray
    order: int
    tf_s: TransferFunction
    poles_s: ComplexArray
    zeros_s: ComplexArray
    gain_s: float
    rate_gain_rad_s_per_m: float
    tf_z: TransferFunction
    arx_a: FloatArray
    arx_b: FloatArray


def paper_tf_s() -> tuple[FloatArray, FloatArray]:
    """The paper's printed F(s) of Eq. (21) as (num, den), highest power first (rad/m): new arrays of
    ``control.arx.FS_NUM`` and ``FS_DEN``, where the coefficients are written once."""
    return np.array(FS_NUM), np.array(FS_DEN)


def paper_tf_z() -> tuple[FloatArray, FloatArray]:
    """The paper's printed F(z) of Eq. (22), rounded to 4 digits (never use it as a plant model)."""
    num = np.array([-0.117, 0.1655, 0.05169, -0.1399, 0.03964])
    den = np.array([1.0, -4.128, 6.677, -5.255, 1.991, -0.285])
    return num, den


def _trim_residual(z: FloatArray, params: GliderParams, buoyancy_n: float, y_g_m: float) -> FloatArray:
    variables, equations = (_GLIDE_VARS, _GLIDE_EQS) if z.size == 3 else (_TURN_VARS, _TURN_EQS)
    s = np.zeros(12)
    s[list(variables)] = z
    return state_derivative(s, y_g_m, buoyancy_n, params)[list(equations)]


def _trim_guess(buoyancy_n: float) -> FloatArray:
    """Sec. 2.3's listed glide, scaled: V ∝ √|B|, pitched down for B > 0 (heavy) and up for B < 0."""
    scale = math.sqrt(abs(buoyancy_n) / PAPER_BUOYANCY_N)
    sign = 1.0 if buoyancy_n >= 0.0 else -1.0
    return np.array([0.83 * scale, 0.011 * scale * sign, -0.65 * sign])


def _solve_trim(guess: FloatArray, params: GliderParams, buoyancy_n: float, y_g_m: float) -> FloatArray | None:
    sol = scipy.optimize.root(_trim_residual, guess, args=(params, buoyancy_n, y_g_m), method="hybr", tol=1e-13)
    z = sol.x
    ok = np.all(np.isfinite(z)) and np.max(np.abs(_trim_residual(z, params, buoyancy_n, y_g_m))) < 1e-9
    theta = z[2] if z.size == 3 else z[4]
    return z if ok and abs(theta) < 0.5 * math.pi else None


def trim(params: GliderParams, buoyancy_n: float, y_g_m: float = 0.0) -> FloatArray:
    """Steady motion of Eqs. (6)-(11) at constant B and y_G, placed at x = y = z = ψ = 0.

    At y_G = 0 this is the straight glide (v = φ = p = r = 0); at y_G ≠ 0 a steady turn (constant body
    velocity, roll, pitch and body rates; ψ grows). Solved with Powell's hybrid method on ν̇ = 0, φ̇ = θ̇ = 0
    from a scaled copy of the paper's listed state; if that fails, from the end of a 600 s simulation.

    Parameters
    ----------
    params : GliderParams
    buoyancy_n : float
        Net buoyancy B (N); must not be 0 (no steady glide without it).
    y_g_m : float
        Held y_G (m).

    Returns
    -------
    (12,) array

    Raises
    ------
    ValueError
        If no steady motion is found.
    """
    if not (math.isfinite(buoyancy_n) and buoyancy_n != 0.0 and math.isfinite(y_g_m)):
        raise ValueError(f"trim: need finite, nonzero buoyancy_n and finite y_g_m, got {buoyancy_n!r}, {y_g_m!r}")
    glide = _solve_trim(_trim_guess(buoyancy_n), params, buoyancy_n, 0.0)
    if glide is None:  # fall back on the attractor: simulate from the Sec. 5.1 state
        s = np.zeros(12)
        s[3] = 0.1
        try:
            for k in range(6000):
                s = rk4_interval(s, 0.0, buoyancy_n, params, 0.1, 0.1 * k)
        except NonFiniteStateError as exc:
            raise ValueError(f"no steady glide found for buoyancy_n={buoyancy_n!r}: {exc}") from exc
        glide = _solve_trim(s[list(_GLIDE_VARS)], params, buoyancy_n, 0.0)
    if glide is None:
        raise ValueError(f"no steady glide found for buoyancy_n={buoyancy_n!r}")
    out = np.zeros(12)
    out[list(_GLIDE_VARS)] = glide
    if y_g_m != 0.0:
        turn = _solve_trim(out[list(_TURN_VARS)], params, buoyancy_n, y_g_m)
        if turn is None:
            raise ValueError(f"no steady turn found for buoyancy_n={buoyancy_n!r}, y_g_m={y_g_m!r}")
        out[list(_TURN_VARS)] = turn
    return out


def jacobians(params: GliderParams, state: FloatArray, buoyancy_n: float, y_g_m: float = 0.0
              ) -> tuple[FloatArray, FloatArray]:
    """∂ẋ/∂x (12x12) and ∂ẋ/∂y_G (12,) of Eqs. (6)-(11) by central differences."""
    x0 = np.asarray(state, dtype=np.float64)
    a = np.empty((12, 12))
    for i in range(12):
        h = 1e-6 * max(1.0, abs(x0[i]))
        e = np.zeros(12)
        e[i] = h
        a[:, i] = (state_derivative(x0 + e, y_g_m, buoyancy_n, params)
                   - state_derivative(x0 - e, y_g_m, buoyancy_n, params)) / (2.0 * h)
    h_u = 1e-7  # y_G is of order 1e-3 m
    b = (state_derivative(x0, y_g_m + h_u, buoyancy_n, params)
         - state_derivative(x0, y_g_m - h_u, buoyancy_n, params)) / (2.0 * h_u)
    return a, b


def _krylov_basis(a: FloatArray, v: FloatArray, rtol: float) -> FloatArray:
    """Orthonormal basis of the Krylov space span{v, Av, A²v, ...} (Arnoldi, reorthogonalized)."""
    n = a.shape[0]
    scale = np.linalg.norm(a, 2) + 1.0
    basis: list[FloatArray] = []
    w = v.astype(np.float64).copy()
    ref = np.linalg.norm(w)
    if ref == 0.0:
        return np.zeros((n, 0))
    for _ in range(n):
        for _ in range(2):  # twice is enough (Kahan-Parlett)
            for q in basis:
                w -= (q @ w) * q
        nw = np.linalg.norm(w)
        if nw <= rtol * ref:
            break
        q = w / nw
        basis.append(q)
        w = a @ q
        ref = scale
    return np.column_stack(basis)


def minimal_realization(a: FloatArray, b: FloatArray, c: FloatArray, rtol: float = 1e-8
                        ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Restrict (A, b, c) to its controllable, then observable, subspace (orthogonal projections).

    Returns (A_m, b_m, c_m) of a minimal SISO realization with the same transfer function.
    """
    qc = _krylov_basis(a, b, rtol)
    ac, bc, cc = qc.T @ a @ qc, qc.T @ b, c @ qc
    qo = _krylov_basis(ac.T, cc, rtol)
    return qo.T @ ac @ qo, qo.T @ bc, cc @ qo


def _tf_from_ss(a: FloatArray, b: FloatArray, c: FloatArray) -> TransferFunction:
    num, den = scipy.signal.ss2tf(a, b.reshape(-1, 1), c.reshape(1, -1), np.zeros((1, 1)))
    num = np.atleast_1d(np.squeeze(num)) / den[0]
    den = den / den[0]
    return TransferFunction(num=num, den=den)


def _clean(coeffs: FloatArray) -> FloatArray:
    """Set coefficients below ``_ZERO_RTOL`` of the largest to exactly 0 (round-off of an exact zero)."""
    out = np.array(coeffs, dtype=np.float64)
    out[np.abs(out) <= _ZERO_RTOL * np.max(np.abs(out))] = 0.0
    return out


def _trim_leading(num: FloatArray, rtol: float = 1e-9) -> FloatArray:
    big = np.max(np.abs(num)) if num.size else 0.0
    nz = np.flatnonzero(np.abs(num) > rtol * big)
    return num[nz[0]:] if nz.size else np.zeros(1)


def zoh_arx(num: FloatArray, den: FloatArray, dt_s: float = 0.1) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH discretization of a strictly proper F(s) = num/den as the ARX (a, b) of Eq. (23).

    Returns ``a = [a_1..a_n]`` and ``b = [b_1..b_n]`` with F(z) = Σ b_i z^{n-i} / (z^n + Σ a_i z^{n-i}).
    """
    num = _trim_leading(np.asarray(num, dtype=np.float64))
    den = np.asarray(den, dtype=np.float64)
    if den[0] == 0.0 or num.size >= den.size:
        raise ValueError("zoh_arx needs a strictly proper F(s) with den[0] != 0")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    a, b, c, d = scipy.signal.tf2ss(num, den)
    ad, bd, cd, _dd, _ = scipy.signal.cont2discrete((a, b, c, d), dt_s, method="zoh")
    tfz = _tf_from_ss(ad, bd.ravel(), cd.ravel())
    n = den.size - 1
    numz = np.concatenate([np.zeros(n + 1 - tfz.num.size), tfz.num])
    return tfz.den[1:].copy(), numz[1:].copy()


def linearize(params: GliderParams, state: FloatArray, buoyancy_n: float, y_g_m: float = 0.0,
              dt_s: float = 0.1) -> Linearization:
    """Linearize Eq. (12) at ``state`` to the minimal y_G -> ψ model, F(s) (Eq. 21), F(z) and ARX (Eqs. 22-23)."""
    x0 = np.array(state, dtype=np.float64)
    a, b = jacobians(params, x0, buoyancy_n, y_g_m)
    c = np.zeros(12)
    c[PSI] = 1.0
    am, bm, cm = minimal_realization(a, b, c)
    tfs = _tf_from_ss(am, bm, cm)
    num_s = _trim_leading(tfs.num)
    den_s = _clean(tfs.den)
    poles = np.linalg.eigvals(am).astype(np.complex128)
    poles[np.abs(poles) <= _ZERO_RTOL * np.max(np.abs(poles))] = 0.0
    zeros = (np.roots(num_s) if num_s.size > 1 else np.zeros(0)).astype(np.complex128)
    rate_gain = num_s[-1] / den_s[-2] if den_s[-1] == 0.0 else math.nan
    ad, bd, cd, _dd, _ = scipy.signal.cont2discrete((am, bm.reshape(-1, 1), cm.reshape(1, -1), np.zeros((1, 1))),
                                                    dt_s, method="zoh")
    tfz = _tf_from_ss(ad, bd.ravel(), cd.ravel())
    arx_a, arx_b = tfz.den[1:].copy(), tfz.num[1:].copy()
    return Linearization(
        state=x0, buoyancy_n=float(buoyancy_n), y_g_m=float(y_g_m), dt_s=float(dt_s),
        residual=state_derivative(x0, y_g_m, buoyancy_n, params), a_full=a, b_full=b,
        a_min=am, b_min=bm, c_min=cm, order=int(am.shape[0]),
        tf_s=TransferFunction(num=num_s, den=den_s), poles_s=np.sort_complex(poles).astype(np.complex128),
        zeros_s=np.sort_complex(zeros).astype(np.complex128), gain_s=float(num_s[0]),
        rate_gain_rad_s_per_m=float(rate_gain),
        tf_z=TransferFunction(num=tfz.num[1:].copy(), den=tfz.den), arx_a=arx_a, arx_b=arx_b,
    )
