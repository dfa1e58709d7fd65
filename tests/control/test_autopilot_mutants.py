"""Autopilot's setters, its estimator reconfiguration and its failed step, against survivors of mutmut on
control/autopilot.py: each refusal with its exact message and its inclusive bound, what a new order carries
over, when learning starts again, and what a step that raised reports and keeps.

The failing step is provoked for real: a yaw sample whose ``__float__`` raises an error that is neither
TypeError nor ValueError (a sensor driver's object gone bad) escapes the sample conversion inside ``step``.
"""

from __future__ import annotations

import math

import pytest

from control.angles import wrap_pi
from control.arx import TABLE4_THETA, ArxPlant, paper_fs_zoh
from control.autopilot import Autopilot, AutopilotConfig, paper_sec52_config


class BadSample:
    """A yaw sample that cannot be read."""

    def __float__(self) -> float:
        raise ArithmeticError("sensor gone")


def _run(ap: Autopilot, n: int) -> ArxPlant:
    """n steps on the paper's plant F(z) in manual mode at a moving command (so that θ̂ has something to learn)."""
    plant = ArxPlant(paper_fs_zoh(ap.dt_s))
    for k in range(n):
        ap.set_manual(0.004 * math.sin(0.3 * k))
        plant.step(ap.step(plant.yaw_rad).u_m)
    return plant


def test_the_recommended_preset_is_its_documentation() -> None:
    """p = 50, Δu blocks of 1, 2, 4, 8 and 15 steps, P(0) = 1e9 I; the rest the paper's; overrides apply."""
    rec, paper = AutopilotConfig.recommended(), AutopilotConfig.paper()
    assert (rec.horizon, rec.blocks, rec.p0) == (50, (1, 2, 4, 8, 15), 1e9)
    assert rec.mpc_settings().blocks == (1, 2, 4, 8, 15)
    assert (rec.order, rec.weights, rec.u_max_m, rec.du_max_m, rec.forgetting) == (
        paper.order, paper.weights, paper.u_max_m, paper.du_max_m, paper.forgetting)
    assert AutopilotConfig.recommended(horizon=60).horizon == 60


def test_set_mode_refuses_an_unknown_mode_with_the_modes_named() -> None:
    ap = Autopilot()
    with pytest.raises(ValueError) as err:
        ap.set_mode("cruise")  # type: ignore[arg-type]
    assert str(err.value) == "mode must be one of ('auto', 'manual', 'off'), got 'cruise'"
    assert ap.mode == AutopilotConfig().mode


def test_set_manual_takes_the_bound_inclusive_and_refuses_bools_strings_and_beyond() -> None:
    ap = Autopilot()
    u_max = ap.config.u_max_m
    for u in (u_max, -u_max, 0, 0.001):
        ap.set_manual(u)
        assert ap.manual_u_m == float(u) and ap.mode == "manual"
    for bad in (False, True, "0.001", math.nan, math.inf, u_max * (1 + 1e-12), -u_max * (1 + 1e-12)):
        with pytest.raises(ValueError) as err:
            ap.set_manual(bad)  # type: ignore[arg-type]
        assert str(err.value) == f"manual command must satisfy |u| <= {u_max} m, got {bad!r}"
    assert ap.manual_u_m == 0.001


def test_configure_estimator_refuses_bad_orders_and_forgetting_with_their_messages() -> None:
    ap = Autopilot()
    for bad in (0, -1, True, False, 1.5, "2"):
        with pytest.raises(ValueError) as err:
            ap.configure_estimator(order=bad)  # type: ignore[arg-type]
        assert str(err.value) == f"order must be an int >= 1, got {bad!r}"
    with pytest.raises(ValueError) as err:
        ap.configure_estimator(order=11)
    assert str(err.value) == "order must be <= 10, got 11"
    for bad in (0.0, -0.5, 1.0 + 1e-12, 1.5, 2.0, "0.9"):
        with pytest.raises(ValueError) as err:
            ap.configure_estimator(forgetting=bad)  # type: ignore[arg-type]
        assert str(err.value) == f"forgetting factor must lie in (0, 1], got {bad!r}"
    assert (ap.order, ap.forgetting) == (5, 1.0)                 # nothing changed
    for order in (1, 10, 5):
        ap.configure_estimator(order=order)
        assert ap.order == order and len(ap.theta) == 2 * order
    for lam in (1e-9, 0.5, 1.0):
        ap.configure_estimator(forgetting=lam)
        assert ap.forgetting == lam


