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
