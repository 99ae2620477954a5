"""Small numpy helpers for the planning's hot paths."""

from __future__ import annotations

import contextlib
import functools
import os
import threading

import numpy as np


def unique(a) -> np.ndarray:
    """``np.unique(a)`` for arrays without NaN (indices, lengths): the sorted distinct values, the same
    array. ``np.unique`` without ``return_index`` asks ``np.ma.is_masked`` first, which imports numpy.ma
    (0.01-0.02 s) in a process that has no other use for it."""
    s = np.sort(np.asarray(a).ravel())
    if len(s) == 0:
        return s
    keep = np.empty(len(s), dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


def stable_argsort(key: np.ndarray) -> np.ndarray:
    """``np.argsort(key, kind="stable")`` of a 1-D array without NaN: the same permutation, from numpy's
    unstable sort (vectorised: a network's 1.4 M vertex keys in 0.04 s against 0.13 s) with each run of
    equal keys put back in index order."""
    order = np.argsort(key)
    ks = key[order]
    eq = ks[1:] == ks[:-1]
    if not eq.any():
        return order
    tied = np.zeros(len(ks), bool)
    tied[1:] = eq
    tied[:-1] |= eq
    at = np.flatnonzero(tied)
    run = np.cumsum(np.concatenate([[True], ~eq]))[at]  # the run of equal keys each tied place is in
    order[at] = order[at][np.lexsort((order[at], run))]
    return order


def halves(run, n: int, min_n: int) -> list:
    """``[run(0, n)]``, or ``[run(0, n // 2), run(n // 2, n)]`` on two threads from ``n >= min_n`` on a
    machine with two cores or more: for work whose time goes into numpy and shapely calls on whole arrays,
    which release the GIL. The threads are joined before it returns (forked.usable asks that no other
    thread runs)."""
    import os

    if n < min_n or (os.cpu_count() or 1) < 2:
        return [run(0, n)]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        return list(pool.map(lambda r: run(*r), ((0, n // 2), (n // 2, n))))


PAIR_MIN = 64  # fewer geometries than this: one call (two threads cost more than they save)


def intersection(a, b) -> np.ndarray:
    """``shapely.intersection(a, b)`` where one of the two is an array of geometries and the other one
    geometry, the array in two halves on two threads (``halves``): the same array, element by element,
    operands in the same order."""
    import shapely

    many_first = isinstance(a, np.ndarray)
    many = a if many_first else b

    def part(lo: int, hi: int):
        return shapely.intersection(many[lo:hi], b) if many_first else shapely.intersection(a, many[lo:hi])

    parts = halves(part, len(many), PAIR_MIN)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def read_only(a, dtype) -> np.ndarray:
    """``a`` as a read-only array of ``dtype`` (a view when it has that type already): numba compiles a loop
    once per signature, and an array's writeable flag is part of it, so the compiled contraction is always
    given read-only inputs (sssp._prime loads that one signature before the tree workers fork)."""
    v = np.asarray(a, dtype).view()
    v.setflags(write=False)
    return v


_PAGES = threading.Lock()
_pages_depth = 0
_pages_before: bool | None = None


def _hugepage_switch():
    """numpy's switch for asking the kernel for transparent huge pages on its large arrays (madvise), or
    None where this numpy has none."""
    core = getattr(np, "_core", None) or getattr(np, "core", None)
    ma = getattr(core, "multiarray", None)
    get, put = getattr(ma, "_get_madvise_hugepage", None), getattr(ma, "_set_madvise_hugepage", None)
    return None if get is None or put is None else (get, put)


@contextlib.contextmanager
def small_pages():
    """While the block runs (and in the processes it forks), numpy's new arrays use ordinary 4 KiB pages
    instead of transparent huge pages. numpy asks for huge pages on every large array; where the kernel
    has to find 2 MB at a time (compaction, or a hypervisor backing the guest's memory), a fresh huge page
    costs far more on its first write: on the development machine, after a few seconds idle, 2.4 ms a MB
    against 0.46 (bench/bench_pages.py; 0.16 against 0.45 right after another process freed as much), and
    a plan's arrays are mostly fresh and written once. The searches over them are no slower (measured).
    A NUMPY_MADVISE_HUGEPAGE in the environment is the user's choice and is kept.
    Nested and threaded uses restore the setting once the last one ends."""
    global _pages_depth, _pages_before  # noqa: PLW0603 - one process-wide numpy setting, under _PAGES
    switch = None if "NUMPY_MADVISE_HUGEPAGE" in os.environ else _hugepage_switch()
    if switch is None:
        yield
        return
    with _PAGES:
        if _pages_depth == 0:
            _pages_before = bool(switch[1](False))
        _pages_depth += 1
    try:
        yield
    finally:
        with _PAGES:
            _pages_depth -= 1
            if _pages_depth == 0:
                switch[1](_pages_before)


def on_small_pages(fn):
    """``fn`` run inside small_pages()."""
    @functools.wraps(fn)
    def run(*args, **kwargs):
        with small_pages():
            return fn(*args, **kwargs)
    return run
