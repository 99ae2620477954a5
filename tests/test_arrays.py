"""arrays.unique is np.unique and arrays.stable_argsort a stable argsort for the arrays the planning passes
them; arrays.small_pages switches numpy's huge pages off and back."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_planner import arrays
from gcs_planner.arrays import small_pages, stable_argsort, unique


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-50, 50), max_size=60), st.lists(st.floats(-1e6, 1e6), max_size=60))
def test_unique_is_numpys_unique(ints, floats):
    for values in (np.array(ints, dtype=np.int64), np.array(floats, dtype=float),
                   np.array(ints, dtype=np.int64).reshape(-1, 1)):
        got, want = unique(values), np.unique(values)
        assert got.dtype == want.dtype and np.array_equal(got, want)



@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 12), max_size=400), st.floats(0.0, 1e5), st.booleans())
def test_stable_argsort_is_a_stable_argsort(ints, scale, signed_zeros):
    keys = np.array(ints, dtype=float) * scale  # many ties (scale 0: every key equal)
    if signed_zeros and len(keys):
        keys[::3] = np.where(keys[::3] == 0, -0.0, keys[::3])  # -0.0 ties with 0.0 in both sorts
    for k in (keys, keys.astype(np.int64), keys[::-1].copy()):
        assert np.array_equal(stable_argsort(k), np.argsort(k, kind="stable"))


def test_stable_argsort_on_a_large_key_with_a_few_ties():
    rng = np.random.default_rng(3)
    keys = np.round(rng.random(200_000) * 1e6, 1)  # about 2 % of the keys repeat
    assert np.count_nonzero(np.diff(np.sort(keys)) == 0) > 1000
    assert np.array_equal(stable_argsort(keys), np.argsort(keys, kind="stable"))


def _hugepages() -> bool:
    switch = arrays._hugepage_switch()
    assert switch is not None, "this numpy has no huge-page switch"
    return bool(switch[0]())


@pytest.mark.skipif("NUMPY_MADVISE_HUGEPAGE" in os.environ,
                    reason="NUMPY_MADVISE_HUGEPAGE is set: small_pages keeps it")
def test_small_pages_switches_huge_pages_off_and_back_nested_and_in_threads():
    switch = arrays._hugepage_switch()
    before = _hugepages()
    try:
        for start in (True, False):
            switch[1](start)
            seen = []
            with small_pages():
                seen.append(_hugepages())
                with small_pages():
                    seen.append(_hugepages())
                seen.append(_hugepages())  # the inner block's end keeps them off
            assert seen == [False] * 3 and _hugepages() is start
        switch[1](True)
        inside, release = threading.Event(), threading.Event()

        def other():
            with small_pages():
                inside.set()
                release.wait(5)

        t = threading.Thread(target=other)
        t.start()
        inside.wait(5)
        with small_pages():
            pass
        assert _hugepages() is False  # the other thread's block still runs
        release.set()
        t.join()
        assert _hugepages() is True
        with pytest.raises(ValueError), small_pages():
            raise ValueError("restored on the way out")
        assert _hugepages() is True
    finally:
        switch[1](before)


def test_small_pages_keeps_the_users_numpy_setting(monkeypatch):
    switch = arrays._hugepage_switch()
    before = _hugepages()
    monkeypatch.setenv("NUMPY_MADVISE_HUGEPAGE", "1")
    try:
        switch[1](True)
        with small_pages():
            assert _hugepages() is True
    finally:
        switch[1](before)
