"""numba-compiled loops for large networks: the bucketed search of sssp.py and the per-tree passes of
contraction.py and search.py (each gives bitwise what its numpy form gives; tests/test_sssp.py checks).
Imported only when a large network is searched: numba loads here, and compiles once per machine."""

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def search(nbr, nw, xptr, xidx, xw, sources, delta, slots, out):  # pragma: no cover - compiled by numba
    """Distances from each of ``sources`` into the rows of ``out``; False if the entry pool ran out. The graph
    as sssp.Layout holds it: each vertex's first two out-edges side by side (``nbr``, ``nw``), the edges of
    vertices with more in the CSR rows ``xptr``/``xidx``/``xw``, in the graph's own order either way."""
    n = nbr.shape[0]
    cap = 3 * n + len(xidx) + 1  # at least one entry per vertex and edge
    ent_v = np.empty(cap, np.int32)
    ent_next = np.empty(cap, np.int64)
    head = np.empty(slots, np.int64)
    mask = slots - 1
    for k in range(len(sources)):
        dist = out[k]
        for i in range(n):
            dist[i] = np.inf
        for i in range(slots):
            head[i] = -1
        free = -1  # entries given back, as a list through ent_next
        src = sources[k]
        dist[src] = 0.0
        ent_v[0] = src
        ent_next[0] = -1
        head[0] = 0
        top = 1  # entries never used start here
        pending = 1
        base = 0  # the bucket being emptied
        while pending > 0:
            slot = base & mask
            while head[slot] != -1:
                e = head[slot]
                head[slot] = ent_next[e]
                pending -= 1
                u = ent_v[e]
                ent_next[e] = free
                free = e
                du = dist[u]
                if np.int64(du / delta) != base:
                    continue  # stale: u was improved into a lower bucket and settled there
                first = nbr[u, 0]
                if first >= -1:  # up to two edges, side by side
                    j0, j1 = 0, 0
                else:  # more: the overflow row
                    j0, j1 = xptr[-2 - first], xptr[-1 - first]
                for a in range(2 if first >= -1 else j1 - j0):
                    if first >= -1:
                        v = nbr[u, a]
                        if v < 0:
                            break
                        nd = du + nw[u, a]
                    else:
                        v = xidx[j0 + a]
                        nd = du + xw[j0 + a]
                    if nd < dist[v]:
                        dist[v] = nd
                        if free != -1:
                            f = free
                            free = ent_next[f]
                        elif top < cap:
                            f = top
                            top += 1
                        else:
                            return False
                        b = np.int64(nd / delta) & mask
                        ent_v[f] = v
                        ent_next[f] = head[b]
                        head[b] = f
                        pending += 1
            base += 1
    return True


@njit(cache=True, nogil=True)
def expand(d, kept, dk, lev, prev, w, grp, other_src, other_w):  # pragma: no cover - compiled by numba
    """contraction._expand for networks whose contracted vertices have at most one other in-edge each:
    ``lev`` (all levels in order), ``prev``, ``w``, ``grp`` concatenated."""
    for i in range(len(kept)):
        d[kept[i]] = dk[i]
    ng = len(other_src)
    for i in range(len(lev)):
        a = d[prev[i]] + w[i]
        g = grp[i]
        if g < ng:
            o = d[other_src[g]] + other_w[g]
            if o < a:
                a = o
        d[lev[i]] = a


@njit(cache=True, nogil=True)
def predecessors_two(pred, template, d, v2, a, wa, b, wb):  # pragma: no cover - compiled by numba
    """contraction.predecessors for the one- and two-in-edge vertices."""
    for i in range(len(pred)):
        pred[i] = template[i]
    for i in range(len(v2)):
        da = d[a[i]]
        db = d[b[i]]
        ca = da + wa[i]
        cb = db + wb[i]
        pred[v2[i]] = b[i] if (cb < ca) or (cb == ca and db < da) else a[i]


@njit(cache=True, nogil=True)
def predecessors_finish(pred, d, source, no_pred):  # pragma: no cover - compiled by numba
    for i in range(len(pred)):
        if d[i] == np.inf:
            pred[i] = no_pred
    pred[source] = no_pred


