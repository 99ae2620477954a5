"""forked.beside: a result computed in a forked child comes back whole (by shared memory), and every way
the child can fail ends with the result computed in this process, or the real error raised here."""

from __future__ import annotations

import os

import numpy as np
import pytest

from gcs_planner import forked

pytestmark = pytest.mark.skipif(not forked.usable(), reason="no fork here (not Linux, one core, or threads)")


def _result() -> dict:
    rng = np.random.default_rng(5)
    return {"a": rng.random(300_000), "b": np.arange(7, dtype=np.int32), "empty": np.zeros(0),
            "strided": rng.random((40, 30))[:, ::3], "name": "net", "nested": [1.5, {"x": np.ones(3)}]}


def _same(a, b) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
    assert a["name"] == b["name"] and a["nested"][0] == b["nested"][0]
    assert np.array_equal(a["nested"][1]["x"], b["nested"][1]["x"])


def test_result_comes_from_the_child_while_here_runs_here():
    parent = os.getpid()
    where, here_ran = [], []

    def there():
        where.append(os.getpid())  # in the child: the parent's list never sees it
        return _result() | {"pid": os.getpid()}

    out = forked.beside(there, lambda: here_ran.append(os.getpid()))
    assert out.pop("pid") != parent and where == [] and here_ran == [parent]
    _same(out, _result())
    out["a"][0] = -1.0  # the arrays are this process's own (copy-on-write), writable
    assert out["a"][0] == -1.0


@pytest.mark.parametrize("expect", [64 << 20, 4096])
def test_pages_made_for_the_result_are_cut_to_what_came(monkeypatch, expect):
    import time

    parent = os.getpid()
    cuts = []
    real = os.ftruncate

    def ftruncate(fd, n):
        if os.getpid() == parent:
            cuts.append(n)
        return real(fd, n)

    monkeypatch.setattr(os, "ftruncate", ftruncate)

    def there():
        time.sleep(0.3)  # the parent makes the pages meanwhile
        return _result() | {"pid": os.getpid()}

    out = forked.beside(there, lambda: None, result_bytes=expect)
    assert out.pop("pid") != parent
    _same(out, _result())
    nbytes = 300_000 * 8  # the largest array; the result is a little more
    assert cuts[0] == expect
    if expect > nbytes:  # more pages than the result needed: given back once it came
        assert len(cuts) == 2 and nbytes < cuts[1] < 2 * nbytes
    else:  # the child lengthened the memfd itself; nothing to give back
        assert cuts == [expect]


def test_a_child_that_fails_has_its_result_computed_here():
    parent = os.getpid()
    calls = []

    def there():
        if os.getpid() != parent:
            raise RuntimeError("child crash")
        calls.append("here")
        return _result()

    _same(forked.beside(there, lambda: None), _result())
    assert calls == ["here"]


def test_a_child_that_dies_has_its_result_computed_here():
    parent = os.getpid()

    def there():
        if os.getpid() != parent:
            os._exit(9)
        return {"v": 3}

    assert forked.beside(there, lambda: None) == {"v": 3}


def test_a_real_error_is_raised_here_with_its_own_traceback():
    def there():
        raise ValueError("no lines fit the area")

    with pytest.raises(ValueError, match="no lines fit"):
        forked.beside(there, lambda: None)


def test_an_error_in_here_stops_the_child_and_is_raised():
    import time

    def there():
        time.sleep(30)
        return 1

    t0 = time.perf_counter()
    with pytest.raises(KeyError):
        forked.beside(there, lambda: {}["missing"])
    assert time.perf_counter() - t0 < 10  # the sleeping child was killed, not waited for


