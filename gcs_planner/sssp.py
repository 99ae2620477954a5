"""Single-source shortest-path distances on large networks: a bucketed label-correcting search (numba).

scipy's Dijkstra spends most of its time in its Fibonacci heap. On the contracted Mikado networks of
large fleets (contraction.py: 0.7 M vertices, 1.4 M edges) a search that keeps its open vertices in
buckets of distance width ``delta`` instead takes a quarter of the time:

* a vertex whose distance falls into bucket ``floor(d / delta)`` is put on that bucket's list; the
  buckets are emptied in order, and a vertex improved while its bucket is being emptied (by an edge
  shorter than ``delta``) goes back on the same list, so it is settled again with its better distance;
* an entry whose vertex has since moved to a lower bucket is stale and skipped;
* the lists live in ``slots`` circular slots, more than the longest edge spans, so a bucket
  ahead never shares a slot with the bucket being emptied.

The result is the fixed point of ``d(v) = min over in-edges (d(u) + w)`` in floating point, which
Dijkstra computes too. Every edge weight is at least 1e-9 (network/build.py floors them), far above
the rounding step of distances of this size, so ``d(u) + w > d(u)`` and the fixed point is unique:
the distances are bitwise scipy's (``tests/test_sssp.py`` checks that on random graphs, and
``bench/bench_sssp.py`` on a fleet network). Predecessors are not computed here; contraction.py
reads them from the distances.

numba compiles the loops once per machine into its cache (beside this file or in numba's user cache):
some 9 s of one core for all of them. A process that finds them all there loads them in about 0.2 s and
makes numba's first call (0.3 s, its run-time set-up) in warm(), so that the tree workers forked
afterwards start without it; search.py loads them from COMPILED_MIN_WORK vertices x trees. A process
that finds any missing (a fresh machine, a new version) compiles only COLD_FIRST (beside the network's
build) and COLD_BESIDE_TREES (while the tree workers search), uses the others' numpy forms (bitwise the
same), and starts a niced background process that compiles them all for the next plan
(tests/test_sssp.py checks all three). Without numba, or with ``GCS_PLANNER_SSSP=scipy``, scipy's
Dijkstra and numpy do the same work.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

ENV_SWITCH = "GCS_PLANNER_SSSP"  # "scipy": always scipy's Dijkstra (the baseline the benches compare against)
BUCKET_SLOTS_MAX = 4096  # circular bucket slots at most; delta grows with the longest edge to respect it
# the bucket width against the mean edge weight: on the contracted 48-aircraft bench network a half settles each
# vertex 1.11 times against 1.32 with the mean; 1-11 % less time a tree on the 12-, 24- and 48-aircraft
# networks (medians of 3, both directions); a quarter (1.03 settles) was no faster on the smaller ones
DELTA_OF_MEAN = 0.5

_failed: str | None = None  # why the compiled loops could not be loaded in this process


def enabled() -> bool:
    """The bucketed search is used: numba is installed and GCS_PLANNER_SSSP is not "scipy"."""
    if os.environ.get(ENV_SWITCH, "") == "scipy" or _failed is not None:
        return False
    from importlib.util import find_spec

    return find_spec("numba") is not None


# on an empty compile cache (a fresh machine's first large plan), the loops compiled in this process: the
# search and the trees' expansion (1.3 s, beside the network's build); every other loop's numpy form does its
# work in this process (bitwise the same), while a niced background process (python -m gcs_planner._kernels)
# compiles them all into the cache for the next plan
COLD_FIRST = ("search", "expand")
COLD_BESIDE_TREES = ("walk",)  # compiled while the tree workers search (warm_closest), on a cold cache
_ready: set[str] | None = None  # the loops usable in this process; None: all of them (the cache held them)
_here: set[str] = set()  # the loops compiled in this process
_background = False  # this process has started the background compile
BACKGROUND_ENV = "GCS_PLANNER_NO_BACKGROUND_COMPILE"  # "1": no background compile (the loops as in a cold run)


def _compile_in_background() -> None:
    """Start the niced compile of every loop into numba's cache, detached (through sh, so that it is
    nobody's child here and outlives this process: a plan that ends first leaves it to finish). Once
    per process; not when BACKGROUND_ENV is "1"."""
    global _background  # noqa: PLW0603 - once per process
    if _background or os.environ.get(BACKGROUND_ENV, "") == "1" or not os.path.exists("/bin/sh"):
        return
    import shlex
    import subprocess
    import sys

    _background = True
    cmd = f"{shlex.quote(sys.executable)} -m {__package__}._kernels </dev/null >/dev/null 2>&1 &"
    try:
        subprocess.run(["/bin/sh", "-c", cmd], check=False, timeout=10)
    except (OSError, subprocess.SubprocessError):
        pass


def warm() -> bool:
    """Import numba and the compiled loops now, and make numba's first call: call before forking workers,
    so that they inherit both.
    False when they are not in use, or cannot be loaded here (then scipy does the work, with a warning)."""
    global _failed  # noqa: PLW0603 - once per process
    if not enabled():
        return False
    try:
        import importlib

        k = importlib.import_module(f"{__package__}._kernels")  # numba compiles or loads the loops here
        missing = k.uncached()
        global _ready  # noqa: PLW0603 - once per process
        if missing:  # a fresh machine (or a new version): compile only what the trees need most, now
            _ready = (set(k._signatures()) - missing) | set(COLD_FIRST) | _here
            _compile_in_background()
            for name in COLD_FIRST:
                for sig in k._signatures()[name]:
                    getattr(k, name).compile(tuple(sig))
            _here.update(COLD_FIRST)
        else:  # all in the cache (since a background compile, too): all of them used from here on
            _ready = None
            _prime(k)
    except Exception as e:  # noqa: BLE001 - a numba that cannot compile or cache here must not stop a plan
        _failed = f"{type(e).__name__}: {e}"
        import warnings

        warnings.warn(f"gcs-planner: the compiled search is off, scipy's Dijkstra is used instead ({_failed})",
                      RuntimeWarning, stacklevel=2)
        return False
    return True


def warm_all() -> bool:
    """warm(), and every loop compiled (or loaded) in this process even on an empty cache: what the tests
    comparing each loop with its numpy form use. False as warm()."""
    if not warm():
        return False
    global _ready  # noqa: PLW0603 - once per process
    if _ready is not None:
        from . import _kernels as k

        k.compile_all()
        _here.update(k._signatures())
        _ready = None
    return True


def _prime(k) -> None:
    """numba's first call in a process costs about 0.3 s whichever loop it is (its runtime's set-up, even
    from the cache): made here, on a one-edge graph, so that the processes forked afterwards (search.py's
    tree workers) start with it done instead of each paying it."""
    out = np.empty((1, 2))
    k.search(np.array([[1, -1], [-1, -1]], np.int32), np.array([[1.0, 0.0], [0.0, 0.0]]), np.zeros(1, np.int64),
             np.zeros(0, np.int32), np.zeros(0), np.array([0], np.int64), 1.0, 4, out)
    # and the contraction's tables and expansion (contraction.py), which each tree worker calls first: loading
    # a compiled loop from numba's cache costs some 0.04 s per process
    from .arrays import read_only

    i64, f64 = (lambda *a: read_only(a, np.int64)), (lambda *a: read_only(a, np.float64))
    k.contract(i64(0, 1, 1), i64(1), f64(1.0), i64(0, 0), 1, i64(), i64(0, 0, 1), i64(0), f64(1.0))
    none = np.zeros(0, np.int64)
    k.expand(out[0], none, np.zeros(0), none, none, np.zeros(0), none, none, np.zeros(0))


def warm_closest() -> None:
    """The parent's first use of coordinate's closest-path search over the trees (read-only arrays, a
    signature of its own that numba loads from its cache): search.py makes it while its forked workers
    compute the trees. A few ms once warm() has made numba's first call in this process."""
    if _ready is not None and kernels() is not None:  # a cold cache: the path walk's loop instead (0.8 s)
        from . import _kernels as k

        for name in COLD_BESIDE_TREES:
            for sig in k._signatures()[name]:
                getattr(k, name).compile(tuple(sig))
            _ready.add(name)
            _here.add(name)
    if kernels("closest", "bounds") is None:
        return
    from . import _kernels as k

    fwd, rev = np.zeros((1, 1)), np.zeros((1, 1))
    for a in (fwd, rev):
        a.setflags(write=False)
    i = np.zeros(1, np.intp)
    lo, hi = np.zeros(1, np.float32), np.zeros(1, np.float32)
    k.bounds(fwd[0], 1, lo, hi)
    b = np.zeros((1, 1), np.float32)
    b.setflags(write=False)
    k.closest(fwd, i, np.zeros(1), rev, i, np.ones((1, 1), bool), np.zeros((1, 1), np.intp), b, b, b, b, 1)


