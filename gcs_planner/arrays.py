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
