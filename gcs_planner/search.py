"""Shortest-path trees on a flight network: forward from vehicles, reversed from targets."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.sparse.csgraph import dijkstra

from . import contraction
from .arrays import read_only
from .network import Network
from .sssp import distances as sssp_distances


@dataclass(frozen=True, slots=True, kw_only=True)
class Trees:
    """Distances and predecessors of the shortest-path trees of one network.

    ``fwd_dist[i, p]`` is the length of the shortest path from vehicle ``sources[i]``'s release
    vertex to vertex ``p``; ``rev_dist[j, p]`` the length from ``p`` to target replica ``sinks[j]``.
    On large networks the predecessors are not stored (``fwd_pred`` etc. are None) but read from the
    distances when a path needs them (``derived``; see shortest_path_trees).
    """

    net: Network
    sources: tuple[str, ...]
    sinks: tuple[str, ...]
    fwd_dist: np.ndarray | None  # None when the trees keep only their kept vertices' distances (fwd_kept)
    rev_dist: np.ndarray | None
    fwd_kept: np.ndarray | None = None  # kept-vertex rows (see shortest_path_trees), with their expansions
    rev_kept: np.ndarray | None = None
    fwd_ex: contraction.Expansion | None = None
    rev_ex: contraction.Expansion | None = None
    fwd_pred: np.ndarray | None = None
    rev_pred: np.ndarray | None = None
    fwd_run: np.ndarray | None = None  # first vertex of the straight run of tree edges ending at each vertex
    rev_run: np.ndarray | None = None  # last vertex of the straight run of reversed-tree edges starting at each
    derived: _DerivedTrees | None = None
    _bounds: dict = field(default_factory=dict, compare=False, repr=False)  # block_bounds's, made once

    def block_bounds(self, sb: int) -> tuple[np.ndarray, ...]:
        """(lo, hi) of every forward row, then of every reversed row: the least and largest distance of each
        block of ``sb`` consecutive vertices (_kernels.bounds), which the compiled closest-path search
        prunes by; made once per block size, the rows on two threads. Needs the compiled loops."""
        with _BOUNDS_LOCK:
            got = self._bounds.get(sb)
            if got is None:  # kept-only trees come with KEPT_BLOCK's from their workers
                got = self._bounds[sb] = (_block_bounds(self.rows("fwd"), sb)
                                          + _block_bounds(self.rows("rev"), sb))
            return got

    def made_bounds(self, sb: int) -> tuple[np.ndarray, ...] | None:
        """block_bounds(sb) if they have been made already, else None (never makes them)."""
        with _BOUNDS_LOCK:
            return self._bounds.get(sb)

    def source_index(self, vid: str) -> int:
        return self.sources.index(vid)

    def sink_index(self, key: str) -> int:
        return self.sinks.index(key)

    @property
    def kept_only(self) -> bool:
        """Only the kept vertices' distances are stored (fwd_kept, rev_kept): see shortest_path_trees."""
        return self.fwd_dist is None

    def value(self, which: str, row: int, v: int) -> float:
        """The distance of vertex ``v`` in forward tree ``row`` (which="fwd") or reversed tree ``row``."""
        if not self.kept_only:
            return float((self.fwd_dist if which == "fwd" else self.rev_dist)[row, v])
        from . import _kernels as k

        ex = self.fwd_ex if which == "fwd" else self.rev_ex
        return float(k.value((self.fwd_kept if which == "fwd" else self.rev_kept)[row], ex.tables, ex.step, int(v)))

    def row(self, which: str, row: int) -> np.ndarray:
        """Forward tree ``row``'s (or reversed tree ``row``'s) distances of every vertex (expanded from the kept
        vertices' when only those are stored: a new array each call)."""
        if not self.kept_only:
            return (self.fwd_dist if which == "fwd" else self.rev_dist)[row]
        return _expanded((self.fwd_kept if which == "fwd" else self.rev_kept)[row],
                         self.fwd_ex if which == "fwd" else self.rev_ex)

    def rows(self, which: str) -> np.ndarray:
        """All of one direction's trees' distances of every vertex (see row): one row per tree."""
        full = self.fwd_dist if which == "fwd" else self.rev_dist
        if full is not None:
            return full
        n = len(self.sources if which == "fwd" else self.sinks)
        return np.stack([self.row(which, r) for r in range(n)]) if n else np.zeros((0, self.net.n_vertices))

    def through(self, i: int, j: int) -> np.ndarray:
        """Every vertex's through-length: forward tree ``i``'s distance + reversed tree ``j``'s."""
        return self.row("fwd", i) + self.row("rev", j)

    def length(self, vid: str, key: str) -> float:
        """Shortest path length vehicle -> target replica (inf when unreachable)."""
        return self.value("fwd", self.source_index(vid), self.net.target_vertex[key])

    def tree(self, which: str, row: int) -> tuple[np.ndarray, np.ndarray]:
        """(predecessors, straight-run table) of forward tree ``row`` (which="fwd") or reversed tree ``row``."""
        if self.derived is not None:
            return self.derived.get(which, row)
        if which == "fwd":
            return self.fwd_pred[row], self.fwd_run[row]
        return self.rev_pred[row], self.rev_run[row]

    def path_via(self, vid: str, key: str, p: int) -> np.ndarray:
        """Junction vertices release -> p -> target (concatenation of the two tree paths).

        Straight runs along one line are collapsed to their end vertices, so consecutive
        junctions are joined either by a straight piece of one line or by one transition edge.
        """
        i, j = self.source_index(vid), self.sink_index(key)
        if self.derived is not None:
            head, tail = self.derived.walk("fwd", i, p)[::-1], self.derived.walk("rev", j, p)
        else:
            head, tail = walk_runs(*self.tree("fwd", i), p)[::-1], walk_runs(*self.tree("rev", j), p)
        return np.concatenate([head, tail[1:]])


