"""arrays.unique is np.unique for the arrays the planning passes it."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_planner.arrays import unique


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-50, 50), max_size=60), st.lists(st.floats(-1e6, 1e6), max_size=60))
def test_unique_is_numpys_unique(ints, floats):
    for values in (np.array(ints, dtype=np.int64), np.array(floats, dtype=float),
                   np.array(ints, dtype=np.int64).reshape(-1, 1)):
        got, want = unique(values), np.unique(values)
        assert got.dtype == want.dtype and np.array_equal(got, want)