def test_reserved_shared_memory_is_handed_out_zero_and_shared_with_children():
    """forked.reserve: shared_array carves its arrays out of one mapping made (and its pages mapped) in
    advance, zero like any new shared array, and what a forked child writes into them the parent sees."""
    forked.reserve(100_000)
    try:
        a = forked.shared_array((3, 1000), np.float64)
        b = forked.shared_array((5,), np.int32)
        assert forked._reserved[1] == -(-24_000 // 64) * 64 + 20  # b right after a, 64-byte aligned
        big = forked.shared_array((20_000,), np.float64)  # more than is left: a mapping of its own
        assert forked._reserved[1] == -(-24_000 // 64) * 64 + 20
        assert not a.any() and not b.any() and not big.any()

        def there():
            a[1] = 7.0
            b[:] = np.arange(5)
            big[-1] = 3.0

        assert forked.side_by_side(lambda: None, there)  # the child did its part
        assert a[1].tolist() == [7.0] * 1000 and not a[0].any() and b.tolist() == [0, 1, 2, 3, 4] and big[-1] == 3
    finally:
        forked.release_reserve()
    assert forked._reserved == []
    assert a[1, -1] == 7.0 and b[-1] == 4  # the pages handed out keep their contents; only the rest is given back
    c = forked.shared_array((10,), np.float64)  # after the release: a mapping of its own again
    assert not c.any() and not np.shares_memory(c, a)


def test_reserved_memory_is_made_page_by_page_where_the_kernel_cannot_populate(monkeypatch):
    monkeypatch.setattr(forked, "populate", lambda buf: False)
    forked.reserve(3 * 4096 + 5)
    try:
        a = forked.shared_array((3 * 512,), np.float64)
        assert a.shape == (1536,) and not a.any()
        a[:] = 1.0
        assert a.sum() == 1536
    finally:
        forked.release_reserve()


def test_populate_maps_a_shared_mapping_or_says_it_cannot():
    import mmap

    buf = mmap.mmap(-1, 8 * 4096, flags=mmap.MAP_SHARED)
    assert forked.populate(buf) in (True, False)  # True from Linux 5.14 on
    assert not np.frombuffer(buf, np.uint8).any()


def test_nothing_is_reserved_beyond_a_share_of_the_available_memory(monkeypatch):
    monkeypatch.setattr(forked, "available_memory", lambda: 1_000_000)
    assert not forked.reserve(300_000) and forked._reserved == []  # more than a quarter of what is free
    a = forked.shared_array((10,), np.float64)  # a mapping of its own, as without a reserve
    assert not a.any()
    assert forked.reserve(200_000) and forked._reserved[1] == 0
    forked.release_reserve()


def test_low_priority_runs_in_a_niced_thread_and_gives_back_its_result_or_error():
    import threading

    here = threading.get_native_id()
    mine = os.getpriority(os.PRIO_PROCESS, here)
    seen = {}

    def work():
        seen["thread"] = threading.get_native_id()
        seen["nice"] = os.getpriority(os.PRIO_PROCESS, seen["thread"])
        return 42

    assert forked.low_priority(work)() == 42
    assert seen["thread"] != here and seen["nice"] == forked.LOW_PRIORITY_NICE
    assert os.getpriority(os.PRIO_PROCESS, here) == mine  # the caller's own priority is untouched
    assert forked.usable()  # the thread is over: forking is safe again
    with pytest.raises(KeyError):
        forked.low_priority(lambda: {}["missing"])()
    # as beside's here: the network comes from the child while the niced work runs here
    assert forked.beside(lambda: {"n": 3}, forked.low_priority(work)) == {"n": 3}


_FREED = """
import sys
import numpy as np
from gcs_planner import forked
def rss():
    return int(open("/proc/self/statm").read().split()[1]) * 4096
if sys.argv[1] == "keep":
    assert forked.keep_freed_memory()
a = np.ones(3 << 20)  # 24 MB, written
before = rss()
del a
print(before - rss())
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="no /proc here")
@pytest.mark.skipif(__import__("platform").libc_ver()[0] != "glibc", reason="not glibc's allocator")
def test_a_process_that_keeps_freed_memory_keeps_a_freed_arrays_pages():
    """forked.keep_freed_memory (the network build's child): a freed 24 MB array's pages stay with the
    process for the next arrays; with glibc's default a fresh process gives them back at once."""
    import subprocess
    import sys

    def given_back(mode: str) -> int:
        out = subprocess.run([sys.executable, "-c", _FREED, mode], capture_output=True, text=True, check=True)
        return int(out.stdout)

    assert given_back("default") >= 20 << 20
    assert given_back("keep") < 1 << 20
