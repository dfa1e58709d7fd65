"""control.cost_meter: the live figures of a setting match the offline ones of the same history."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control.cost_meter import CostMeter
from control.energy import inner_mass_work_j


def _history(n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.clip(np.cumsum(rng.uniform(-1e-4, 1e-4, n)), -5e-3, 5e-3)


def test_energy_since_the_start_is_eq44_of_the_command_history() -> None:
    u = _history(500)
    m = CostMeter(0.1, 5e-3, 1e-4)
    for v in u:
        m.step(0.0, float(v))
    assert m.energy_j == pytest.approx(inner_mass_work_j(u), rel=1e-12)
    assert m.energy_window_j == pytest.approx(inner_mass_work_j(u), rel=1e-12)   # 50 s < 60 s


def test_the_window_holds_the_last_60_s_and_a_restart_keeps_the_two_older_commands() -> None:
    u = _history(2000)
    m = CostMeter(0.1, 5e-3, 1e-4, window_s=60.0)
    for v in u[:1500]:
        m.step(0.0, float(v))
    assert m.energy_window_j == pytest.approx(inner_mass_work_j(u[1500 - 602:1500]), rel=1e-9)
    m.restart(150.0)
    assert (m.energy_j, m.energy_window_j, m.rms_err_rad, m.limit_s, m.since_t_s) == (0.0, 0.0, None, 0.0, 150.0)
    for v in u[1500:]:
        m.step(0.0, float(v))
    # the first term of the new setting ends at its first command: the two before come from the old one
    assert m.energy_j == pytest.approx(inner_mass_work_j(u[1498:]), rel=1e-12)


def test_rms_error_and_time_at_the_limits() -> None:
    m = CostMeter(0.1, 5e-3, 1e-4)
    errs = [0.1, -0.2, math.nan, 0.3]
    us = [1e-4, 2e-4, 2.5e-4, 5e-3]   # rate limit twice (0 -> 1e-4 has no previous command: not counted)
    for e, v in zip(errs, us, strict=True):
        m.step(e, v)
    assert m.rms_err_rad == pytest.approx(math.sqrt((0.01 + 0.04 + 0.09) / 3))
    assert m.limit_s == pytest.approx(0.2)   # 1e-4 -> 2e-4 (rate), 2.5e-4 -> 5e-3 (rate and bound)


def test_bad_construction_is_refused() -> None:
    with pytest.raises(ValueError):
        CostMeter(0.0, 5e-3, 1e-4)


# --- survivors of mutmut on control/cost_meter.py ------------------------------------------------------------

def test_every_parameter_must_be_positive_and_small_ones_are_fine() -> None:
    good = {"dt_s": 0.1, "u_max_m": 0.005, "du_max_m": 1e-4, "window_s": 60.0, "glider_mass_kg": 49.193,
            "inner_mass_kg": 11.0}
    for name in good:
        for bad in (0.0, -1.0):
            with pytest.raises(ValueError) as err:
                CostMeter(**{**good, name: bad})
            assert str(err.value) == "dt_s, bounds, window and masses must be > 0"
    small = CostMeter(0.1, 0.005, 1e-4, window_s=0.5, glider_mass_kg=0.5, inner_mass_kg=0.25)
    assert small.since_t_s == 0.0 and small.energy_j == 0.0 and small.rms_err_rad is None


def test_a_command_within_limit_rel_of_a_bound_counts_as_at_it_inclusive() -> None:
    """|u| >= u_max (1 - LIMIT_REL) or |Δu| >= du_max (1 - LIMIT_REL) is a step at a bound: at exactly that
    value too; a little further inside is not."""
    from control.cost_meter import LIMIT_REL

    u_max, du_max = 0.005, 1e-4
    for u in (u_max * (1 - LIMIT_REL), -u_max * (1 - LIMIT_REL), u_max * (1 - 0.5 * LIMIT_REL)):
        m = CostMeter(0.1, u_max, du_max)
        m.step(0.0, u)
        assert m.limit_steps == 1, u
    m = CostMeter(0.1, u_max, du_max)
    m.step(0.0, u_max * (1 - 2 * LIMIT_REL))
    assert m.limit_steps == 0
    for du in (du_max * (1 - LIMIT_REL), -du_max * (1 - LIMIT_REL)):
        m = CostMeter(0.1, u_max, du_max)
        m.step(0.0, 0.0)
        m.step(0.0, du)
        assert m.limit_steps == 1, du
    m.step(0.0, du + du_max * (1 - 2 * LIMIT_REL))             # a move a little inside the rate bound
    assert m.limit_steps == 1


def test_a_window_shorter_than_a_step_holds_the_last_term_and_the_default_is_60_s() -> None:
    u = _history(200)
    short = CostMeter(0.1, 0.005, 1e-4, window_s=0.02)          # rounds to 0 steps: one term
    default = CostMeter(1.0, 0.005, 1e-4)                        # 60 steps of 1 s
    for v in u:
        short.step(0.0, float(v))
        default.step(0.0, float(v))
    assert short.energy_window_j == pytest.approx(inner_mass_work_j(u[-3:], dt_s=0.1), rel=1e-12)
    assert default.energy_window_j == pytest.approx(inner_mass_work_j(u[-62:], dt_s=1.0), rel=1e-12)



def test_a_large_term_leaves_no_error_behind_after_the_next_re_sum() -> None:
    """``energy_window_j`` is a running sum (the term that leaves subtracted, the new one added); a term ~1e19
    times the others swallows them while it is in the window (double precision keeps 16 digits), and its
    subtraction cannot bring them back. The figure is re-summed exactly (``math.fsum``) at every ``window``-th
    term of the setting, so the error lasts fewer than ``window`` steps: here the large term (a step of 5 mm,
    the window's 5th term) leaves it exactly at the 10th, where the re-sum makes the figure Eq. (44) of the
    window's commands, and it stays so (wiggles of 1e-12 m). Without the re-sum the error stays for good."""
    win = 5                                                            # 0.5 s of 0.1 s steps
    u = [5e-3] * win + [0.0] + [1e-12 * (k % 2) for k in range(1, 40)]  # terms: 4 zeros, 5 mm², then tiny
    for restarted in (False, True):
        m = CostMeter(0.1, 5e-3, 1e-4, window_s=0.5)
        first = 0
        if restarted:          # the count starts again at a restart, whose first term ends at its first command
            for v in [-5e-3, 0.0, *u[:2]]:
                m.step(0.0, v)
            m.restart(1.0)
            first = 2
        for i, v in enumerate(u[first:], first):
            m.step(0.0, v)
            if i >= 1 + 2 * win:                                       # the 10th term on (term j ends at u[j+1])
                window = inner_mass_work_j(u[i - win - 1:i + 1])       # the last win terms: win + 2 commands
                assert window > 0.0 and m.energy_window_j == pytest.approx(window, rel=1e-12, abs=0.0), i
