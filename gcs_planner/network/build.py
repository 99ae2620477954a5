"""Building the Mikado flight network: crossings, transitions, feasibility filter and CSR graph."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import scipy.sparse as sp
import shapely

from .. import forked
from ..arrays import halves, intersection, on_small_pages, stable_argsort, unique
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
    # geometry.path_points's dense points of the transitions it has sampled, by (step, edge id)
    curve_points: dict = field(default_factory=dict, repr=False, compare=False)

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
    inter = intersection(segs, free)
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


@dataclass(frozen=True, slots=True)
class _Transitions:
    """Candidate (or kept) transitions: from line, to line, start s on the from line, end s on the to
    line, signed turn, manoeuvre curvature, the crossing's s on the from line, and the free piece
    (_Intervals) each end lies in."""

    f_line: np.ndarray
    t_line: np.ndarray
    s_a: np.ndarray
    s_b: np.ndarray
    turn: np.ndarray
    kappa: np.ndarray
    s_cross: np.ndarray
    piece_a: np.ndarray
    piece_b: np.ndarray

    def __len__(self) -> int:
        return len(self.f_line)

    def subset(self, keep: np.ndarray) -> _Transitions:
        return _Transitions(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))


def _crossings(lines: LineSet) -> tuple[np.ndarray, ...]:
    """Every pair of lines crossing at more than MIN_TURN_RAD: (i, j, s on i, s on j, signed turn i -> j)."""
    P, A, Ln, D = lines.p0, lines.angle, lines.length, lines.direction
    ii, jj = np.triu_indices(len(lines), k=1)
    cross = D[ii, 0] * D[jj, 1] - D[ii, 1] * D[jj, 0]
    ok = np.abs(cross) > np.sin(MIN_TURN_RAD)
    ii, jj, cross = ii[ok], jj[ok], cross[ok]
    w = P[jj] - P[ii]
    ti = (w[:, 0] * D[jj, 1] - w[:, 1] * D[jj, 0]) / cross
    tj = (w[:, 0] * D[ii, 1] - w[:, 1] * D[ii, 0]) / cross
    ok = (ti >= 0) & (ti <= Ln[ii]) & (tj >= 0) & (tj <= Ln[jj])
    ii, jj, ti, tj = ii[ok], jj[ok], ti[ok], tj[ok]
    return ii, jj, ti, tj, np.mod(A[jj] - A[ii] + np.pi, 2 * np.pi) - np.pi


def _directed(crossings: tuple, max_turn: float) -> tuple[np.ndarray, ...]:
    """Both directions of every crossing whose turn is allowed: (from line, to line, crossing's s on each,
    signed turn), the forward directions first."""
    ii, jj, ti, tj, dpsi = crossings
    f_line, t_line = np.concatenate([ii, jj]), np.concatenate([jj, ii])
    f_s, t_s = np.concatenate([ti, tj]), np.concatenate([tj, ti])
    turn = np.concatenate([dpsi, -dpsi])
    allowed = np.abs(turn) <= max_turn
    return f_line[allowed], t_line[allowed], f_s[allowed], t_s[allowed], turn[allowed]


def _candidate_transitions(lines: LineSet, directed: tuple, iv: _Intervals, kappas: np.ndarray, sigma: float
                           ) -> list[_Transitions]:
    """Transitions of every strength (one _Transitions each, in ``kappas`` order) at the ``directed``
    crossings whose ends lie on the lines, in free space, in the same free piece as the crossing."""
    f_line, t_line, f_s, t_s, turn = directed
    out = []
    at_a, at_b = iv.which(f_line, f_s), iv.which(t_line, t_s)  # the crossing's free piece on each line
    for kap in kappas:
        dist = cl.tangent_distance(turn, kap, sigma)
        s_a, s_b = f_s - dist, t_s + dist
        good = (s_a >= 0) & (s_b <= lines.length[t_line])
        ia = iv.which(f_line[good], s_a[good])
        ib = iv.which(t_line[good], s_b[good])
        same = (ia >= 0) & (ia == at_a[good]) & (ib >= 0) & (ib == at_b[good])
        idx = np.nonzero(good)[0][same]
        out.append(_Transitions(f_line[idx], t_line[idx], s_a[idx], s_b[idx], turn[idx], np.full(len(idx), kap),
                                f_s[idx], ia[same], ib[same]))
    return out


def _concat(parts: list[_Transitions]) -> _Transitions:
    return _Transitions(*(np.concatenate([getattr(p, f) for p in parts]) for f in _Transitions.__dataclass_fields__))


def _triangle_suspects(lines: LineSet, tr: _Transitions, polys, circles, tree) -> np.ndarray:
    """Transitions whose triangle (start, crossing, end), which holds the curve, touches an obstacle or
    threat: cheap bounding tests first, exact triangle tests for what remains."""
    P, D = lines.p0, lines.direction
    p_f, d_f = P[tr.f_line], D[tr.f_line]
    start = p_f + tr.s_a[:, None] * d_f
    crossing = p_f + tr.s_cross[:, None] * d_f
    end = P[tr.t_line] + tr.s_b[:, None] * D[tr.t_line]
    hit = np.zeros(len(tr), bool)
    g = (start + crossing + end) / 3.0  # bounding circle of each triangle around its centroid
    r = np.sqrt(np.maximum.reduce([((start - g) ** 2).sum(1), ((crossing - g) ** 2).sum(1), ((end - g) ** 2).sum(1)]))
    for cx, cy, R in circles:  # threat circles: exact triangle test in numpy
        near = np.nonzero(np.hypot(g[:, 0] - cx, g[:, 1] - cy) <= r + R)[0]
        hit[near] |= _triangle_hits_circle(start[near], crossing[near], end[near], np.array([cx, cy]), R)
    if polys:
        tmin = np.minimum(np.minimum(start, crossing), end)
        tmax = np.maximum(np.maximum(start, crossing), end)
        box_hit = np.zeros(len(tr), bool)
        for bx0, by0, bx1, by1 in shapely.bounds(np.array(polys, dtype=object)):
            box_hit |= (tmin[:, 0] <= bx1) & (tmax[:, 0] >= bx0) & (tmin[:, 1] <= by1) & (tmax[:, 1] >= by0)
        suspect = np.nonzero(box_hit & ~hit)[0]
        if len(suspect):
            tri = np.stack([start[suspect], crossing[suspect], end[suspect], start[suspect]], axis=1)
            pairs = tree.query(shapely.polygons(tri), predicate="intersects")
            hit[suspect[pairs[0]]] = True
    return np.nonzero(hit)[0]


def _curves_hit(lines: LineSet, tr: _Transitions, sigma: float, circles, tree) -> tuple[np.ndarray, int]:
    """Which of the transitions ``tr`` really touch an obstacle or threat: each curve sampled every
    CURVE_TEST_STEP_M and its chords tested, CHORD_MARGIN_M wider for the bulge between samples.
    Returns (hit mask, curves tested against polygons)."""
    _, _, _, ltot = cl.transition_params(tr.turn, tr.kappa, sigma)
    nseg = np.maximum(2, np.ceil(ltot / CURVE_TEST_STEP_M).astype(np.int64))
    owner = np.repeat(np.arange(len(tr)), nseg + 1)
    first = np.concatenate([[0], np.cumsum(nseg + 1)[:-1]])
    s_smp = (np.arange(len(owner)) - first[owner]) / nseg[owner] * ltot[owner]
    start = lines.p0[tr.f_line] + tr.s_a[:, None] * lines.direction[tr.f_line]
    wx, wy, _, _ = cl.world_points_grouped(start, lines.angle[tr.f_line], tr.turn, tr.kappa, sigma, s_smp, owner)
    pts = np.column_stack([wx, wy])
    bad = np.zeros(len(tr), bool)
    seg_ok = np.ones(len(owner), bool)  # segments between consecutive samples of one curve
    seg_ok[np.cumsum(nseg + 1) - 1] = False
    i0 = np.nonzero(seg_ok)[0]
    for cx, cy, R in circles:
        d = _segment_distance(pts[i0], pts[i0 + 1], np.array([cx, cy]))
        np.logical_or.at(bad, owner[i0], d <= R + CHORD_MARGIN_M)
    n_tested = 0
    if tree is not None:
        cu = np.nonzero(~bad)[0]
        n_tested = len(cu)
        if len(cu):
            sel = ~bad[owner]
            compact = np.cumsum(~bad) - 1  # linestrings() needs indices 0..n-1
            curves = shapely.linestrings(pts[sel], indices=compact[owner[sel]])
            near = tree.query(curves, predicate="dwithin", distance=CHORD_MARGIN_M)[0]
            bad[cu[unique(near)]] = True
    return bad, n_tested


def _feasible(lines: LineSet, tr: _Transitions, sigma: float, polys, circles) -> tuple[np.ndarray, dict]:
    """Which transitions keep clear of every obstacle and threat (a mask), and the filter's counts."""
    counts = {"triangles_hitting_obstacles": 0, "curves_sampled": 0}
    keep = np.ones(len(tr), bool)
    if not (polys or circles) or not len(tr):
        return keep, counts
    tree = shapely.STRtree(polys) if polys else None
    hit_t = _triangle_suspects(lines, tr, polys, circles, tree)
    counts["triangles_hitting_obstacles"] = len(hit_t)
    if len(hit_t):
        bad, counts["curves_sampled"] = _curves_hit(lines, tr.subset(hit_t), sigma, circles, tree)
        keep[hit_t[bad]] = False
    return keep, counts


