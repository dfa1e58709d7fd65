"""sim.preview: the what-if preview reproduces the closed loop it predicts, and is honest about the plant."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from control.angles import unwrap_next
from control.arx import TABLE4_THETA, ArxModel, ArxPlant, paper_fs_zoh
from control.autopilot import Autopilot, AutopilotConfig
from control.energy import inner_mass_work_j
from sim.environment import Environment
from sim.linearize import trim
from sim.params import GliderParams
from sim.plant import SimulatedGlider
from sim.preview import Candidate, PreviewStart, SixDofStart, figures, preview, preview_many

DEG = math.pi / 180.0
EXACT = paper_fs_zoh()
EXACT_THETA = tuple(EXACT.theta.tolist())


def _loop(pilot: Autopilot, plant: ArxPlant, steps: int) -> tuple[list[float], list[float]]:
    ys, us = [], []
    for _ in range(steps):
        y = plant.yaw_rad
        u = pilot.step(y).u_m
        plant.step(u)
        ys.append(y)
        us.append(u)
    return ys, us


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "autopilot"])
@pytest.mark.parametrize("preset", ["paper", "recommended"])
def test_preview_on_the_exact_model_is_the_loop_that_follows(preset: str, fast: bool) -> None:
    """A frozen autopilot on the plant θ̂ describes exactly: the preview equals what the loop then does (by
    either path: the frozen-law fast one, or ``Autopilot.step`` itself)."""
    make = AutopilotConfig.paper if preset == "paper" else AutopilotConfig.recommended
    cfg = make(theta0=EXACT_THETA, adapting=False)
    pilot, plant = Autopilot(cfg, ref_yaw_rad=25 * DEG), ArxPlant(EXACT)
    ys, us = _loop(pilot, plant, 200)                       # mid-turn: a transient is under way
    start = PreviewStart(EXACT_THETA, tuple(math.remainder(y, 2 * math.pi) for y in ys), tuple(us), 25 * DEG,
                         cfg.weights)
    cand = Candidate(1.0, 0.4, -10 * DEG)
    pred = preview(cfg, start, cand, 30.0, fast=fast)
    pilot.set_weights(1.0, 0.4)
    pilot.set_reference(-10 * DEG)
    # the preview's t_s[0] is the first sample after now, y(k+1), and the command decided on it
    true_y, true_u = _loop(pilot, plant, 300)
    _assert_same_loop(pred, true_y, true_u, fast)
    assert not pred.figures.settle_s <= 5.0     # a 35° turn takes time (NaN: not settled within the span)
    assert pred.figures.rms_err_rad > 10 * DEG


def _assert_same_loop(pred, true_y: list[float], true_u: list[float], fast: bool) -> None:
    assert pred.primed
    assert pred.t_s[0] == pytest.approx(0.1) and pred.t_s.size == len(true_y)
    # equal up to the frame: the record is wrapped, so the preview's unwrapped frame may differ by 2π m
    frame = 2 * math.pi * round((pred.yaw_rad[0] - true_y[0]) / (2 * math.pi))
    np.testing.assert_allclose(pred.yaw_rad - frame, true_y, rtol=0, atol=1e-9)
    # Autopilot.step is the loop's own code (bit for bit but the frame); the fast path evaluates the same
    # equations in another order: its round-off grows with |y| (4e-12 m measured near π), docs/control.md
    np.testing.assert_allclose(pred.u_m, true_u, rtol=0, atol=1e-11 if fast else 1e-12)


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "autopilot"])
def test_a_record_that_crosses_pi_is_previewed_like_any_other(fast: bool) -> None:
    """The wrapped record crosses ±π inside the priming window (the turn from 170° to 195°)."""
    cfg = AutopilotConfig.recommended(theta0=EXACT_THETA, adapting=False)
    y0, ref = 170 * DEG, 195 * DEG
    pilot, plant = Autopilot(cfg, ref_yaw_rad=ref), ArxPlant(EXACT, y0_rad=y0)
    ys, us = [], []
    while not ys or ys[-1] <= math.pi:
        y, u = _loop(pilot, plant, 1)
        ys += y
        us += u
    y, u = _loop(pilot, plant, 20)   # 20 steps past π: the 64-step priming window holds the crossing
    ys, us = ys + y, us + u
    assert ys[-64] < math.pi < ys[-1]
    start = PreviewStart(EXACT_THETA, tuple(math.remainder(y, 2 * math.pi) for y in ys), tuple(us), ref,
                         cfg.weights)
    pred = preview(cfg, start, Candidate(1.0, 0.2), 20.0, fast=fast)
    pilot.set_weights(1.0, 0.2)
    _assert_same_loop(pred, *_loop(pilot, plant, 200), fast)


def test_a_glider_at_rest_on_its_reference_stays_there_and_costs_nothing() -> None:
    cfg = AutopilotConfig.paper(theta0=EXACT_THETA)
    start = PreviewStart(EXACT_THETA, (0.3,) * 40, (0.0,) * 40, 0.3, cfg.weights)
    pred = preview(cfg, start, Candidate(1.0, 0.1), 120.0)
    assert pred.steps_solved < 20                       # the fixed point is held, not solved 1200 times
    np.testing.assert_allclose(pred.yaw_rad, 0.3, atol=1e-12)
    np.testing.assert_allclose(pred.u_m, 0.0, atol=1e-15)
    f = pred.figures
    assert (f.settle_s, f.overshoot_rad, f.limit_s) == (0.0, 0.0, 0.0)
    assert f.rms_err_rad < 1e-12 and f.energy_j < 1e-20   # round-off of a QP solved near u = 0


def test_more_move_suppression_costs_less_energy_and_tracks_slower() -> None:
    """Table 5's trade-off, on the identified model: w2 up, energy down, settling slower."""
    cfg = AutopilotConfig.paper(theta0=EXACT_THETA)
    start = PreviewStart(EXACT_THETA, (0.0,) * 10, (0.0,) * 10, 0.0, cfg.weights)
    preds = preview_many(cfg, start, [Candidate(1.0, w2, 20 * DEG) for w2 in (0.05, 0.5, 5.0)], 60.0)
    energy = [p.figures.energy_j for p in preds]
    rms_err = [p.figures.rms_err_rad for p in preds]
    assert energy[0] > energy[1] > energy[2] > 0.0
    assert rms_err[0] < rms_err[1] < rms_err[2]


