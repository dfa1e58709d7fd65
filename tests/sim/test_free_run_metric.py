"""The free-run prediction metric of ``sim.metrics`` (the estimator's convergence in docs/findings.md)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control.arx import ArxModel, paper_fs_zoh
from sim import metrics as mx


def _data(n: int = 1200, seed: int = 0) -> tuple[ArxModel, np.ndarray, np.ndarray]:
    """The exact ZOH of the paper's F(s) driven by the Sec. 5.1 excitation (uniform ±1.5 mm)."""
    model = paper_fs_zoh()
    u = np.random.default_rng(seed).uniform(-0.0015, 0.0015, n)
    return model, model.simulate(u), u


def test_the_true_model_predicts_the_held_out_window_exactly() -> None:
    model, y, u = _data()
    assert mx.free_run_error_ratio(model.theta, y, u, 800, 1200) < 1e-9
    np.testing.assert_allclose(mx.free_run_yaw(model.theta, y, u, 800, 1200), y[800:], rtol=0, atol=1e-12)


def test_free_run_never_reads_a_measured_yaw_inside_the_window() -> None:
    model, y, u = _data()
    spoiled = y.copy()
    spoiled[900:] += 1.0   # what a one-step predictor would follow
    np.testing.assert_array_equal(mx.free_run_yaw(model.theta, spoiled, u, 900, 1200),
                                  mx.free_run_yaw(model.theta, y, u, 900, 1200))
    assert mx.free_run_error_ratio(model.theta, spoiled, u, 900, 1200) > 0.5   # the jump counts in full


def test_a_wrong_gain_is_worse_than_the_right_one_and_persistence_is_the_unit() -> None:
    model, y, u = _data()
    def gain(f: float) -> float:
        return mx.free_run_error_ratio(np.r_[model.theta[:5], f * model.theta[5:]], y, u, 800, 1200)

    # A wrong gain also makes the state implied by the past samples wrong, which the integrator carries on.
    assert 1e-6 < gain(0.99) < gain(0.9) < gain(0.5)
    # "the yaw stays where it is" as an ARX model: y(k) = y(k-1), no input.
    persist = np.r_[1.0, np.zeros(4), np.zeros(5)]
    assert mx.free_run_error_ratio(persist, y, u, 800, 1200) == pytest.approx(1.0, abs=1e-12)


def test_an_unstable_model_is_infinitely_wrong() -> None:
    _, y, u = _data()
    assert mx.free_run_error_ratio(np.r_[3.0, np.zeros(9)], y, u, 100, 1200) == math.inf


def test_window_bounds_are_checked() -> None:
    model, y, u = _data()
    with pytest.raises(ValueError):
        mx.free_run_yaw(model.theta, y, u, 3, 100)   # needs n = 5 samples before the window


def test_first_time_below() -> None:
    t = np.arange(6.0)
    assert mx.first_time_below(t, np.array([5, 0.1, 3, 0.2, 0.1, 0.05]), 0.5) == 3.0
    assert mx.first_time_below(t, np.full(6, 0.1), 0.5) == 0.0
    assert math.isnan(mx.first_time_below(t, np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.9]), 0.5))


def test_segments_restart_from_the_measurements() -> None:
    model, y, u = _data()
    slow = np.r_[model.theta[:5], 0.9 * model.theta[5:]]
    whole = mx.free_run_error_ratio(slow, y, u, 800, 1200)
    short = mx.free_run_error_ratio(slow, y, u, 800, 1200, segment=50)
    assert short < whole                      # a gain error has less time to accumulate in 5 s than in 40 s
    assert mx.free_run_error_ratio(model.theta, y, u, 800, 1200, segment=50) < 1e-9
    assert mx.free_run_error_ratio(slow, y, u, 800, 1200, segment=400) == whole


def test_the_compiled_free_run_equals_arx_simulate_bit_for_bit() -> None:
    """``free_run_yaw`` runs a compiled loop; it must be ``ArxModel.simulate`` exactly (same sums, same order),
    also for an unstable estimate that overflows to inf."""
    rng = np.random.default_rng(7)
    for n, scale in ((5, 1.0), (2, 1.0), (5, 40.0)):   # the last: unstable, overflows within the window
        theta = np.r_[rng.normal(0.0, 0.4, n) * scale, rng.normal(0.0, 0.05, n)]
        y, u = rng.normal(0.0, 1.0, 600), rng.uniform(-5e-3, 5e-3, 600)
        model = ArxModel.from_theta(theta)
        with np.errstate(all="ignore"):
            want = model.simulate(u[n:600], y0_rad=y[n - 1::-1][:n], u0_m=u[n - 1::-1][:n])
        got = mx.free_run_yaw(theta, y, u, n, 600)
        np.testing.assert_array_equal(got, want)
        assert scale == 1.0 or not np.all(np.isfinite(got))
