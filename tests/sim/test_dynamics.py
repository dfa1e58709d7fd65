"""Eqs. (1)-(18): rotations, the numpy reference derivative, its compiled twin, energy, and signs."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from sim import kernel
from sim.dynamics import (
    euler_rate_matrix,
    flow_angles,
    mechanical_energy_j,
    rotation_bi,
    rotation_bw,
    rotation_ib,
    rotation_wb,
    state_derivative,
    viscous_wrench,
)
from sim.integrate import rk4_interval
from sim.linearize import trim
from sim.params import GliderParams, skew, total_mass_matrix

E1, E2, E3 = np.eye(3)
TABLE1 = ("x_alpha0", "x_alpha2", "y_beta1", "y_p1", "y_r1", "z_alpha0", "z_alpha1", "z_q1", "k_p1",
          "m_alpha1", "m_q1", "n_p1", "n_r1", "n_beta1")


def _random_states(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = rng.normal(scale=0.3, size=(n, 12))
    s[:, 0:3] *= 100.0
    s[:, 3] += 0.8
    s[:, 7] = np.clip(s[:, 7], -1.2, 1.2)
    return s


def test_rotations_are_the_matrix_exponentials_of_eqs_1_to_4() -> None:
    rng = np.random.default_rng(1)
    for phi, theta, psi, alpha, beta in rng.uniform(-3.0, 3.0, size=(20, 5)):
        r_ib = scipy.linalg.expm(skew(E3) * psi) @ scipy.linalg.expm(skew(E2) * theta) @ scipy.linalg.expm(
            skew(E1) * phi)
        np.testing.assert_allclose(rotation_ib(phi, theta, psi), r_ib, atol=1e-13)
        np.testing.assert_allclose(rotation_bi(phi, theta, psi), r_ib.T, atol=1e-13)
        r_bw = scipy.linalg.expm(-skew(E2) * alpha) @ scipy.linalg.expm(skew(E3) * beta)
        np.testing.assert_allclose(rotation_bw(alpha, beta), r_bw, atol=1e-13)
        np.testing.assert_allclose(rotation_wb(alpha, beta), r_bw.T, atol=1e-13)


def test_flow_angles_of_eq_5_invert_the_wind_frame_of_eq_3() -> None:
    rng = np.random.default_rng(2)
    cases = np.column_stack([rng.uniform(0.1, 2.0, 20), rng.uniform(-1.0, 1.0, (20, 2))])
    for speed, alpha, beta in cases:
        v_b = rotation_bw(alpha, beta) @ np.array([speed, 0.0, 0.0])  # the flow along the wind x axis
        got = flow_angles(v_b)
        np.testing.assert_allclose(got, (speed, alpha, beta), atol=1e-12)
    assert flow_angles(np.zeros(3)) == (0.0, 0.0, 0.0)


def test_euler_rates_of_eq_11_are_consistent_with_eq_1() -> None:
    """d/dt R_IB(Ω(t)) = R_IB ω̂ when Ω̇ = R_ΩB ω (central difference along the Euler-rate direction)."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        ang = rng.uniform(-1.2, 1.2, 3)
        omega = rng.normal(size=3)
        rate = euler_rate_matrix(ang[0], ang[1]) @ omega
        h = 1e-6
        d_r = (rotation_ib(*(ang + h * rate)) - rotation_ib(*(ang - h * rate))) / (2 * h)
        np.testing.assert_allclose(d_r, rotation_ib(*ang) @ skew(omega), atol=1e-8)


def test_kernel_derivative_equals_the_numpy_reference() -> None:
    p = GliderParams()
    rng = np.random.default_rng(4)
    for s in _random_states(50):
        y_g, buoy = rng.uniform(-0.005, 0.005), rng.uniform(-8.0, 8.0)
        ref = state_derivative(s, y_g, buoy, p)
        got = kernel.derivative_alloc(s, y_g, buoy, p.vector)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_kernel_mass_matrix_inverse() -> None:
    p = GliderParams()
    for y_g in (-0.004, 0.0, 0.0025):
        inv = kernel.mass_matrix_inverse(p.vector, y_g)
        np.testing.assert_allclose(inv @ total_mass_matrix(p, y_g), np.eye(6), atol=1e-13)


