"""ARX structure (Eqs. 23-24, 26), the exact ZOH of F(s) and the paper's parameter tables."""

from __future__ import annotations

import re

import numpy as np
import pytest

from control.arx import (
    PRINTED_FZ_THETA,
    TABLE4_THETA,
    TABLE6_THETA,
    ArxHistory,
    ArxModel,
    ArxPlant,
    paper_fs_zoh,
    regression_vector,
)


def test_zoh_reproduces_printed_fz_to_its_digits() -> None:
    m = paper_fs_zoh(0.1)
    printed = ArxModel.from_theta(PRINTED_FZ_THETA)
    np.testing.assert_allclose(m.a, printed.a, rtol=0, atol=6e-4)
    np.testing.assert_allclose(m.b, printed.b, rtol=0, atol=6e-5)


def test_zoh_keeps_integrator_apart_from_slow_pole() -> None:
    poles = np.sort(np.roots(np.r_[1.0, paper_fs_zoh().a]).real)[::-1]
    assert poles[0] == pytest.approx(1.0, abs=1e-9)
    assert poles[1] == pytest.approx(np.exp(-0.11029024 * 0.1), abs=1e-6)
    printed = np.roots(np.r_[1.0, ArxModel.from_theta(PRINTED_FZ_THETA).a])
    # the rounded print merges them: its two largest poles are both within 2e-3 of 1 (a near-double pole)
    assert np.sum(np.abs(printed - 1.0) < 2e-3) == 2


def test_theta_layout_is_minus_a_then_b() -> None:
    m = ArxModel(a=(0.1, 0.2), b=(3.0, 4.0))
    np.testing.assert_array_equal(m.theta, [-0.1, -0.2, 3.0, 4.0])
    assert ArxModel.from_theta(m.theta) == m
    with pytest.raises(ValueError):
        ArxModel(a=(0.1,), b=(1.0, 2.0))
    with pytest.raises(ValueError):
        ArxModel.from_theta([1.0, 2.0, 3.0])


def test_tables_read_as_b1_to_b5() -> None:
    t4 = ArxModel.from_theta(TABLE4_THETA)
    assert t4.a == (-0.58, -0.37, -0.18, -0.0095, 0.16)
    assert t4.b == (-0.080, -0.17, -0.17, -0.13, -0.093)   # Table 4's "b0..b4"
    t6 = ArxModel.from_theta(TABLE6_THETA)
    assert t6.b[0] == -0.067 and t6.a[-1] == -0.11


@pytest.mark.parametrize("order", [1, 2, 5, 7])
def test_regression_vector_predicts_eq23(order: int) -> None:
    rng = np.random.default_rng(order)
    m = ArxModel(a=tuple(rng.normal(size=order) * 0.2), b=tuple(rng.normal(size=order)))
    u = rng.normal(size=40)
    y = m.simulate(u)
    hist = ArxHistory(order)
    for k in range(40):
        psi = hist.psi
        ypast = [y[k - i] if k - i >= 0 else 0.0 for i in range(1, order + 1)]
        upast = [u[k - i] if k - i >= 0 else 0.0 for i in range(1, order + 1)]
        np.testing.assert_array_equal(psi, regression_vector(ypast, upast))
        assert psi @ m.theta == pytest.approx(y[k], abs=1e-12)     # Eq. (26) with the true θ
        hist.push(y[k], u[k])


@pytest.mark.parametrize("order", [1, 2, 5])
def test_plant_steps_through_what_simulate_runs(order: int) -> None:
    rng = np.random.default_rng(10 + order)
    m = ArxModel(a=tuple(rng.normal(size=order) * 0.2), b=tuple(rng.normal(size=order)))
    u = rng.normal(size=40)
    plant = ArxPlant(m)
    seen = []
    for uk in u:
        seen.append(plant.yaw_rad)      # y(k), before u(k) is held
        plant.step(float(uk))
    np.testing.assert_array_equal(seen, m.simulate(u))


