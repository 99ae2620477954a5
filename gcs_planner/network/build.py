"""Building the Mikado flight network: crossings, transitions, feasibility filter and CSR graph."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import shapely

from ..scenario import Scenario, VehicleType
from ..wind import Wind, ground_speed, local_wind_vector
from . import clothoid as cl
from .lines import APPROACH, RANDOM, RELEASE, TANGENT, LineSet, approach_line, random_lines, release_line, tangent_lines

MIN_TURN_RAD = np.radians(1.0)  # crossings flatter than this get no transition
CURVE_TEST_STEP_M = 80.0  # curve sampling for the obstacle test: chord error <= 0.8 m at R = 1000 m
CIRCLE_SEGMENTS = 64  # polygon circumscribing a threat circle (for the straight-line intervals)
CHORD_MARGIN_M = 1.0  # the curve bulges <= 0.8 m from its 80 m test chords


@dataclass(frozen=True, slots=True, kw_only=True)
class Network:
    """A flight network for one vehicle type. Edge arrays are in CSR order (edge id = CSR index)."""

    vtype: VehicleType
    sigma: float
    lines: LineSet
    vx: np.ndarray
    vy: np.ndarray
    vangle: np.ndarray
    vline: np.ndarray
    vs: np.ndarray
    graph: sp.csr_array
    e_src: np.ndarray
    e_dst: np.ndarray
    e_len: np.ndarray
    e_dpsi: np.ndarray  # signed turn of a transition (0 for straight edges)
    e_kappa: np.ndarray  # manoeuvre curvature of a transition (0 for straight edges)
    e_key: np.ndarray  # src * n_vertices + dst, sorted (edge lookup)
    release_vertex: dict[str, int]
    target_vertex: dict[str, int]  # key "target_id#k" (k-th approach heading)
    stats: dict = field(default_factory=dict)
    wind: Wind | None = None  # None: still air, graph weights are lengths
    wind_xy: np.ndarray | None = None  # the wind in the local frame (m/s) when there is wind
    design_speed_mps: float = 0.0  # the speed the curves are built for (curvature = a / v^2)

    @property
    def n_vertices(self) -> int:
        return len(self.vx)

    @property
    def n_edges(self) -> int:
        return len(self.e_src)

    def reversed_graph(self) -> sp.csr_array:
        return self.graph.T.tocsr()

    def edge_ids(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Edge ids of the edges u -> v (which must exist)."""
        u = np.asarray(u, dtype=np.int64)
        v = np.asarray(v, dtype=np.int64)
        key = self.e_key
        q = u * self.n_vertices + v
        idx = np.searchsorted(key, q)
        if np.any(idx >= len(key)) or np.any(key[np.minimum(idx, len(key) - 1)] != q):
            raise ValueError("path uses an edge that is not in the network")
        return idx


def forbidden_parts(sc: Scenario) -> tuple[list[shapely.Geometry], list[tuple[float, float, float]]]:
    """Forbidden polygons (inflated obstacles, the area's outside) and exact circles (inflated threats)."""
    clr = sc.mission.clearance_m
    polys: list[shapely.Geometry] = []
    for o in sc.obstacles:
        for part in shapely.get_parts(o.polygon):
            polys.append(part.buffer(clr, quad_segs=8) if clr > 0 else part)
    outside = sc.area.convex_hull.difference(sc.area)
    if not outside.is_empty and outside.area > 1e-6 * sc.area.area:
        polys.extend(g for g in shapely.get_parts(outside) if g.area > 0)
    circles = [(t.xy[0], t.xy[1], t.radius_m + clr) for t in sc.threats]
    return polys, circles


def free_space(sc: Scenario, polys: list[shapely.Geometry], circles: list[tuple[float, float, float]]
               ) -> shapely.Geometry:
    """The area minus the forbidden polygons and polygons circumscribing the threat circles (prepared)."""
    q = CIRCLE_SEGMENTS // 4
    discs = [shapely.Point(cx, cy).buffer(R / np.cos(np.pi / CIRCLE_SEGMENTS) + 0.01, quad_segs=q)
             for cx, cy, R in circles]
    geoms = polys + discs
    free = sc.area.difference(shapely.union_all(geoms)) if geoms else sc.area
    shapely.prepare(free)
    return free


