"""What the vehicle loop steers: the :class:`Plant` protocol, and :class:`SimPlant`, the simulator behind it.

The vehicle loop (``server.vehicle.runtime``) only ever calls ``measure()`` then ``apply(u_m)`` once per control
step, and ``restart_dive()`` when a dive reached its maximum depth. The serial bridge to real hardware
(:class:`server.vehicle.serial_plant.SerialPlant`) implements the same protocol: ``measure()`` returns the
board's latest readings (``None`` for what it cannot know, or ``None`` for the whole sample when the newest
reading is stale) and ``apply()`` sends the y_G command; ``link_status()`` reports its serial link.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from server import schema
from server.schema import Source
from sim.environment import SCENARIOS, Environment
from sim.linearize import trim
from sim.params import GliderParams
from sim.plant import SimulatedGlider

# Indices of the 12-state of sim.dynamics: position (x, y, z) in the inertial frame (z down, i.e. depth), body
# velocities (u, v, w), Euler angles (phi, theta, psi), body rates (p, q, r).
_X, _Y, _Z, _PSI = 0, 1, 2, 8


@dataclass(frozen=True, slots=True)
class PlantSample:
    """One step's readings, SI units; ``None`` for what a source cannot know (a bridge knows no x_m)."""

    yaw_rad: float
    roll_rad: float | None = None
    pitch_rad: float | None = None
    depth_m: float | None = None
    x_m: float | None = None
    y_m: float | None = None
    speed_m_s: float | None = None
    buoyancy_n: float | None = None


@runtime_checkable
class Plant(Protocol):
    """A vehicle's body: sensors in, the moving-mass command out, one control interval at a time."""

    source: Source
    dt_s: float

    def measure(self) -> PlantSample | None:
        """The readings at the start of this step; ``None`` if no fresh reading came (the step is skipped)."""
        ...

    def apply(self, u_m: float) -> None:
        """Command y_G = ``u_m`` (m) for the coming interval (the simulator integrates it here)."""
        ...

    def restart_dive(self) -> None:
        """The dive reached its maximum depth: begin the next one from the surface (hardware: a no-op)."""
        ...

    def link_status(self) -> schema.Link | None:
        """The link's counters and timings for this step's record (``None``: a plant without a link)."""
        ...

    def close(self) -> None:
        ...


class SimPlant:
    """:class:`sim.plant.SimulatedGlider` behind the :class:`Plant` protocol.

    The glider starts in the steady straight glide of ``sim.linearize.trim`` at the scenario's initial net
    buoyancy, at the surface, heading ``yaw0_rad``. :meth:`restart_dive` puts it back into that glide at the
    surface, above where it is and on the heading it has, with the scenario's clock restarted: each dive of a
    long simulation replays the scenario.

    Parameters
    ----------
    scenario
        A name of ``sim.environment.SCENARIOS``.
    rng
        Sensor noise of this glider (give each glider its own).
    dt_s
        Control interval, s.
    yaw0_rad
        Initial heading, rad.
    glide_state
        The trimmed glide (12,) at x = y = z = psi = 0, if the caller already solved it (a fleet solves it once).
    """

    source: Source = "sim"

    def __init__(self, scenario: str = "calm", *, rng: np.random.Generator, dt_s: float = 0.1,
                 yaw0_rad: float = 0.0, params: GliderParams | None = None,
                 glide_state: np.ndarray | None = None) -> None:
        self.env_factory = scenario_factory(scenario)
        self.scenario = scenario
        self.params = params if params is not None else GliderParams()
        self.dt_s = float(dt_s)
        self._rng = rng
        self._glide = (glide_state if glide_state is not None
                       else glide_state_for(scenario, self.params)).copy()
        self.glider = self._new_glider(x_m=0.0, y_m=0.0, yaw_rad=yaw0_rad)

    def _new_glider(self, *, x_m: float, y_m: float, yaw_rad: float) -> SimulatedGlider:
        state0 = self._glide.copy()
        state0[_X], state0[_Y], state0[_Z], state0[_PSI] = x_m, y_m, 0.0, yaw_rad
        return SimulatedGlider(self.params, self.env_factory(), self._rng, state0, dt_s=self.dt_s)

    def measure(self) -> PlantSample:
        m = self.glider.measure()
        return PlantSample(yaw_rad=m.yaw_rad, roll_rad=m.roll_rad, pitch_rad=m.pitch_rad, depth_m=m.depth_m,
                           x_m=m.x_m, y_m=m.y_m, speed_m_s=m.speed_m_s, buoyancy_n=m.buoyancy_n)

    def apply(self, u_m: float) -> None:
        self.glider.step(u_m)

    def restart_dive(self) -> None:
        s = self.glider.state
        yaw = math.remainder(float(s[_PSI]), 2.0 * math.pi)
        self.glider = self._new_glider(x_m=float(s[_X]), y_m=float(s[_Y]), yaw_rad=yaw)

    def link_status(self) -> None:
        return None

    def close(self) -> None:
        pass


def scenario_factory(scenario: str) -> Callable[[], Environment]:
    """The environment factory of ``scenario``; ``ValueError`` naming the choices if it is unknown."""
    try:
        return SCENARIOS[scenario]
    except KeyError:
        raise ValueError(f"unknown scenario {scenario!r}: choose one of {sorted(SCENARIOS)}") from None


def glide_state_for(scenario: str, params: GliderParams) -> np.ndarray:
    """The steady glide at the scenario's initial net buoyancy (``sim.linearize.trim``)."""
    env = scenario_factory(scenario)()
    return trim(params, env.buoyancy_n(0.0))
