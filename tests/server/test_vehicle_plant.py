"""server.vehicle.plant: the simulator behind the Plant protocol (the real sim.plant.SimulatedGlider
underneath)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from server.vehicle.plant import Plant, PlantSample, SimPlant


def run(plant: SimPlant, steps: int, u_m: float = 0.0) -> PlantSample:
    for _ in range(steps):
        plant.measure()
        plant.apply(u_m)
    return plant.measure()


def test_sim_plant_is_a_plant_and_glides_down() -> None:
    plant = SimPlant("calm", rng=np.random.default_rng(0))
    assert isinstance(plant, Plant) and plant.source == "sim" and plant.dt_s == 0.1
    m0 = plant.measure()
    assert m0.depth_m == 0.0 and m0.yaw_rad == 0.0 and m0.x_m == 0.0
    m = run(plant, 100)
    assert m.depth_m > 2.0 and m.x_m > 5.0  # a steady glide, down and forward
    assert all(math.isfinite(v) for v in (m.roll_rad, m.pitch_rad, m.speed_m_s, m.buoyancy_n))
    assert m.pitch_rad < 0.0 and m.buoyancy_n == pytest.approx(4.9)


def test_restart_dive_goes_back_to_the_surface_above_where_it_was() -> None:
    plant = SimPlant("calm", rng=np.random.default_rng(0))
    before = run(plant, 300, u_m=0.002)  # turning
    assert before.depth_m > 5.0 and abs(before.yaw_rad) > 0.1
    plant.restart_dive()
    after = plant.measure()
    assert after.depth_m == 0.0
    assert (after.x_m, after.y_m) == pytest.approx((before.x_m, before.y_m), abs=1.0)
    assert after.yaw_rad == pytest.approx(before.yaw_rad, abs=0.05)
    assert run(plant, 50).depth_m > 0.5  # and dives again


def test_noise_is_per_glider_and_reproducible() -> None:
    def yaws(seed: int) -> list[float]:
        plant = SimPlant("lake", rng=np.random.default_rng(seed))
        return [run(plant, 1).yaw_rad for _ in range(20)]

    assert yaws(1) == yaws(1)
    assert yaws(1) != yaws(2)


def test_unknown_scenario_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="calm"):
        SimPlant("storm", rng=np.random.default_rng(0))