def test_plant_starts_at_rest_at_y0() -> None:
    plant = ArxPlant(paper_fs_zoh(), y0_rad=0.2)
    for _ in range(20):
        plant.step(0.0)
    assert plant.yaw_rad == pytest.approx(0.2, abs=1e-12)   # F(z) has a pole at 1: a held output stays


def test_history_fill_pads_with_last_value() -> None:
    h = ArxHistory(3)
    h.fill([1.0], [2.0, 3.0])
    np.testing.assert_array_equal(h.psi, [1, 1, 1, 2, 3, 3])


@pytest.mark.parametrize("size", [0, 1, 3])
def test_a_theta_of_odd_or_zero_length_is_refused_with_its_length(size: int) -> None:
    with pytest.raises(ValueError, match=rf"^θ must have even length 2n, got {size}$"):
        ArxModel.from_theta(np.full(size, 0.1))


def test_simulate_starts_from_the_given_past_by_hand() -> None:
    """Order 2, a = (-0.5, 0.25), b = (2, -1): y(k) = 0.5 y(k-1) - 0.25 y(k-2) + 2 u(k-1) - u(k-2), from
    y(-1) = 1, y(-2) = 2, u(-1) = 0.1, u(-2) = 0.3 and u(0) = u(1) = 0, by hand."""
    m = ArxModel(a=(-0.5, 0.25), b=(2.0, -1.0))
    y = m.simulate([0.0, 0.0, 0.0], y0_rad=[1.0, 2.0], u0_m=[0.1, 0.3])
    y0 = 0.5 * 1.0 - 0.25 * 2.0 + 2 * 0.1 - 0.3          # -0.1
    y1 = 0.5 * y0 - 0.25 * 1.0 + 2 * 0.0 - 0.1           # -0.4
    y2 = 0.5 * y1 - 0.25 * y0                            # -0.175
    np.testing.assert_allclose(y, [y0, y1, y2], rtol=1e-15, atol=1e-16)


def test_simulate_runs_in_double_precision_whatever_the_past_is_given_in() -> None:
    """Past values given as float32 (a recording) give the outputs of the same values as float64."""
    m = paper_fs_zoh()
    rng = np.random.default_rng(8)
    y0 = rng.normal(0, 1, 5).astype(np.float32)
    u0 = rng.uniform(-5e-3, 5e-3, 5).astype(np.float32)
    u = rng.uniform(-5e-3, 5e-3, 30)
    np.testing.assert_array_equal(m.simulate(u, y0, u0), m.simulate(u, y0.astype(float), u0.astype(float)))


def test_regression_vector_refuses_unequal_lengths_with_both() -> None:
    with pytest.raises(ValueError, match=r"^need as many past outputs as inputs, got 2 and 3$"):
        regression_vector([0.1, 0.2], [0.0, 0.0, 0.0])


@pytest.mark.parametrize(("a", "b", "message"), [
    ((0.1,), (1.0, 2.0), "need na = nb >= 1, got 1 and 2"),
    ((), (), "need na = nb >= 1, got 0 and 0"),
    ((0.1, float("nan")), (1.0, 2.0), "ARX coefficients must be finite"),
    ((0.1,), (float("inf"),), "ARX coefficients must be finite"),
])
def test_an_arx_model_refuses_bad_coefficients_with_the_reason(a: tuple, b: tuple, message: str) -> None:
    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        ArxModel(a=a, b=b)


def test_a_history_of_order_zero_is_refused_with_it() -> None:
    with pytest.raises(ValueError, match=r"^order must be >= 1, got 0$"):
        ArxHistory(0)


def test_filling_a_history_with_nothing_empties_it_to_zero() -> None:
    hist = ArxHistory(2)
    hist.fill([0.5, 0.6], [1e-3, 2e-3])
    hist.fill([], [])
    np.testing.assert_array_equal(hist.psi, np.zeros(4))
