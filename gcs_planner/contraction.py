"""Shortest-path trees over a Mikado network with its pass-through vertices contracted.

Every transition of a Mikado network leaves one line at an *exit* vertex (one edge in, two out) and
joins another at an *entry* vertex (two in, one out), so about half of all vertices have a single
out-edge: the straight piece to the next vertex of their line. A path that reaches such a vertex
can only go on along the line until the next vertex with a choice. Contracting those runs gives a
graph with half the vertices and two thirds of the edges on which Dijkstra takes half the time;
the distances of the contracted vertices and the predecessors of all vertices are then recovered
from the kept vertices' distances with a few array passes:

* a contracted vertex ``v`` is reached either along its line from ``v - step`` or by one of its
  other in-edges, whose sources are all kept (a contracted vertex's only out-edge is straight), so
  ``d(v) = min(best other in-edge, d(v - step) + w)``, evaluated run by run in line order;
* the predecessor of every vertex is the in-edge source ``u`` minimising ``d(u) + w``; on an exact
  tie the source with the smaller ``d(u)`` wins, which is the one scipy's Dijkstra settles (and so
  records) first.

Distances of the kept vertices are sums of the same edge weights in another order, so they agree
with a plain Dijkstra to floating-point rounding (1e-7 m on 80 km networks); ``tests/test_contraction``
checks distances and trees against scipy on random networks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import sssp
from .arrays import read_only

NO_PRED = -9999  # scipy's predecessor value for roots and unreachable vertices


@dataclass(frozen=True, slots=True)
class InEdges:
    """Every vertex's in-edges in the searched graph, by in-degree: what a tree is read from."""

    n_vertices: int
    one: tuple[np.ndarray, np.ndarray]  # vertices with one in-edge, and its source
    two: tuple[np.ndarray, ...]  # vertices with two in-edges: vertex, source a, weight a, source b, weight b
    many: tuple[np.ndarray, ...]  # the rest (3 or more): in-edge sources, weights, group starts, counts, vertices
    template: np.ndarray  # predecessors before a tree is read: the one-in-edge vertices' sources, NO_PRED elsewhere


def in_edges(graph_t: sp.csr_array) -> InEdges:
    """The in-edge tables of the graph whose transpose (CSR) is ``graph_t``."""
    tptr, tsrc, tw = graph_t.indptr, graph_t.indices, graph_t.data
    indeg = np.diff(tptr)
    v1 = np.flatnonzero(indeg == 1).astype(np.int32)
    v2 = np.flatnonzero(indeg == 2).astype(np.int32)
    a2 = tptr[v2]
    vm = np.flatnonzero(indeg > 2).astype(np.int32)
    em = np.repeat(indeg > 2, indeg)
    template = np.full(graph_t.shape[0], NO_PRED, np.int32)
    template[v1] = tsrc[tptr[v1]]
    return InEdges(n_vertices=graph_t.shape[0], one=(v1, tsrc[tptr[v1]]),
                   two=(v2, tsrc[a2], tw[a2], tsrc[a2 + 1], tw[a2 + 1]),
                   many=(tsrc[em], tw[em], np.concatenate([[0], np.cumsum(indeg[vm])[:-1]]).astype(np.int64),
                         indeg[vm], vm), template=template)


@dataclass(frozen=True, slots=True)
class Contraction:
    """One search direction of a network: the contracted graph and the tables that expand its trees."""

    step: int  # +1: the searched graph's straight edges go v -> v + 1 (forward trees); -1: reversed
    graph: sp.csr_array  # kept vertices only
    kept: np.ndarray  # network index of every kept vertex
    kept_id: np.ndarray  # network index -> kept index (-1: contracted)
    # the contracted vertices by their place in their run (1, 2, ...), all levels concatenated in order
    # (level k is lev[bounds[k]:bounds[k + 1]]), with what each reads:
    lev: np.ndarray
    lev_bounds: np.ndarray
    lev_prev: np.ndarray  # its neighbour before it on its line (lev - step)
    lev_w: np.ndarray  # the weight of the straight edge from that neighbour
    lev_group: np.ndarray  # its group of other in-edges (n_groups: none)
    other_src: np.ndarray  # non-straight in-edges of contracted vertices, grouped by destination
    other_w: np.ndarray
    other_start: np.ndarray | None  # first edge of each group (None: every group is one edge)
    n_groups: int
    graph_t: sp.csr_array  # the searched graph's transpose (its in-edges)
    inn: InEdges | None = None  # in_edges(graph_t), made when a tree's predecessors are first needed
    fast: sssp.Layout | None = None  # the graph as the compiled search reads it (search_layout), made once

    @property
    def n_vertices(self) -> int:
        return len(self.kept_id)

    def search_layout(self) -> sssp.Layout | None:
        """sssp.layout(graph), made once (a process that forks tree workers makes it first, so that they
        share it); None where the compiled search is not in use, or the graph has no edge."""
        if self.fast is None and sssp.kernels("search") is not None and self.graph.nnz:
            object.__setattr__(self, "fast", sssp.layout(self.graph))  # a cache on a frozen dataclass
        return self.fast

    def in_edge_tables(self) -> InEdges:
        """in_edges(graph_t), made once (only trees that store their predecessors read it)."""
        if self.inn is None:
            object.__setattr__(self, "inn", in_edges(self.graph_t))  # a cache on a frozen dataclass
        return self.inn


