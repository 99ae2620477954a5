"""Linear bottleneck assignment of vehicles to target replicas.

Threshold algorithm: binary search over the sorted distinct costs for the smallest threshold
under which a perfect matching exists (scipy's Hopcroft-Karp ``maximum_bipartite_matching``).
Tie rule among all bottleneck-optimal assignments: the one needing the least total prolongation
(``linear_sum_assignment`` over the pairs with cost <= the bottleneck that some such assignment uses:
``usable_pairs``; the others can be in none, so their prolongation is never asked for). Without further
information every vehicle is prolonged up to the bottleneck, so that is the assignment with the
largest total cost; a caller that knows how long each pair's prolonged path would really be passes
``prolongation`` (a function of the bottleneck and the allowed-pair mask returning the matrix to
minimise).
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components, maximum_bipartite_matching

from .arrays import unique


def _load_lsap():
    """scipy's ``linear_sum_assignment``, loaded from its compiled module ``scipy.optimize._lsap`` without
    running ``scipy/optimize/__init__.py``: that imports all of scipy.optimize, 0.15-0.3 s of every CLI
    start on this machine for one function (scipy.optimize re-exports this very function). Falls back
    to the public import when the layout differs."""
    try:
        name = "scipy.optimize._lsap"
        so = next((Path(scipy.__file__).parent / "optimize").glob("_lsap.*"))
        loader = importlib.machinery.ExtensionFileLoader(name, str(so))
        spec = importlib.util.spec_from_file_location(name, so, loader=loader)
        mod = importlib.util.module_from_spec(spec)
        loader.exec_module(mod)
        return mod.linear_sum_assignment
    except Exception:  # noqa: BLE001 - any surprise: the documented import
        from scipy.optimize import linear_sum_assignment

        return linear_sum_assignment


linear_sum_assignment = _load_lsap()


@dataclass(frozen=True, slots=True)
class Assignment:
    cols: tuple[int, ...]  # column (target replica) of every row (vehicle)
    bottleneck: float
    total: float


def _matching(mask: np.ndarray) -> np.ndarray:
    m = maximum_bipartite_matching(sp.csr_array(mask.astype(np.int8)), perm_type="column")
    return m


def usable_pairs(ok: np.ndarray) -> np.ndarray:
    """The pairs of ``ok`` (rows <= columns, every row matchable) that belong to at least one matching of
    every row within ``ok``.

    Pair (i, j) outside the matching M belongs to one iff giving j to i can be made up for: the column
    M(i) frees is taken back along an alternating cycle (j and M(i) in one strongly connected component
    of the digraph with an arc j -> j' wherever the row holding j has the pair (that row, j')), or the
    chain of rows displaced from j ends at a column M leaves free (j reaches a free column there)."""
    n, m = ok.shape
    matching = _matching(ok)
    if (matching < 0).any():
        raise ValueError("usable_pairs: some row has no column in a matching of every row")
    owner = np.full(m, -1, np.int64)
    owner[matching] = np.arange(n)
    held = np.flatnonzero(owner >= 0)
    # arcs j -> j' for every held column j and every pair of its holder
    rr, cc = np.nonzero(ok[owner[held]])
    arcs = sp.csr_array((np.ones(len(rr), np.int8), (held[rr], cc)), shape=(m, m))
    _, comp = connected_components(arcs, directed=True, connection="strong")
    # columns from which a free column can be reached: searched backwards from the free ones
    free = np.flatnonzero(owner < 0)
    to_free = np.zeros(m, bool)
    if len(free):
        # the arcs reversed, and one extra vertex m with an arc to every free column
        src, dst = np.concatenate([cc, np.full(len(free), m)]), np.concatenate([held[rr], free])
        back = sp.csr_array((np.ones(len(src), np.int8), (src, dst)), shape=(m + 1, m + 1))
        to_free[breadth_first_order(back, m, directed=True, return_predecessors=False)[1:]] = True
    usable = ok & (to_free[None, :] | (comp[None, :] == comp[matching][:, None]))
    usable[np.arange(n), matching] = True
    return usable


def bottleneck_assignment(cost: np.ndarray, forbidden: set[tuple[int, int]] | None = None,
                          prolongation: Callable[[float, np.ndarray], np.ndarray] | None = None
                          ) -> Assignment | None:
    """Optimal bottleneck assignment of every row to a distinct column (rows <= columns).

    ``inf`` marks impossible pairs, ``forbidden`` excludes further pairs. None if no assignment exists.
    ``prolongation(tau, ok)`` gives the prolongation of every usable pair (finite where ``ok``: usable_pairs);
    the default is ``tau - cost``.
    """
    c = np.array(cost, dtype=float)
    n, m = c.shape
    if n == 0:
        return Assignment((), 0.0, 0.0)
    if n > m:
        return None
    for i, j in forbidden or ():
        c[i, j] = np.inf
    finite = np.isfinite(c)
    if not finite.any(axis=1).all():
        return None
    vals = unique(c[finite])
    # a perfect matching must exist with everything finite
    if (_matching(finite) < 0).any():
        return None
    lo, hi = 0, len(vals) - 1
    # the bottleneck is at least the largest row minimum and column minimum over used columns
    lo = int(np.searchsorted(vals, np.min(np.where(finite, c, np.inf), axis=1).max()))
    while lo < hi:
        mid = (lo + hi) // 2
        if (_matching(c <= vals[mid]) < 0).any():
            lo = mid + 1
        else:
            hi = mid
    tau = vals[lo]
    ok = usable_pairs(c <= tau)
    # pairs no assignment under tau can use are infinite, which linear_sum_assignment treats as forbidden
    if prolongation is None:
        w = np.where(ok, tau - c, np.inf)
    else:
        w = np.where(ok, np.asarray(prolongation(float(tau), ok), dtype=float), np.inf)
    rows, cols = linear_sum_assignment(w)
    if not ok[rows, cols].all():  # a perfect matching exists under tau, so the optimum uses allowed pairs only
        raise AssertionError(f"bottleneck assignment: the least-prolongation matching at threshold {tau:g} uses a "
                             "forbidden pair; this is a bug")
    out = np.empty(n, dtype=np.int64)
    out[rows] = cols
    return Assignment(tuple(int(x) for x in out), float(tau), float(c[np.arange(n), out].sum()))


def cut_off(cost: np.ndarray) -> tuple[list[int], list[int]]:
    """Rows and columns with no finite entry at all (vehicles / targets cut off from everything)."""
    finite = np.isfinite(np.asarray(cost, dtype=float))
    return list(np.nonzero(~finite.any(axis=1))[0]), list(np.nonzero(~finite.any(axis=0))[0])
