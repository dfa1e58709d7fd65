"""Inner-mass work, Eqs. (44)-(46)."""

from __future__ import annotations

import numpy as np
import pytest

from control.energy import inner_mass_work_j


def test_hand_computed_example() -> None:
    m, ml = 49.193, 5.0
    u = [0.0, 1e-3, 1e-3]
    f0 = (m / ml) * ml * (1e-3 - 2e-3 + 0.0) / 0.1**2          # Eq. (45): 0.01 = Ts²
    d0 = (m / ml) * (1e-3 - 0.0)                                # Eq. (46)
    assert inner_mass_work_j(u) == pytest.approx(abs(f0 * d0), rel=1e-12)


def test_no_work_without_acceleration_and_ts_squared_scaling() -> None:
    assert inner_mass_work_j(np.full(50, 3e-3)) == 0.0
    assert inner_mass_work_j(np.linspace(0, 1e-3, 50)) == pytest.approx(0.0, abs=1e-15)
    rng = np.random.default_rng(0)
    u = rng.uniform(-1e-3, 1e-3, 4000)
    assert inner_mass_work_j(u, dt_s=0.2) == pytest.approx(inner_mass_work_j(u) / 4, rel=1e-12)
    assert inner_mass_work_j(u, glider_mass_kg=2 * 49.193) == pytest.approx(4 * inner_mass_work_j(u), rel=1e-12)


def test_sum_runs_over_n_minus_2_terms() -> None:
    u = np.zeros(4000)
    u[-1] = 1e-3                     # only the last term (i = 3997, the paper's 3998th) sees it ...
    assert inner_mass_work_j(u) == 0.0   # ... and its Δu_i = u[3998] - u[3997] = 0
    u[-2] = 1e-3
    assert inner_mass_work_j(u) > 0.0
    assert inner_mass_work_j([0.0, 1.0]) == 0.0


def test_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        inner_mass_work_j([0.0, np.nan, 0.0])
    with pytest.raises(ValueError):
        inner_mass_work_j([0.0, 0.0, 0.0], dt_s=0.0)


@pytest.mark.parametrize("kwargs", [{"glider_mass_kg": 0.0}, {"inner_mass_kg": 0.0}, {"glider_mass_kg": -1.0},
                                    {"inner_mass_kg": np.inf}, {"dt_s": np.nan}])
def test_a_mass_or_sample_time_of_zero_or_worse_is_refused_with_the_reason(kwargs: dict) -> None:
    with pytest.raises(ValueError, match=r"^masses and dt_s must be finite and > 0$"):
        inner_mass_work_j([0.0, 1e-3, 0.0], **kwargs)


def test_a_non_finite_command_is_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match=r"^command history must be finite$"):
        inner_mass_work_j([0.0, 1e-3, np.inf])


def test_masses_below_one_kilogram_are_masses_too() -> None:
    """Eqs. (44)-(46) scale as (m/m_l)² · m_l: halving both masses halves the work, by hand for one term."""
    u = [0.0, 1e-3, 1e-3]
    f0 = (0.5 / 0.25) * 0.25 * (1e-3 - 2e-3 + 0.0) / 0.1**2
    d0 = (0.5 / 0.25) * 1e-3
    assert inner_mass_work_j(u, glider_mass_kg=0.5, inner_mass_kg=0.25) == pytest.approx(abs(f0 * d0), rel=1e-12)


def test_a_single_precision_history_is_summed_in_double_precision() -> None:
    """A float32 recording gives the work of the same values as float64 (not float32 arithmetic)."""
    u32 = np.random.default_rng(3).uniform(-5e-3, 5e-3, 400).astype(np.float32)
    assert inner_mass_work_j(u32) == pytest.approx(inner_mass_work_j(u32.astype(np.float64)), rel=1e-13)