def _segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    ab = b - a
    u = np.clip(((c - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-18), 0.0, 1.0)
    q = a + ab * u[:, None]
    return np.hypot(q[:, 0] - c[0], q[:, 1] - c[1])


def _triangle_hits_circle(p: np.ndarray, q: np.ndarray, r: np.ndarray, c: np.ndarray, R: float) -> np.ndarray:
    """Triangles (p, q, r) that intersect the closed disc (c, R)."""
    near = (_segment_distance(p, q, c) <= R) | (_segment_distance(q, r, c) <= R) | (_segment_distance(r, p, c) <= R)

    def side(a, b):
        return (b[:, 0] - a[:, 0]) * (c[1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[0] - a[:, 0])

    s1, s2, s3 = side(p, q), side(q, r), side(r, p)
    inside = ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))
    return near | inside


def _free_intervals(p0: np.ndarray, d: np.ndarray, length: np.ndarray, free: shapely.Geometry
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Free pieces of every line as (line, s_start, s_end), sorted by line then s."""
    segs = shapely.linestrings(np.stack([p0, p0 + length[:, None] * d], axis=1))
    inter = shapely.intersection(segs, free)
    parts, idx = shapely.get_parts(inter, return_index=True)
    if len(parts) == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    # only line parts (points where a line grazes the free space are useless)
    is_line = shapely.get_type_id(parts) == 1
    parts, idx = parts[is_line], idx[is_line]
    coords, cidx = shapely.get_coordinates(parts, return_index=True)
    s = np.einsum("ij,ij->i", coords - p0[idx[cidx]], d[idx[cidx]])
    smin = np.full(len(parts), np.inf)
    smax = np.full(len(parts), -np.inf)
    np.minimum.at(smin, cidx, s)
    np.maximum.at(smax, cidx, s)
    order = np.lexsort((smin, idx))
    return idx[order].astype(np.int64), smin[order], smax[order]


class _Intervals:
    def __init__(self, line: np.ndarray, s0: np.ndarray, s1: np.ndarray, scale: float) -> None:
        self.scale = scale
        self.k0 = line * scale + s0
        self.k1 = line * scale + s1
        self.line = line

    def which(self, line: np.ndarray, s: np.ndarray, tol: float = 1e-6) -> np.ndarray:
        """Index of the free interval holding (line, s), or -1."""
        k = line * self.scale + s
        i = np.searchsorted(self.k0, k + tol, side="right") - 1
        ok = (i >= 0)
        ic = np.maximum(i, 0)
        ok &= (self.line[ic] == line) & (k <= self.k1[ic] + tol)
        return np.where(ok, i, -1)


def build_lines(sc: Scenario, vtype: VehicleType, rng: np.random.Generator, n_lines: int,
                free: shapely.Geometry) -> LineSet:
    """All lines of one network: random, tangent, release (vehicles of this type), approach (all targets)."""
    area = sc.area
    p_r, a_r, l_r = random_lines(area, n_lines, rng)
    cap = max(8, n_lines // 10)
    p_t, a_t, l_t = tangent_lines(sc, free, cap)
    p0 = [p_r, p_t]
    ang = [a_r, a_t]
    ln = [l_r, l_t]
    kind = [np.full(len(a_r), RANDOM, np.int8), np.full(len(a_t), TANGENT, np.int8)]
    owner = [""] * (len(a_r) + len(a_t))
    special = [np.full(len(a_r) + len(a_t), np.nan)]
    for v in sc.vehicles:
        if v.type != vtype:
            continue
        p, a, L = release_line(area, v.xy, v.angle_rad)
        p0.append(p[None]), ang.append(np.array([a])), ln.append(np.array([L]))
        kind.append(np.array([RELEASE], np.int8)), owner.append(v.id), special.append(np.array([0.0]))
    for t in sc.targets:
        for k, a_t in enumerate(t.approach_angles_rad):
            p, a, L, st = approach_line(area, t.xy, a_t)
            p0.append(p[None]), ang.append(np.array([a])), ln.append(np.array([L]))
            kind.append(np.array([APPROACH], np.int8)), owner.append(f"{t.id}#{k}"), special.append(np.array([st]))
    return LineSet(p0=np.vstack(p0), angle=np.mod(np.concatenate(ang), 2 * np.pi), length=np.concatenate(ln),
                   kind=np.concatenate(kind), owner=tuple(owner), special_s=np.concatenate(special))


def design_speed(vtype: VehicleType, wind: Wind) -> float:
    """The speed a vehicle type's curves are built for.

    Still air: the nominal speed (the seed paper's rule, unchanged). In wind: the highest ground
    speed the vehicle can reach, its maximum airspeed plus the wind speed, so that every curve
    keeps Vg^2 * kappa within the lateral-acceleration limit on any course.
    """
    return vtype.speed_mps if wind.calm else vtype.max_speed_mps + wind.speed_mps


def edge_times(src_angle: np.ndarray, dpsi: np.ndarray, kappa: np.ndarray, length: np.ndarray, sigma: float,
               va: float, w: np.ndarray) -> np.ndarray:
    """Flight time of every edge at true airspeed ``va`` in the wind ``w`` (local frame).

    Straight edges (dpsi 0) fly one course; transitions are integrated over their heading
    (Gauss-Legendre nodes on each clothoid and on the arc)."""
    out = length / ground_speed(va, src_angle, w)
    tr = np.nonzero(dpsi != 0)[0]
    if len(tr):
        head, wts = cl.heading_quadrature(dpsi[tr], kappa[tr], sigma)
        out[tr] = (wts / ground_speed(va, src_angle[tr, None] + head, w)).sum(1)
    return out


def build_network(sc: Scenario, vtype: VehicleType, rng: np.random.Generator, *, n_lines: int | None = None,
                  progress: Callable[[str], None] | None = None) -> Network:
    """Build the flight network of one vehicle type.

    In still air the graph's edge weights are lengths. In wind (``sc.mission.wind``) they are flight
    times at the type's nominal airspeed times that airspeed ("still-air-equivalent metres"), so
    the shortest-path trees run on time while every caller keeps working in metres of nominal flight.
    """
    t_all = time.perf_counter()
    wind = sc.mission.wind
    v_design = design_speed(vtype, wind)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    n_lines = sc.mission.lines if n_lines is None else n_lines
    polys, circles = forbidden_parts(sc)
    free = free_space(sc, polys, circles)
    lines = build_lines(sc, vtype, rng, n_lines, free)
    timings["lines"] = time.perf_counter() - t0
    if progress:
        progress(f"network: {len(lines)} lines")

    # ---------------------------------------------------------------- free pieces of the lines
    t0 = time.perf_counter()
    P, A, Ln = lines.p0, lines.angle, lines.length
    D = lines.direction
    iv_line, iv_s0, iv_s1 = _free_intervals(P, D, Ln, free)
    scale = float(Ln.max() + 1e4) if len(Ln) else 1.0
    iv = _Intervals(iv_line, iv_s0, iv_s1, scale)
    timings["free_intervals"] = time.perf_counter() - t0

    # ---------------------------------------------------------------- crossings
    t0 = time.perf_counter()
    n = len(lines)
    ii, jj = np.triu_indices(n, k=1)
    cross = D[ii, 0] * D[jj, 1] - D[ii, 1] * D[jj, 0]
    ok = np.abs(cross) > np.sin(MIN_TURN_RAD)
    ii, jj, cross = ii[ok], jj[ok], cross[ok]
    w = P[jj] - P[ii]
    ti = (w[:, 0] * D[jj, 1] - w[:, 1] * D[jj, 0]) / cross
    tj = (w[:, 0] * D[ii, 1] - w[:, 1] * D[ii, 0]) / cross
    ok = (ti >= 0) & (ti <= Ln[ii]) & (tj >= 0) & (tj <= Ln[jj])
    ii, jj, ti, tj = ii[ok], jj[ok], ti[ok], tj[ok]
    # turn from line i onto line j (signed, CCW positive)
    dpsi = np.mod(A[jj] - A[ii] + np.pi, 2 * np.pi) - np.pi
    n_cross = len(ii)
    timings["crossings"] = time.perf_counter() - t0

    # ---------------------------------------------------------------- transitions (candidates)
    t0 = time.perf_counter()
    sigma = cl.sharpness_from_roll_rate(v_design, vtype.roll_rate_dps)
    max_turn = np.radians(sc.mission.max_turn_deg)
    kappas = np.array([a / v_design**2 for a in vtype.maneuver_lateral_accels_mps2])
    # both directions: (from, to, s_from_at_crossing, s_to_at_crossing, signed turn)
    f_line = np.concatenate([ii, jj])
    t_line = np.concatenate([jj, ii])
    f_s = np.concatenate([ti, tj])
    t_s = np.concatenate([tj, ti])
    turn = np.concatenate([dpsi, -dpsi])
    allowed = np.abs(turn) <= max_turn
    f_line, t_line, f_s, t_s, turn = f_line[allowed], t_line[allowed], f_s[allowed], t_s[allowed], turn[allowed]
    cand = []
    for kap in kappas:
        dist = cl.tangent_distance(turn, kap, sigma)
        s_a = f_s - dist
        s_b = t_s + dist
        good = (s_a >= 0) & (s_b <= Ln[t_line])
        # both ends in free space and in the same free piece as the crossing on each line
        ia = iv.which(f_line[good], s_a[good])
        ic_a = iv.which(f_line[good], f_s[good])
        ib = iv.which(t_line[good], s_b[good])
        ic_b = iv.which(t_line[good], t_s[good])
        g2 = (ia >= 0) & (ia == ic_a) & (ib >= 0) & (ib == ic_b)
        idx = np.nonzero(good)[0][g2]
        cand.append((idx, np.full(len(idx), kap), s_a[idx], s_b[idx], dist[idx]))
    c_idx = np.concatenate([c[0] for c in cand])
    c_kap = np.concatenate([c[1] for c in cand])
    c_sa = np.concatenate([c[2] for c in cand])
    c_sb = np.concatenate([c[3] for c in cand])
    c_from, c_to, c_turn = f_line[c_idx], t_line[c_idx], turn[c_idx]
    n_candidates = len(c_idx)
    timings["transitions"] = time.perf_counter() - t0

    # ---------------------------------------------------------------- obstacle test of the curves
    # A transition lies inside the triangle (start, crossing, end). Cheap conservative tests first
    # (bounding boxes, a clearance field), exact shapely tests only for what remains.
    t0 = time.perf_counter()
    start = P[c_from] + c_sa[:, None] * D[c_from]
    keep = np.ones(len(c_idx), bool)
    n_tri_hits = 0
    n_curves_tested = 0
    if (polys or circles) and len(c_idx):
        crossing = P[c_from] + f_s[c_idx][:, None] * D[c_from]
        end = P[c_to] + c_sb[:, None] * D[c_to]
        hit = np.zeros(len(c_idx), bool)
        # bounding circle of each triangle around its centroid
        g = (start + crossing + end) / 3.0
        r = np.sqrt(np.maximum.reduce([((start - g) ** 2).sum(1), ((crossing - g) ** 2).sum(1),
                                       ((end - g) ** 2).sum(1)]))
        for cx, cy, R in circles:  # threat circles: exact triangle test in numpy
            near = np.nonzero(np.hypot(g[:, 0] - cx, g[:, 1] - cy) <= r + R)[0]
            hit[near] |= _triangle_hits_circle(start[near], crossing[near], end[near], np.array([cx, cy]), R)
        if polys:
            tree = shapely.STRtree(polys)
            fb = shapely.bounds(np.array(polys, dtype=object))
            tmin = np.minimum(np.minimum(start, crossing), end)
            tmax = np.maximum(np.maximum(start, crossing), end)
            box_hit = np.zeros(len(c_idx), bool)
            for bx0, by0, bx1, by1 in fb:
                box_hit |= (tmin[:, 0] <= bx1) & (tmax[:, 0] >= bx0) & (tmin[:, 1] <= by1) & (tmax[:, 1] >= by0)
            suspect = np.nonzero(box_hit & ~hit)[0]
            if len(suspect):
                tri = np.stack([start[suspect], crossing[suspect], end[suspect], start[suspect]], axis=1)
                pairs = tree.query(shapely.polygons(tri), predicate="intersects")
                hit[suspect[pairs[0]]] = True
        hit_t = np.nonzero(hit)[0]
        n_tri_hits = len(hit_t)
        if len(hit_t):
            _, _, _, ltot = cl.transition_params(c_turn[hit_t], c_kap[hit_t], sigma)
            nseg = np.maximum(2, np.ceil(ltot / CURVE_TEST_STEP_M).astype(np.int64))
            owner = np.repeat(np.arange(len(hit_t)), nseg + 1)
            first = np.concatenate([[0], np.cumsum(nseg + 1)[:-1]])
            frac = (np.arange(len(owner)) - first[owner]) / nseg[owner]
            s_smp = frac * ltot[owner]
            wx, wy, _, _ = cl.world_points_grouped(start[hit_t], A[c_from[hit_t]], c_turn[hit_t], c_kap[hit_t],
                                                   sigma, s_smp, owner)
            pts = np.column_stack([wx, wy])
            bad = np.zeros(len(hit_t), bool)
            # segments between consecutive samples of one curve
            seg_ok = np.ones(len(owner), bool)
            seg_ok[np.cumsum(nseg + 1) - 1] = False
            i0 = np.nonzero(seg_ok)[0]
            for cx, cy, R in circles:
                d = _segment_distance(pts[i0], pts[i0 + 1], np.array([cx, cy]))
                np.logical_or.at(bad, owner[i0], d <= R + CHORD_MARGIN_M)
            if polys:
                cu = np.nonzero(~bad)[0]
                n_curves_tested = len(cu)
                if len(cu):
                    sel = ~bad[owner]
                    compact = np.cumsum(~bad) - 1  # linestrings() needs indices 0..n-1
                    curves = shapely.linestrings(pts[sel], indices=compact[owner[sel]])
                    bad_local = np.unique(tree.query(curves, predicate="intersects")[0])
                    bad[cu[bad_local]] = True
            keep[hit_t[bad]] = False
    c_from, c_to, c_sa, c_sb, c_turn, c_kap = (x[keep] for x in (c_from, c_to, c_sa, c_sb, c_turn, c_kap))
    c_len = cl.transition_params(c_turn, c_kap, sigma)[3]
    timings["obstacle_filter"] = time.perf_counter() - t0

    # ---------------------------------------------------------------- vertices and edges
    t0 = time.perf_counter()
    nt = len(c_from)
    sp_lines = np.nonzero(~np.isnan(lines.special_s))[0]
    v_line = np.concatenate([c_from, c_to, sp_lines]).astype(np.int64)
    v_s = np.concatenate([c_sa, c_sb, lines.special_s[sp_lines]])
    order = np.argsort(v_line * scale + v_s, kind="stable")  # number vertices along lines
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    v_line, v_s = v_line[order], v_s[order]
    vx = P[v_line, 0] + v_s * D[v_line, 0]
    vy = P[v_line, 1] + v_s * D[v_line, 1]
    vang = A[v_line]
    special_vertex = rank[2 * nt:]
    # transitions in the order of their start vertices (no sort needed: read off the vertex order)
    t_ord = order[order < nt]
    tr_src, tr_dst = rank[t_ord], rank[nt + t_ord]
    c_turn, c_kap, c_len = c_turn[t_ord], c_kap[t_ord], c_len[t_ord]
    # straight edges between consecutive vertices of one line inside one free piece
    vpiece = iv.which(v_line, v_s)
    same = (v_line[1:] == v_line[:-1]) & (vpiece[1:] == vpiece[:-1]) & (vpiece[1:] >= 0)
    st_src = np.nonzero(same)[0]
    st_dst = st_src + 1
    st_len = v_s[st_dst] - v_s[st_src]
    nv = len(vx)
    # CSR order (src, then dst): both runs are sorted by src, a stable merge keeps that cheap
    src = np.concatenate([st_src, tr_src])
    dst = np.concatenate([st_dst, tr_dst])
    key = src.astype(np.int64) * nv + dst
    o = np.argsort(key, kind="stable")
    src, dst, key = src[o], dst[o], key[o]
    elen = np.concatenate([st_len, c_len])[o]
    edpsi = np.concatenate([np.zeros(len(st_src)), c_turn])[o]
    ekap = np.concatenate([np.zeros(len(st_src)), c_kap])[o]
    w_xy = None
    if wind.calm:
        weight = elen
    else:
        w_xy = local_wind_vector(wind, sc.frame)
        weight = vtype.speed_mps * edge_times(vang[src], edpsi, ekap, elen, sigma, vtype.speed_mps, w_xy)
    # parallel edges deduplicated by minimum weight (COO -> CSR would sum them)
    dup = np.nonzero(key[1:] == key[:-1])[0]
    if len(dup):
        first = np.ones(len(src), bool)
        first[dup + 1] = False
        starts = np.nonzero(first)[0]
        best = np.minimum.reduceat(weight, starts)
        # keep the attributes of the shortest (in wind: fastest) edge of each group
        grp = np.cumsum(first) - 1
        is_best = weight == best[grp]
        pick = np.zeros(len(src), bool)
        pick[starts] = True
        sel = np.nonzero(is_best)[0]
        _, fi = np.unique(grp[sel], return_index=True)
        pick[:] = False
        pick[sel[fi]] = True
        src, dst, elen, edpsi, ekap, weight = (src[pick], dst[pick], elen[pick], edpsi[pick], ekap[pick],
                                               weight[pick])
    indptr = np.zeros(nv + 1, np.int64)
    np.add.at(indptr, src + 1, 1)
    indptr = np.cumsum(indptr)
    # zero-length edges (coincident vertices) must stay edges: floor at 1 nm
    graph = sp.csr_array((np.maximum(weight, 1e-9), dst.astype(np.int32), indptr), shape=(nv, nv))
    rel = {}
    tgt = {}
    for k, li in enumerate(sp_lines):
        if lines.kind[li] == RELEASE:
            rel[lines.owner[li]] = int(special_vertex[k])
        else:
            tgt[lines.owner[li]] = int(special_vertex[k])
    timings["graph"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    key = src.astype(np.int64) * nv + dst
    for a in (vx, vy, vang, v_line, v_s, src, dst, elen, edpsi, ekap, key):
        a.setflags(write=False)
    stats = {
        "lines": len(lines),
        "line_kinds": lines.counts(),
        "crossings": int(n_cross),
        "transition_candidates": int(n_candidates),
        "triangles_hitting_obstacles": int(n_tri_hits),
        "curves_sampled": int(n_curves_tested),
        "transitions": int(nt),
        "vertices": int(nv),
        "edges": int(len(src)),
        "straight_edges": int(np.count_nonzero(ekap == 0)),
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
    }
    return Network(vtype=vtype, sigma=float(sigma), lines=lines, vx=vx, vy=vy, vangle=vang, vline=v_line, vs=v_s,
                   graph=graph, e_src=src, e_dst=dst, e_len=elen, e_dpsi=edpsi, e_kappa=ekap, e_key=key,
                   release_vertex=rel,
                   target_vertex=tgt, stats=stats, wind=None if wind.calm else wind, wind_xy=w_xy,
                   design_speed_mps=float(v_design))
