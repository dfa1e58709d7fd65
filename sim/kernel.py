"""Compiled (numba) twin of :func:`sim.dynamics.state_derivative` and the RK4 loops of ``sim/integrate.py``.

Scalar code, one equation per block, each citing its number; ``tests/sim/test_dynamics.py`` and
``tests/sim/test_integrate.py`` check it against the numpy reference to round-off. Compiled with
``nogil=True`` so that gliders stepped in several threads can overlap. The parameters arrive packed as
``GliderParams.vector`` (order: ``sim.params.PARAM_ORDER``). The generalized mass matrix M_RB(y_G) + M_add
depends on y_G only, so its inverse is formed once per zero-order-hold interval and reused by every RK4 stage.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim.params import FloatArray

# Indices into GliderParams.vector (must follow sim.params.PARAM_ORDER; a test pins them).
XA0, XA2, YB1, YP1, YR1, ZA0, ZA1, ZQ1 = 0, 1, 2, 3, 4, 5, 6, 7
KP1, MA1, MQ1, NP1, NR1, NB1 = 8, 9, 10, 11, 12, 13
LEN, MASS, AREA, RHO, IXX, IYY, IZZ = 14, 15, 16, 17, 18, 19, 20
L11, L22, L26, L33, L35, L44, L55, L66 = 21, 22, 23, 24, 25, 26, 27, 28
GRAV, XG, ZG = 29, 30, 31


@njit(cache=True, nogil=True)
def mass_matrix_inverse(pv: FloatArray, y_g: float) -> FloatArray:
    """Inverse of M_RB(y_G) + M_add (Eqs. 6, 18) by Gauss-Jordan with partial pivoting (6x6)."""
    m = pv[MASS]
    xg, zg = pv[XG], pv[ZG]
    a = np.zeros((6, 6))
    for i in range(3):
        a[i, i] = m
    # -m R̂_G (top right) and m R̂_G (bottom left), R̂_G = [[0,-zg,yg],[zg,0,-xg],[-yg,xg,0]]
    a[0, 4] = m * zg
    a[0, 5] = -m * y_g
    a[1, 3] = -m * zg
    a[1, 5] = m * xg
    a[2, 3] = m * y_g
    a[2, 4] = -m * xg
    a[3, 1] = -m * zg
    a[3, 2] = m * y_g
    a[4, 0] = m * zg
    a[4, 2] = -m * xg
    a[5, 0] = -m * y_g
    a[5, 1] = m * xg
    a[3, 3] = pv[IXX]
    a[4, 4] = pv[IYY]
    a[5, 5] = pv[IZZ]
    # Eq. (18): Table 3 added mass, cross terms symmetric
    a[0, 0] += pv[L11]
    a[1, 1] += pv[L22]
    a[2, 2] += pv[L33]
    a[3, 3] += pv[L44]
    a[4, 4] += pv[L55]
    a[5, 5] += pv[L66]
    a[1, 5] += pv[L26]
    a[5, 1] += pv[L26]
    a[2, 4] += pv[L35]
    a[4, 2] += pv[L35]
    inv = np.eye(6)
    for col in range(6):
        piv = col
        for row in range(col + 1, 6):
            if abs(a[row, col]) > abs(a[piv, col]):
                piv = row
        if piv != col:
            for k in range(6):
                a[col, k], a[piv, k] = a[piv, k], a[col, k]
                inv[col, k], inv[piv, k] = inv[piv, k], inv[col, k]
        d = 1.0 / a[col, col]
        for k in range(6):
            a[col, k] *= d
            inv[col, k] *= d
        for row in range(6):
            if row != col:
                f = a[row, col]
                if f != 0.0:
                    for k in range(6):
                        a[row, k] -= f * a[col, k]
                        inv[row, k] -= f * inv[col, k]
    return inv


@njit(cache=True, nogil=True)
def derivative(s: FloatArray, y_g: float, buoy: float, pv: FloatArray, minv: FloatArray, out: FloatArray) -> None:
    """Write ẋ of Eqs. (6)-(11) into ``out``; ``minv`` is :func:`mass_matrix_inverse` at the same y_G."""
    u, v, w = s[3], s[4], s[5]
    phi, theta, psi = s[6], s[7], s[8]
    p, q, r = s[9], s[10], s[11]
    m = pv[MASS]
    xg, zg = pv[XG], pv[ZG]
    sph, cph = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    sps, cps = math.sin(psi), math.cos(psi)
    # Eq. (1): R_IB = Rz(ψ) Ry(θ) Rx(φ)
    r00 = cps * cth
    r01 = cps * sth * sph - sps * cph
    r02 = cps * sth * cph + sps * sph
    r10 = sps * cth
    r11 = sps * sth * sph + cps * cph
    r12 = sps * sth * cph - cps * sph
    r20 = -sth
    r21 = cth * sph
    r22 = cth * cph
    # Eq. (10): ḃ = R_IB v_B
    out[0] = r00 * u + r01 * v + r02 * w
    out[1] = r10 * u + r11 * v + r12 * w
    out[2] = r20 * u + r21 * v + r22 * w
    # Eq. (11): Ω̇ = R_ΩB ω_B
    tth = sth / cth
    out[6] = p + sph * tth * q + cph * tth * r
    out[7] = cph * q - sph * r
    out[8] = (sph * q + cph * r) / cth
    # Eq. (5): V, α, β
    speed = math.sqrt(u * u + v * v + w * w)
    if speed > 0.0:
        alpha = math.atan2(w, u)
        beta = math.asin(min(1.0, max(-1.0, v / speed)))
    else:
        alpha = 0.0
        beta = 0.0
    qs = 0.5 * pv[RHO] * speed * speed * pv[AREA]
    qr = 0.5 * pv[RHO] * speed * pv[AREA] * pv[LEN]  # × (p, q, r): Eqs. (15)-(17) times V²
    ell = pv[LEN]
    # Eq. (13), Eq. (14) (M_Q^1 for the printed "Y_Q^1")
    fx = qs * (pv[XA0] + pv[XA2] * alpha * alpha)
    fy = qs * pv[YB1] * beta + qr * (pv[YP1] * p + pv[YR1] * r)
    fz = qs * (pv[ZA1] * alpha + pv[ZA0]) + qr * pv[ZQ1] * q
    mx = qr * ell * pv[KP1] * p
    my = qs * ell * pv[MA1] * alpha + qr * ell * pv[MQ1] * q
    mz = qs * ell * pv[NB1] * beta + qr * ell * (pv[NP1] * p + pv[NR1] * r)
    # Eq. (8): B = R_BI [0,0,B], g = R_BI [0,0,g]  (third row of R_IB = R_BI e3)
    fx += r20 * buoy
    fy += r21 * buoy
    fz += r22 * buoy
    g = pv[GRAV]
    gx, gy, gz = r20 * g, r21 * g, r22 * g
    mx += m * (y_g * gz - zg * gy)  # m R_G × g
    my += m * (zg * gx - xg * gz)
    mz += m * (xg * gy - y_g * gx)
    # Eq. (7): F_fic = m ω×v + m ω×(ω×R_G)
    wvx = q * w - r * v
    wvy = r * u - p * w
    wvz = p * v - q * u
    wrx = q * zg - r * y_g
    wry = r * xg - p * zg
    wrz = p * y_g - q * xg
    fx -= m * (wvx + (q * wrz - r * wry))
    fy -= m * (wvy + (r * wrx - p * wrz))
    fz -= m * (wvz + (p * wry - q * wrx))
    # Eq. (7): M_fic = ω×(M_B ω) + m R_G×(ω×v)
    hx, hy, hz = pv[IXX] * p, pv[IYY] * q, pv[IZZ] * r
    mx -= (q * hz - r * hy) + m * (y_g * wvz - zg * wvy)
    my -= (r * hx - p * hz) + m * (zg * wvx - xg * wvz)
    mz -= (p * hy - q * hx) + m * (xg * wvy - y_g * wvx)
    # Eq. (6) with Eq. (18) on the left: ν̇ = (M_RB + M_add)^-1 rhs
    rhs0, rhs1, rhs2, rhs3, rhs4, rhs5 = fx, fy, fz, mx, my, mz
    for i in range(6):
        acc = (minv[i, 0] * rhs0 + minv[i, 1] * rhs1 + minv[i, 2] * rhs2
               + minv[i, 3] * rhs3 + minv[i, 4] * rhs4 + minv[i, 5] * rhs5)
        if i < 3:
            out[3 + i] = acc
        else:
            out[6 + i] = acc


@njit(cache=True, nogil=True)
def rk4_interval(s0: FloatArray, y_g: float, buoy: float, pv: FloatArray, dt: float, n_sub: int,
                 out: FloatArray) -> bool:
    """Classical RK4, ``n_sub`` equal substeps over one ZOH interval of length ``dt`` (s); True if finite."""
    minv = mass_matrix_inverse(pv, y_g)
    h = dt / n_sub
    k1 = np.empty(12)
    k2 = np.empty(12)
    k3 = np.empty(12)
    k4 = np.empty(12)
    tmp = np.empty(12)
    for i in range(12):
        out[i] = s0[i]
    for _ in range(n_sub):
        derivative(out, y_g, buoy, pv, minv, k1)
        for i in range(12):
            tmp[i] = out[i] + 0.5 * h * k1[i]
        derivative(tmp, y_g, buoy, pv, minv, k2)
        for i in range(12):
            tmp[i] = out[i] + 0.5 * h * k2[i]
        derivative(tmp, y_g, buoy, pv, minv, k3)
        for i in range(12):
            tmp[i] = out[i] + h * k3[i]
        derivative(tmp, y_g, buoy, pv, minv, k4)
        for i in range(12):
            out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    for i in range(12):
        if not math.isfinite(out[i]):
            return False
    return True


@njit(cache=True, nogil=True)
def rk4_interval_batch(s0: FloatArray, y_g: FloatArray, buoy: FloatArray, pv: FloatArray, dt: float,
                       n_sub: int, out: FloatArray) -> int:
    """:func:`rk4_interval` for each row of ``s0`` (N, 12) with parameter row ``pv[n]`` (N, P; a broadcast
    view for a fleet of identical gliders); returns the first non-finite row, or -1."""
    bad = -1
    row = np.empty(12)
    for n in range(s0.shape[0]):
        ok = rk4_interval(s0[n], y_g[n], buoy[n], pv[n], dt, n_sub, row)
        for i in range(12):
            out[n, i] = row[i]
        if not ok and bad < 0:
            bad = n
    return bad


@njit(cache=True, nogil=True)
def derivative_alloc(s: FloatArray, y_g: float, buoy: float, pv: FloatArray) -> FloatArray:
    """Convenience for tests and the bench baseline: ẋ with a fresh mass-matrix inverse."""
    out = np.empty(12)
    derivative(s, y_g, buoy, pv, mass_matrix_inverse(pv, y_g), out)
    return out
