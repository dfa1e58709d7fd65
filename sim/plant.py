"""A simulated glider: the six-DOF model, its environment and its sensors behind one small object.

The state that persists (time, 12-state, last applied y_G) lives here and :meth:`SimulatedGlider.step` is its
only mutator. Measurements follow the sensors of Sec. 6: compass attitude (with the environment's additive
yaw disturbance, surface waves and noise), pressure depth, position (only a simulator knows it), speed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.angles import wrap_pi
from sim.environment import Environment
from sim.integrate import rk4_interval
from sim.params import FloatArray, GliderParams


def initial_state_sec51() -> FloatArray:
    """The initial condition of Sec. 5.1: at the origin, u = 0.1 m/s, everything else 0."""
    s = np.zeros(12)
    s[3] = 0.1
    return s


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the glider's sensors report at ``t_s`` (s). Angles in rad, yaw wrapped to (-π, π]."""

    t_s: float
    yaw_rad: float
    roll_rad: float
    pitch_rad: float
    depth_m: float
    x_m: float
    y_m: float
    speed_m_s: float
    buoyancy_n: float


class SimulatedGlider:
    """One simulated glider stepped in zero-order-hold intervals of ``dt_s``.

    Parameters
    ----------
    params : GliderParams, optional
        Defaults to the paper's Secs. 5-6 values.
    env : Environment, optional
        Defaults to ``Environment()`` (calm, B = 4.9 N).
    rng : numpy.random.Generator, optional
        Source of sensor noise; defaults to ``np.random.default_rng(0)`` so a run is reproducible.
    state0 : (12,) array, optional
        Initial state; defaults to the Sec. 5.1 state ``[0, 0, 0, 0.1, 0, ...]``.
    dt_s : float
        Control interval (s), 0.1 in the paper.
    """

    def __init__(
        self,
        params: GliderParams | None = None,
        env: Environment | None = None,
        rng: np.random.Generator | None = None,
        state0: FloatArray | None = None,
        dt_s: float = 0.1,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        self.params = params if params is not None else GliderParams()
        self.env = env if env is not None else Environment()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        state = initial_state_sec51() if state0 is None else np.array(state0, dtype=np.float64)
        if state.shape != (12,) or not np.all(np.isfinite(state)):
            raise ValueError(f"state0 must be 12 finite numbers, got {state!r}")
        self.state: FloatArray = state
        self.dt_s = float(dt_s)
        self.t_s = 0.0
        self.k = 0  # intervals done; t_s = k * dt_s without accumulated round-off
        self.y_g_m = 0.0  # last applied y_G (m)

    def measure(self) -> Measurement:
        """Sensor readings now: the environment's yaw disturbance, waves and noise included."""
        s, env, t = self.state, self.env, self.t_s
        depth = float(s[2])
        yaw = s[8] + env.yaw_disturbance_rad(t) + env.wave_yaw_rad(t, depth)
        roll = s[6] + env.wave_roll_rad(t, depth)
        pitch = float(s[7])
        if env.yaw_noise_std_rad > 0.0:
            yaw += self.rng.normal(0.0, env.yaw_noise_std_rad)
        if env.attitude_noise_std_rad > 0.0:
            roll += self.rng.normal(0.0, env.attitude_noise_std_rad)
            pitch += self.rng.normal(0.0, env.attitude_noise_std_rad)
        if env.depth_noise_std_m > 0.0:
            depth += self.rng.normal(0.0, env.depth_noise_std_m)
        return Measurement(
            t_s=t,
            yaw_rad=wrap_pi(float(yaw)),
            roll_rad=float(roll),
            pitch_rad=float(pitch),
            depth_m=depth,
            x_m=float(s[0]),
            y_m=float(s[1]),
            speed_m_s=float(np.linalg.norm(s[3:6])),
            buoyancy_n=env.buoyancy_n(t),
        )

    def step(self, y_g_m: float) -> None:
        """Advance ``dt_s`` holding y_G = ``y_g_m`` (m) (ZOH) and B = B(t) at the interval start.

        Raises
        ------
        ValueError
            If ``y_g_m`` is not finite (the state is left untouched).
        sim.integrate.NonFiniteStateError
            If the state became non-finite (the state is left untouched).
        """
        y_g = float(y_g_m)
        new = rk4_interval(self.state, y_g, self.env.buoyancy_n(self.t_s), self.params, self.dt_s, self.t_s)
        self.state = new
        self.y_g_m = y_g
        self.k += 1
        self.t_s = self.k * self.dt_s