def test_only_the_ratio_of_the_weights_matters_and_repeats_are_shared() -> None:
    """Eqs. (30)-(32) scale as a whole: (1, 0.1) and (2, 0.2) are the same closed loop (to round-off)."""
    cfg = AutopilotConfig.recommended(theta0=EXACT_THETA)
    start = PreviewStart(EXACT_THETA, (0.0,) * 10, (0.0,) * 10, 0.0, cfg.weights)
    turn = 30 * DEG
    one, two = (preview(cfg, start, Candidate(w1, w2, turn), 60.0) for w1, w2 in ((1.0, 0.1), (2.0, 0.2)))
    np.testing.assert_allclose(two.yaw_rad, one.yaw_rad, rtol=0, atol=1e-9)
    np.testing.assert_allclose(two.u_m, one.u_m, rtol=0, atol=1e-12)
    other = preview(cfg, start, Candidate(1.0, 1.0, turn), 60.0)
    assert np.max(np.abs(other.yaw_rad - one.yaw_rad)) > 1e-3           # a different ratio is another loop
    assert other.figures.energy_j < 0.6 * one.figures.energy_j
    many = preview_many(cfg, start, [Candidate(1.0, 0.1, turn), Candidate(2.0, 0.2, turn),
                                     Candidate(1.0, 0.1, 0.0), Candidate(1.0, 1.0, turn)], 60.0)
    assert [p.steps_solved > 0 for p in many] == [True, False, True, True]
    assert many[1].candidate == Candidate(2.0, 0.2, turn) and np.array_equal(many[1].yaw_rad, many[0].yaw_rad)
    np.testing.assert_allclose(many[3].yaw_rad, other.yaw_rad, rtol=0, atol=0)