@pytest.mark.parametrize("adapting", [True, False])
def test_a_new_order_keeps_adapting_forgetting_and_the_past(adapting: bool) -> None:
    """The new estimator adapts (or not) as the old one did, with its λ; the new history is the old one, cut to
    the new order or padded with its oldest value (ArxHistory.fill)."""
    ap = Autopilot()
    ap.configure_estimator(adapting=adapting, forgetting=0.99)
    assert ap.adapting is adapting
    _run(ap, 12)
    y_old, u_old = ap.past
    ap.configure_estimator(order=2)
    assert ap.adapting is adapting and ap.forgetting == 0.99
    assert ap.past == (y_old[:2], u_old[:2])
    ap.configure_estimator(order=7)
    assert ap.past == ((*y_old[:2], *[y_old[1]] * 5), (*u_old[:2], *[u_old[1]] * 5))


def test_configure_estimator_switches_adapting_both_ways() -> None:
    ap = Autopilot()
    for value in (False, True, False):
        ap.configure_estimator(adapting=value)
        assert ap.adapting is value


@pytest.mark.parametrize("seen", [1, 2, 8])
def test_after_a_new_order_the_estimator_does_not_learn_for_order_steps(seen: int) -> None:
    """After samples were seen, a new order n is followed by n steps whose Ψ holds carried-over (or padded)
    values: θ̂ stays at θ(0) of the new estimator through them, and learns at the next one; the MPC goes on."""
    ap = Autopilot(AutopilotConfig.paper(mode="auto"))
    plant = _run(ap, seen)
    ap.set_mode("auto")
    ap.configure_estimator(order=2)
    theta0 = ap.theta
    for k in range(3):
        step = ap.step(plant.yaw_rad + 0.01 * (k + 1))
        plant.step(step.u_m)
        assert step.mpc.status == "solved"
        if k < 2:
            assert ap.theta == theta0, k
    assert ap.theta != theta0


def test_a_step_that_raises_before_any_sample_holds_zero_and_pushes_rest() -> None:
    ap = Autopilot(AutopilotConfig.paper(mode="auto"), ref_yaw_rad=0.5)
    step = ap.step(BadSample())  # type: ignore[arg-type]
    assert (step.u_m, step.mode, step.ref_yaw_rad) == (0.0, "auto", 0.5)
    m = step.mpc
    assert (m.status, m.solve_us, m.iters, m.cost, m.horizon_u_m, m.horizon_yaw_rad) == (
        "held", None, None, None, (), ())
    assert m.notice == "control step failed: ArithmeticError: sensor gone"
    assert step.estimate.order == 5 and step.estimate.a == step.estimate.b == (0.0,) * 5
    assert ap.past == ((0.0,) * 5, (0.0,) * 5)


def test_a_step_that_raises_after_samples_holds_u_and_pushes_the_last_yaw() -> None:
    """The history stays in step (the last finite yaw and the held command enter it), the report names the
    exception, and the estimator does not learn from the next `order` regressors that hold the substitute."""
    ap = Autopilot(AutopilotConfig.paper(mode="manual"), ref_yaw_rad=-1.0)
    _run(ap, 10)
    ap.set_mode("manual")
    y_before, u_before = ap.past
    u_held = ap.u_m
    step = ap.step(BadSample())  # type: ignore[arg-type]
    assert (step.u_m, step.mode, step.ref_yaw_rad) == (u_held, "manual", -1.0)
    assert step.mpc.notice == "control step failed: ArithmeticError: sensor gone"
    assert step.estimate.order == 5 and len(step.estimate.b) == 5
    y_after, u_after = ap.past
    assert y_after == (y_before[0], *y_before[:-1]) and u_after == (u_held, *u_before[:-1])
    theta = ap.theta
    for k in range(5):
        ap.step(y_before[0] + 0.01 * k)
        assert ap.theta == theta, k


