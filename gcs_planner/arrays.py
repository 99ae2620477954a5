"""Small numpy helpers for the planning's hot paths."""

from __future__ import annotations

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
