"""Six-DOF equations of motion of the glider, Eqs. (1)-(18): the readable numpy reference.

State ``[x, y, z, u, v, w, phi, theta, psi, p, q, r]`` (m, m/s, rad, rad/s): position of the centre of
buoyancy in the inertial frame (z down), body-frame velocity (x forward, y starboard, z down), ZYX Euler
angles, body-frame angular rate. Inputs: y_G (m, the moving-mass offset, the control) and the net buoyancy
B (N, positive = net downward force).

Added mass (Eq. 18) is moved to the left-hand side, so Eq. (12) is solved as the explicit ODE
``(M_RB(y_G) + M_add) ν̇ = rhs``. The compiled twin of :func:`state_derivative` lives in ``sim/kernel.py``;
``tests/sim/test_dynamics.py`` checks that both agree. Interpretation choices: ``docs/physics.md``.
"""
from __future__ import annotations

import math

import numpy as np

from sim.params import FloatArray, GliderParams, skew, total_mass_matrix


def _rot_x(a: float) -> FloatArray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> FloatArray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> FloatArray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_ib(phi_rad: float, theta_rad: float, psi_rad: float) -> FloatArray:
    """R_IB of Eq. (1), e^{ê3ψ} e^{ê2θ} e^{ê1φ}: maps body-frame vectors to the inertial frame."""
    return _rot_z(psi_rad) @ _rot_y(theta_rad) @ _rot_x(phi_rad)


def rotation_bi(phi_rad: float, theta_rad: float, psi_rad: float) -> FloatArray:
    """R_BI = R_IB^T, Eq. (2): maps inertial-frame vectors to the body frame."""
    return rotation_ib(phi_rad, theta_rad, psi_rad).T


def rotation_bw(alpha_rad: float, beta_rad: float) -> FloatArray:
    """R_BW of Eq. (3), e^{-ê2α} e^{ê3β}: maps wind-frame vectors to the body frame."""
    return _rot_y(-alpha_rad) @ _rot_z(beta_rad)


def rotation_wb(alpha_rad: float, beta_rad: float) -> FloatArray:
    """R_WB = R_BW^T, Eq. (4)."""
    return rotation_bw(alpha_rad, beta_rad).T


def euler_rate_matrix(phi_rad: float, theta_rad: float) -> FloatArray:
    """R_ΩB of Eq. (11): body angular rate -> ZYX Euler-angle rates (singular at θ = ±π/2)."""
    sp, cp = math.sin(phi_rad), math.cos(phi_rad)
    ct, tt = math.cos(theta_rad), math.tan(theta_rad)
    return np.array([[1.0, sp * tt, cp * tt], [0.0, cp, -sp], [0.0, sp / ct, cp / ct]])


def flow_angles(v_b_m_s: FloatArray) -> tuple[float, float, float]:
    """Speed V, angle of attack α and sideslip β of Eq. (5).

    α = atan2(w, u) (equal to the paper's arctan(w/u) for u > 0, continuous through u = 0) and
    β = arcsin(v/V); both are 0 at V = 0, where every viscous term of Eqs. (13)-(14) vanishes anyway.
    """
    u, v, w = (float(c) for c in v_b_m_s)
    speed = math.sqrt(u * u + v * v + w * w)
    if speed == 0.0:
        return 0.0, 0.0, 0.0
    return speed, math.atan2(w, u), math.asin(max(-1.0, min(1.0, v / speed)))


def viscous_wrench(params: GliderParams, v_b_m_s: FloatArray, omega_b_rad_s: FloatArray) -> FloatArray:
    """Viscous force and moment about CB in the body frame, Eqs. (13)-(17) (N, N·m).

    The non-dimensional rates P, Q, R = (p, q, r) L / V (Eqs. 15-17) are multiplied out with V², so the
    rate terms read 0.5 ρ V S L p and the expression has no 1/V singularity. Eq. (14)'s "Y_Q^1 Q" is read
    as M_Q^1 Q (Table 1).
    """
    pr = params
    speed, alpha, beta = flow_angles(v_b_m_s)
    p, q, r = (float(c) for c in omega_b_rad_s)
    qs = 0.5 * pr.rho_kg_m3 * speed * speed * pr.wing_area_m2  # 0.5 ρ V² S
    qr = 0.5 * pr.rho_kg_m3 * speed * pr.wing_area_m2 * pr.length_m  # 0.5 ρ V² S × (L/V)
    ell = pr.length_m
    force = np.array([
        qs * (pr.x_alpha0 + pr.x_alpha2 * alpha * alpha),  # Eq. (13), X
        qs * pr.y_beta1 * beta + qr * (pr.y_p1 * p + pr.y_r1 * r),  # Eq. (13), Y
        qs * (pr.z_alpha1 * alpha + pr.z_alpha0) + qr * pr.z_q1 * q,  # Eq. (13), Z
    ])
    moment = np.array([
        qr * ell * pr.k_p1 * p,  # Eq. (14), K
        qs * ell * pr.m_alpha1 * alpha + qr * ell * pr.m_q1 * q,  # Eq. (14), M (M_Q^1, not "Y_Q^1")
        qs * ell * pr.n_beta1 * beta + qr * ell * (pr.n_p1 * p + pr.n_r1 * r),  # Eq. (14), N
    ])
    return np.concatenate([force, moment])