@dataclass(frozen=True, slots=True)
class Expansion:
    """What reads a full-network distance from a row of kept-vertex distances (one search direction):
    the compiled loops' ``ex`` tuple (_kernels.value and the others). A contracted vertex's distance is
    min(its other in-edges, all from kept vertices; its line neighbour's (v - step) + the straight edge),
    as _expand computes it."""

    step: int
    kept_id: np.ndarray  # int32, network index -> kept index (-1: contracted)
    w: np.ndarray  # float64: the straight in-edge's weight of each contracted vertex (0 for kept ones)
    group: np.ndarray  # int32: each contracted vertex's group of other in-edges (len(g_start) - 2: none)
    g_start: np.ndarray  # int64: each group's first edge, then twice the edge count (the empty "none" group)
    g_src: np.ndarray  # int32: kept index of each other in-edge's source
    g_w: np.ndarray  # float64: its weight

    @property
    def tables(self) -> tuple:
        return self.kept_id, self.w, self.group, self.g_start, self.g_src, self.g_w

    @property
    def n_vertices(self) -> int:
        return len(self.kept_id)


def expansion(c: Contraction) -> Expansion:
    """The Expansion of a contraction's trees (read-only arrays, the compiled loops' signature)."""
    n = c.n_vertices
    w = np.zeros(n)
    w[c.lev] = c.lev_w
    group = np.full(n, c.n_groups, np.int32)
    group[c.lev] = c.lev_group
    ne = len(c.other_src)
    starts = np.arange(c.n_groups) if c.other_start is None else np.asarray(c.other_start)
    g_start = np.concatenate([starts, [ne, ne]]).astype(np.int64)
    g_src = c.kept_id[c.other_src]
    if (g_src < 0).any():
        raise AssertionError("a contracted vertex's other in-edge comes from a contracted vertex; this is a bug")
    return Expansion(c.step, read_only(c.kept_id, np.int32), read_only(w, np.float64), read_only(group, np.int32),
                     read_only(g_start, np.int64), read_only(g_src, np.int32), read_only(c.other_w, np.float64))