def test_figures_of_a_known_trajectory() -> None:
    cfg = AutopilotConfig.paper()
    t = 0.1 * np.arange(1, 11)
    # a step from 0 toward 1 rad: 0.5, 1.2 (0.2 past), then 1.0 for good; u ramps at the rate limit twice
    yaw = np.array([0.5, 1.2, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    u = np.array([1e-4, 2e-4, 2e-4, 2e-4, 2e-4, 2e-4, 2e-4, 2e-4, 2e-4, 2e-4])
    f = figures(t, yaw, u, 1.0, 0.0, 0.0, cfg, transient_s=0.3, settle_tol_rad=0.01)
    err = yaw - 1.0
    assert f.rms_err_rad == pytest.approx(math.sqrt(np.mean(err ** 2)))
    assert f.rms_err_after_rad == 0.0
    assert f.settle_s == pytest.approx(0.3)           # last outside at t = 0.2, plus one interval
    assert f.overshoot_rad == pytest.approx(0.2)
    assert f.limit_s == pytest.approx(0.2)
    assert f.energy_j == pytest.approx(inner_mass_work_j(np.r_[0.0, u]))


def test_bad_input_is_refused_clearly() -> None:
    cfg = AutopilotConfig.paper(theta0=EXACT_THETA)
    start = PreviewStart(EXACT_THETA, (0.0,), (0.0,), 0.0, cfg.weights)
    with pytest.raises(ValueError, match="w1"):
        Candidate(-1.0, 0.1)
    with pytest.raises(ValueError, match="both"):
        Candidate(0.0, 0.0)
    with pytest.raises(ValueError, match="span_s"):
        preview(cfg, start, Candidate(1.0, 0.1), 0.0)
    with pytest.raises(ValueError, match="SixDofStart"):
        preview(cfg, start, Candidate(1.0, 0.1), 1.0, plant="sixdof")
    with pytest.raises(ValueError, match="as many"):
        PreviewStart(EXACT_THETA, (0.0, 0.1), (0.0,), 0.0, cfg.weights)
    with pytest.raises(ValueError, match="even"):
        PreviewStart((1.0, 2.0, 3.0), (0.0,), (0.0,), 0.0, cfg.weights)
    with pytest.raises(ValueError, match="finite"):
        PreviewStart(EXACT_THETA, (math.nan,), (0.0,), 0.0, cfg.weights)


# --- honesty: the preview of the setting then applied against what the simulated glider does -----------------
HONEST_SPAN_S = 40.0


@pytest.fixture(scope="module")
def honesty() -> dict[str, object]:
    """A simulated glider steered like the vehicle (adapting RLS, the recommended preset, calm), after a
    20° turn and back to learn from; then 30° is previewed with w2 = 0.3 and then applied."""
    params = GliderParams()
    cfg = AutopilotConfig.recommended(theta0=TABLE4_THETA)
    glider = SimulatedGlider(params, Environment(), np.random.default_rng(0), trim(params, 4.9).copy())
    pilot = Autopilot(cfg, 0.0)
    ys: list[float] = []
    us: list[float] = []

    def step() -> tuple[float, float]:
        m = glider.measure()
        st = pilot.step(m.yaw_rad)
        glider.step(st.u_m)
        ys.append(m.yaw_rad)
        us.append(st.u_m)
        return m.yaw_rad, st.u_m

    pilot.set_reference(20 * DEG)
    for _ in range(400):
        step()
    pilot.set_reference(0.0)
    for _ in range(400):
        step()
    th = pilot.theta
    start = PreviewStart(th, tuple(ys[-300:]), tuple(us[-300:]), 0.0, pilot.weights)
    m = glider.measure()
    s6 = SixDofStart(m.buoyancy_n, m.depth_m, m.x_m, m.y_m)
    cand = Candidate(1.0, 0.3, 30 * DEG)
    preds = {plant: preview(cfg, start, cand, HONEST_SPAN_S, plant=plant, sixdof=s6, params=params)
             for plant in ("arx", "sixdof")}
    pilot.set_weights(1.0, 0.3)
    pilot.set_reference(30 * DEG)
    y_prev = ys[-1]
    actual_y, actual_u = [], []
    # the glider already holds u(k) of the last record: the next step measures y(k+1), as the preview's first
    for _ in range(round(HONEST_SPAN_S / cfg.dt_s)):
        y, u = step()
        y_prev = unwrap_next(y, y_prev)
        actual_y.append(y_prev)
        actual_u.append(u)
    return {"preds": preds, "y": np.array(actual_y), "u": np.array(actual_u), "start": start, "cfg": cfg,
            "sixdof": s6, "params": params}


def _honesty(h: dict[str, object], plant: str) -> tuple[float, float]:
    pred = h["preds"][plant]  # type: ignore[index]
    start, cfg = h["start"], h["cfg"]
    actual = figures(pred.t_s, h["y"], h["u"], pred.ref_yaw_rad, start.yaw_rad[-1], start.u_m[-1], cfg)
    rms_diff = float(np.sqrt(np.mean((pred.yaw_rad - h["y"]) ** 2)))
    return rms_diff, pred.figures.energy_j / actual.energy_j


def test_honesty_on_the_identified_model(honesty: dict[str, object]) -> None:
    """docs/operator.md, *Preview honesty*: measured 1.9° heading RMS difference, energy ratio 0.84."""
    rms_diff, energy_ratio = _honesty(honesty, "arx")
    assert rms_diff < 2.5 * DEG
    assert 0.6 < energy_ratio < 1.5


def test_honesty_on_the_six_dof_model_is_closer(honesty: dict[str, object]) -> None:
    """The six-DOF preview differs from the glider only by θ̂'s learning and the start's steady motion:
    measured 0.83°, energy ratio 0.97."""
    rms_six, ratio_six = _honesty(honesty, "sixdof")
    rms_arx, _ = _honesty(honesty, "arx")
    assert rms_six < 1.0 * DEG
    assert rms_six < rms_arx
    assert 0.85 < ratio_six < 1.15


# --- the fast path: the frozen law (control.mpc_law, sim.preview_kernel) is the autopilot's loop ---------------
def test_fast_preview_is_the_autopilot_loop(honesty: dict[str, object]) -> None:
    """On a learnt θ̂ and a recorded start (the honesty glider's), over 120 s with the input and rate limits
    binding for tens of seconds: the fast path's trajectories are ``Autopilot.step``'s to round-off, and so are
    its figures, the steps it solved (a start at rest: the fixed point) and the priming."""
    start, cfg = honesty["start"], honesty["cfg"]
    cands = [Candidate(1.0, 0.01, 30 * DEG), Candidate(1.0, 0.1, 30 * DEG), Candidate(0.5, 1.0, 30 * DEG),
             Candidate(1.0, 0.1, -60 * DEG), Candidate(1.0, 0.3)]
    fast = preview_many(cfg, start, cands, 120.0)
    slow = preview_many(cfg, start, cands, 120.0, fast=False)
    rest = PreviewStart(EXACT_THETA, (0.3,) * 40, (0.0,) * 40, 0.3, cfg.weights)   # an exact integrator
    fast.append(preview(cfg, rest, Candidate(1.0, 0.1), 120.0))
    slow.append(preview(cfg, rest, Candidate(1.0, 0.1), 120.0, fast=False))
    for f, s in zip(fast, slow, strict=True):
        np.testing.assert_allclose(f.yaw_rad, s.yaw_rad, rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.u_m, s.u_m, rtol=0, atol=1e-11)
        assert (f.steps_solved, f.primed, f.ref_yaw_rad) == (s.steps_solved, s.primed, s.ref_yaw_rad)
        for name in ("rms_err_rad", "rms_err_after_rad", "overshoot_rad", "energy_j", "limit_s"):
            assert getattr(f.figures, name) == pytest.approx(getattr(s.figures, name), rel=1e-6, abs=1e-12), name
    assert min(p.figures.limit_s for p in fast[:4]) >= 10.0        # saturated for 10 s or more
    assert fast[-1].steps_solved < 20                               # the fixed point, found alike


def test_fast_six_dof_preview_is_the_autopilot_loop(honesty: dict[str, object]) -> None:
    """The six-DOF preview with the frozen law in place of ``Autopilot.step`` (same SimulatedGlider): the same
    loop to round-off over 60 s of a saturated 30° turn."""
    start, cfg = honesty["start"], honesty["cfg"]
    kw = {"plant": "sixdof", "sixdof": honesty["sixdof"], "params": honesty["params"]}
    cand = Candidate(1.0, 0.05, 30 * DEG)
    fast = preview(cfg, start, cand, 60.0, **kw)
    slow = preview(cfg, start, cand, 60.0, fast=False, **kw)
    np.testing.assert_allclose(fast.yaw_rad, slow.yaw_rad, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.u_m, slow.u_m, rtol=0, atol=1e-11)
    assert fast.primed == slow.primed and fast.figures.limit_s >= 10.0
    assert fast.figures.energy_j == pytest.approx(slow.figures.energy_j, rel=1e-6)


@pytest.mark.parametrize("forgetting", [1.0, 0.98])
def test_the_estimator_would_not_move_in_a_preview_on_the_arx_model(honesty: dict[str, object],
                                                                   forgetting: float) -> None:
    """Why θ̂ may be frozen: on Eq. (23) with θ̂ itself, noise-free, the RLS prediction error (Eq. 26) is
    round-off, so Eq. (25) moves θ̂ by round-off only (λ < 1: P winds up and is reset by the guard, θ̂ stays);
    the adapting loop is the frozen one to round-off, through a saturated 30° turn."""
    th = honesty["start"].theta
    runs = {}
    for adapting in (True, False):
        cfg = AutopilotConfig.recommended(theta0=th, adapting=adapting, forgetting=forgetting)
        pilot, plant = Autopilot(cfg, 30 * DEG), ArxPlant(ArxModel.from_theta(th))
        ys, us = _loop(pilot, plant, 1200)
        runs[adapting] = (np.array(ys), np.array(us), np.array(pilot.theta), pilot.step(plant.yaw_rad).estimate)
    (y1, u1, th1, est), (y0, u0, th0, _) = runs[True], runs[False]
    np.testing.assert_array_equal(th0, th)                          # frozen: θ(0) as given
    assert np.max(np.abs(th1 - th0)) <= 1e-8
    assert abs(est.err_rad) <= 1e-12
    np.testing.assert_allclose(y1, y0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(u1, u0, rtol=0, atol=1e-11)
    assert np.count_nonzero(np.abs(np.diff(np.r_[0.0, u0])) >= 0.99e-4) >= 20     # the rate limit bound
    assert (est.resets >= 1) == (forgetting < 1.0)


def test_a_diverging_model_falls_back_to_the_autopilot() -> None:
    """Where the yaw jumps by more than π in a step (the autopilot unwraps it), the fast path declines and the
    setting is stepped by ``Autopilot.step`` itself: bit for bit the answer of ``fast=False``."""
    theta = (1.5, 0.0, 0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0, 0.0)   # a pole at 1.5 the bounded input cannot hold
    cfg = AutopilotConfig.recommended(theta0=theta)
    start = PreviewStart(theta, (0.01,) * 40, (0.0,) * 40, 0.0, cfg.weights)
    fast = preview(cfg, start, Candidate(1.0, 0.1), 20.0)
    slow = preview(cfg, start, Candidate(1.0, 0.1), 20.0, fast=False)
    assert np.max(np.abs(np.diff(slow.yaw_rad))) > 1e10              # it does diverge
    np.testing.assert_array_equal(fast.yaw_rad, slow.yaw_rad)
    np.testing.assert_array_equal(fast.u_m, slow.u_m)


@pytest.mark.parametrize("case", ["order 1", "bounds of metres"])
def test_a_setting_the_frozen_law_declines_is_previewed_by_the_autopilot(case: str) -> None:
    """Order 1 (the law's state has no u(k-1)) and bounds whose shift rounds apart (tests/control/
    test_mpc_law_mutants.py): the fast path declines and the answer is ``fast=False``'s bit for bit (the law's
    AssertionError escaped the preview, and the route would have answered 500)."""
    if case == "order 1":
        theta = (EXACT_THETA[0], EXACT_THETA[5])
        cfg = AutopilotConfig.paper(order=1, theta0=theta)
    else:
        theta = EXACT_THETA
        cfg = AutopilotConfig.paper(theta0=theta, u_max_m=1.3756658904315002, du_max_m=0.0002852297479905831,
                                    blocks=(1, 2, 2))
    start = PreviewStart(theta, (0.01,) * 40, (0.0,) * 40, 0.0, cfg.weights)
    fast = preview(cfg, start, Candidate(1.0, 0.1, 0.3), 20.0)
    slow = preview(cfg, start, Candidate(1.0, 0.1, 0.3), 20.0, fast=False)
    assert np.max(np.abs(slow.u_m)) > 0.0                           # it does steer
    np.testing.assert_array_equal(fast.yaw_rad, slow.yaw_rad)
    np.testing.assert_array_equal(fast.u_m, slow.u_m)


def test_fast_preview_with_the_osqp_backend_is_the_autopilot_loop(honesty: dict[str, object]) -> None:
    """The constrained steps go to whichever backend the vehicle runs: OSQP's answers are certified on the
    bounds given (``Mpc.solve_scaled`` sets the certificate's centres from them, as ``Mpc.build`` does)."""
    start = honesty["start"]
    cfg = dataclasses.replace(honesty["cfg"], backend="osqp")
    cand = Candidate(1.0, 0.05, 30 * DEG)
    fast = preview(cfg, start, cand, 40.0)
    slow = preview(cfg, start, cand, 40.0, fast=False)
    np.testing.assert_allclose(fast.yaw_rad, slow.yaw_rad, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.u_m, slow.u_m, rtol=0, atol=1e-11)
    assert fast.figures.limit_s >= 10.0
