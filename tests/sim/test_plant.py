"""SimulatedGlider: the Sec. 5.1 start, the steady glide, ZOH stepping, measurements, bad input."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim.environment import SCENARIOS, Environment
from sim.integrate import NonFiniteStateError, rk4_interval
from sim.linearize import trim
from sim.params import GliderParams
from sim.plant import Measurement, SimulatedGlider, initial_state_sec51


def test_default_start_is_the_sec_5_1_state() -> None:
    g = SimulatedGlider()
    expected = np.zeros(12)
    expected[3] = 0.1
    assert np.array_equal(g.state, expected) and np.array_equal(initial_state_sec51(), expected)
    assert g.t_s == 0.0 and g.params == GliderParams() and g.env == Environment()


def test_steady_glide_from_the_sec_5_1_state() -> None:
    """From u = 0.1 m/s the glider settles on the model's own steady glide (x_G = 0.0013 m, B = 4.9 N)."""
    g = SimulatedGlider()
    for _ in range(1200):
        g.step(0.0)
    eq = trim(GliderParams(), 4.9)
    np.testing.assert_allclose(g.state[3:], eq[3:], atol=1e-6)
    assert g.state[7] < -0.4  # nose down, diving
    assert g.state[2] > 30.0 and g.state[0] > 50.0  # down and forward
    assert g.t_s == pytest.approx(120.0, abs=1e-12)
    m = g.measure()
    assert m.speed_m_s == pytest.approx(math.hypot(eq[3], eq[5]), rel=1e-6)
    assert m.depth_m == g.state[2] and m.pitch_rad == g.state[7]


def test_step_holds_y_g_and_takes_b_at_the_interval_start() -> None:
    env = Environment(buoyancy_steps=((0.1, 2.0),))
    g = SimulatedGlider(env=env)
    s0 = g.state.copy()
    g.step(0.001)
    np.testing.assert_array_equal(g.state, rk4_interval(s0, 0.001, 4.9, g.params, 0.1, 0.0))
    s1 = g.state.copy()
    g.step(-0.001)
    np.testing.assert_array_equal(g.state, rk4_interval(s1, -0.001, 6.9, g.params, 0.1, 0.1))
    assert g.y_g_m == -0.001 and g.k == 2


def test_measurement_wraps_yaw_and_adds_the_disturbance_only_to_the_measurement() -> None:
    state = trim(GliderParams(), 4.9)
    state[8] = 3.1
    g = SimulatedGlider(env=Environment(yaw_impulses=((0.0, 5.0, 0.2),)), state0=state)
    m = g.measure()
    assert isinstance(m, Measurement)
    assert m.yaw_rad == pytest.approx(3.3 - 2.0 * math.pi)
    assert g.state[8] == 3.1  # the plant's yaw is untouched
    assert -math.pi < m.yaw_rad <= math.pi
    g.state[8] = -math.pi - 0.2  # plus the 0.2 rad disturbance: -π, which wraps to +π
    assert g.measure().yaw_rad == pytest.approx(math.pi)


def test_sensor_noise_is_drawn_from_the_rng() -> None:
    env = dataclasses.replace(SCENARIOS["lake"](), wave_yaw_rms_rad=0.0, wave_roll_rms_rad=0.0)
    state = trim(GliderParams(), 1.0)
    a = SimulatedGlider(env=env, rng=np.random.default_rng(11), state0=state)
    b = SimulatedGlider(env=env, rng=np.random.default_rng(11), state0=state)
    ya = [a.measure().yaw_rad for _ in range(2000)]
    assert ya == [b.measure().yaw_rad for _ in range(2000)]
    assert np.std(ya) == pytest.approx(env.yaw_noise_std_rad, rel=0.1)
    assert np.mean(ya) == pytest.approx(0.0, abs=4 * env.yaw_noise_std_rad / math.sqrt(2000))


def test_lake_waves_fade_as_the_glider_dives() -> None:
    env = dataclasses.replace(SCENARIOS["lake"](), yaw_noise_std_rad=0.0, attitude_noise_std_rad=0.0,
                              depth_noise_std_m=0.0)
    g = SimulatedGlider(env=env, state0=trim(GliderParams(), 1.0))
    near = []
    for _ in range(100):  # first 10 s, within a few metres of the surface
        near.append(g.measure().yaw_rad - g.state[8])
        g.step(0.0)
    for _ in range(900):
        g.step(0.0)
    assert g.state[2] > 15.0
    far = [g.measure().yaw_rad - g.state[8]]
    assert np.max(np.abs(near)) > 0.02 and abs(far[0]) < 1e-3


def test_bad_input_raises_and_loses_nothing() -> None:
    g = SimulatedGlider()
    g.step(0.001)
    before, t = g.state.copy(), g.t_s
    with pytest.raises(ValueError, match="y_g_m"):
        g.step(float("nan"))
    assert np.array_equal(g.state, before) and g.t_s == t
    g.state = before.copy()
    g.state[3] = 1e160
    with pytest.raises(NonFiniteStateError, match=r"t_s=0\.1 "):
        g.step(0.0)
    assert g.state[3] == 1e160 and g.t_s == t
    with pytest.raises(ValueError, match="state0"):
        SimulatedGlider(state0=np.zeros(5))
    with pytest.raises(ValueError, match="dt_s"):
        SimulatedGlider(dt_s=0.0)