@dataclass(frozen=True, slots=True)
class _KeptPart:
    """The transitions of a range of directed crossings: the kept ones of each strength, how many candidates
    there were, the filter's counts and how long making the candidates took."""

    kept: list[_Transitions]
    n_candidates: int
    counts: dict
    candidates_s: float


def _kept_part(lines: LineSet, directed: tuple, lo: int, hi: int, iv: _Intervals, kappas: np.ndarray, sigma: float,
               polys, circles) -> _KeptPart:
    """Candidate transitions at directed crossings ``lo:hi`` and the ones the obstacle filter keeps.

    Every test is made transition by transition, so any split of the crossings gives the same transitions;
    within one strength they keep the crossings' order."""
    t0 = time.perf_counter()
    parts = _candidate_transitions(lines, tuple(a[lo:hi] for a in directed), iv, kappas, sigma)
    t1 = time.perf_counter()
    keep, counts = _feasible(lines, _concat(parts), sigma, polys, circles)
    bounds = np.cumsum([0] + [len(p) for p in parts])
    kept = [p.subset(keep[a:b]) for p, a, b in zip(parts, bounds[:-1], bounds[1:], strict=True)]
    return _KeptPart(kept, int(bounds[-1]), counts, t1 - t0)


SPLIT_MIN_CROSSINGS = 100_000  # directed crossings from which the transitions are made on two cores
THREAD_MIN_CROSSINGS = 20_000  # below SPLIT_MIN_CROSSINGS, from here: in two threads of this process