def test_added_mass_is_on_the_left_hand_side() -> None:
    """At rest, level, CG at CB, B pulls straight down: the (w, q) block of M_RB + M_add alone is accelerated.

    [[m + λ33, λ35], [λ35, Iyy + λ55]] [ẇ, q̇] = [B, 0] (Eq. 6 with Eq. 18 moved left).
    """
    p = dataclasses.replace(GliderParams(), x_g_m=0.0, z_g_m=0.0)
    d = state_derivative(np.zeros(12), 0.0, 4.9, p)
    a, c, b = p.mass_kg + p.lambda33_kg, p.iyy_kg_m2 + p.lambda55_kg_m2, p.lambda35_kg_m
    det = a * c - b * b
    assert d[5] == pytest.approx(4.9 * c / det, rel=1e-12)
    assert d[10] == pytest.approx(-4.9 * b / det, rel=1e-12)
    np.testing.assert_allclose(np.delete(d, [5, 10]), 0.0, atol=1e-15)


def test_viscous_wrench_has_no_singularity_at_rest_and_eq_14_uses_m_q() -> None:
    p = GliderParams()
    assert np.all(viscous_wrench(p, np.zeros(3), np.array([0.1, 0.2, 0.3])) == 0.0)
    v_b, omega = np.array([0.8, 0.0, 0.0]), np.array([0.0, 0.1, 0.0])
    base = viscous_wrench(p, v_b, omega)
    alt = viscous_wrench(dataclasses.replace(p, m_q1=2 * p.m_q1), v_b, omega)
    q_term = 0.5 * p.rho_kg_m3 * 0.8 * p.wing_area_m2 * p.length_m**2 * p.m_q1 * 0.1
    assert alt[4] - base[4] == pytest.approx(q_term, rel=1e-12)  # pitch moment changes by M_Q^1 Q · ½ρV²SL


@pytest.mark.parametrize("no_added_mass", [False, True])
def test_energy_is_conserved_with_water_forces_off(no_added_mass: bool) -> None:
    """Viscous coefficients zero: ½νᵀMν - B z - m g e3·R_IB R_G stays constant along RK4 (20 s)."""
    changes = dict.fromkeys(TABLE1, 0.0)
    if no_added_mass:
        changes.update(lambda11_kg=0.0, lambda22_kg=0.0, lambda26_kg_m=0.0, lambda33_kg=0.0, lambda35_kg_m=0.0,
                       lambda44_kg_m2=0.0, lambda55_kg_m2=0.0, lambda66_kg_m2=0.0)
    p = dataclasses.replace(GliderParams(), **changes)
    s = np.array([0.0, 0.0, 0.0, 0.5, 0.1, 0.05, 0.3, -0.4, 0.2, 0.2, -0.1, 0.15])
    y_g, buoy = 0.002, 1.5
    e0 = mechanical_energy_j(s, y_g, buoy, p)
    worst = 0.0
    for k in range(200):
        s = rk4_interval(s, y_g, buoy, p, 0.1, 0.1 * k)
        worst = max(worst, abs(mechanical_energy_j(s, y_g, buoy, p) - e0))
    assert s[2] > 1.0  # it really moved (sank) and exchanged potential for kinetic energy
    assert worst < 1e-8 * (1.0 + abs(buoy * s[2]))  # observed 4e-10 J against ~11 J exchanged


def test_viscous_forces_dissipate_energy() -> None:
    """With water forces on and no buoyancy work (B = 0, CG at CB), the mechanical energy only decreases."""
    p = dataclasses.replace(GliderParams(), x_g_m=0.0, z_g_m=0.0)
    s = np.array([0.0, 0.0, 0.0, 0.8, 0.05, 0.02, 0.1, -0.2, 0.0, 0.1, 0.05, -0.05])
    e0 = e_prev = mechanical_energy_j(s, 0.0, 0.0, p)
    for k in range(150):
        s = rk4_interval(s, 0.0, 0.0, p, 0.1, 0.1 * k)
        e = mechanical_energy_j(s, 0.0, 0.0, p)
        assert e <= e_prev + 1e-12
        e_prev = e
    assert e_prev < 0.5 * e0


def test_sign_of_the_yaw_response_to_positive_y_g() -> None:
    """Moving the mass to starboard (+y_G) rolls the glider starboard-down (φ > 0) and turns it to port (ψ < 0).

    This is the sign of the paper's F(s) (negative gain, Eq. 21); docs/physics.md, "Signs".
    """
    p = GliderParams()
    s = trim(p, 4.9)
    for k in range(300):
        s = rk4_interval(s, 0.001, 4.9, p, 0.1, 0.1 * k)
        if k == 20:
            assert s[6] > 0.01  # rolled to starboard within 2 s
    assert s[6] > 0.1
    assert s[8] < -0.02  # yaw decreasing: a turn to port
    assert s[11] < 0.0  # body yaw rate negative
