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


PAIR_MIN = 64  # fewer geometries than this: one call (two threads cost more than they save)


def intersection(a, b) -> np.ndarray:
    """``shapely.intersection(a, b)`` where one of the two is an array of geometries and the other one
    geometry: the array cut in two halves, each intersected on its own thread (shapely's vectorised
    functions release the GIL while GEOS works). The same array, element by element, operands in the
    same order. The threads are joined before it returns (forked.usable asks that no other thread runs)."""
    import os

    import shapely

    many_first = isinstance(a, np.ndarray)
    many = a if many_first else b
    if len(many) < PAIR_MIN or (os.cpu_count() or 1) < 2:
        return shapely.intersection(a, b)
    from concurrent.futures import ThreadPoolExecutor

    def part(chunk):
        return shapely.intersection(chunk, b) if many_first else shapely.intersection(a, chunk)

    h = len(many) // 2
    with ThreadPoolExecutor(2) as pool:
        first, second = pool.map(part, (many[:h], many[h:]))
    return np.concatenate([first, second])