def test_a_refused_argument_changes_nothing() -> None:
    """All arguments are validated before anything changes: a new order with a bad λ leaves the order."""
    ap = Autopilot()
    _run(ap, 6)
    theta, past = ap.theta, ap.past
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="forgetting factor must lie in"):
            ap.configure_estimator(order=3, forgetting=bad)
        assert (ap.order, ap.forgetting, ap.theta, ap.past) == (5, 1.0, theta, past)


def test_configuring_keeps_the_estimate_unless_reset() -> None:
    ap = Autopilot()
    theta0 = ap.theta
    _run(ap, 20)
    learnt = ap.theta
    assert learnt != theta0
    ap.configure_estimator(forgetting=0.99)
    ap.configure_estimator(adapting=True)
    assert ap.theta == learnt
    ap.configure_estimator(reset=True)
    assert ap.theta == theta0


def test_the_estimate_report_is_theta_and_the_a_priori_prediction() -> None:
    """a = -θ̂[:n], b = θ̂[n:], and the prediction of y(k) is θ̂(k-1)·Ψ(k) (Eq. 27) from the estimate and the
    history before the step, wrapped; its error is y(k) minus it; `adapting` is the estimator's."""
    ap = Autopilot()
    plant = _run(ap, 15)
    for _ in range(3):
        theta, (y_past, u_past) = ap.theta, ap.past
        pred = sum(t * v for t, v in zip(theta, (*y_past, *u_past), strict=True))
        yaw = plant.yaw_rad
        step = ap.step(yaw + 4.0 * math.pi)                    # unwrapped against the last sample: yaw
        plant.step(step.u_m)
        est = step.estimate
        assert est.order == 5 and est.adapting is True
        assert est.a == tuple(-v for v in ap.theta[:5]) and est.b == ap.theta[5:]
        assert est.pred_yaw_rad == pytest.approx(math.remainder(pred, 2.0 * math.pi), abs=1e-12)
        assert est.err_rad == pytest.approx(yaw - pred, abs=1e-12)


def test_the_configuration_refuses_bad_values_with_their_messages() -> None:
    for dt in (0.0, -0.1, math.inf, math.nan):
        with pytest.raises(ValueError) as err:
            AutopilotConfig(dt_s=dt)
        assert str(err.value) == f"dt_s must be finite and > 0, got {dt}"
    with pytest.raises(ValueError) as err:
        AutopilotConfig(mode="cruise")  # type: ignore[arg-type]
    assert str(err.value) == "mode must be one of ('auto', 'manual', 'off'), got 'cruise'"
    with pytest.raises(ValueError) as err:
        AutopilotConfig(weights=(1.0, 0.1))  # type: ignore[arg-type]
    assert str(err.value) == "weights must be an MpcWeights"
    assert AutopilotConfig(dt_s=1e-3).dt_s == 1e-3


def test_the_configuration_passes_every_field_on() -> None:
    cfg = AutopilotConfig(s1_rad=3.0, s2_m=0.02, u_max_m=0.004, du_max_m=0.0002, terminal_weight=0.5,
                          forgetting=0.98, order=3, p0=10.0, adapting=False)
    m = cfg.mpc_settings()
    assert (m.horizon, m.s1_rad, m.s2_m, m.u_max_m, m.du_max_m, m.blocks, m.terminal_weight, m.backend) == (
        cfg.horizon, 3.0, 0.02, 0.004, 0.0002, cfg.blocks, 0.5, cfg.backend)
    r = cfg.rls_settings()
    assert (r.order, r.p0, r.forgetting) == (3, 10.0, 0.98)
    ap = Autopilot(cfg)
    assert (ap.adapting, ap.forgetting, ap.order, ap.ref_yaw_rad) == (False, 0.98, 3, 0.0)


def test_the_reference_refuses_what_is_not_a_finite_number() -> None:
    ap = Autopilot(ref_yaw_rad=0.25)
    for bad in (True, "0.5", None, math.nan, -math.inf):
        with pytest.raises(ValueError) as err:
            ap.set_reference(bad)  # type: ignore[arg-type]
        assert str(err.value) == f"reference must be a finite angle in rad, got {bad!r}"
    assert ap.ref_yaw_rad == 0.25


