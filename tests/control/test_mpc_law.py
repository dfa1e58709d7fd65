"""control.mpc_law: the MPC with θ̂ and the weights frozen is Eq. (43)'s constant law where no bound binds, and
the MPC's own QP where one does; either way the command ``Mpc.solve`` gives, to round-off."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control.angles import nearest_equivalent
from control.arx import ArxPlant, paper_fs_zoh
from control.autopilot import Autopilot, AutopilotConfig
from control.mpc import X_SCALE_M, Mpc, MpcWeights
from control.mpc_law import FrozenLaw

DEG = math.pi / 180.0
EXACT = paper_fs_zoh()
THETA = np.array(EXACT.theta)


@pytest.mark.parametrize("preset", ["paper", "recommended"])
@pytest.mark.parametrize("weights", [(1.0, 0.1), (1.0, 0.01), (0.5, 1.0), (0.0, 1.0)])
def test_the_law_gives_the_autopilots_command_at_every_step_of_a_saturated_turn(
        preset: str, weights: tuple[float, float]) -> None:
    make = AutopilotConfig.paper if preset == "paper" else AutopilotConfig.recommended
    cfg = make(theta0=tuple(THETA.tolist()), adapting=False, weights=MpcWeights(*weights))
    pilot, plant = Autopilot(cfg, ref_yaw_rad=40 * DEG), ArxPlant(EXACT)
    law = FrozenLaw(Mpc(5, cfg.mpc_settings(), MpcWeights(*weights)), THETA)
    n, free, bound, worst = 5, 0, 0, 0.0
    for k in range(400):
        y = plant.yaw_rad
        y_past, u_past = pilot.past
        u = pilot.step(y).u_m
        plant.step(u)
        if k == 0:
            continue                                    # the autopilot's first step assumes rest before it
        s = np.r_[y, y_past[:n - 1], u_past[:n - 1], nearest_equivalent(40 * DEG, y)]
        free += law.unconstrained_ok(s)
        bound += not law.unconstrained_ok(s)
        got = law.command(s)
        assert got is not None
        worst = max(worst, abs(got - u))
    assert worst <= 1e-11                               # m; |u| up to 5e-3: round-off of F s (docs/control.md)
    if weights[1] / max(weights[0], 1e-300) <= 0.1:     # a brisk turn: both kinds of step occur
        assert free >= 5 and bound >= 20, (free, bound)
    if weights[0] == 0.0:                               # w1 = 0: nothing to track, u decays freely to 0
        assert free == 399


def test_the_law_is_linear_and_read_from_the_mpc() -> None:
    """f(s = 0) = 0 (Eq. 41 has no constant term), the bounds shift with u(k-1) alone, and x* = -H⁻¹ F s is
    the MPC's own Eq. (43) (``Mpc.unconstrained``) at a state where no bound binds."""
    cfg = AutopilotConfig.recommended()
    mpc = Mpc(5, cfg.mpc_settings(), MpcWeights(1.0, 0.3))
    law = FrozenLaw(mpc, THETA)
    mpc.build(THETA, 0.0, np.zeros(5), np.zeros(5), 0.0)
    assert np.all(mpc.scaled_qp()[1] == 0.0)
    # Eq. (33): every block's end u(k-1) + Σ Δu shifts with u(k-1); Eq. (34) bounds the Δu themselves
    np.testing.assert_array_equal(law.shift, np.r_[[-1.0 / X_SCALE_M] * 5, [0.0] * 5])
    y, u_prev = 0.31, 1.2e-3
    s = np.r_[y, [0.3102, 0.3104, 0.3106, 0.3108], [u_prev] * 4, 0.3]
    mpc.build(THETA, y, np.r_[s[1:5], 0.0], np.r_[s[5:9], 0.0], 0.3)
    assert law.unconstrained_ok(s)
    x_star = mpc.unconstrained()
    assert law.command(s) == pytest.approx(float(mpc.inputs(x_star)[0]), abs=1e-13)


def test_no_law_without_input_effect_or_with_bad_theta() -> None:
    """b = 0 and w2 = 0: the Hessian is zero (``Mpc.solve`` holds); a θ of the wrong size or not finite."""
    mpc = Mpc(5, AutopilotConfig.recommended().mpc_settings(), MpcWeights(1.0, 0.0))
    with pytest.raises((ValueError, np.linalg.LinAlgError)):
        FrozenLaw(mpc, np.r_[THETA[:5], np.zeros(5)])
    with pytest.raises(ValueError, match="finite"):
        FrozenLaw(mpc, THETA[:4])
    with pytest.raises(ValueError, match="finite"):
        FrozenLaw(mpc, np.r_[THETA[:9], math.nan])


def test_the_law_with_a_terminal_weight_and_the_paper_structure() -> None:
    """The options beyond the paper enter Eq. (41) too (``Mpc.linear_term``): a terminal weight, with and
    without move blocking; the law's command is the MPC's at states of a turn."""
    for blocks in (None, (1, 2, 4, 8, 15)):
        cfg = AutopilotConfig.recommended(theta0=tuple(THETA.tolist()), adapting=False, terminal_weight=3.0,
                                          blocks=blocks)
        pilot, plant = Autopilot(cfg, ref_yaw_rad=20 * DEG), ArxPlant(EXACT)
        law = FrozenLaw(Mpc(5, cfg.mpc_settings(), cfg.weights), THETA)   # checks Q, d against Mpc.build
        for k in range(150):
            y = plant.yaw_rad
            y_past, u_past = pilot.past
            u = pilot.step(y).u_m
            plant.step(u)
            if k:
                s = np.r_[y, y_past[:4], u_past[:4], nearest_equivalent(20 * DEG, y)]
                assert law.command(s) == pytest.approx(u, abs=1e-11)
