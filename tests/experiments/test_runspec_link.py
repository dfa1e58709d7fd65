"""The processor-in-loop link models of ``RunSpec`` (docs/findings.md): a late command and a coarse yaw."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim import experiments as ex


def _spec(**change: object) -> ex.RunSpec:
    base = ex.experiments(quick=True)["weight-sweep"][1]          # Sec. 5.2 schedule, w2 = 0.1
    return dataclasses.replace(base, duration_s=30.0, **change)  # type: ignore[arg-type]


def _run(spec: ex.RunSpec) -> ex.Trace:
    from control.arx import TABLE4_THETA

    return ex.run(spec, ex.paper_params(), ex.rng_for(0, spec), np.array(TABLE4_THETA))


def test_without_delay_the_plant_gets_the_command_of_the_step() -> None:
    tr = _run(_spec())
    np.testing.assert_allclose(tr.u_m, tr.horizon_u_m[:, 0], rtol=0, atol=1e-12)


def test_a_delay_of_two_steps_hands_each_command_on_two_steps_late() -> None:
    tr = _run(_spec(delay_steps=2))
    assert np.all(tr.u_m[:2] == 0.0)
    np.testing.assert_allclose(tr.u_m[2:], tr.horizon_u_m[:-2, 0], rtol=0, atol=1e-12)
    assert np.max(np.abs(tr.u_m)) > 1e-4    # it did steer (the 10° step at 2.5 s)


def test_a_coarse_link_changes_what_the_controller_sees_not_the_measurement() -> None:
    fine, coarse = _run(_spec()), _run(_spec(yaw_quantum_rad=math.radians(2.0)))
    np.testing.assert_array_equal(fine.yaw_rad[:1], coarse.yaw_rad[:1])
    assert not np.allclose(fine.u_m, coarse.u_m)
    # The estimator learns from the rounded yaw, whose steps it cannot predict.
    assert np.nanmax(np.abs(coarse.err_rad)) > np.nanmax(np.abs(fine.err_rad))
