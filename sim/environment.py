"""The environment the paper tests against: net-buoyancy schedules, yaw disturbances, noise, surface waves.

Everything is deterministic given the dataclass (the wave phases come from its ``seed``) except the sensor
noise, which the plant draws from its own ``rng``. Amplitudes the paper shows only in figures (the steps of
Fig. 11, the impulses of Fig. 21, the waves of Fig. 24) are our choices, documented in ``docs/physics.md``.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from sim.params import FloatArray

RHO_WATER_KG_M3 = 998.2  # Table 2
G_M_S2 = 9.81


def water_weight_n(volume_ml: float, rho_kg_m3: float = RHO_WATER_KG_M3, g_m_s2: float = G_M_S2) -> float:
    """Weight ρ g V (N) of ``volume_ml`` (ml) of water: the net-buoyancy change of pumping it in (Sec. 6).

    A flow of Q ml/s therefore gives dB/dt = ``water_weight_n(Q)`` N/s.
    """
    return rho_kg_m3 * g_m_s2 * volume_ml * 1e-6


@dataclass(frozen=True)
class Environment:
    """Inputs of the world around one glider.

    Net buoyancy (N): ``buoyancy0_n`` + the sum of ``buoyancy_steps`` ((t_s, delta_n) pairs, active from
    t_s on) + ``buoyancy_rate_n_s`` × (t - ``ramp_start_s``) for t > ramp_start_s, the ramp part capped at
    ``ramp_limit_n`` (a full tank).

    Additive yaw disturbance on the *measured* yaw (rad, Sec. 5.4): ``yaw_impulses`` are
    (start_s, duration_s, amplitude_rad) rectangles.

    Surface waves (Sec. 6, Fig. 24), also on the measured attitude: ``wave_components`` sinusoids of total
    RMS ``wave_yaw_rms_rad`` in yaw (``wave_roll_rms_rad`` in roll) with periods spread over
    [``wave_period_min_s``, ``wave_period_max_s``] and seeded random phases, decaying as exp(-depth /
    ``wave_decay_depth_m``) below the surface.

    Sensor noise (white, Gaussian, drawn by the plant's rng): ``yaw_noise_std_rad``,
    ``attitude_noise_std_rad`` (roll and pitch), ``depth_noise_std_m``.
    """

    buoyancy0_n: float = 4.9
    buoyancy_steps: tuple[tuple[float, float], ...] = ()
    buoyancy_rate_n_s: float = 0.0
    ramp_start_s: float = 0.0
    ramp_limit_n: float = math.inf
    yaw_impulses: tuple[tuple[float, float, float], ...] = ()
    yaw_noise_std_rad: float = 0.0
    attitude_noise_std_rad: float = 0.0
    depth_noise_std_m: float = 0.0
    wave_yaw_rms_rad: float = 0.0
    wave_roll_rms_rad: float = 0.0
    wave_period_min_s: float = 2.0
    wave_period_max_s: float = 6.0
    wave_decay_depth_m: float = 1.0
    wave_components: int = 8
    seed: int = 0
    _wave_omega: FloatArray = field(init=False, repr=False, compare=False)
    _wave_phase: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("buoyancy0_n", "buoyancy_rate_n_s", "ramp_start_s", "yaw_noise_std_rad",
                     "attitude_noise_std_rad", "depth_noise_std_m", "wave_yaw_rms_rad", "wave_roll_rms_rad",
                     "wave_period_min_s", "wave_period_max_s", "wave_decay_depth_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"Environment.{name} must be finite, got {getattr(self, name)!r}")
        for name in ("yaw_noise_std_rad", "attitude_noise_std_rad", "depth_noise_std_m", "wave_yaw_rms_rad",
                     "wave_roll_rms_rad"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"Environment.{name} must be >= 0, got {getattr(self, name)!r}")
        if not (0.0 < self.wave_period_min_s <= self.wave_period_max_s):
            raise ValueError("Environment.wave_period_min_s must satisfy 0 < min <= wave_period_max_s")
        if not self.wave_decay_depth_m > 0.0:
            raise ValueError(f"Environment.wave_decay_depth_m must be > 0, got {self.wave_decay_depth_m!r}")
        if not self.wave_components >= 1:
            raise ValueError(f"Environment.wave_components must be >= 1, got {self.wave_components!r}")
        if math.isnan(self.ramp_limit_n) or self.ramp_limit_n < 0.0:
            raise ValueError(f"Environment.ramp_limit_n must be >= 0, got {self.ramp_limit_n!r}")
        for t_s, delta_n in self.buoyancy_steps:
            if not (math.isfinite(t_s) and math.isfinite(delta_n)):
                raise ValueError(f"Environment.buoyancy_steps entries must be finite, got {(t_s, delta_n)!r}")
        for start_s, dur_s, amp_rad in self.yaw_impulses:
            if not (math.isfinite(start_s) and math.isfinite(amp_rad) and math.isfinite(dur_s) and dur_s > 0):
                raise ValueError(f"Environment.yaw_impulses entry {(start_s, dur_s, amp_rad)!r} is invalid")
        rng = np.random.default_rng(self.seed)
        periods = np.linspace(self.wave_period_min_s, self.wave_period_max_s, self.wave_components)
        object.__setattr__(self, "_wave_omega", 2.0 * math.pi / periods)
        object.__setattr__(self, "_wave_phase", rng.uniform(0.0, 2.0 * math.pi, (2, self.wave_components)))

    def buoyancy_n(self, t_s: float) -> float:
        """Net buoyancy B(t) (N), positive downward."""
        b = self.buoyancy0_n + sum(d for t0, d in self.buoyancy_steps if t_s >= t0)
        if self.buoyancy_rate_n_s != 0.0 and t_s > self.ramp_start_s:
            ramp = self.buoyancy_rate_n_s * (t_s - self.ramp_start_s)
            b += math.copysign(min(abs(ramp), self.ramp_limit_n), ramp)
        return float(b)

    def yaw_disturbance_rad(self, t_s: float) -> float:
        """Additive disturbance on the measured yaw (rad) at ``t_s``: the impulses of Sec. 5.4."""
        return float(sum(a for t0, d, a in self.yaw_impulses if t0 <= t_s < t0 + d))

    def _wave(self, t_s: float, depth_m: float, channel: int) -> float:
        """Unit-RMS wave signal (channel 0 yaw, 1 roll) at ``t_s`` and ``depth_m`` (m below the surface)."""
        decay = math.exp(-max(depth_m, 0.0) / self.wave_decay_depth_m)
        s = np.sin(self._wave_omega * t_s + self._wave_phase[channel]).sum()
        return float(decay * s * math.sqrt(2.0 / self.wave_components))

    def wave_yaw_rad(self, t_s: float, depth_m: float) -> float:
        """Surface-wave disturbance on the measured yaw (rad)."""
        return 0.0 if self.wave_yaw_rms_rad == 0.0 else self.wave_yaw_rms_rad * self._wave(t_s, depth_m, 0)

    def wave_roll_rad(self, t_s: float, depth_m: float) -> float:
        """Surface-wave disturbance on the measured roll (rad), with its own seeded phases."""
        return 0.0 if self.wave_roll_rms_rad == 0.0 else self.wave_roll_rms_rad * self._wave(t_s, depth_m, 1)


def excitation(rng: np.random.Generator, n: int, amplitude_m: float = 0.0015) -> FloatArray:
    """Sec. 5.1 excitation: ``n`` y_G values uniform on [-amplitude_m, amplitude_m] (m), one per interval."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n!r}")
    if not (math.isfinite(amplitude_m) and amplitude_m >= 0.0):
        raise ValueError(f"amplitude_m must be finite and >= 0, got {amplitude_m!r}")
    return rng.uniform(-amplitude_m, amplitude_m, n)


