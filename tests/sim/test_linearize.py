"""Trim, the linearization of Sec. 2.3 against the paper's F(s), ZOH/ARX (Eqs. 21-23)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from sim.dynamics import state_derivative
from sim.integrate import rk4_interval
from sim.linearize import (
    PAPER_EQUILIBRIUM,
    linearize,
    minimal_realization,
    paper_tf_s,
    paper_tf_z,
    trim,
    zoh_arx,
)
from sim.params import GliderParams

P23 = GliderParams.paper_linearization()


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


@pytest.mark.parametrize("x_g_m", [0.0013, 0.0023])
@pytest.mark.parametrize("buoyancy_n", [1.0, 4.9, 8.8])
def test_trim_is_a_steady_straight_glide(x_g_m: float, buoyancy_n: float) -> None:
    p = GliderParams(x_g_m=x_g_m)
    s = trim(p, buoyancy_n)
    assert s[3] > 0.0 and s[7] < 0.0  # forward, nose down
    assert np.all(s[[0, 1, 2, 4, 6, 8, 9, 10, 11]] == 0.0)
    np.testing.assert_allclose(state_derivative(s, 0.0, buoyancy_n, p)[3:], 0.0, atol=1e-12)
    s2 = s.copy()
    for k in range(100):  # and the integrator keeps it there
        s2 = rk4_interval(s2, 0.0, buoyancy_n, p, 0.1, 0.1 * k)
    np.testing.assert_allclose(s2[3:], s[3:], atol=1e-10)


def test_trim_with_y_g_is_a_steady_turn_to_port() -> None:
    p = GliderParams()
    s = trim(p, 4.9, 0.001)
    d = state_derivative(s, 0.001, 4.9, p)
    np.testing.assert_allclose(d[[3, 4, 5, 6, 7, 9, 10, 11]], 0.0, atol=1e-12)
    assert s[6] > 0.0 and d[8] < 0.0  # rolled starboard-down, yaw rate negative
    with pytest.raises(ValueError, match="buoyancy_n"):
        trim(p, 0.0)


def test_paper_state_is_near_but_not_at_our_trim() -> None:
    """Sec. 2.3 lists u = 0.83 m/s, w = 0.011 m/s, θ = -0.65 rad; our trim of the stated model at the same
    R_G and B is u = 0.8135, w = 0.01176, θ = -0.6251 (docs/physics.md). The bounds pin those differences.
    """
    residual = state_derivative(PAPER_EQUILIBRIUM, 0.0, 4.9, P23)
    assert np.max(np.abs(residual[3:])) > 1e-4  # not an equilibrium of the stated model
    s = trim(P23, 4.9)
    assert abs(s[3] - 0.83) < 0.03 and abs(s[5] - 0.011) < 0.0015 and abs(s[7] - -0.65) < 0.04


def test_linearization_at_the_paper_state_reproduces_the_papers_f_of_s() -> None:
    """Differences observed (docs/physics.md): poles ≤ 1.3 %, zeros -9.35/-0.565 ≤ 0.5 % and the slow zero
    -0.0213 vs -0.0222 4.2 %, gain k 0.7 %, steady rate gain 5.6 %. The paper prints 4 digits (≤ 0.05 %); the
    rest comes from its MATLAB linearization at a state that is not an exact equilibrium. Tolerances sit
    at about 1.5x the observed differences so that a change of the model (e.g. viscous forces in the wind
    frame, or Munk moments) fails here.
    """
    lin = linearize(P23, PAPER_EQUILIBRIUM, 4.9)
    num, den = paper_tf_s()
    assert lin.order == 5
    paper_poles = np.sort(np.roots(den).real)
    ours = np.sort(lin.poles_s.real)
    assert np.all(np.abs(lin.poles_s.imag) == 0.0)
    assert ours[-1] == 0.0 and paper_poles[-1] == 0.0  # the integrator of ψ
    for a, b in zip(ours[:-1], paper_poles[:-1], strict=True):
        assert _rel(a, b) < 0.02
    paper_zeros = np.sort(np.roots(num).real)
    zeros = np.sort(lin.zeros_s.real)
    assert _rel(zeros[0], paper_zeros[0]) < 0.01 and _rel(zeros[1], paper_zeros[1]) < 0.01
    assert _rel(zeros[2], paper_zeros[2]) < 0.065
    assert _rel(lin.gain_s, num[0]) < 0.011
    assert _rel(lin.rate_gain_rad_s_per_m, num[-1] / den[-2]) < 0.09
    np.testing.assert_allclose(lin.tf_s.den, den, rtol=0.01, atol=1e-12)
    np.testing.assert_allclose(lin.tf_s.num, num, rtol=0.085)


def test_minimal_model_has_the_frequency_response_of_the_full_model() -> None:
    lin = linearize(P23, PAPER_EQUILIBRIUM, 4.9)
    c = np.zeros(12)
    c[8] = 1.0
    for w in (0.01, 0.3, 3.0, 30.0):
        full = c @ np.linalg.solve(1j * w * np.eye(12) - lin.a_full, lin.b_full)
        mini = np.polyval(lin.tf_s.num, 1j * w) / np.polyval(lin.tf_s.den, 1j * w)
        assert abs(mini - full) < 1e-8 * abs(full)


def test_minimal_realization_removes_uncontrollable_and_unobservable_parts() -> None:
    rng = np.random.default_rng(0)
    a = np.zeros((6, 6))
    a[:2, :2] = [[-1.0, 2.0], [-2.0, -1.0]]  # controllable and observable
    a[2, 2], a[3, 3], a[4:, 4:] = -3.0, -5.0, [[0.0, 1.0], [-4.0, -0.5]]
    b = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # state 3 and block 4-5 uncontrollable
    c = np.array([1.0, 1.0, 0.0, 1.0, 1.0, 1.0])  # state 2 unobservable
    t = np.linalg.qr(rng.normal(size=(6, 6)))[0]  # hide the structure
    am, bm, cm = minimal_realization(t @ a @ t.T, t @ b, c @ t.T)
    assert am.shape == (2, 2)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(am)), [-1 - 2j, -1 + 2j], atol=1e-10)
    for w in (0.1, 1.0, 10.0):
        full = c @ np.linalg.solve(1j * w * np.eye(6) - a, b)
        assert abs(cm @ np.linalg.solve(1j * w * np.eye(2) - am, bm) - full) < 1e-12


def test_zoh_of_the_papers_f_of_s_reproduces_its_f_of_z() -> None:
    """F(s) is printed with 4 significant digits: its exact ZOH matches the printed F(z) to 1e-3 relative."""
    a, b = zoh_arx(*paper_tf_s(), dt_s=0.1)
    numz, denz = paper_tf_z()
    np.testing.assert_allclose(a, denz[1:], rtol=1e-3)
    np.testing.assert_allclose(b, numz, rtol=1e-3)
    # the trap of PAPER-NOTES: the printed F(z) has a double pole at 1, the exact one 1 and ~0.989
    printed = np.sort(np.abs(np.roots(denz)))
    exact = np.sort(np.abs(np.roots(np.r_[1.0, a])))
    assert abs(printed[-1] - 1.0) < 1e-4 and abs(printed[-2] - 1.0) < 1e-4
    assert abs(exact[-1] - 1.0) < 1e-9 and abs(exact[-2] - 0.989) < 1e-3


def test_zoh_arx_is_the_exact_sampled_response() -> None:
    """ARX recursion of Eq. (23) == the continuous F(s) driven by a held input, sampled (augmented expm)."""
    num, den = paper_tf_s()
    a, b = zoh_arx(num, den, 0.1)
    ac, bc, cc, _ = scipy.signal.tf2ss(num, den)
    n = ac.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n:] = ac, bc
    phi = scipy.linalg.expm(aug * 0.1)
    u = np.random.default_rng(1).uniform(-1e-3, 1e-3, 200)
    x = np.zeros(n)
    y_exact = np.zeros(200)
    for k in range(200):
        y_exact[k] = (cc @ x).item()
        x = phi[:n, :n] @ x + phi[:n, n] * u[k]
    y = np.zeros(200)
    for k in range(200):
        y[k] = sum(b[i - 1] * u[k - i] for i in range(1, 6) if k - i >= 0) - sum(
            a[i - 1] * y[k - i] for i in range(1, 6) if k - i >= 0)
    np.testing.assert_allclose(y, y_exact, rtol=1e-8, atol=1e-10 * np.max(np.abs(y_exact)))


def test_zoh_arx_rejects_improper_or_bad_input() -> None:
    with pytest.raises(ValueError, match="strictly proper"):
        zoh_arx(np.array([1.0, 2.0]), np.array([1.0, 3.0]))
    with pytest.raises(ValueError, match="dt_s"):
        zoh_arx(np.array([1.0]), np.array([1.0, 3.0]), 0.0)


def test_arx_predicts_the_nonlinear_model_near_trim() -> None:
    """Small excitation (±0.05 mm) from the Secs. 5-6 trim: the ARX yaw tracks the six-DOF yaw to 1e-4."""
    p = GliderParams()
    s = trim(p, 4.9)
    lin = linearize(p, s, 4.9)
    u = np.random.default_rng(2).uniform(-5e-5, 5e-5, 300)
    psi = np.zeros(300)
    for k in range(300):
        psi[k] = s[8]
        s = rk4_interval(s, u[k], 4.9, p, 0.1, 0.1 * k)
    y = np.zeros(300)
    for k in range(300):
        y[k] = sum(lin.arx_b[i - 1] * u[k - i] for i in range(1, 6) if k - i >= 0) - sum(
            lin.arx_a[i - 1] * y[k - i] for i in range(1, 6) if k - i >= 0)
    assert np.max(np.abs(psi)) > 2e-4
    assert np.max(np.abs(y - psi)) < 1e-4 * np.max(np.abs(psi))  # observed 7e-7: the nonlinearity is tiny here
    assert lin.rate_gain_rad_s_per_m < 0.0 and lin.gain_s < 0.0  # +y_G turns to port (docs/physics.md)