@njit(cache=True, nogil=True)
def runs(pred, same_line, forward, out):  # pragma: no cover - compiled by numba
    """search._runs: the first (forward) or last (reversed) vertex of each vertex's straight run."""
    n = len(pred)
    if forward:
        cur = 0
        for v in range(n):
            if v > 0 and pred[v] == v - 1 and same_line[v]:
                out[v] = cur
            else:
                cur = v
                out[v] = v
    else:
        cur = n
        for v in range(n - 1, -1, -1):
            if v < n - 1 and pred[v] == v + 1 and same_line[v]:
                out[v] = cur
            else:
                cur = v
                out[v] = v


@njit(cache=True, nogil=True)
def _pred_of(indptr, indices, data, d, source, v, no_pred):  # pragma: no cover - compiled by numba
    """contraction.predecessors for one vertex: its in-edge source of least d(u) + w, on a tie the
    smaller d(u), then the first; ``indptr``/``indices``/``data``: the in-edges (CSR of the transpose)."""
    if v == source or d[v] == np.inf:
        return no_pred
    j0, j1 = indptr[v], indptr[v + 1]
    if j0 == j1:
        return no_pred
    best = indices[j0]
    bd = d[best]
    bc = bd + data[j0]
    for j in range(j0 + 1, j1):
        u = indices[j]
        du = d[u]
        c = du + data[j]
        if c < bc or (c == bc and du < bd):
            best, bd, bc = u, du, c
    return best


@njit(cache=True, nogil=True)
def walk(indptr, indices, data, d, source, same_line, step, v, no_pred, out):  # pragma: no cover - numba
    """search.walk_runs over the tree of the distances ``d`` without its predecessor and run tables: from
    ``v`` to the root, each vertex's predecessor found from its in-edges as it is reached, straight runs
    (predecessor ``v - step`` on the same line) collapsed to their ends. Writes the vertices into
    ``out`` (length n + 1) and returns their count, -1 on a cycle."""
    n = len(d)
    k = 0
    out[k] = v
    k += 1
    while True:
        a = v
        u = _pred_of(indptr, indices, data, d, source, a, no_pred)
        while u == a - step and same_line[a]:
            a = u
            u = _pred_of(indptr, indices, data, d, source, a, no_pred)
        if a != v:
            out[k] = a
            k += 1
        if u < 0:
            return k
        if k >= n:
            return -1
        out[k] = u
        k += 1
        v = u


@njit(cache=True, nogil=True, inline="always")
def _members(f, q, p0, p1, lo, hi, idx, val, k):  # pragma: no cover - compiled by numba
    """The window's members among vertices p0 .. p1 - 1 written from ``k`` on; returns the new count."""
    for p in range(p0, p1):
        v = f[p] + q[p]
        if v >= lo and v <= hi:
            idx[k] = p
            val[k] = v
            k += 1
    return k


@njit(cache=True, nogil=True)
def window(f, q, lo, hi, idx, val):  # pragma: no cover - compiled by numba
    """coordinate.candidate_order's window: the vertices p with lo <= f[p] + q[p] <= hi, ascending, into
    ``idx`` and their sums into ``val``; returns how many."""
    return _members(f, q, 0, len(f), lo, hi, idx, val, 0)