def contract(graph: sp.csr_array, graph_t: sp.csr_array, vline: np.ndarray, step: int,
             keep: list[int]) -> Contraction:
    """Contract ``graph`` (CSR, searched from the vertices ``keep``, which stay); ``graph_t`` is its
    transpose (the in-edges). ``vline`` gives each vertex's line; a line's vertices are consecutive."""
    k = sssp.kernels("contract")
    if k is not None:
        return _contract_compiled(k, graph, graph_t, vline, step, keep)
    n = graph.shape[0]
    ar = np.arange(n, dtype=np.int32)
    indptr, idx, wt = graph.indptr, graph.indices, graph.data
    outdeg = np.diff(indptr)
    chain = np.zeros(n, bool)  # one out-edge, straight to the next vertex of the same line
    if step == 1:
        chain[:-1] = vline[:-1] == vline[1:]
    else:
        chain[1:] = vline[1:] == vline[:-1]
    chain &= outdeg == 1
    maybe = np.nonzero(chain)[0]
    chain[maybe] = idx[indptr[maybe]] == maybe + step
    chain[np.asarray(keep, dtype=np.int64)] = False
    links = np.nonzero(chain)[0]
    kept = np.nonzero(~chain)[0]
    kept_id = np.full(n, -1, np.int32)
    kept_id[kept] = np.arange(len(kept), dtype=np.int32)

    # the kept vertex each vertex's run ends at, and the straight length from the vertex to it
    w_out = np.zeros(n)
    w_out[links] = wt[indptr[links]]
    if step == 1:
        run_end = np.minimum.accumulate(np.where(chain, n, ar)[::-1])[::-1]
        run_start = np.maximum.accumulate(np.where(chain, -1, ar))
    else:
        run_end = np.maximum.accumulate(np.where(chain, -1, ar))
        run_start = np.minimum.accumulate(np.where(chain, n, ar)[::-1])[::-1]
    to_end = _run_sums(w_out, links, _by_place(links, np.abs(run_end[links] - links)), step)

    # contracted edges: every out-edge of a kept vertex, followed to the end of the run it enters
    src = np.repeat(ar, outdeg)
    from_kept = ~chain[src]
    v, w = idx[from_kept], wt[from_kept]
    ends = run_end[v]
    cptr = np.zeros(len(kept) + 1, np.int64)
    cptr[1:] = np.cumsum(outdeg[kept])
    cgraph = sp.csr_array((w + to_end[v], kept_id[ends].astype(np.int32), cptr), shape=(len(kept), len(kept)))

    # in-edges (the searched graph's transpose): straight ones and the others
    tptr, tsrc, tw = graph_t.indptr, graph_t.indices, graph_t.data
    indeg = np.diff(tptr)
    tdst = np.repeat(ar, indeg)
    straight = tsrc == tdst - step
    w_straight = np.full(n, np.inf)
    w_straight[tdst[straight]] = tw[straight]
    other = ~straight & chain[tdst]
    o_src, o_w, o_dst = tsrc[other], tw[other], tdst[other]
    o_first = np.flatnonzero(np.r_[True, o_dst[1:] != o_dst[:-1]]) if len(o_dst) else np.zeros(0, np.int64)

    # contracted vertices by their place in their run (1: right after a kept vertex), in line order,
    # with what each level reads (gathered once here, not once per tree)
    levels = _by_place(links, np.abs(links - run_start[links]))
    lev = np.concatenate(levels) if levels else np.zeros(0, np.int64)
    bounds = np.concatenate([[0], np.cumsum([len(x) for x in levels])]).astype(np.int64)
    n_groups = len(o_first)
    group_of = np.full(n, n_groups, np.int64)
    group_of[o_dst[o_first]] = np.arange(n_groups)

    return Contraction(step=step, graph=cgraph, kept=kept, kept_id=kept_id, lev=lev, lev_bounds=bounds,
                       lev_prev=lev - step, lev_w=w_straight[lev], lev_group=group_of[lev],
                       other_src=o_src, other_w=o_w, other_start=None if n_groups == len(o_dst) else o_first,
                       n_groups=n_groups, graph_t=graph_t)


def _contract_compiled(k, graph: sp.csr_array, graph_t: sp.csr_array, vline: np.ndarray, step: int,
                       keep: list[int]) -> Contraction:
    """contract with _kernels.contract: the same tables (tests/test_sssp.py compares every array)."""
    i64, f64 = (lambda a: read_only(a, np.int64)), (lambda a: read_only(a, np.float64))
    (kept, kept_id, cptr, cind, cdata, lev, bounds, lev_w, lev_group, o_src, o_w,
     o_first) = k.contract(i64(graph.indptr), i64(graph.indices), f64(graph.data), i64(vline), step, i64(keep),
                           i64(graph_t.indptr), i64(graph_t.indices), f64(graph_t.data))
    o_src = o_src.astype(graph_t.indices.dtype, copy=False)  # as the numpy form's
    n_groups = len(o_first)
    return Contraction(step=step, graph=sp.csr_array((cdata, cind, cptr), shape=(len(kept), len(kept))), kept=kept,
                       kept_id=kept_id, lev=lev, lev_bounds=bounds, lev_prev=lev - step, lev_w=lev_w,
                       lev_group=lev_group, other_src=o_src, other_w=o_w,
                       other_start=None if n_groups == len(o_src) else o_first, n_groups=n_groups,
                       graph_t=graph_t)


def _by_place(vertices: np.ndarray, place: np.ndarray) -> tuple[np.ndarray, ...]:
    """``vertices`` grouped by ``place`` (1, 2, ...): one array per place."""
    if not len(vertices):
        return ()
    order = np.argsort(place.astype(np.int16 if place.max() < 2**15 else np.int64), kind="stable")
    bounds = np.cumsum(np.bincount(place))
    return tuple(vertices[order[bounds[k - 1]:bounds[k]]] for k in range(1, len(bounds)))