def kernels(*names: str):
    """The compiled loops (gcs_planner._kernels) if they are in use in this process and ``names`` among
    them are ready (compiled or in the cache: see COLD_FIRST), else None: loaded by warm() for large
    networks only, so that small ones never import numba."""
    import sys

    mod = sys.modules.get("gcs_planner._kernels")
    if mod is None or not enabled():
        return None
    return mod if _ready is None or _ready.issuperset(names) else None


@dataclass(frozen=True, slots=True)
class Layout:
    """A graph as the compiled search reads it: each vertex's first two out-edges side by side, one row of
    ``nbr`` (target vertices, -1: none) and of ``w`` (weights) per vertex, so that a settled vertex's edges
    come in two cache lines instead of three arrays' (CSR: indptr, indices, data); nearly every vertex
    of a contracted Mikado network has exactly two (kept exit vertices: the line and the transition).
    A vertex with more has ``nbr[v, 0] = -2 - r`` and all its edges in row ``r`` of the CSR overflow
    ``xptr``/``xidx``/``xw``. Edges keep the graph's order. ``delta`` and ``slots``: the search's bucket
    width and circular slot count for these weights. A fifth less time a tree than the CSR arrays
    (bench/bench_sssp.py)."""

    nbr: np.ndarray
    w: np.ndarray
    xptr: np.ndarray
    xidx: np.ndarray
    xw: np.ndarray
    delta: float
    slots: int

    @property
    def n_vertices(self) -> int:
        return self.nbr.shape[0]