@njit(cache=True, nogil=True)
def window_pruned(f, q, flo, fhi, rlo, rhi, sb, lo, hi, idx, val):  # pragma: no cover - compiled by numba
    """window() with the rows' block bounds (float32, rounded outwards): a block of ``sb`` vertices whose
    bounds put every sum outside [lo, hi] holds no member and is skipped; the same members, ascending."""
    n = len(f)
    k = 0
    for b in range((n + sb - 1) // sb):
        if not ((np.float64(flo[b]) + rlo[b] > hi) or (np.float64(fhi[b]) + rhi[b] < lo)):
            k = _members(f, q, b * sb, min(b * sb + sb, n), lo, hi, idx, val, k)
    return k


@njit(cache=True, nogil=True)
def _block_min(f, q, g, p0, p1):  # pragma: no cover - compiled by numba
    """min over p0 <= p < p1 of |f[p] + q[p] - g|, in four independent running minima (a minimum is
    exact in any order; one chain of compares is 2.6 times slower here)."""
    m0 = m1 = m2 = m3 = np.inf
    p = p0
    while p + 4 <= p1:
        v0 = abs((f[p] + q[p]) - g)
        v1 = abs((f[p + 1] + q[p + 1]) - g)
        v2 = abs((f[p + 2] + q[p + 2]) - g)
        v3 = abs((f[p + 3] + q[p + 3]) - g)
        m0 = v0 if v0 < m0 else m0
        m1 = v1 if v1 < m1 else m1
        m2 = v2 if v2 < m2 else m2
        m3 = v3 if v3 < m3 else m3
        p += 4
    while p < p1:
        v0 = abs((f[p] + q[p]) - g)
        m0 = v0 if v0 < m0 else m0
        p += 1
    m0 = m1 if m1 < m0 else m0
    m2 = m3 if m3 < m2 else m2
    return m2 if m2 < m0 else m0


@njit(cache=True, nogil=True, inline="always")
def _cannot_beat(flo, fhi, rlo, rhi, fr, cr, k, g, best):  # pragma: no cover - compiled by numba
    """Block k's bounds (forward row fr, reversed row cr) put every through-length in it at least ``best``
    from the goal ``g``: rounding is monotonic, so fl(f + q) lies within [fl(lo_f + lo_q), fl(hi_f + hi_q)]."""
    return (np.float64(flo[fr, k]) + rlo[cr, k] - g >= best
            or g - (np.float64(fhi[fr, k]) + rhi[cr, k]) >= best)


@njit(cache=True, nogil=True, inline="always")
def _first_at(f, q, g, m, p0, p1):  # pragma: no cover - compiled by numba
    """The first p0 <= p < p1 whose |f[p] + q[p] - g| is ``m`` (p1 if none)."""
    for p in range(p0, p1):
        if abs((f[p] + q[p]) - g) == m:
            return p
    return p1


@njit(cache=True, nogil=True)
def bounds(x, sb, lo, hi):  # pragma: no cover - compiled by numba
    """The least and the largest value of each block of ``sb`` consecutive entries of ``x`` (the last
    block may be shorter), into the float32 ``lo`` and ``hi`` rounded outwards (half the memory; a bound
    looser by at most a float32 step, some 0.01 m at 100 km): what closest prunes its blocks by."""
    n = len(x)
    for b in range((n + sb - 1) // sb):
        p0 = b * sb
        p1 = min(p0 + sb, n)
        mn = np.inf
        mx = -np.inf
        for p in range(p0, p1):
            v = x[p]
            mn = v if v < mn else mn
            mx = v if v > mx else mx
        a = np.float32(mn)
        if a > mn:
            a = np.nextafter(a, np.float32(-np.inf))
        z = np.float32(mx)
        if z < mx:
            z = np.nextafter(z, np.float32(np.inf))
        lo[b] = a
        hi[b] = z


@njit(cache=True, nogil=True)
def closest(fwd, frows, goals, rev, crows, allowed, best_k, flo, fhi, rlo, rhi, sb):  # pragma: no cover
    """coordinate.prolongation_matrix's search: for each allowed pair (vehicle a, column b) the first
    vertex p of least |fwd[frows[a], p] + rev[crows[b], p] - goals[a]| (0 when every length is
    infinite), into ``best_k[a, b]``. Chunk by chunk over the vertices, so that every tree is read
    from memory once for all pairs (the chunks of all trees stay in cache). Within a chunk, each block
    of ``sb`` vertices is skipped when the blocks' bounds (``flo``/``fhi``: bounds() of each fwd row,
    ``rlo``/``rhi`` of each rev row) show that no sum in it can come closer to the goal than the best
    so far: rounding is monotonic, so fl(f + q) lies within [fl(lo_f + lo_q), fl(hi_f + hi_q)] and a
    skipped block holds no vertex a full scan would pick. In a block scanned the least value first
    (_block_min), the vertex only where it beats the best so far."""
    n = fwd.shape[1]
    mi, mj = len(frows), len(crows)
    bv = np.full((mi, mj), np.inf)
    for a in range(mi):
        for b in range(mj):
            best_k[a, b] = 0
    step = 4096
    for p0 in range(0, n, step):
        p1 = min(p0 + step, n)
        k0, k1 = p0 // sb, (p1 + sb - 1) // sb
        for a in range(mi):
            fr = frows[a]
            f = fwd[fr]
            g = goals[a]
            for b in range(mj):
                if not allowed[a, b]:
                    continue
                cr = crows[b]
                q = rev[cr]
                best = bv[a, b]
                for k in range(k0, k1):
                    if _cannot_beat(flo, fhi, rlo, rhi, fr, cr, k, g, best):
                        continue
                    s0 = k * sb
                    s1 = min(s0 + sb, n)
                    m = _block_min(f, q, g, s0, s1)
                    if m < best:
                        best_k[a, b] = _first_at(f, q, g, m, s0, s1)
                        best = m
                bv[a, b] = best


# Kept-vertex rows (search.py's Trees on large networks store only the contracted graph's distances):
# ``ex`` is a contraction.Expansion's tables (kept_id, w, group, g_start, g_src, g_w) and ``step`` its
# direction; a contracted vertex's distance is min(its other in-edges from kept vertices, its line
# neighbour's + the straight edge), contraction._expand's very operations, so every value is bitwise the
# expanded tree's.


@njit(cache=True, nogil=True, inline="always")
def _contracted(d, kd, w, group, g_start, g_src, g_w, v):  # pragma: no cover - compiled by numba
    """The distance of contracted vertex ``v`` whose line neighbour (v - step) has distance ``d``."""
    a = d + w[v]
    g = group[v]
    for e in range(g_start[g], g_start[g + 1]):
        o = kd[g_src[e]] + g_w[e]
        if o < a:
            a = o
    return a


@njit(cache=True, nogil=True, inline="always")
def _value(kd, kept_id, w, group, g_start, g_src, g_w, step, v):  # pragma: no cover - compiled by numba
    u = v
    while kept_id[u] < 0:
        u -= step
    d = kd[kept_id[u]]
    while u != v:
        u += step
        d = _contracted(d, kd, w, group, g_start, g_src, g_w, u)
    return d


@njit(cache=True, nogil=True)
def value(kd, ex, step, v):  # pragma: no cover - compiled by numba
    """The full network's distance of vertex ``v`` from the kept-vertex row ``kd``: back along its line to
    the kept vertex its run starts at, then forward through the run."""
    kept_id, w, group, g_start, g_src, g_w = ex
    return _value(kd, kept_id, w, group, g_start, g_src, g_w, step, v)


@njit(cache=True, nogil=True)
def values(kd, ex, step, vs, out):  # pragma: no cover - compiled by numba
    """value() of each vertex of ``vs``, into ``out``."""
    kept_id, w, group, g_start, g_src, g_w = ex
    for i in range(len(vs)):
        out[i] = _value(kd, kept_id, w, group, g_start, g_src, g_w, step, vs[i])


@njit(cache=True, nogil=True, inline="always")
def _block(kd, kept_id, w, group, g_start, g_src, g_w, step, s0, s1, buf):  # pragma: no cover - numba
    if step == 1:
        d = _value(kd, kept_id, w, group, g_start, g_src, g_w, step, s0)
        buf[0] = d
        for v in range(s0 + 1, s1):
            k = kept_id[v]
            d = kd[k] if k >= 0 else _contracted(d, kd, w, group, g_start, g_src, g_w, v)
            buf[v - s0] = d
    else:
        d = _value(kd, kept_id, w, group, g_start, g_src, g_w, step, s1 - 1)
        buf[s1 - 1 - s0] = d
        for v in range(s1 - 2, s0 - 1, -1):
            k = kept_id[v]
            d = kd[k] if k >= 0 else _contracted(d, kd, w, group, g_start, g_src, g_w, v)
            buf[v - s0] = d


@njit(cache=True, nogil=True)
def expand_block(kd, ex, step, s0, s1, buf):  # pragma: no cover - compiled by numba
    """The distances of vertices s0 .. s1 - 1 into buf[0 : s1 - s0], each run in its own direction."""
    kept_id, w, group, g_start, g_src, g_w = ex
    _block(kd, kept_id, w, group, g_start, g_src, g_w, step, s0, s1, buf)


@njit(cache=True, nogil=True)
def window_kept(fk, fex, rk, rex, flo, fhi, rlo, rhi, sb, lo, hi, idx, val):  # pragma: no cover - numba
    """window() over kept-vertex rows (forward ``fk``, reversed ``rk``): blocks of ``sb`` vertices whose
    bounds (float32, rounded outwards) put every sum outside [lo, hi] are skipped, the others expanded.
    coordinate._candidates asks for a part of the window around its goal at a time: [goal - D, goal + D]
    within it, the members strictly within D of the goal filtered there."""
    fid, fw, fgr, fgs, fsrc, fgw = fex
    rid, rw, rgr, rgs, rsrc, rgw = rex
    n = len(fid)
    fb = np.empty(sb)
    qb = np.empty(sb)
    k = 0
    for b in range((n + sb - 1) // sb):
        if (np.float64(flo[b]) + rlo[b] > hi) or (np.float64(fhi[b]) + rhi[b] < lo):
            continue
        s0 = b * sb
        s1 = min(s0 + sb, n)
        _block(fk, fid, fw, fgr, fgs, fsrc, fgw, 1, s0, s1, fb)
        _block(rk, rid, rw, rgr, rgs, rsrc, rgw, -1, s0, s1, qb)
        for i in range(s1 - s0):
            v = fb[i] + qb[i]
            if v >= lo and v <= hi:
                idx[k] = s0 + i
                val[k] = v
                k += 1
    return k


@njit(cache=True, nogil=True)
def closest_kept(fk, frows, goals, rk, crows, allowed, best_k, best_v, flo, fhi, rlo, rhi, sb, fex, rex,
                 c0, c1):  # pragma: no cover - compiled by numba
    """closest() over kept-vertex rows, for the vertices c0 .. c1 - 1 (c0 a multiple of ``sb``), also writing
    each pair's least deviation into ``best_v``: the blocks scanned are expanded once per row and chunk
    (each chunk's blocks of every row stay in cache). On the 48-aircraft bench layout half of all blocks
    of a row are scanned for one pair or another. (Starting each pair from the block its bounds make
    most promising, to prune from the start, scanned no fewer blocks: 5.7 % of the pairs' either way.)"""
    fid, fw, fgr, fgs, fsrc, fgw = fex
    rid, rw, rgr, rgs, rsrc, rgw = rex
    mi, mj = len(frows), len(crows)
    for a in range(mi):
        for b in range(mj):
            best_k[a, b] = 0
            best_v[a, b] = np.inf
    nsb = max(1, 4096 // sb)
    step = nsb * sb
    fbuf = np.empty((mi, step))
    rbuf = np.empty((mj, step))
    fdone = np.zeros((mi, nsb), np.bool_)
    rdone = np.zeros((mj, nsb), np.bool_)
    for p0 in range(c0, c1, step):
        p1 = min(p0 + step, c1)
        fdone[:, :] = False
        rdone[:, :] = False
        k0 = p0 // sb
        for a in range(mi):
            fr = frows[a]
            g = goals[a]
            f = fbuf[a]
            for b in range(mj):
                if not allowed[a, b]:
                    continue
                cr = crows[b]
                q = rbuf[b]
                best = best_v[a, b]
                for kk in range((p1 - p0 + sb - 1) // sb):
                    k = k0 + kk
                    if _cannot_beat(flo, fhi, rlo, rhi, fr, cr, k, g, best):
                        continue
                    s0 = p0 + kk * sb
                    s1 = min(s0 + sb, p1)
                    o0, o1 = s0 - p0, s1 - p0
                    if not fdone[a, kk]:
                        _block(fk[fr], fid, fw, fgr, fgs, fsrc, fgw, 1, s0, s1, f[o0:o1])
                        fdone[a, kk] = True
                    if not rdone[b, kk]:
                        _block(rk[cr], rid, rw, rgr, rgs, rsrc, rgw, -1, s0, s1, q[o0:o1])
                        rdone[b, kk] = True
                    m = _block_min(f, q, g, o0, o1)
                    if m < best:
                        best_k[a, b] = p0 + _first_at(f, q, g, m, o0, o1)
                        best = m
                best_v[a, b] = best


@njit(cache=True, nogil=True)
def _pred_kept(indptr, indices, data, kd, kept_id, w, group, g_start, g_src, g_w, step, source, v,
               no_pred):  # pragma: no cover - compiled by numba
    """_pred_of with the distances read from a kept-vertex row."""
    dv = _value(kd, kept_id, w, group, g_start, g_src, g_w, step, v)
    if v == source or dv == np.inf:
        return no_pred
    j0, j1 = indptr[v], indptr[v + 1]
    if j0 == j1:
        return no_pred
    best = indices[j0]
    bd = _value(kd, kept_id, w, group, g_start, g_src, g_w, step, best)
    bc = bd + data[j0]
    for j in range(j0 + 1, j1):
        u = indices[j]
        du = _value(kd, kept_id, w, group, g_start, g_src, g_w, step, u)
        c = du + data[j]
        if c < bc or (c == bc and du < bd):
            best, bd, bc = u, du, c
    return best


@njit(cache=True, nogil=True)
def walk_kept(indptr, indices, data, kd, ex, source, same_line, step, v, no_pred, out):  # pragma: no cover
    """walk() over the tree of a kept-vertex row."""
    kept_id, w, group, g_start, g_src, g_w = ex
    n = len(kept_id)
    k = 0
    out[k] = v
    k += 1
    while True:
        a = v
        u = _pred_kept(indptr, indices, data, kd, kept_id, w, group, g_start, g_src, g_w, step, source, a, no_pred)
        while u == a - step and same_line[a]:
            a = u
            u = _pred_kept(indptr, indices, data, kd, kept_id, w, group, g_start, g_src, g_w, step, source, a,
                           no_pred)
        if a != v:
            out[k] = a
            k += 1
        if u < 0:
            return k
        if k >= n:
            return -1
        out[k] = u
        k += 1
        v = u


@njit(cache=True, nogil=True)
def contract(indptr, idx, wt, vline, step, keep, tptr, tsrc, tw):  # pragma: no cover - compiled by numba
    """contraction.contract's tables in a few passes over the vertices (the numpy form makes some twenty
    whole-array passes): the same arrays, the same sums in the same order. ``indptr``/``idx``/``wt``:
    the searched graph (CSR), ``tptr``/``tsrc``/``tw`` its transpose. Returns (kept, kept_id, cptr,
    cindices, cdata, lev, lev_bounds, lev_w, lev_group, other_src, other_w, other_first)."""
    n = len(indptr) - 1
    chain = np.empty(n, np.bool_)  # one out-edge, straight to the next vertex of the same line
    n_kept = 0
    for v in range(n):
        u = v + step
        c = 0 <= u < n and vline[v] == vline[u] and indptr[v + 1] - indptr[v] == 1 and idx[indptr[v]] == u
        chain[v] = c
        if not c:
            n_kept += 1
    for s in keep:
        if chain[s]:
            chain[s] = False
            n_kept += 1
    kept = np.empty(n_kept, np.int64)
    kept_id = np.empty(n, np.int32)
    k = 0
    for v in range(n):
        if chain[v]:
            kept_id[v] = -1
        else:
            kept[k] = v
            kept_id[v] = k
            k += 1
    # each vertex's run end (the kept vertex its straight run leads to, by its kept index), its straight
    # length to it, and its place in its run counted from the kept vertex before it (1: right after it)
    end_id = np.empty(n, np.int32)
    to_end = np.empty(n)
    place = np.empty(n, np.int32)
    for i in range(n):  # against the searched direction: from each run's end back to its start
        v = n - 1 - i if step == 1 else i
        if chain[v]:
            end_id[v] = end_id[v + step]
            to_end[v] = wt[indptr[v]] + to_end[v + step]
        else:
            end_id[v] = kept_id[v]
            to_end[v] = 0.0
    max_place = 0
    for i in range(n):  # along the searched direction
        v = i if step == 1 else n - 1 - i
        if chain[v]:
            p = place[v - step] + 1 if 0 <= v - step < n else 1
            place[v] = p
            if p > max_place:
                max_place = p
        else:
            place[v] = 0
    # contracted edges: every out-edge of a kept vertex, followed to the end of the run it enters
    cptr = np.empty(n_kept + 1, np.int64)
    cptr[0] = 0
    for i in range(n_kept):
        cptr[i + 1] = cptr[i] + (indptr[kept[i] + 1] - indptr[kept[i]])
    cind = np.empty(cptr[n_kept], np.int32)
    cdata = np.empty(cptr[n_kept])
    e = 0
    for i in range(n_kept):
        for j in range(indptr[kept[i]], indptr[kept[i] + 1]):
            w = idx[j]
            cdata[e] = wt[j] + to_end[w]
            cind[e] = end_id[w]
            e += 1
    # in-edges of contracted vertices: the straight one (its weight, read below), and the others grouped by
    # destination
    n_other = 0
    for v in range(n):
        if chain[v]:
            for j in range(tptr[v], tptr[v + 1]):
                if tsrc[j] != v - step:
                    n_other += 1
    o_src = np.empty(n_other, tsrc.dtype)
    o_w = np.empty(n_other)
    o_first = np.empty(n_other, np.int64)
    # contracted vertices by their place, ascending, each place's in vertex order
    bounds = np.zeros(max_place + 1, np.int64)
    for v in range(n):
        if chain[v]:
            bounds[place[v]] += 1
    for p in range(1, max_place + 1):
        bounds[p] += bounds[p - 1]
    fill = np.empty(max_place + 1, np.int64)
    fill[0] = 0
    for p in range(1, max_place + 1):  # a loop: numba takes seconds to compile a slice assignment
        fill[p] = bounds[p - 1]
    n_lev = bounds[-1]
    lev = np.empty(n_lev, np.int64)
    lev_w = np.empty(n_lev)
    lev_group = np.empty(n_lev, np.int64)
    e = 0
    g = 0
    for v in range(n):
        if not chain[v]:
            continue
        at = fill[place[v]]
        fill[place[v]] += 1
        lev[at] = v
        lev_w[at] = np.inf
        grp = -1
        for j in range(tptr[v], tptr[v + 1]):
            if tsrc[j] == v - step:
                lev_w[at] = tw[j]  # the straight in-edge (the last, should there be parallel ones)
            else:
                if grp == -1:
                    grp = g
                    o_first[g] = e
                    g += 1
                o_src[e] = tsrc[j]
                o_w[e] = tw[j]
                e += 1
        lev_group[at] = grp
    for i in range(n_lev):
        if lev_group[i] == -1:
            lev_group[i] = g  # no other in-edge: the group past the last
    return kept, kept_id, cptr, cind, cdata, lev, bounds, lev_w, lev_group, o_src, o_w, o_first[:g]


def _signatures() -> dict:
    """Each loop's argument types as the planner calls it (``rc``: a read-only array, ``wc``: a writable
    one, C order): compile_all compiles exactly these, so that a plan after it compiles nothing
    (tests/test_sssp.py checks that against a plan)."""
    from numba import types as t

    def rc(dtype, ndim=1):
        return t.Array(dtype, ndim, "C", readonly=True)

    def wc(dtype, ndim=1):
        return t.Array(dtype, ndim, "C")

    i32, i64, f32, f64, b1 = t.int32, t.int64, t.float32, t.float64, t.boolean
    ex = t.Tuple((rc(i32), rc(f64), rc(i32), rc(i64), rc(i32), rc(f64)))  # contraction.Expansion.tables
    return {
        "search": [(wc(i32, 2), wc(f64, 2), wc(i64), wc(i32), wc(f64), wc(i64), f64, i64, wc(f64, 2))],
        "contract": [(rc(i64), rc(i64), rc(f64), rc(i64), i64, rc(i64), rc(i64), rc(i64), rc(f64))],
        "expand": [(wc(f64), wc(i64), wc(f64), wc(i64), wc(i64), wc(f64), wc(i64), wc(i64), wc(f64))],
        "predecessors_two": [(wc(i32), wc(i32), d, wc(i32), wc(i64), wc(f64), wc(i64), wc(f64))
                             for d in (wc(f64), rc(f64))],
        "predecessors_finish": [(wc(i32), d, i64, i64) for d in (wc(f64), rc(f64))],
        "runs": [(wc(i32), wc(b1), b1, wc(i32))],
        "walk": [(wc(i64), wc(i64), wc(f64), rc(f64), i64, wc(b1), i64, i64, i64, wc(i64))],
        "window": [(rc(f64), rc(f64), f64, f64, wc(i64), wc(f64))],
        "window_pruned": [(rc(f64), rc(f64), rc(f32), rc(f32), rc(f32), rc(f32), i64, f64, f64, wc(i64), wc(f64))],
        "bounds": [(rc(f64), i64, wc(f32), wc(f32))],
        "value": [(rc(f64), ex, i64, i64)],
        "values": [(rc(f64), ex, i64, wc(i64), wc(f64))],
        "expand_block": [(rc(f64), ex, i64, i64, i64, wc(f64))],
        "window_kept": [(rc(f64), ex, rc(f64), ex, rc(f32), rc(f32), rc(f32), rc(f32), i64, f64, f64, wc(i64),
                         wc(f64))],
        "closest_kept": [(rc(f64, 2), wc(i64), wc(f64), rc(f64, 2), wc(i64), wc(b1, 2), wc(i64, 2), wc(f64, 2),
                          rc(f32, 2), rc(f32, 2), rc(f32, 2), rc(f32, 2), i64, ex, ex, i64, i64)],
        "walk_kept": [(wc(i64), wc(i64), wc(f64), rc(f64), ex, i64, wc(b1), i64, i64, i64, wc(i64))],
        "closest": [(rc(f64, 2), wc(i64), wc(f64), rc(f64, 2), wc(i64), wc(b1, 2), wc(i64, 2), rc(f32, 2),
                     rc(f32, 2), rc(f32, 2), rc(f32, 2), i64)],
    }


def uncached() -> set[str] | None:
    """The loops (by name) not all of whose signatures numba's cache holds for this machine's CPU; None
    when that cannot be told (numba's cache index is internal: then the caller assumes they are)."""
    try:
        out = set()
        for name, sigs in _signatures().items():
            f = globals()[name]
            magic = f.targetctx.codegen().magic_tuple()
            have = {key[0] for key in f._cache._cache_file._load_index() if key[1] == magic}
            if not all(tuple(s) in have for s in sigs):
                out.add(name)
        return out
    except Exception:  # noqa: BLE001 - any change in numba's internals: no answer
        return None


def compile_all() -> None:
    """Compile (or load) every loop for every signature in _signatures(), into numba's cache."""
    for name, sigs in _signatures().items():
        for s in sigs:
            globals()[name].compile(tuple(s))


def _compile_once() -> None:
    """compile_all at the lowest priority, unless another process is doing it for the same cache (a lock
    file per cache location in the temporary directory): several cold plans at once start one compile."""
    import fcntl
    import hashlib
    import os
    import tempfile

    os.nice(19)  # the planning process that started it keeps the cores
    where = f"{os.environ.get('NUMBA_CACHE_DIR', '')}|{os.path.abspath(__file__)}"
    name = f"gcs-planner-compile-{os.getuid()}-{hashlib.sha1(where.encode()).hexdigest()[:12]}.lock"
    with open(os.path.join(tempfile.gettempdir(), name), "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return  # another process compiles them
        compile_all()


if __name__ == "__main__":  # python -m gcs_planner._kernels: what sssp.py starts in the background
    _compile_once()
