"""Environment: buoyancy schedules, yaw impulses, waves, excitation, the named scenarios."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.environment import SCENARIOS, Environment, excitation, water_weight_n


def test_scenarios_exist_and_build() -> None:
    assert {"calm", "buoyancy-steps", "disturbance", "lake"} <= set(SCENARIOS)
    for make in SCENARIOS.values():
        assert isinstance(make(), Environment)


def test_calm_is_constant_4_9_n_without_disturbance() -> None:
    env = SCENARIOS["calm"]()
    for t in (0.0, 100.0, 1e4):
        assert env.buoyancy_n(t) == 4.9
        assert env.yaw_disturbance_rad(t) == 0.0
        assert env.wave_yaw_rad(t, 0.0) == 0.0


def test_buoyancy_steps_at_200_and_350_s() -> None:
    env = SCENARIOS["buoyancy-steps"]()
    assert env.buoyancy_n(199.9) == 4.9
    assert env.buoyancy_n(200.0) == pytest.approx(5.9)
    assert env.buoyancy_n(349.9) == pytest.approx(5.9)
    assert env.buoyancy_n(350.0) == pytest.approx(6.9)


def test_lake_ramp_is_4_ml_per_s_of_water_from_1_n_until_the_tank_is_full() -> None:
    env = SCENARIOS["lake"]()
    rate = 998.2 * 9.81 * 4e-6
    assert water_weight_n(4.0) == pytest.approx(rate, rel=1e-12)
    assert env.buoyancy_n(0.0) == 1.0
    assert env.buoyancy_n(10.0) - env.buoyancy_n(0.0) == pytest.approx(10.0 * rate, rel=1e-12)
    assert env.buoyancy_n(100.0) == pytest.approx(1.0 + 100.0 * rate)
    full = 1.0 + 998.2 * 9.81 * 800e-6  # 800 ml tank after 200 s
    assert env.buoyancy_n(200.0) == pytest.approx(full)
    assert env.buoyancy_n(500.0) == pytest.approx(full)


def test_disturbance_impulses_at_110_and_120_s_for_5_s() -> None:
    env = SCENARIOS["disturbance"]()
    t = np.arange(0.0, 200.0, 0.1)
    d = np.array([env.yaw_disturbance_rad(float(x)) for x in t])
    on = d != 0.0
    assert np.all(on[(t >= 110.0) & (t < 114.95)]) and np.all(on[(t >= 120.0) & (t < 124.95)])
    assert not np.any(on[(t < 109.95) | ((t > 115.05) & (t < 119.95)) | (t > 125.05)])
    assert on.sum() == 100  # 2 × 5 s at 0.1 s
    assert env.buoyancy_n(110.0) == 4.9


def test_waves_are_seeded_and_decay_with_depth() -> None:
    env = Environment(wave_yaw_rms_rad=0.05, wave_roll_rms_rad=0.03, seed=3)
    t = np.arange(0.0, 600.0, 0.1)
    surface = np.array([env.wave_yaw_rad(float(x), 0.0) for x in t])
    assert np.sqrt(np.mean(surface**2)) == pytest.approx(0.05, rel=0.15)
    deep = np.array([env.wave_yaw_rad(float(x), 10.0) for x in t])
    assert np.max(np.abs(deep)) < math.exp(-10.0 / env.wave_decay_depth_m) * np.max(np.abs(surface)) * 1.0001
    roll = np.array([env.wave_roll_rad(float(x), 0.0) for x in t])
    assert abs(np.corrcoef(surface, roll)[0, 1]) < 0.5  # independent phases, not a copy
    same = Environment(wave_yaw_rms_rad=0.05, wave_roll_rms_rad=0.03, seed=3)
    other = Environment(wave_yaw_rms_rad=0.05, wave_roll_rms_rad=0.03, seed=4)
    assert same.wave_yaw_rad(12.3, 0.5) == env.wave_yaw_rad(12.3, 0.5)
    assert other.wave_yaw_rad(12.3, 0.5) != env.wave_yaw_rad(12.3, 0.5)
    assert same == env


def test_excitation_is_uniform_within_1_5_mm_and_seeded() -> None:
    u = excitation(np.random.default_rng(7), 20000)
    assert u.shape == (20000,)
    assert np.max(np.abs(u)) <= 0.0015
    assert np.max(u) > 0.00149 and np.min(u) < -0.00149
    assert abs(np.mean(u)) < 2e-5
    assert np.std(u) == pytest.approx(0.0015 / math.sqrt(3.0), rel=0.02)
    assert np.array_equal(u, excitation(np.random.default_rng(7), 20000))
    assert np.max(np.abs(excitation(np.random.default_rng(7), 10, 0.001))) <= 0.001
    with pytest.raises(ValueError, match="amplitude_m"):
        excitation(np.random.default_rng(0), 3, -1.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"buoyancy0_n": math.nan}, "buoyancy0_n"), ({"yaw_noise_std_rad": -1.0}, "yaw_noise_std_rad"),
     ({"wave_decay_depth_m": 0.0}, "wave_decay_depth_m"), ({"wave_period_min_s": 9.0}, "wave_period_min_s"),
     ({"yaw_impulses": ((1.0, 0.0, 0.1),)}, "yaw_impulses"),
     ({"buoyancy_steps": ((math.inf, 1.0),)}, "buoyancy_steps"),
     ({"ramp_limit_n": -1.0}, "ramp_limit_n"), ({"wave_components": 0}, "wave_components")],
)
def test_invalid_environment_raises_naming_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        Environment(**kwargs)  # type: ignore[arg-type]
