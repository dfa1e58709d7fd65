"""sim.model_health: the identified model against persistence, p steps ahead and in free run."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control.arx import ArxPlant, paper_fs_zoh
from sim.model_health import model_health

EXACT = paper_fs_zoh()
THETA = tuple(EXACT.theta.tolist())


def _record(steps: int = 600, seed: int = 1) -> tuple[list[float], list[float]]:
    """y(k), u(k) of the exact plant under a slow random input (records: yaw, then the command decided)."""
    rng = np.random.default_rng(seed)
    plant = ArxPlant(EXACT, y0_rad=3.0)   # near +π: the record wraps, the figures must not jump
    ys, us = [], []
    u = 0.0
    for _ in range(steps):
        ys.append(math.remainder(plant.yaw_rad, 2 * math.pi))
        u = float(np.clip(u + rng.uniform(-1e-4, 1e-4), -5e-3, 5e-3))
        us.append(u)
        plant.step(u)
    return ys, us


def test_the_true_model_beats_persistence_on_both_figures() -> None:
    ys, us = _record()
    unwrapped = np.unwrap(ys)
    p = 10
    pred = [*unwrapped[p:], *[math.nan] * p]          # a perfect p-step prediction, wrapped or not
    h = model_health(THETA, ys, us, [math.remainder(v, 2 * math.pi) for v in pred], p)
    assert h.samples == 600 and h.horizon == p
    assert h.free_run_rms_rad < 1e-9 < h.free_run_persist_rms_rad
    assert h.pred_p_rms_rad < 1e-12 < h.pred_p_persist_rms_rad
    assert h.no_better_than_persistence is False


def test_a_model_that_only_holds_the_yaw_is_flagged() -> None:
    ys, us = _record()
    hold = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)   # y(k) = y(k-1): persistence itself
    h = model_health(hold, ys, us)
    assert h.free_run_rms_rad == pytest.approx(h.free_run_persist_rms_rad, rel=1e-12)
    assert h.pred_p_rms_rad is None and h.no_better_than_persistence is True


def test_a_diverging_model_is_infinitely_bad_not_hidden() -> None:
    ys, us = _record()
    unstable = (2.5, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)   # poles at 2 and 0.5
    h = model_health(unstable, ys, us)
    assert h.free_run_rms_rad == math.inf and h.no_better_than_persistence is True


def test_short_or_inconsistent_records() -> None:
    h = model_health(THETA, [0.0] * 3, [0.0] * 3)
    assert h.free_run_rms_rad is None and h.no_better_than_persistence is None
    with pytest.raises(ValueError, match="one value per record"):
        model_health(THETA, [0.0, 0.1], [0.0])