_BOUNDS_LOCK = threading.Lock()


def _block_bounds(rows: np.ndarray, sb: int) -> tuple[np.ndarray, np.ndarray]:
    from concurrent.futures import ThreadPoolExecutor

    from .sssp import kernels

    k = kernels("bounds")
    nb = -(-rows.shape[1] // sb)
    lo, hi = np.empty((len(rows), nb), np.float32), np.empty((len(rows), nb), np.float32)
    with ThreadPoolExecutor(max_workers=2) as pool:  # the loop releases the GIL
        list(pool.map(lambda r: k.bounds(rows[r], sb, lo[r], hi[r]), range(len(rows))))
    return read_only(lo, np.float32), read_only(hi, np.float32)


class _DerivedTrees:
    """Paths read from stored distances, without stored predecessors: with the compiled loops, each path
    vertex's predecessor is found from its in-edges as the path is walked (``walk``); without them, a
    tree's predecessors and run tables are derived whole, the last few kept (a vehicle's candidates all
    use the same two trees). Either way the predecessor is contraction.predecessors's. Thread-safe."""

    KEEP = 4

    def __init__(self, net: Network, rgraph, same: dict[str, np.ndarray], roots: dict[str, list[int]],
                 dist: dict[str, np.ndarray], kept: dict[str, tuple] | None = None):
        self._in_csr = {"fwd": rgraph, "rev": net.graph}  # each direction's in-edges, as CSR rows
        self._inn: dict[str, contraction.InEdges] = {}
        self._same = same
        self._roots = roots
        self._dist = dist  # each direction's full rows, or (kept-only trees) empty, with ``kept`` instead:
        self._kept = kept  # direction -> (kept-vertex rows, contraction.Expansion)
        self._cache: OrderedDict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._lock = threading.Lock()

    def walk(self, which: str, row: int, v: int) -> np.ndarray:
        """walk_runs(*get(which, row), v), the same vertices, found without the whole tree's tables."""
        from .sssp import kernels

        g = self._in_csr[which]
        step = 1 if which == "fwd" else -1
        if self._kept is not None:  # distances read from the kept vertices' as the walk goes
            from . import _kernels as k

            kd, ex = self._kept[which]
            out = np.empty(ex.n_vertices + 1, np.int64)
            n = k.walk_kept(g.indptr, g.indices, g.data, kd[row], ex.tables, self._roots[which][row],
                            self._same[which], step, int(v), contraction.NO_PRED, out)
        else:
            k = kernels("walk")
            if k is None:
                return walk_runs(*self.get(which, row), v)
            d = self._dist[which][row]
            out = np.empty(len(d) + 1, np.int64)
            n = k.walk(g.indptr, g.indices, g.data, d, self._roots[which][row], self._same[which], step, int(v),
                       contraction.NO_PRED, out)
        if n < 0:
            raise RuntimeError("predecessor cycle")
        return out[:n].copy()

    def get(self, which: str, row: int) -> tuple[np.ndarray, np.ndarray]:
        key = (which, row)
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
            if which not in self._inn:
                self._inn[which] = contraction.in_edges(self._in_csr[which])
            d = self._dist[which][row] if self._kept is None else self._full_row(which, row)
            pred = contraction.predecessors(self._inn[which], d, self._roots[which][row])
            run = _runs(pred, self._same[which], which == "fwd")
            for a in (pred, run):
                a.setflags(write=False)
            self._cache[key] = (pred, run)
            while len(self._cache) > self.KEEP:
                self._cache.popitem(last=False)
            return pred, run


    def _full_row(self, which: str, row: int) -> np.ndarray:
        kd, ex = self._kept[which]
        return _expanded(kd[row], ex)


def _expanded(kd: np.ndarray, ex: contraction.Expansion) -> np.ndarray:
    """Every vertex's distance of the tree whose kept-vertex row is ``kd`` (a new array)."""
    from . import _kernels as k

    out = np.empty(ex.n_vertices)
    if len(out):
        k.expand_block(kd, ex.tables, ex.step, 0, len(out), out)
    return out


def _same_line(net: Network) -> dict[str, np.ndarray]:
    """Per direction: whether each vertex's neighbour along the tree's straight edges is on its line."""
    same_prev = np.zeros(net.n_vertices, bool)
    same_prev[1:] = net.vline[1:] == net.vline[:-1]
    same_next = np.zeros(net.n_vertices, bool)
    same_next[:-1] = same_prev[1:]
    return {"fwd": same_prev, "rev": same_next}


def walk_runs(pred: np.ndarray, run: np.ndarray, v: int) -> np.ndarray:
    """Follow a tree from ``v`` to its root, jumping over straight runs (Python steps = transitions)."""
    out = [int(v)]
    v = int(v)
    nv = len(pred)
    while True:
        a = int(run[v])
        if a != v:
            out.append(a)
            v = a
        u = int(pred[v])
        if u < 0:
            break
        out.append(u)
        v = u
        if len(out) > nv:
            raise RuntimeError("predecessor cycle")
    return np.array(out, dtype=np.int64)


def walk(pred: np.ndarray, v: int) -> np.ndarray:
    """Follow predecessors from ``v`` to the tree root; returns [v, pred[v], ..., root]."""
    out = [int(v)]
    nv = len(pred)
    while True:
        u = int(pred[out[-1]])
        if u < 0:
            break
        out.append(u)
        if len(out) > nv:
            raise RuntimeError("predecessor cycle")
    return np.array(out, dtype=np.int64)


PARALLEL_MIN_WORK = 500_000  # vertices x trees from which the trees are computed in two processes (fig6: 1.1 M)
PRED_MEMORY_BYTES = 1_500_000_000  # stored predecessors + run tables above this: derived on demand instead
ONE_CONTRACTION_MIN_BYTES = 1_500_000_000  # the trees' distances above this: see _one_contraction_at_a_time
CONTRACT_MIN_TREES = 8  # trees in one direction from which contracting the graph first pays (see contraction.py)
# the same where the compiled search runs (vertices x all trees >= COMPILED_MIN_WORK): its contraction and
# searches are fast enough to pay sooner (4 aircraft x 1000 lines: trees 1.52 -> 0.52 s)
CONTRACT_MIN_TREES_COMPILED = 4
CONTRACT_MIN_VERTICES = 50_000
COMPILED_MIN_WORK = 10_000_000  # vertices x trees from which loading the compiled search (sssp.py) pays


PREDICTED_VERTICES_PER_LINE2 = 1.3  # vertices of a network of n lines / n^2 (bench/scenarios.py's: 1.35-1.5)
RESERVED_VERTICES_PER_LINE2 = 1.5  # the same, at the top of that range: the trees' memory reserved for them
# the largest reserve made beside a build: its pages add to the build's own peak (a 2000-line fallback
# network of 24 aircraft: 2.3 GB on top of the build child's 1.4 GB, 4.25 GB of the machine's memory in
# all, against 3.9 GB without, in the same time), so beyond this the tree workers make their pages
# themselves; fleet24's 1000-line reserve (0.58 GB) stays
RESERVE_BESIDE_BUILD_MAX_BYTES = 1 << 30


def warm_beside_build(n_lines: int, n_trees: int) -> bool:
    """Whether the network about to be built is to be built in a forked child while this process loads and
    warms the compiled search up (sssp.warm: 0.4 s, otherwise paid between the build and the trees):
    forking is usable, the compiled search is, and a network of ``n_lines`` lines is predicted large
    enough for it (PREDICTED_VERTICES_PER_LINE2 x lines^2 x trees >= COMPILED_MIN_WORK). A network that
    turns out smaller is searched by scipy as usual; the warm-up then only took the idle core's time."""
    from . import forked, sssp

    return (PREDICTED_VERTICES_PER_LINE2 * n_lines ** 2 * n_trees >= COMPILED_MIN_WORK and forked.usable()
            and sssp.enabled())


NETWORK_BYTES_PER_VERTEX = 138  # a network's arrays (network/build.py), about 1.5 edges a vertex: 190 MB for 1.4 M


def predicted_network_bytes(n_lines: int) -> int:
    """What the arrays of a network of ``n_lines`` lines are predicted to take (PREDICTED_VERTICES_PER_LINE2,
    the low end of the range: pages made for more than comes are wasted work)."""
    return int(NETWORK_BYTES_PER_VERTEX * PREDICTED_VERTICES_PER_LINE2 * n_lines ** 2)


def while_the_network_is_built(n_lines: int, n_trees: int) -> None:
    """What this process does while a forked child builds a network of ``n_lines`` lines on which
    ``n_trees`` trees are to be searched (coordinate.py, when warm_beside_build): the compiled search
    loaded and warmed up (sssp.warm), and the trees' distances' shared memory reserved with its pages
    made (forked.reserve, RESERVED_VERTICES_PER_LINE2 x lines^2 vertices a tree): otherwise each of the
    tree workers' first writes into a page is a page fault, 0.2-0.4 s of fleet24's trees here. Not
    reserved when that is more than RESERVE_BESIDE_BUILD_MAX_BYTES (memory before time). The pages are made
    at the lowest priority (forked.low_priority: the build runs in two processes at times, and this one's
    page-making would take a core from them); the compiled search is loaded (or, on an empty cache, its
    first loops compiled) at the normal one, as the trees wait for it. The caller ends the reserve
    (forked.release_reserve) once the trees are made."""
    from . import forked, sssp

    sssp.warm()
    # the kept-only trees' rows and bounds (KEPT_SHARE of the vertices, and a float32 pair per KEPT_BLOCK),
    # or the full rows
    nv = int(RESERVED_VERTICES_PER_LINE2 * n_lines ** 2)
    per_vertex = KEPT_SHARE * 8 + 8 / KEPT_BLOCK if kept_rows(nv, n_trees) else 8
    nbytes = int(nv * n_trees * per_vertex)
    if nbytes <= RESERVE_BESIDE_BUILD_MAX_BYTES:  # at the lowest priority: the build keeps the cores
        forked.low_priority(partial(forked.reserve, nbytes))()


@dataclass(frozen=True, slots=True, kw_only=True)
class _TreeJob:
    """Everything one tree computation reads, and the arrays it writes: passed explicitly, never global,
    so that threads planning different networks cannot see each other's graphs."""

    graph: object
    rgraph: object
    src: tuple[int, ...]
    dst: tuple[int, ...]
    same: dict  # "fwd"/"rev" -> see _same_line
    out: dict  # "fwd"/"rev" -> (dist, pred, run) arrays (in shared memory when forked workers write them;
    #            pred and run None when the predecessors are derived later)
    contract: dict  # "fwd"/"rev" -> search that direction over the contracted graph (built where it is used)
    vline: np.ndarray
    built: dict  # "fwd"/"rev" -> Contraction, filled by the process that needs it (each its own copy)


def _runs(pred: np.ndarray, same_line: np.ndarray, forward: bool, out: np.ndarray | None = None) -> np.ndarray:
    """Straight-run jump table of one tree (see walk_runs), written into ``out`` when given."""
    from .sssp import kernels

    n = len(pred)
    run = np.empty(n, np.int32) if out is None else out
    k = kernels("runs")
    if k is not None:
        k.runs(pred, same_line, forward, run)
        return run
    ar = np.arange(n, dtype=np.int32)
    straight = np.zeros(n, bool)
    if forward:  # the tree edge into v is the straight one from v - 1
        np.equal(pred[1:], ar[:-1], out=straight[1:])
        straight &= same_line
        np.maximum.accumulate(np.where(straight, np.int32(0), ar), out=run)
    else:  # the reversed tree's edge out of v is the straight one to v + 1
        np.equal(pred[:-1], ar[1:], out=straight[:-1])
        straight &= same_line
        np.minimum.accumulate(np.where(straight, np.int32(n), ar)[::-1], out=run[::-1])
    return run


def _tree_rows(job: _TreeJob, which: str, rows: list[int]) -> None:
    """Dijkstra from some sources, results written into the job's output arrays."""
    g = job.graph if which == "fwd" else job.rgraph
    srcs = job.src if which == "fwd" else job.dst
    dist, pred, run = job.out[which]
    same = job.same[which]
    if job.contract[which]:
        if which not in job.built:
            _contract_here(job, which)
        c = job.built[which]
        for k, dk in contraction.kept_distance_batches(c, [srcs[r] for r in rows]):
            r = rows[k]  # expanded straight into the output rows
            contraction.expand_tree(c, dk, srcs[r], dist[r], None if pred is None else pred[r])
            if pred is not None:
                _runs(pred[r], same, which == "fwd", out=run[r])
        return
    if pred is None:
        dist[rows] = np.atleast_2d(dijkstra(g, directed=True, indices=[srcs[r] for r in rows]))
        return
    d, p = dijkstra(g, directed=True, indices=[srcs[r] for r in rows], return_predecessors=True)
    d, p = np.atleast_2d(d), np.atleast_2d(p)
    for k, r in enumerate(rows):
        dist[r] = d[k]
        pred[r] = p[k]
        _runs(p[k], same, which == "fwd", out=run[r])


_WORKER_JOB: _TreeJob | _KeptJob | None = None  # set only inside a forked worker process, by _init_worker


def _init_worker(job: _TreeJob | _KeptJob) -> None:
    global _WORKER_JOB  # noqa: PLW0603 - the worker process's own copy; the parent never writes it
    _WORKER_JOB = job


def _worker(task: tuple[str, list[int]]) -> None:
    assert _WORKER_JOB is not None
    _tree_rows(_WORKER_JOB, *task)


def _contracted(nv: int, counts: dict[str, int], contract: bool | None) -> dict[str, bool]:
    """Per direction: searched over the contracted graph (from CONTRACT_MIN_TREES trees in it, or from
    CONTRACT_MIN_TREES_COMPILED where the compiled search will run)."""
    if contract is not None:
        return dict.fromkeys(counts, contract)
    from . import sssp

    least = (CONTRACT_MIN_TREES_COMPILED if nv * sum(counts.values()) >= COMPILED_MIN_WORK and sssp.enabled()
             else CONTRACT_MIN_TREES)
    return {w: n >= least and nv >= CONTRACT_MIN_VERTICES for w, n in counts.items()}


def _all_trees(net: Network, rgraph, same: dict, src: list[int], dst: list[int], workers: int,
               use: dict[str, bool], compiled: bool, with_pred: bool = True) -> dict:
    nv = net.n_vertices
    from . import forked

    alloc = forked.shared_array if workers > 1 else (lambda shape, dtype: np.empty(shape, dtype))
    out = {}
    for which, n in (("fwd", len(src)), ("rev", len(dst))):
        out[which] = ((alloc((n, nv), np.float64), alloc((n, nv), np.int32), alloc((n, nv), np.int32)) if with_pred
                      else (alloc((n, nv), np.float64), None, None))
    counts = {"fwd": len(src), "rev": len(dst)}
    job = _TreeJob(graph=net.graph, rgraph=rgraph, src=tuple(src), dst=tuple(dst), same=same, out=out,
                   contract=use, vline=net.vline, built={})
    tasks = _tasks(counts, use, workers)
    from . import sssp

    if workers > 1 and compiled:
        import multiprocessing as mp

        def pool_of(part: list, warm: bool) -> None:
            # fork: the children inherit the job (graphs, shared output arrays) without pickling it
            with mp.get_context("fork").Pool(workers, initializer=_init_worker, initargs=(job,)) as pool:
                done = pool.map_async(_worker, part, chunksize=1)
                if warm:
                    sssp.warm_closest()  # the parent's numba start-up, while the workers search
                done.get()

        if _one_contraction_at_a_time(nv, counts, use):
            for k, which in enumerate(w for w in ("fwd", "rev") if counts[w]):
                _contract_here(job, which)  # the workers inherit it: one copy, not one each
                pool_of(_dealt(which, counts[which], workers), warm=k == 0)
                del job.built[which]
        else:
            pool_of(tasks, warm=True)
    elif workers > 1:
        _split_with_child(job, tasks)
    else:
        for t in tasks:
            _tree_rows(job, *t)
    return out


KEPT_BLOCK = 32  # vertices per block of the kept-only trees' bounds (coordinate.CLOSEST_BLOCK)
KEPT_TASK_TREES = 4  # trees per task of the kept-only trees' pool (the two workers share the tasks out)
# the compiled loops the kept-only trees need: their search, and every reader of their distances
KEPT_KERNELS = ("search", "contract", "expand", "bounds", "value", "values", "expand_block", "window_kept",
                "closest_kept", "walk_kept")
KEPT_SHARE = 0.5  # kept vertices / all vertices of a contracted Mikado network (0.50 on the bench layouts)
# full rows from this size on are not stored: the kept vertices' rows instead (shortest_path_trees). Below it
# the full rows' pages are made beside the network's build (RESERVE_BESIDE_BUILD_MAX_BYTES) and the readers
# of full rows are faster (12 x 1000: tie rule 0.07 against 0.24 s, candidates 0.11 against 0.25 s); above it
# the workers would make 1.75 GB of pages themselves (48 x 1000: trees 9.5-10.2 -> 7.0-7.3 s here, with the
# tie rule 1.9 -> 2.5 s, measured side by side while this machine ran slow)
KEPT_MIN_BYTES = 1 << 30


def kept_rows(n_vertices: int, n_trees: int) -> bool:
    """Whether trees over ``n_vertices`` vertices, ``n_trees`` of them, keep only their kept vertices' rows:
    their full rows would take KEPT_MIN_BYTES or more, and every loop they need is compiled (KEPT_KERNELS)."""
    from . import sssp

    return n_vertices * n_trees * 8 >= KEPT_MIN_BYTES and sssp.kernels(*KEPT_KERNELS) is not None


@dataclass(frozen=True, slots=True, kw_only=True)
class _KeptJob:
    """What the kept-only trees' workers read and write (see _kept_trees)."""

    built: dict  # "fwd"/"rev" -> Contraction
    roots: dict  # "fwd"/"rev" -> network vertex of each tree's root
    kept: dict  # "fwd"/"rev" -> kept-vertex distance rows (shared memory when forked workers write them)
    bounds: dict  # "fwd"/"rev" -> (lo, hi) float32 rows of KEPT_BLOCK bounds (_kernels.bounds)


_SCRATCH: list = []  # this process's full-row buffer for the kept-only trees' expansion


def _kept_task(job: _KeptJob, which: str, r0: int, r1: int) -> None:
    """Trees r0 .. r1 - 1 of one direction: their kept vertices' distances straight into the job's rows;
    each expanded once into a scratch row (reused) for its block bounds (the contraction's level passes,
    contraction.expand_tree: faster than a pass that expands block by block without the row)."""
    from .sssp import kernels

    c = job.built[which]
    rows = job.kept[which]
    sssp_distances(c.graph, [int(c.kept_id[s]) for s in job.roots[which][r0:r1]], out=rows[r0:r1],
                   fast=c.search_layout())
    if not _SCRATCH or len(_SCRATCH[0]) != c.n_vertices:
        _SCRATCH[:] = [np.empty(c.n_vertices)]
    full = _SCRATCH[0]
    view = read_only(full, np.float64)
    k = kernels("bounds")
    lo, hi = job.bounds[which]
    for r in range(r0, r1):
        contraction.expand_tree(c, rows[r], job.roots[which][r], full, None)
        k.bounds(view, KEPT_BLOCK, lo[r], hi[r])


def _kept_worker(task: tuple[str, int, int]) -> None:
    assert _WORKER_JOB is not None
    _kept_task(_WORKER_JOB, *task)


def _kept_trees(net: Network, rgraph, src: list[int], dst: list[int], workers: int) -> tuple[dict, dict, dict]:
    """The trees of both directions as kept-vertex rows: (rows, expansions, bounds) by direction. Both
    contractions are made here first, on two threads (the compiled contraction releases the GIL), so that
    the rows can be allocated at their size and the workers share one copy of each; the trees are then
    dealt out KEPT_TASK_TREES at a time to a pool of ``workers`` (forked: they inherit it all), or made
    here with one worker."""
    from concurrent.futures import ThreadPoolExecutor

    from . import forked, sssp

    roots = {"fwd": list(src), "rev": list(dst)}

    def con(which: str) -> tuple[contraction.Contraction, contraction.Expansion]:
        g, gt = (net.graph, rgraph) if which == "fwd" else (rgraph, net.graph)
        c = contraction.contract(g, gt, net.vline, 1 if which == "fwd" else -1, roots[which])
        c.search_layout()  # here, for the workers to share
        return c, contraction.expansion(c)

    with ThreadPoolExecutor(max_workers=2) as pool:
        made = dict(zip(("fwd", "rev"), pool.map(con, ("fwd", "rev"))))
    built = {w: m[0] for w, m in made.items()}
    ex = {w: m[1] for w, m in made.items()}
    alloc = forked.shared_array if workers > 1 else (lambda shape, dtype: np.empty(shape, dtype))
    nb = -(-net.n_vertices // KEPT_BLOCK)
    kept = {w: alloc((len(roots[w]), len(built[w].kept)), np.float64) for w in roots}
    bounds = {w: (alloc((len(roots[w]), nb), np.float32), alloc((len(roots[w]), nb), np.float32)) for w in roots}
    job = _KeptJob(built=built, roots=roots, kept=kept, bounds=bounds)
    tasks = [(w, r0, min(r0 + KEPT_TASK_TREES, len(roots[w]))) for w in ("fwd", "rev")
             for r0 in range(0, len(roots[w]), KEPT_TASK_TREES)]
    if workers > 1:
        import multiprocessing as mp

        with mp.get_context("fork").Pool(workers, initializer=_init_worker, initargs=(job,)) as pool:
            done = pool.map_async(_kept_worker, tasks, chunksize=1)
            sssp.warm_closest()  # the parent's numba start-up, while the workers search
            done.get()
    else:
        for t in tasks:
            _kept_task(job, *t)
    for a in (*kept.values(), *(b for pair in bounds.values() for b in pair)):
        a.setflags(write=False)
    return kept, ex, bounds


def _one_contraction_at_a_time(nv: int, counts: dict[str, int], use: dict[str, bool]) -> bool:
    """Whether a pool's two workers search one direction after the other over one contraction made here,
    instead of one direction each over its own: when the trees' distances alone take more than
    ONE_CONTRACTION_MIN_BYTES. Memory before time: a 2000-line fallback network of 24 aircraft holds
    2.2 GB of distances, and a second contraction (0.3 GB) on top; the contraction made here instead of
    in the workers side by side costs its time once more (1.5 s there)."""
    return all(use.values()) and (counts["fwd"] + counts["rev"]) * nv * 8 > ONE_CONTRACTION_MIN_BYTES


def _contract_here(job: _TreeJob, which: str) -> None:
    """The contraction _tree_rows would make for ``which``, made in this process and kept in the job."""
    g, gt = (job.graph, job.rgraph) if which == "fwd" else (job.rgraph, job.graph)
    srcs = job.src if which == "fwd" else job.dst
    job.built[which] = contraction.contract(g, gt, job.vline, 1 if which == "fwd" else -1, list(srcs))
    job.built[which].search_layout()


def _split_with_child(job: _TreeJob, tasks: list[tuple[str, list[int]]]) -> None:
    """Every other task in one forked child, the rest here, both writing into the job's shared arrays
    (forked.side_by_side: should the child fail, its rows are computed here after all). Cheaper than a
    pool (no worker start-up, nothing pickled), so it pays from a fig6-sized network on."""
    from . import forked

    def rows(part):
        return lambda: [_tree_rows(job, *t) for t in part]

    forked.side_by_side(rows(tasks[0::2]), rows(tasks[1::2]))


def _tasks(counts: dict[str, int], contracted: dict[str, bool], workers: int) -> list[tuple[str, list[int]]]:
    """The trees split over the workers. With two workers and contracted searches in both directions of
    similar size, one worker takes each direction, so each contraction is built once; otherwise each
    direction's rows are dealt out in turn."""
    nf, nr = counts["fwd"], counts["rev"]
    if workers == 2 and contracted["fwd"] and contracted["rev"] and 2 * min(nf, nr) >= max(nf, nr):
        return [("fwd", list(range(nf))), ("rev", list(range(nr)))]
    return [t for which, n in counts.items() for t in _dealt(which, n, workers)]


def _dealt(which: str, n: int, workers: int) -> list[tuple[str, list[int]]]:
    """The ``n`` trees of one direction dealt out in turn to the workers (the ones that get any)."""
    return [(which, rows) for k in range(workers) if (rows := list(range(k, n, workers)))]


def shortest_path_trees(net: Network, vehicle_ids: list[str], target_keys: list[str],
                        workers: int | None = None, contract: bool | None = None,
                        derive_pred: bool | None = None, kept: bool | None = None) -> Trees:
    """2n Dijkstra trees (scipy.sparse.csgraph): forward per vehicle, reversed per target replica.

    Problems from PARALLEL_MIN_WORK vertices x trees on use both cores: the trees are split between
    this process and a forked child (with the compiled search, over a pool of two while this process
    warms numba up), all writing into shared memory (scipy's Dijkstra holds the GIL). Forking is only
    safe while no other thread runs (forked.usable), so otherwise (a caller planning in threads) the
    trees are computed serially. coordinate.py's own thread pool runs after the trees, never beside a
    fork.

    A direction with at least CONTRACT_MIN_TREES trees on a large network (CONTRACT_MIN_TREES_COMPILED
    where the compiled search runs) is searched over the contracted graph (contraction.py: half the
    vertices, same trees up to rounding); ``contract`` True/False forces it either way (tests compare
    the two). The predecessors are not stored but
    derived from the distances where a path is read (``_DerivedTrees``) when the compiled search is in
    use (its walk finds each path vertex's predecessor as it goes: no per-tree pass, a third less
    memory) or when storing them would take more than PRED_MEMORY_BYTES; ``derive_pred`` forces
    either way.

    Where the compiled search runs with every loop in the cache (KEPT_KERNELS) and the full rows would
    take KEPT_MIN_BYTES or more (kept_rows), the trees keep only their kept vertices' distances
    (``fwd_kept``/``rev_kept``: half the memory, no full rows written) with the tables that read any
    vertex's from them (``fwd_ex``/``rev_ex``: Trees.value, Trees.row, and the compiled readers in
    coordinate.py), and each tree's block bounds (Trees.block_bounds), made by the workers as they go;
    ``kept`` forces it (True; with the compiled loops) or the full rows (False).
    """

    src = [net.release_vertex[v] for v in vehicle_ids]
    dst = [net.target_vertex[k] for k in target_keys]
    if workers is None:
        big = net.n_vertices * (len(src) + len(dst)) >= PARALLEL_MIN_WORK
        from . import forked

        workers = 2 if big and forked.usable() else 1
    nv = net.n_vertices
    use = _contracted(nv, {"fwd": len(src), "rev": len(dst)}, contract)
    from . import sssp

    # the compiled search (numba's start-up ~0.65 s) for large contracted searches: loaded once here,
    # inherited by forked workers
    compiled = any(use.values()) and nv * (len(src) + len(dst)) >= COMPILED_MIN_WORK and sssp.warm()
    if derive_pred is None:  # with the compiled loops, a path's predecessors are found as it is walked
        derive_pred = compiled or (len(src) + len(dst)) * nv * 8 > PRED_MEMORY_BYTES
    rgraph, same = net.reversed_graph(), _same_line(net)  # once, for the searches and the derived trees
    if kept is None:
        kept = compiled and derive_pred and all(use.values()) and kept_rows(nv, len(src) + len(dst))
    elif kept and not (sssp.warm() and sssp.kernels(*KEPT_KERNELS) is not None):
        raise ValueError("kept-only trees need the compiled loops (numba, and sssp.warm_all in this process)")
    if kept:
        rows, ex, bounds = _kept_trees(net, rgraph, src, dst, workers)
        derived = _DerivedTrees(net, rgraph, same, {"fwd": src, "rev": dst}, {},
                                kept={w: (rows[w], ex[w]) for w in rows})
        return Trees(net=net, sources=tuple(vehicle_ids), sinks=tuple(target_keys), fwd_dist=None, rev_dist=None,
                     fwd_kept=rows["fwd"], rev_kept=rows["rev"], fwd_ex=ex["fwd"], rev_ex=ex["rev"],
                     derived=derived, _bounds={KEPT_BLOCK: (*bounds["fwd"], *bounds["rev"])})
    out = _all_trees(net, rgraph, same, src, dst, workers, use, compiled, with_pred=not derive_pred)
    for a in (*out["fwd"], *out["rev"]):
        if a is not None:
            a.setflags(write=False)
    (fd, fp, fwd_run), (rd, rp, rev_run) = out["fwd"], out["rev"]
    derived = (_DerivedTrees(net, rgraph, same, {"fwd": src, "rev": dst}, {"fwd": fd, "rev": rd})
               if derive_pred else None)
    return Trees(net=net, sources=tuple(vehicle_ids), sinks=tuple(target_keys), fwd_dist=fd, fwd_pred=fp,
                 rev_dist=rd, rev_pred=rp, fwd_run=fwd_run, rev_run=rev_run, derived=derived)
