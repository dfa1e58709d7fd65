"""Model health: is the identified model θ̂ any better than "the yaw stays where it is"?

The one-step prediction error of Eq. (26) says little on this plant: persistence, ŷ(k) = y(k-1), predicts one
step ahead about as well as θ̂ does. Two figures that do discriminate, each beside the same figure for the
persistence guess, over a recorded window (the last minute of records):

* **p steps ahead**: the yaw the MPC predicted for y(k+p) at step k (the last of its Eq. 29 horizon) against the
  yaw then measured; persistence predicts y(k) for it. The MPC's prediction assumes its own planned inputs,
  which the receding horizon revises, so this is the controller's foresight as it acts on it.
* **free run**: Eq. (23) with the current θ̂ driven by the recorded inputs from the window's first n samples,
  against the recorded yaw; persistence holds the window's starting yaw.

A model no better than persistence on either figure is flagged (``no_better_than_persistence``); a θ̂ whose
free run diverges has an infinite free-run error. The free run is ``sim.metrics.free_run_yaw``, the one the
paper's experiments use. Pure.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from control.angles import unwrap_next, wrap_pi_array
from sim.metrics import free_run_yaw

__all__ = ["ModelHealth", "model_health"]


@dataclass(frozen=True, slots=True)
class ModelHealth:
    """RMS errors (rad) of the model and of persistence over ``samples`` records (None: not enough data)."""

    samples: int
    horizon: int | None
    pred_p_rms_rad: float | None
    pred_p_persist_rms_rad: float | None
    free_run_rms_rad: float | None
    free_run_persist_rms_rad: float | None

    @property
    def no_better_than_persistence(self) -> bool | None:
        """True if the model's error is at least persistence's on a figure that could be computed."""
        pairs = [(m, p) for m, p in ((self.pred_p_rms_rad, self.pred_p_persist_rms_rad),
                                     (self.free_run_rms_rad, self.free_run_persist_rms_rad))
                 if m is not None and p is not None]
        return None if not pairs else any(m >= p for m, p in pairs)


def _rms(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    with np.errstate(over="ignore"):   # a huge (diverging) error squares to inf: that is its verdict
        return float(np.sqrt(np.mean(x * x))) if x.size else None


def model_health(theta: Sequence[float], yaw_rad: Sequence[float], u_m: Sequence[float],
                 pred_p_rad: Sequence[float] | None = None, horizon: int | None = None) -> ModelHealth:
    """Both figures over a window of consecutive records.

    Parameters
    ----------
    theta : sequence of float
        θ̂ = [-a, b] of Eq. (23).
    yaw_rad, u_m : sequence of float
        Measured yaw y(k) (wrapped or not) and command u(k) of each record, oldest first.
    pred_p_rad : sequence of float, optional
        The MPC's predicted y(k+p) made at each record (NaN where it did not solve).
    horizon : int, optional
        p.
    """
    if len(yaw_rad) != len(u_m) or (pred_p_rad is not None and len(pred_p_rad) != len(u_m)):
        raise ValueError("yaw_rad, u_m and pred_p_rad must have one value per record")
    y = np.empty(len(yaw_rad))
    for k, v in enumerate(yaw_rad):
        y[k] = v if k == 0 else unwrap_next(float(v), float(y[k - 1]))
    u = np.asarray(u_m, dtype=float)
    n_rec = y.size
    pred = pers = None
    if pred_p_rad is not None and horizon is not None and horizon >= 1 and n_rec > horizon:
        p = horizon
        e_model = wrap_pi_array(np.asarray(pred_p_rad[:-p], dtype=np.float64) - y[p:])  # NaN stays NaN
        pred, pers = _rms(e_model), _rms(y[:-p] - y[p:])
    free = free_pers = None
    n = len(theta) // 2
    if n_rec > n:
        # y(n), y(n+1), ... from the first n records only, then from its own outputs (sim.metrics.free_run_yaw)
        sim = free_run_yaw(np.asarray(theta, dtype=np.float64), y, u, n, n_rec)
        free = _rms(sim - y[n:]) if np.all(np.isfinite(sim)) else math.inf   # a diverging θ̂: infinitely bad
        free_pers = _rms(y[n - 1] - y[n:])
    return ModelHealth(n_rec, horizon, pred, pers, free, free_pers)
