"""RK4 over ZOH intervals: convergence (the choice of the default step), batch == single, non-finite errors."""
from __future__ import annotations

import re

import numpy as np
import pytest

from sim.environment import excitation
from sim.integrate import (
    DEFAULT_STEP_S,
    NonFiniteStateError,
    rk4_interval,
    rk4_interval_batch,
    rk4_interval_reference,
    substeps,
)
from sim.params import GliderParams
from sim.plant import initial_state_sec51


def _run(max_step_s: float, n: int, buoyancy_n: float = 4.9) -> np.ndarray:
    p = GliderParams()
    u = excitation(np.random.default_rng(0), n)
    s = initial_state_sec51()
    out = np.empty((n, 12))
    for k in range(n):
        s = rk4_interval(s, u[k], buoyancy_n, p, 0.1, 0.1 * k, max_step_s=max_step_s)
        out[k] = s
    return out


def test_fourth_order_convergence_and_the_default_step() -> None:
    """50 s from the Sec. 5.1 state under the Sec. 5.1 excitation, B = 8.8 N (the lake's largest, fastest).

    The error of step h against h/16 falls ~16x per halving (RK4), and at the default 0.025 s it is below
    1e-5 in every velocity/angle/rate state and 1e-8 rad in yaw (docs/physics.md, "Integration step").
    """
    ref = _run(DEFAULT_STEP_S / 16, 500, 8.8)
    errs = [np.max(np.abs(_run(h, 500, 8.8) - ref)[:, 3:]) for h in (0.1, 0.05, DEFAULT_STEP_S)]
    assert errs[0] / errs[1] > 10.0 and errs[1] / errs[2] > 10.0
    default = _run(DEFAULT_STEP_S, 500, 8.8)
    assert np.max(np.abs(default - ref)[:, 3:]) < 1e-5
    assert np.max(np.abs(default - ref)[:, 8]) < 1e-8


def test_substeps() -> None:
    assert substeps(0.1) == 4
    assert substeps(0.1, 0.1) == 1
    assert substeps(0.1, 0.03) == 4
    assert substeps(0.01) == 1
    with pytest.raises(ValueError, match="dt_s"):
        substeps(0.0)
    with pytest.raises(ValueError, match="max_step_s"):
        substeps(0.1, float("nan"))


def test_compiled_rk4_equals_the_numpy_reference() -> None:
    p = GliderParams()
    s = np.array([1.0, 2.0, 3.0, 0.7, 0.05, 0.02, 0.1, -0.5, 0.3, 0.01, -0.02, 0.03])
    for y_g in (0.0, 0.0015, -0.003):
        np.testing.assert_allclose(rk4_interval(s, y_g, 4.9, p), rk4_interval_reference(s, y_g, 4.9, p),
                                   rtol=1e-12, atol=1e-13)


def test_input_is_held_over_the_interval() -> None:
    """One 0.1 s interval == two 0.05 s intervals with the same y_G (same substep): a zero-order hold."""
    p = GliderParams()
    s = initial_state_sec51()
    one = rk4_interval(s, 0.002, 4.9, p, 0.1)
    two = rk4_interval(rk4_interval(s, 0.002, 4.9, p, 0.05), 0.002, 4.9, p, 0.05)
    np.testing.assert_allclose(one, two, rtol=1e-14, atol=1e-15)
    assert not np.allclose(one, rk4_interval(s, 0.0, 4.9, p, 0.1), rtol=0, atol=1e-9)


def test_batch_equals_single() -> None:
    p = GliderParams()
    rng = np.random.default_rng(5)
    states = np.tile(initial_state_sec51(), (7, 1))
    states[:, 3] = rng.uniform(0.1, 0.9, 7)
    states[:, 7] = rng.uniform(-0.6, 0.0, 7)
    y_g = rng.uniform(-0.0015, 0.0015, 7)
    buoy = rng.uniform(1.0, 8.0, 7)
    for _ in range(20):
        batch = rk4_interval_batch(states, y_g, buoy, p)
        single = np.array([rk4_interval(states[i], y_g[i], buoy[i], p) for i in range(7)])
        assert np.array_equal(batch, single)
        states = batch
    # scalars broadcast
    broadcast = rk4_interval_batch(states, 0.001, 4.9, p)
    np.testing.assert_array_equal(broadcast[2], rk4_interval(states[2], 0.001, 4.9, p))
    assert rk4_interval_batch(np.zeros((0, 12)), np.zeros(0), np.zeros(0), p).shape == (0, 12)


def test_batch_with_one_parameter_set_per_glider() -> None:
    """A parameter sweep over x_G: each row equals the single-glider step with its own parameters."""
    sweep = [GliderParams(x_g_m=x) for x in (0.0005, 0.0013, 0.0023)]
    states = np.tile(initial_state_sec51(), (3, 1))
    for _ in range(10):
        batch = rk4_interval_batch(states, np.full(3, 0.001), np.full(3, 4.9), sweep)
        single = np.array([rk4_interval(states[i], 0.001, 4.9, sweep[i]) for i in range(3)])
        assert np.array_equal(batch, single)
        states = batch
    assert len({tuple(row) for row in states}) == 3  # the parameters really differ per row
    with pytest.raises(ValueError, match="params"):
        rk4_interval_batch(states, np.zeros(3), np.full(3, 4.9), sweep[:2])


def test_non_finite_state_raises_naming_time_and_state() -> None:
    p = GliderParams()
    s = initial_state_sec51()
    s[3] = 1e160  # V² overflows to inf: the derivative turns NaN inside the interval
    with pytest.raises(NonFiniteStateError, match=re.escape("t_s=12.3")) as info:
        rk4_interval(s, 0.0, 4.9, p, 0.1, t_s=12.3)
    assert "u=" in str(info.value) and "psi=" in str(info.value) and "started from" in str(info.value)
    assert info.value.state0 is not None and info.value.state0[3] == 1e160
    assert info.value.t_s == 12.3 and info.value.state.shape == (12,)
    assert isinstance(info.value, FloatingPointError)
    bad = initial_state_sec51()
    bad[8] = np.nan
    with pytest.raises(NonFiniteStateError, match="initial state"):
        rk4_interval(bad, 0.0, 4.9, p, t_s=1.0)


def test_non_finite_batch_names_the_glider() -> None:
    p = GliderParams()
    states = np.tile(initial_state_sec51(), (4, 1))
    states[2, 3] = 1e160
    with pytest.raises(NonFiniteStateError, match="glider 2") as info:
        rk4_interval_batch(states, np.zeros(4), np.full(4, 4.9), p, t_s=5.0)
    assert "t_s=5" in str(info.value)
    states[2, 3] = np.inf
    with pytest.raises(NonFiniteStateError, match="glider 2"):
        rk4_interval_batch(states, np.zeros(4), np.full(4, 4.9), p)


def test_bad_inputs_raise_value_error() -> None:
    p = GliderParams()
    s = initial_state_sec51()
    with pytest.raises(ValueError, match="y_g_m"):
        rk4_interval(s, float("nan"), 4.9, p)
    with pytest.raises(ValueError, match="buoyancy_n"):
        rk4_interval(s, 0.0, float("inf"), p)
    with pytest.raises(ValueError, match="shape"):
        rk4_interval(np.zeros(11), 0.0, 4.9, p)
    with pytest.raises(ValueError, match=re.escape("y_g_m[1]")):
        rk4_interval_batch(np.tile(s, (3, 1)), np.array([0.0, np.nan, 0.0]), np.full(3, 4.9), p)