def _run_sums(w_out: np.ndarray, links: np.ndarray, from_end: tuple[np.ndarray, ...], step: int) -> np.ndarray:
    """Straight length from every vertex to the end of its run, summed along the run from its end
    (local sums, so the rounding does not grow with the line's length); 0 for kept vertices."""
    out = np.zeros(len(w_out))
    for vs in from_end:
        out[vs] = w_out[vs] + out[vs + step]
    return out


def trees(c: Contraction, sources: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Distances and predecessors of the full network from each source, as scipy's dijkstra gives them."""
    dist = np.empty((len(sources), c.n_vertices))
    pred = np.empty((len(sources), c.n_vertices), np.int32)
    for k, dk in kept_distance_batches(c, sources):
        expand_tree(c, dk, sources[k], dist[k], pred[k])
    return dist, pred


def kept_distances(c: Contraction, sources: list[int]) -> np.ndarray:
    """Shortest distances over the contracted graph (sssp.py: scipy's Dijkstra's values, found faster):
    one row of kept-vertex distances per source."""
    return sssp.distances(c.graph, [int(c.kept_id[s]) for s in sources], fast=c.search_layout())


def kept_distance_batches(c: Contraction, sources: list[int], batch: int = 4):
    """``kept_distances`` a few sources at a time (memory): yields (index into sources, row)."""
    for b0 in range(0, len(sources), batch):
        for k, row in enumerate(kept_distances(c, sources[b0:b0 + batch])):
            yield b0 + k, row


def expand_tree(c: Contraction, dk: np.ndarray, source: int, dist: np.ndarray, pred: np.ndarray | None) -> None:
    """One tree of the full network from its kept-vertex distances ``dk``, written into ``dist`` (and
    ``pred`` unless None)."""
    k = sssp.kernels("expand")
    if k is not None and c.other_start is None:
        k.expand(dist, c.kept, dk, c.lev, c.lev_prev, c.lev_w, c.lev_group, c.other_src, c.other_w)
    else:
        dist[c.kept] = dk  # every other vertex is on one of the levels _expand fills in
        _expand(c, dist)
    if pred is not None:
        predecessors(c.in_edge_tables(), dist, source, out=pred)


def _expand(c: Contraction, d: np.ndarray) -> None:
    """Fill in the contracted vertices' distances from the kept ones (in place)."""
    other = np.empty(c.n_groups + 1)
    other[-1] = np.inf  # the group of vertices without other in-edges
    if c.n_groups and c.other_start is None:
        np.add(d[c.other_src], c.other_w, out=other[:-1])
    elif c.n_groups:
        np.minimum.reduceat(d[c.other_src] + c.other_w, c.other_start, out=other[:-1])
    b = c.lev_bounds
    for k in range(len(b) - 1):
        lev, prev, w, grp = (a[b[k]:b[k + 1]] for a in (c.lev, c.lev_prev, c.lev_w, c.lev_group))
        d[lev] = np.minimum(other[grp], d[prev] + w)


def predecessors(c: InEdges, d: np.ndarray, source: int, out: np.ndarray | None = None) -> np.ndarray:
    """The shortest-path tree of the distances ``d``: each vertex's best in-edge source (on an exact tie
    the source with the smaller distance, which Dijkstra settles first; then the first in order);
    written into ``out`` when given."""
    pred = np.empty(c.n_vertices, np.int32) if out is None else out
    v2, a, wa, b, wb = c.two
    k = sssp.kernels("predecessors_two", "predecessors_finish")
    if k is not None:
        k.predecessors_two(pred, c.template, d, v2, a, wa, b, wb)
    else:
        np.copyto(pred, c.template)
        da, db = d[a], d[b]
        ca, cb = da + wa, db + wb
        pred[v2] = np.where((cb < ca) | ((cb == ca) & (db < da)), b, a)
    src, w, start, count, vm = c.many
    if len(vm):
        du = d[src]
        cand = du + w
        tie = cand == np.repeat(np.minimum.reduceat(cand, start), count)
        du_tie = np.where(tie, du, np.inf)
        pick = tie & (du_tie == np.repeat(np.minimum.reduceat(du_tie, start), count))
        first = np.minimum.reduceat(np.where(pick, np.arange(len(cand)), len(cand)), start)
        pred[vm] = src[first]
    if k is not None:
        k.predecessors_finish(pred, d, source, NO_PRED)
        return pred
    unreached = np.isinf(d)
    if unreached.any():
        pred[unreached] = NO_PRED
    pred[source] = NO_PRED
    return pred
