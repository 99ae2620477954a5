"""rounding.rounded gives exactly the floats of Python's round, value by value."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_planner.rounding import rounded


def _same(got, want) -> bool:
    return all((g == w and math.copysign(1, g) == math.copysign(1, w)) or (math.isnan(g) and math.isnan(w))
               for g, w in zip(got, want, strict=True))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=50), st.integers(0, 9))
def test_any_floats_round_as_python_rounds_them(values, n):
    assert _same(rounded(values, n), [round(v, n) for v in values])


@pytest.mark.parametrize("n", range(0, 10))
def test_halves_and_near_halves_round_as_python_rounds_them(n):
    """Decimals ending in 5 one place beyond ``n`` (whose doubles lie just above or below the half, or
    on it), their neighbouring doubles, and coordinates of the kind the files carry."""
    rng = np.random.default_rng(n)
    halves = (rng.integers(-10 ** 7, 10 ** 7, 20_000) * 10 + 5) / 10.0 ** (n + 1)
    near = np.concatenate([halves, np.nextafter(halves, np.inf), np.nextafter(halves, -np.inf)])
    coords = rng.uniform(-180, 180, 20_000)
    for values in (near, coords, coords * 1000, halves[:100] * 1e-6):
        assert _same(rounded(values, n), [round(float(v), n) for v in values])


def test_shapes_are_kept_as_nested_lists():
    a = np.array([[1.23456, -2.5], [0.125, 3.0]])
    assert rounded(a, 2) == [[1.23, -2.5], [0.12, 3.0]]
    assert rounded([], 3) == []
    with pytest.raises(ValueError, match="ndigits"):
        rounded([1.0], 16)