def layout(graph) -> Layout:
    """The Layout of ``graph`` (CSR, weights > 0, at least one edge)."""
    n = graph.shape[0]
    ip, ix, wt = graph.indptr, graph.indices, graph.data
    deg = np.diff(ip)
    nbr = np.full((n, 2), -1, np.int32)
    w = np.zeros((n, 2))
    for col in (0, 1):
        has = np.flatnonzero((deg > col) & (deg <= 2))
        nbr[has, col] = ix[ip[has] + col]
        w[has, col] = wt[ip[has] + col]
    many = np.flatnonzero(deg > 2)
    nbr[many, 0] = -2 - np.arange(len(many), dtype=np.int32)
    in_many = np.repeat(deg > 2, deg)
    xptr = np.concatenate([[0], np.cumsum(deg[many])]).astype(np.int64)
    w_max = float(wt.max())
    delta = max(float(wt.mean()) * DELTA_OF_MEAN, w_max / (BUCKET_SLOTS_MAX - 2))
    slots = 1 << int(np.ceil(np.log2(w_max / delta + 2)))
    return Layout(nbr, w, xptr, ix[in_many].astype(np.int32), wt[in_many].astype(np.float64), delta, slots)


def distances(graph, sources: list[int], out: np.ndarray | None = None, fast: Layout | None = None) -> np.ndarray:
    """Distances from each source to every vertex of ``graph`` (CSR, weights > 0): one row per source,
    inf where unreachable; the same values as ``scipy.sparse.csgraph.dijkstra``. The compiled search
    once warm() has loaded it in this process, else scipy's. Written into ``out`` (C order, a row per
    source) when given. ``fast``: the graph's Layout, made once by a caller that searches it again
    (contraction.Contraction.search_layout), else made here."""
    k = kernels("search")
    if k is None or not len(sources):
        got = _scipy(graph, sources)
        if out is None:
            return got
        out[...] = got.reshape(out.shape)
        return out
    n = graph.shape[0]
    if out is None:
        out = np.empty((len(sources), n))
    if n == 0:
        return out
    if len(graph.data) == 0:
        out.fill(np.inf)
        out[np.arange(len(sources)), sources] = 0.0
        return out
    lay = layout(graph) if fast is None else fast
    ok = k.search(lay.nbr, lay.w, lay.xptr, lay.xidx, lay.xw, np.asarray(sources, dtype=np.int64), lay.delta,
                  lay.slots, out)
    if not ok:  # the entry pool ran out (not seen on flight networks): scipy's answer instead
        out[...] = _scipy(graph, sources)
    return out


def _scipy(graph, sources: list[int]) -> np.ndarray:
    from scipy.sparse.csgraph import dijkstra

    return np.atleast_2d(dijkstra(graph, directed=True, indices=list(sources)))