# Sec. 6: 4 ml/s of water into an 800 ml tank, from about 1 N.
LAKE_FLOW_ML_S = 4.0
LAKE_TANK_ML = 800.0


def calm() -> Environment:
    """Constant B = 4.9 N, no disturbance, no noise (Secs. 5.1-5.3 default)."""
    return Environment()


def buoyancy_steps() -> Environment:
    """Fig. 11: B = 4.9 N, stepping up by 1 N at 200 s and by another 1 N at 350 s (step sizes our choice)."""
    return Environment(buoyancy_steps=((200.0, 1.0), (350.0, 1.0)))


def disturbance() -> Environment:
    """Sec. 5.4 / Fig. 21: two 5 s impulses of +0.2 rad on the measured yaw at 110 s and 120 s."""
    return Environment(yaw_impulses=((110.0, 5.0, 0.2), (120.0, 5.0, 0.2)))


def lake() -> Environment:
    """Sec. 6: B from 1 N rising at ρ g × 4 ml/s until the 800 ml tank is full, waves, compass noise."""
    return Environment(
        buoyancy0_n=1.0,
        buoyancy_rate_n_s=water_weight_n(LAKE_FLOW_ML_S),  # N/s
        ramp_limit_n=water_weight_n(LAKE_TANK_ML),
        yaw_noise_std_rad=math.radians(0.3),
        attitude_noise_std_rad=math.radians(0.2),
        depth_noise_std_m=0.02,
        wave_yaw_rms_rad=math.radians(3.0),
        wave_roll_rms_rad=math.radians(2.0),
        seed=6,
    )


SCENARIOS: Mapping[str, Callable[[], Environment]] = MappingProxyType({
    "calm": calm,
    "buoyancy-steps": buoyancy_steps,
    "disturbance": disturbance,
    "lake": lake,
})
