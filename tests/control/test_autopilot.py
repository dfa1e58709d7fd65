"""The autopilot: modes, settings applied at the next step, reference rule, guards, closed-loop bounds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.arx import TABLE4_THETA, ArxHistory, ArxPlant, paper_fs_zoh
from control.autopilot import Autopilot, AutopilotConfig
from control.mpc import BACKENDS, MpcWeights

U_MAX, DU_MAX = 0.005, 1e-4
PLANT = paper_fs_zoh()
EXACT = tuple(PLANT.theta.tolist())


def _run(ap: Autopilot, plant: ArxPlant, n: int) -> list:
    out = []
    for _ in range(n):
        s = ap.step(plant.yaw_rad)
        plant.step(s.u_m)
        out.append(s)
    return out


def _run_tracking(ap: Autopilot, plant: ArxPlant, n: int) -> tuple[list, np.ndarray]:
    """``_run`` plus the plant's own yaw after each step: tracking is judged by the plant, not by the
    estimator's prediction (which a wrong estimate could make agree with the reference)."""
    out, yaw = [], []
    for _ in range(n):
        s = ap.step(plant.yaw_rad)
        plant.step(s.u_m)
        out.append(s)
        yaw.append(plant.yaw_rad)
    return out, np.asarray(yaw)


def _assert_bounds(steps: list, u0: float = 0.0) -> None:
    u = np.array([u0] + [s.u_m for s in steps])
    assert np.max(np.abs(u)) <= U_MAX
    assert np.max(np.abs(np.diff(u))) <= DU_MAX * (1 + 1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_closed_loop_30deg_step_respects_bounds_and_tracks(backend: str) -> None:
    ap = Autopilot(AutopilotConfig.paper(theta0=EXACT, backend=backend), ref_yaw_rad=math.radians(30))
    steps, plant_yaw = _run_tracking(ap, ArxPlant(PLANT), 1500)
    _assert_bounds(steps)
    assert all(s.mpc.status == "solved" for s in steps)
    yaw = np.degrees(plant_yaw[-50:])
    assert np.all(np.abs(yaw - 30.0) < 1.0)
    s = steps[-1]
    assert len(s.mpc.horizon_u_m) == 5 and len(s.mpc.horizon_yaw_rad) == 5
    assert s.mpc.cost is not None and s.mpc.iters is not None and s.mpc.solve_us is not None
    assert s.estimate.order == 5 and len(s.estimate.a) == 5 and s.estimate.cov_trace > 0


def test_recommended_preset_closed_loop() -> None:
    ap = Autopilot(AutopilotConfig.recommended(theta0=EXACT), ref_yaw_rad=math.radians(30))
    steps, plant_yaw = _run_tracking(ap, ArxPlant(PLANT), 600)
    _assert_bounds(steps)
    assert len(steps[-1].mpc.horizon_u_m) == 50
    yaw = np.degrees(plant_yaw[-50:])
    assert np.all(np.abs(yaw - 30.0) < 1.0)


def test_weight_change_applies_at_next_step_without_new_solver() -> None:
    cfg = AutopilotConfig.paper(theta0=EXACT)
    a, b = Autopilot(cfg, math.radians(0.5)), Autopilot(cfg, math.radians(0.5))
    pa, pb = ArxPlant(PLANT), ArxPlant(PLANT)
    for _ in range(30):
        sa, sb = a.step(pa.yaw_rad), b.step(pb.yaw_rad)
        assert sa.u_m == sb.u_m
        pa.step(sa.u_m)
        pb.step(sb.u_m)
    solver = a._mpc._backend
    a.set_weights(1.0, 5.0)
    assert a.weights == MpcWeights(1.0, 5.0)
    sa, sb = a.step(pa.yaw_rad), b.step(pb.yaw_rad)
    assert abs(sb.u_m - sb.mpc.horizon_u_m[0]) < 1e-15 and abs(sb.u_m) < 0.9 * U_MAX   # not saturated
    assert abs(sa.u_m - sb.u_m) > 1e-7
    assert a._mpc._backend is solver
    with pytest.raises(ValueError):
        a.set_weights(-1.0, 0.1)
    with pytest.raises(ValueError):
        a.set_weights(0.0, 0.0)
    assert a.weights == MpcWeights(1.0, 5.0)


def test_manual_slews_at_rate_limit_and_off_holds() -> None:
    ap = Autopilot(AutopilotConfig.paper(theta0=EXACT))
    plant = ArxPlant(PLANT)
    ap.set_manual(0.00125)
    assert ap.mode == "manual" and ap.manual_u_m == 0.00125
    steps = _run(ap, plant, 20)
    u = [s.u_m for s in steps]
    np.testing.assert_allclose(u[:12], np.arange(1, 13) * 1e-4, rtol=1e-12)
    assert u[12:] == [0.00125] * 8
    assert all(s.mpc.status == "off" and s.mode == "manual" for s in steps)
    ap.set_mode("off")
    steps = _run(ap, plant, 5)
    assert [s.u_m for s in steps] == [0.00125] * 5
    assert steps[-1].mode == "off"
    with pytest.raises(ValueError):
        ap.set_manual(0.0051)
    with pytest.raises(ValueError):
        ap.set_manual(math.nan)
    with pytest.raises(ValueError):
        ap.set_mode("cruise")  # type: ignore[arg-type]
    assert ap.mode == "off"
    # back to auto: the first move is counted against the last applied command
    ap.set_mode("auto")
    s = ap.step(plant.yaw_rad)
    assert abs(s.u_m - 0.00125) <= DU_MAX * (1 + 1e-12) and s.mpc.status == "solved"


def test_estimator_runs_with_mpc_off() -> None:
    """The paper's calibration phase: MPC off, the estimator learns from the applied commands."""
    ap = Autopilot(AutopilotConfig.paper(p0=1e9))
    plant = ArxPlant(PLANT)
    rng = np.random.default_rng(4)
    theta0 = np.array(ap.theta)
    errs = []
    for k in range(600):
        if k % 15 == 0:
            ap.set_manual(float(rng.uniform(-1.5e-3, 1.5e-3)))
        s = ap.step(plant.yaw_rad)
        plant.step(s.u_m)
        if s.estimate.err_rad is not None:
            errs.append(abs(s.estimate.err_rad))
        assert s.mpc.status == "off"
    assert not np.allclose(ap.theta, theta0)
    assert np.mean(errs[-100:]) < 0.1 * np.mean(errs[:50])


def test_non_finite_yaw_holds_and_is_skipped() -> None:
    ap = Autopilot(AutopilotConfig.paper(theta0=EXACT), ref_yaw_rad=0.3)
    plant = ArxPlant(PLANT)
    _run(ap, plant, 30)
    u_before = ap.u_m
    s = ap.step(math.nan)
    plant.step(s.u_m)
    assert s.u_m == u_before and s.mpc.status == "held" and s.mpc.notice
    assert s.estimate.skipped == 1
    theta = ap.theta
    steps = _run(ap, plant, 5)                 # Ψ holds the substitute: predict, do not learn
    assert all(st_.mpc.status == "solved" for st_ in steps)
    assert ap.theta == theta
    _run(ap, plant, 3)
    assert ap.theta != theta                   # learning resumes
    assert ap.step(plant.yaw_rad).estimate.skipped == 1
    # other numeric types are accepted; a non-number is a missing sample, never an exception
    assert ap.step(np.float32(plant.yaw_rad)).mpc.status == "solved"
    s = ap.step("north")  # type: ignore[arg-type]
    assert s.mpc.status == "held" and s.estimate.skipped == 2


def test_reference_is_wrapped_and_taken_nearest() -> None:
    ap = Autopilot(AutopilotConfig.paper(theta0=EXACT))
    ap.set_reference(3 * math.pi)
    assert ap.ref_yaw_rad == math.pi
    # exactly opposite: turn toward increasing yaw; b < 0 here, so u goes negative
    s = ap.step(0.0)
    assert s.ref_yaw_rad == math.pi and s.u_m < 0
    ap2 = Autopilot(AutopilotConfig.paper(theta0=EXACT), ref_yaw_rad=-math.pi + 0.01)
    assert ap2.step(0.0).u_m > 0
    # 10° -> 350° is a 20° turn to port (decreasing yaw: u > 0), from an unwrapped yaw of 10° + 720°
    ap3 = Autopilot(AutopilotConfig.paper(theta0=EXACT), ref_yaw_rad=math.radians(350))
    assert ap3.step(math.radians(10) + 4 * math.pi).u_m > 0
    with pytest.raises(ValueError):
        ap.set_reference(math.inf)


def test_configure_estimator_order_forgetting_adapting_reset() -> None:
    ap = Autopilot(AutopilotConfig.paper(theta0=TABLE4_THETA))
    plant = ArxPlant(PLANT)
    _run(ap, plant, 20)
    solver = ap._mpc._backend
    ap.configure_estimator(order=2, forgetting=0.99)
    assert ap.order == 2 and ap.forgetting == 0.99
    steps = _run(ap, plant, 10)
    assert steps[-1].estimate.order == 2 and len(steps[-1].estimate.b) == 2
    assert steps[-1].mpc.status == "solved"
    assert ap._mpc._backend is solver
    ap.configure_estimator(adapting=False)
    th = ap.theta
    _run(ap, plant, 5)
    assert ap.theta == th and not ap.adapting
    ap.configure_estimator(order=5, reset=True, adapting=True)
    assert ap.theta == TABLE4_THETA
    for bad in ({"order": 0}, {"forgetting": 0.0}, {"forgetting": 1.5}):
        with pytest.raises(ValueError):
            ap.configure_estimator(**bad)  # type: ignore[arg-type]
    assert ap.order == 5


def test_presets() -> None:
    p = AutopilotConfig.paper()
    assert (p.order, p.horizon, p.weights, p.s1_rad, p.s2_m) == (5, 5, MpcWeights(1.0, 0.1), 2 * math.pi, 0.01)
    assert (p.u_max_m, p.du_max_m, p.forgetting, p.p0, p.theta0, p.backend) == (
        0.005, 1e-4, 1.0, 1000.0, None, "daqp")
    assert p.blocks is None and p.terminal_weight == 0.0
    r = AutopilotConfig.recommended()
    assert r.horizon == 50 and r.blocks is not None and sum(r.blocks) <= r.horizon and r.backend == "daqp"
    assert r.p0 == 1e9 and r.weights == p.weights and (r.u_max_m, r.du_max_m) == (p.u_max_m, p.du_max_m)
    assert AutopilotConfig.paper(order=2).order == 2
    assert dataclasses.replace(r, backend="osqp").backend == "osqp"
    with pytest.raises(ValueError):
        AutopilotConfig.paper(horizon=0)
    with pytest.raises(ValueError):
        AutopilotConfig.paper(mode="fast")  # type: ignore[arg-type]


@settings(max_examples=25, deadline=None)
@given(
    w1=st.floats(0.01, 10.0), w2=st.floats(0.0, 5.0),
    ref_deg=st.floats(-360.0, 360.0),
    manual_mm=st.floats(-5.0, 5.0),
    switch=st.integers(0, 40),
    backend=st.sampled_from(BACKENDS),
)
def test_closed_loop_never_violates_bounds(w1: float, w2: float, ref_deg: float, manual_mm: float,
                                           switch: int, backend: str) -> None:
    ap = Autopilot(AutopilotConfig.paper(theta0=EXACT, weights=MpcWeights(w1, w2), backend=backend),
                   ref_yaw_rad=math.radians(ref_deg))
    plant = ArxPlant(PLANT, y0_rad=0.2)
    steps = _run(ap, plant, switch)
    ap.set_manual(manual_mm * 1e-3)
    steps += _run(ap, plant, 10)
    ap.set_mode("auto")
    steps += _run(ap, plant, 40)
    _assert_bounds(steps)


def test_reports_are_frozen_dataclasses() -> None:
    """The reports fill their slots through the slot descriptors (a faster __init__): still frozen dataclasses
    with every field set, equal to themselves rebuilt by ``dataclasses.replace``."""
    from control.autopilot import EstimateReport, MpcReport, PilotStep

    ap = Autopilot(AutopilotConfig.paper(theta0=EXACT), ref_yaw_rad=0.2)
    s = ap.step(0.0)
    for rep in (s, s.estimate, s.mpc):
        assert dataclasses.is_dataclass(rep)
        values = {f.name: getattr(rep, f.name) for f in dataclasses.fields(rep)}
        assert dataclasses.replace(rep) == rep and type(rep)(**values) == rep
        assert hash(rep) == hash(type(rep)(**values))
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(rep, dataclasses.fields(rep)[0].name, None)
    e = EstimateReport(2, (0.1, 0.2), (0.3, 0.4), 0.5, 0.6, 7.0, False, 8, 9, "n", 10)
    assert (e.order, e.a, e.b, e.pred_yaw_rad, e.err_rad, e.cov_trace, e.adapting, e.skipped, e.resets,
            e.notice, e.theta_resets) == (2, (0.1, 0.2), (0.3, 0.4), 0.5, 0.6, 7.0, False, 8, 9, "n", 10)
    assert EstimateReport(2, (0.1,), (0.2,), None, None, 1.0, True, 0, 0, None).theta_resets == 0
    m = MpcReport("held", 1.0, 2, 3.0, (4.0,), (5.0,), "n")
    assert (m.status, m.solve_us, m.iters, m.cost, m.horizon_u_m, m.horizon_yaw_rad, m.notice) == (
        "held", 1.0, 2, 3.0, (4.0,), (5.0,), "n")
    p = PilotStep(1e-3, "off", 0.1, e, m)
    assert (p.u_m, p.mode, p.ref_yaw_rad, p.estimate, p.mpc) == (1e-3, "off", 0.1, e, m)
    assert "EstimateReport(order=2" in repr(e)


@pytest.mark.parametrize("backend", BACKENDS)
def test_absurd_parameters_hold_with_a_notice(backend: str) -> None:
    """θ of Table 4 × 1e40 (DAQP used to raise ZeroDivisionError out of the step): every step holds u(k-1)
    with the reason, for every backend; the autopilot goes on."""
    theta0 = tuple(v * 1e40 for v in TABLE4_THETA)
    ap = Autopilot(AutopilotConfig.paper(theta0=theta0, backend=backend, adapting=False), ref_yaw_rad=0.5)
    for k in range(5):
        s = ap.step(0.01 * k)
        assert s.u_m == 0.0 and s.mpc.status == "held" and s.mpc.notice, s.mpc
    ap.configure_estimator(order=2)                    # a sane estimate again: it solves
    steps = [ap.step(0.05) for _ in range(4)]
    assert steps[-1].mpc.status == "solved"


def test_an_exception_anywhere_in_the_step_holds_with_a_notice() -> None:
    """A fault planted in the autopilot's own state (a history of the wrong order) makes the step raise inside;
    the step holds u(k-1) with the exception named, and the autopilot recovers once the state is sound."""
    ap = Autopilot(AutopilotConfig.paper(theta0=EXACT), ref_yaw_rad=0.3)
    plant = ArxPlant(PLANT)
    _run(ap, plant, 10)
    u_before = ap.u_m
    good = ap._hist
    ap._hist = ArxHistory(1)                           # Ψ of length 2 against θ̂ of length 10
    s = ap.step(plant.yaw_rad)
    assert s.u_m == u_before and s.mpc.status == "held"
    assert s.mpc.notice is not None and s.mpc.notice.startswith("control step failed: ")
    ap._hist = good
    steps = _run(ap, plant, 8)
    assert steps[-1].mpc.status == "solved"


def test_non_finite_estimate_is_reset_to_theta0_with_an_event() -> None:
    """θ̂ not finite (however it came about) made every prediction non-finite, every sample skipped and the MPC
    hold until an operator reset it. Now the next update resets θ̂ to θ(0), counts it and says so."""
    ap = Autopilot(AutopilotConfig.paper(theta0=EXACT), ref_yaw_rad=0.3)
    plant = ArxPlant(PLANT)
    _run(ap, plant, 10)
    ap._est.theta[3] = math.nan                        # the planted fault
    s = ap.step(plant.yaw_rad)
    plant.step(s.u_m)
    assert s.estimate.theta_resets == 1 and s.estimate.notice and "θ(0)" in s.estimate.notice
    assert ap.theta == EXACT and s.mpc.status == "solved"
    assert s.estimate.skipped == 0 and s.estimate.resets == 0
    steps = _run(ap, plant, 20)
    assert all(st_.mpc.status == "solved" for st_ in steps) and steps[-1].estimate.theta_resets == 1