def _kept_transitions(lines: LineSet, directed: tuple, iv: _Intervals, kappas: np.ndarray, sigma: float, polys,
                      circles) -> tuple[_Transitions, int, dict, float, int, int]:
    """Every kept transition, strength by strength and in the crossings' order within one (the order of one
    pass over all crossings), the number of candidates, the filter's counts, the seconds this process
    (its first thread) spent making candidates, and how many processes and threads made them. Large
    networks: the second half of the crossings in a forked helper (forked.beside) while this process
    makes the first. Mid-sized ones (fig6: 56,000 crossings): the two halves in two threads, as most of
    the work is numpy and shapely calls on whole arrays, which release the GIL."""
    n = len(directed[0])
    run = partial(_kept_part, lines, directed, iv=iv, kappas=kappas, sigma=sigma, polys=polys, circles=circles)
    if n < SPLIT_MIN_CROSSINGS or not forked.usable():
        parts = halves(run, n, THREAD_MIN_CROSSINGS)
        processes, threads = 1, len(parts)
    else:
        first: list[_KeptPart] = []
        second = forked.beside(partial(run, n // 2, n), lambda: first.append(run(0, n // 2)))
        parts = [first[0], second]
        processes, threads = 2, 1
    kept = _concat([h.kept[k] for k in range(len(kappas)) for h in parts])  # kappas: never empty (scenario.py)
    counts = {k: sum(h.counts[k] for h in parts) for k in parts[0].counts}
    return kept, sum(h.n_candidates for h in parts), counts, parts[0].candidates_s, processes, threads


@dataclass(frozen=True, slots=True)
class _Vertices:
    line: np.ndarray
    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    angle: np.ndarray
    piece: np.ndarray     # the free piece (_Intervals) each vertex lies in
    special: np.ndarray   # vertex of every release/approach line's special point (in sp_lines order)
    tr_src: np.ndarray    # start and end vertex of every kept transition (in t_order)
    tr_dst: np.ndarray
    t_order: np.ndarray   # transitions in the order of their start vertices


def _vertices(lines: LineSet, tr: _Transitions, sp_lines: np.ndarray, scale: float, iv: _Intervals) -> _Vertices:
    """Transition ends and special points as vertices, numbered along their lines."""
    nt = len(tr)
    v_line = np.concatenate([tr.f_line, tr.t_line, sp_lines]).astype(np.int64)
    v_s = np.concatenate([tr.s_a, tr.s_b, lines.special_s[sp_lines]])
    # the transition ends' free pieces are known already (_candidate_transitions); the special points' here
    v_piece = np.concatenate([tr.piece_a, tr.piece_b, iv.which(sp_lines, lines.special_s[sp_lines])])
    order = stable_argsort(v_line * scale + v_s)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    v_line, v_s = v_line[order], v_s[order]
    P, D = lines.p0, lines.direction
    t_ord = order[order < nt]  # read off the vertex order: no sort needed
    return _Vertices(v_line, v_s, P[v_line, 0] + v_s * D[v_line, 0], P[v_line, 1] + v_s * D[v_line, 1],
                     lines.angle[v_line], v_piece[order], rank[2 * nt:], rank[t_ord], rank[nt + t_ord], t_ord)


def _fastest_of_parallel(key: np.ndarray, weight: np.ndarray) -> np.ndarray | None:
    """Parallel edges (same key, sorted) reduced to the one of least weight (COO -> CSR would sum them):
    a mask of the edges to keep, None when there are no parallel edges."""
    dup = np.nonzero(key[1:] == key[:-1])[0]
    if not len(dup):
        return None
    first = np.ones(len(key), bool)
    first[dup + 1] = False
    starts = np.nonzero(first)[0]
    grp = np.cumsum(first) - 1
    sel = np.nonzero(weight == np.minimum.reduceat(weight, starts)[grp])[0]
    _, fi = np.unique(grp[sel], return_index=True)
    pick = np.zeros(len(key), bool)
    pick[sel[fi]] = True
    return pick


def _edges(vtx: _Vertices, tr: _Transitions, c_len: np.ndarray, weight_of) -> dict:
    """Straight edges between consecutive vertices of one free piece and the transitions, in CSR order
    (src, then dst), parallel edges reduced to the fastest; ``weight_of(src, dpsi, kappa, length)``."""
    vpiece = vtx.piece
    same = (vtx.line[1:] == vtx.line[:-1]) & (vpiece[1:] == vpiece[:-1]) & (vpiece[1:] >= 0)
    st_src = np.nonzero(same)[0]
    nv = len(vtx.x)
    src = np.concatenate([st_src, vtx.tr_src])
    dst = np.concatenate([st_src + 1, vtx.tr_dst])
    key = src.astype(np.int64) * nv + dst
    o = np.argsort(key, kind="stable")  # both runs are sorted by src: a stable merge keeps that cheap
    zeros = np.zeros(len(st_src))
    e = {"src": src[o], "dst": dst[o], "len": np.concatenate([vtx.s[st_src + 1] - vtx.s[st_src], c_len])[o],
         "dpsi": np.concatenate([zeros, tr.turn[vtx.t_order]])[o],
         "kappa": np.concatenate([zeros, tr.kappa[vtx.t_order]])[o]}
    e["weight"] = weight_of(e["src"], e["dpsi"], e["kappa"], e["len"])
    pick = _fastest_of_parallel(key[o], e["weight"])
    if pick is not None:
        e = {k: v[pick] for k, v in e.items()}
    e["key"] = e["src"].astype(np.int64) * nv + e["dst"]
    return e


def _csr(e: dict, nv: int) -> sp.csr_array:
    indptr = np.zeros(nv + 1, np.int64)
    np.add.at(indptr, e["src"] + 1, 1)
    # zero-length edges (coincident vertices) must stay edges: floor at 1 nm
    return sp.csr_array((np.maximum(e["weight"], 1e-9), e["dst"].astype(np.int32), np.cumsum(indptr)),
                        shape=(nv, nv))


@on_small_pages
def build_network(sc: Scenario, vtype: VehicleType, rng: np.random.Generator, *, n_lines: int | None = None,
                  progress: Callable[[str], None] | None = None) -> Network:
    """Build the flight network of one vehicle type.

    In still air the graph's edge weights are lengths. In wind (``sc.mission.wind``) they are flight
    times at the type's nominal airspeed times that airspeed ("still-air-equivalent metres"), so
    the shortest-path trees run on time while every caller keeps working in metres of nominal flight.
    Phases: lines, free pieces, crossings, candidate transitions, obstacle filter, vertices + graph.
    """
    t_all = time.perf_counter()
    wind = sc.mission.wind
    v_design = design_speed(vtype, wind)
    timings: dict[str, float] = {}

    def lap(name: str, t0: float) -> float:
        now = time.perf_counter()
        timings[name] = now - t0
        return now

    t0 = time.perf_counter()
    polys, circles = forbidden_parts(sc)
    free = free_space(sc, polys, circles)
    lines = build_lines(sc, vtype, rng, sc.mission.lines if n_lines is None else n_lines, free)
    t0 = lap("lines", t0)
    if progress:
        progress(f"network: {len(lines)} lines")
    scale = float(lines.length.max() + 1e4) if len(lines) else 1.0
    iv = _Intervals(*_free_intervals(lines.p0, lines.direction, lines.length, free), scale)
    t0 = lap("free_intervals", t0)
    crossings = _crossings(lines)
    t0 = lap("crossings", t0)
    sigma = cl.sharpness_from_roll_rate(v_design, vtype.roll_rate_dps)
    kappas = np.array([a / v_design**2 for a in vtype.maneuver_lateral_accels_mps2])
    directed = _directed(crossings, np.radians(sc.mission.max_turn_deg))
    tr, n_cand, counts, t_cand, workers, threads = _kept_transitions(lines, directed, iv, kappas, sigma, polys,
                                                                     circles)
    timings["transitions"] = t_cand  # this process's part when two made them (see transition_processes)
    c_len = cl.transition_params(tr.turn, tr.kappa, sigma)[3]
    t0 = lap("obstacle_filter", t0 + t_cand)
    sp_lines = np.nonzero(~np.isnan(lines.special_s))[0]
    vtx = _vertices(lines, tr, sp_lines, scale, iv)
    w_xy = None if wind.calm else local_wind_vector(wind, sc.frame)

    def weight_of(src, dpsi, kappa, length):
        if w_xy is None:
            return length
        return vtype.speed_mps * edge_times(vtx.angle[src], dpsi, kappa, length, sigma, vtype.speed_mps, w_xy)

    e = _edges(vtx, tr, c_len[vtx.t_order], weight_of)
    graph = _csr(e, len(vtx.x))
    ends = {RELEASE: {}, APPROACH: {}}
    for k, li in enumerate(sp_lines):
        ends[RELEASE if lines.kind[li] == RELEASE else APPROACH][lines.owner[li]] = int(vtx.special[k])
    lap("graph", t0)
    timings["total"] = time.perf_counter() - t_all
    timings["transition_processes"] = workers  # how the time was spent, not what was built: not in the stats
    timings["transition_threads"] = threads
    for a in (vtx.x, vtx.y, vtx.angle, vtx.line, vtx.s, *e.values()):
        a.setflags(write=False)
    stats = {"lines": len(lines), "line_kinds": lines.counts(), "crossings": int(len(crossings[0])),
             "transition_candidates": n_cand, **{k: int(v) for k, v in counts.items()},
             "transitions": int(len(tr)), "vertices": int(len(vtx.x)), "edges": int(len(e["src"])),
             "straight_edges": int(np.count_nonzero(e["kappa"] == 0)),
             "timings_s": {k: round(v, 4) for k, v in timings.items()}}
    return Network(vtype=vtype, sigma=float(sigma), lines=lines, vx=vtx.x, vy=vtx.y, vangle=vtx.angle,
                   vline=vtx.line, vs=vtx.s, graph=graph, e_src=e["src"], e_dst=e["dst"], e_len=e["len"],
                   e_dpsi=e["dpsi"], e_kappa=e["kappa"], e_key=e["key"], release_vertex=ends[RELEASE],
                   target_vertex=ends[APPROACH], stats=stats, wind=None if wind.calm else wind, wind_xy=w_xy,
                   design_speed_mps=float(v_design))