def test_the_first_sample_fills_the_history_as_rest_and_is_not_learnt_from() -> None:
    ap = Autopilot(AutopilotConfig.paper(mode="off"))
    theta0 = ap.theta
    ap.step(0.3)
    assert ap.past == ((0.3,) * 5, (0.0,) * 5)
    for k in range(4):
        ap.step(0.3 + 0.01 * k)
        assert ap.theta == theta0, k


def test_a_non_finite_sample_holds_and_enters_the_history_as_the_prediction() -> None:
    """In auto mode a NaN sample holds u(k-1) with the documented report, and the history gets θ̂·Ψ (Eq. 27,
    computed here from the estimate and the history before the step), not the last yaw."""
    ap = Autopilot(AutopilotConfig.paper(mode="auto"), ref_yaw_rad=0.4)
    plant = _run(ap, 15)
    ap.set_mode("auto")
    for _ in range(3):
        plant.step(ap.step(plant.yaw_rad).u_m)
    theta, (y_past, u_past) = ap.theta, ap.past
    pred = sum(t * v for t, v in zip(theta, (*y_past, *u_past), strict=True))
    u_prev = ap.u_m
    step = ap.step(math.nan)
    assert step.u_m == u_prev
    m = step.mpc
    assert (m.status, m.solve_us, m.iters, m.cost, m.horizon_u_m, m.horizon_yaw_rad, m.notice) == (
        "held", None, None, None, (), (), "non-finite yaw sample")
    assert ap.past[0][0] == pytest.approx(pred, abs=1e-12) and ap.past[0][0] != y_past[0]


def test_a_solved_step_reports_its_prediction_wrapped_and_manual_steps_report_off() -> None:
    """Near ±π the predicted headings of a solved step lie in (-π, π] (wrapped, some near -π or π, not all
    π); in manual and off mode the MPC report is the "off" one."""
    ap = Autopilot(AutopilotConfig.paper(mode="auto"), ref_yaw_rad=math.pi - 0.05)
    plant = _run(ap, 15)
    ap.set_mode("auto")
    for _ in range(3):
        step = ap.step(plant.yaw_rad + 3.0)
        plant.step(step.u_m)
    m = step.mpc
    assert m.status == "solved" and len(m.horizon_yaw_rad) == ap.config.horizon
    assert all(-math.pi < v <= math.pi for v in m.horizon_yaw_rad)
    assert len(set(m.horizon_yaw_rad)) > 1
    for mode in ("manual", "off"):
        ap.set_mode(mode)  # type: ignore[arg-type]
        m = ap.step(plant.yaw_rad + 3.0).mpc
        assert (m.status, m.horizon_u_m, m.horizon_yaw_rad, m.notice) == ("off", (), (), None)


def test_a_prediction_of_exactly_minus_pi_is_reported_as_pi() -> None:
    """The reported predictions are wrapped as ``wrap_pi`` wraps, into (-π, π]: a predicted heading of -π (the
    float nearest it) is reported as π. With b = 0 (θ = [-a₁, b₁] = [1, 0], not adapting) the input moves
    nothing, G = 0, and Eq. (29) predicts y(k+i) = y(k) exactly: the first sample, -π, is predicted."""
    ap = Autopilot(AutopilotConfig.paper(order=1, theta0=(1.0, 0.0), adapting=False))
    m = ap.step(-math.pi).mpc
    assert ap.theta == (1.0, 0.0) and m.status == "solved" and m.notice is None
    assert m.horizon_yaw_rad == (math.pi,) * ap.config.horizon == tuple(
        wrap_pi(-math.pi) for _ in range(ap.config.horizon))


def test_the_sec52_start_is_the_paper_with_table_4() -> None:
    cfg = paper_sec52_config(horizon=7)
    assert cfg == AutopilotConfig.paper(theta0=TABLE4_THETA, horizon=7)
    assert cfg.theta0 == TABLE4_THETA and cfg.horizon == 7 and cfg.p0 == AutopilotConfig.paper().p0
