"""Angle wrapping and the reference rule (control.angles)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from control.angles import nearest_equivalent, unwrap_next, wrap_pi, wrap_pi_array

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


# --- wrap_pi_array: wrap_pi of every element, bit for bit (its docstring) ---------------------------------------
def _bits_of_wrap_pi(xs: list[float]) -> np.ndarray:
    return np.array([wrap_pi(x) for x in xs], dtype=np.float64).view(np.int64)


_EDGES = [0.0, -0.0, math.pi, -math.pi, np.nextafter(math.pi, 4.0), np.nextafter(-math.pi, -4.0),
          np.nextafter(math.pi, 0.0), np.nextafter(-math.pi, 0.0), 2 * math.pi, -2 * math.pi, 3 * math.pi,
          -3 * math.pi, 4 * math.pi, -5 * math.pi, 7.0, -7.0, 1e15, -1e15, 2.0 ** 60, math.inf, -math.inf]


def test_wrap_pi_array_is_wrap_pi_bit_for_bit_at_the_edges() -> None:
    """-π and every odd multiple of π map to +π, values just past ±π wrap, non-finite values pass through."""
    got = wrap_pi_array(_EDGES)
    assert got.dtype == np.float64 and got.shape == (len(_EDGES),)
    np.testing.assert_array_equal(got.view(np.int64), _bits_of_wrap_pi(_EDGES))
    assert got[3] == math.pi and got[11] == math.pi and got[13] == math.pi
    assert got[-2] == math.inf and got[-1] == -math.inf
    nan = wrap_pi_array([math.nan, 1.0])
    assert math.isnan(nan[0]) and nan[1] == 1.0


@given(st.lists(st.floats(min_value=-1e12, max_value=1e12, allow_nan=False), min_size=1, max_size=20))
def test_wrap_pi_array_is_wrap_pi_bit_for_bit(xs: list[float]) -> None:
    np.testing.assert_array_equal(wrap_pi_array(xs).view(np.int64), _bits_of_wrap_pi(xs))


def test_wrap_pi_array_takes_any_array_like_and_returns_a_new_float_array() -> None:
    a = np.array([4.0, -4.0])
    out = wrap_pi_array(a)
    assert out is not a and a.tolist() == [4.0, -4.0]
    np.testing.assert_array_equal(out, [4.0 - 2 * math.pi, -4.0 + 2 * math.pi])
    ints = wrap_pi_array([7, -7, 0])
    assert ints.dtype == np.float64
    np.testing.assert_array_equal(ints, [wrap_pi(7.0), wrap_pi(-7.0), 0.0])
    np.testing.assert_array_equal(wrap_pi_array(np.float32(4.0)), wrap_pi(4.0))


def test_wrap_pi_array_passes_non_finite_values_without_a_warning() -> None:
    """±inf and NaN come back unchanged, silently: the model-health and preview paths wrap arrays with gaps."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = wrap_pi_array([math.inf, -math.inf, math.nan, 4.0])
    assert out[0] == math.inf and out[1] == -math.inf and math.isnan(out[2]) and out[3] == wrap_pi(4.0)
