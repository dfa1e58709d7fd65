"""Angle wrapping and the reference rule (control.angles)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from control.angles import nearest_equivalent, unwrap_next, wrap_pi

finite_angles = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@given(finite_angles)
def test_wrap_pi_range_and_equivalence(x: float) -> None:
    w = wrap_pi(x)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(x), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(x), abs=1e-9)
    assert wrap_pi(w) == w


@pytest.mark.parametrize(("x", "expected"), [
    (0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi), (-3 * math.pi, math.pi),
    (2 * math.pi, 0.0), (math.radians(350), math.radians(-10)), (-math.radians(190), math.radians(170)),
])
def test_wrap_pi_values(x: float, expected: float) -> None:
    assert wrap_pi(x) == pytest.approx(expected, abs=1e-12)


def test_wrap_pi_passes_nan_through() -> None:
    assert math.isnan(wrap_pi(math.nan))


def test_nearest_equivalent_short_way() -> None:
    # From 10° to 350° is a 20° turn to port, not 340° to starboard.
    r = nearest_equivalent(math.radians(350), math.radians(10))
    assert r == pytest.approx(math.radians(-10), abs=1e-12)
    # Unwrapped current yaw: the target is taken next to it, several turns away from zero.
    r = nearest_equivalent(math.radians(5), 4 * math.pi + math.radians(355))
    assert r == pytest.approx(4 * math.pi + math.radians(365), abs=1e-9)


def test_nearest_equivalent_exactly_opposite_turns_to_increasing_yaw() -> None:
    # Documented rule: a difference of exactly 180° turns toward increasing yaw (+π).
    assert nearest_equivalent(math.pi, 0.0) == math.pi
    assert nearest_equivalent(0.0, math.pi) == 2 * math.pi
    assert nearest_equivalent(-math.pi / 2, math.pi / 2) == pytest.approx(3 * math.pi / 2, abs=1e-15)


@given(finite_angles, st.floats(min_value=-1e3, max_value=1e3, allow_nan=False))
def test_nearest_equivalent_property(target: float, current: float) -> None:
    r = nearest_equivalent(target, current)
    assert -math.pi - 1e-9 < r - current <= math.pi + 1e-9
    assert math.cos(r) == pytest.approx(math.cos(target), abs=1e-7)
    assert math.sin(r) == pytest.approx(math.sin(target), abs=1e-7)


def test_unwrap_sequence_crosses_pi() -> None:
    samples = [math.radians(d) for d in (170, 179, -179, -170, -160)]
    out = [samples[0]]
    for s in samples[1:]:
        out.append(unwrap_next(s, out[-1]))
    assert [round(math.degrees(v)) for v in out] == [170, 179, 181, 190, 200]