def generalized_forces(params: GliderParams, state: FloatArray, y_g_m: float, buoyancy_n: float) -> FloatArray:
    """Right-hand side of Eq. (6) with Eq. (18) moved left: F_ext - F_fic (6,), body frame.

    Eq. (7) fictitious terms, Eq. (8) external terms: net buoyancy R_BI [0, 0, B] and the gravity moment
    m R̂_G R_BI g about CB, plus the viscous wrench of Eqs. (13)-(14) (Eq. 9 without its inertial part).
    """
    m = params.mass_kg
    v_b = state[3:6]
    omega = state[9:12]
    r_g = np.array([params.x_g_m, y_g_m, params.z_g_m])
    r_bi = rotation_bi(state[6], state[7], state[8])
    m_b = np.diag([params.ixx_kg_m2, params.iyy_kg_m2, params.izz_kg_m2])
    w_hat = skew(omega)
    f_fic = m * w_hat @ v_b + m * w_hat @ (w_hat @ r_g)  # Eq. (7)
    m_fic = w_hat @ (m_b @ omega) + m * skew(r_g) @ (w_hat @ v_b)  # Eq. (7)
    b_body = r_bi @ np.array([0.0, 0.0, buoyancy_n])  # Eq. (8), B = R_BI B_ine
    g_body = r_bi @ np.array([0.0, 0.0, params.g_m_s2])  # Eq. (8), g = R_BI g_ine
    vis = viscous_wrench(params, v_b, omega)  # Eq. (9) viscous part
    force = vis[:3] + b_body - f_fic
    moment = vis[3:] + m * skew(r_g) @ g_body - m_fic
    return np.concatenate([force, moment])


def state_derivative(state: FloatArray, y_g_m: float, buoyancy_n: float, params: GliderParams) -> FloatArray:
    """Time derivative of the 12-state, Eqs. (6)-(11) with Eq. (18) on the left-hand side.

    Parameters
    ----------
    state : (12,) array
        ``[x, y, z, u, v, w, phi, theta, psi, p, q, r]`` in m, m/s, rad, rad/s.
    y_g_m : float
        Lateral centre-of-gravity offset y_G (m), the control input.
    buoyancy_n : float
        Net buoyancy B (N), positive downward.
    params : GliderParams

    Returns
    -------
    (12,) array
        ``[ẋ, ẏ, ż, u̇, v̇, ẇ, φ̇, θ̇, ψ̇, ṗ, q̇, ṙ]``.
    """
    state = np.asarray(state, dtype=np.float64)
    rhs = generalized_forces(params, state, y_g_m, buoyancy_n)
    nu_dot = np.linalg.solve(total_mass_matrix(params, y_g_m), rhs)
    out = np.empty(12)
    out[0:3] = rotation_ib(state[6], state[7], state[8]) @ state[3:6]  # Eq. (10)
    out[6:9] = euler_rate_matrix(state[6], state[7]) @ state[9:12]  # Eq. (11)
    out[3:6] = nu_dot[:3]  # Eq. (6)
    out[9:12] = nu_dot[3:]
    return out


def mechanical_energy_j(state: FloatArray, y_g_m: float, buoyancy_n: float, params: GliderParams) -> float:
    """Kinetic energy ½ νᵀ(M_RB + M_add)ν plus the potentials of B and of the offset weight (J).

    Conserved by Eqs. (6)-(11) when the viscous wrench is zero and y_G is constant (Eq. 7's fictitious
    terms do no work): the potential of the net buoyancy is -B z and that of the weight m g acting at R_G
    about CB is -m g e3·(R_IB R_G). Used by the conservation test.
    """
    nu = np.asarray(state[3:12], dtype=np.float64)[[0, 1, 2, 6, 7, 8]]
    kinetic = 0.5 * nu @ total_mass_matrix(params, y_g_m) @ nu
    r_g = np.array([params.x_g_m, y_g_m, params.z_g_m])
    cg_depth_m = (rotation_ib(state[6], state[7], state[8]) @ r_g)[2]
    return float(kinetic - buoyancy_n * state[2] - params.mass_kg * params.g_m_s2 * cg_depth_m)
