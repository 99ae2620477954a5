"""Directed straight lines of the Mikado network: random, tangent, release and approach lines.

A line is a start point, a direction angle (local frame, CCW from +x) and a length; it runs
from ``p0`` to ``p0 + length * (cos a, sin a)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from ..arrays import intersection
from ..scenario import Scenario

RANDOM, TANGENT, RELEASE, APPROACH = 0, 1, 2, 3
KIND_NAMES = {RANDOM: "random", TANGENT: "tangent", RELEASE: "release", APPROACH: "approach"}
TANGENT_MARGIN_M = 10.0  # tangent lines pass this far outside the inflated obstacles


@dataclass(frozen=True, slots=True, kw_only=True)
class LineSet:
    p0: np.ndarray  # (N, 2)
    angle: np.ndarray  # (N,)
    length: np.ndarray  # (N,)
    kind: np.ndarray  # (N,) int8
    owner: tuple[str, ...]  # vehicle id / "target-id#k" for release / approach lines, "" otherwise
    special_s: np.ndarray  # (N,) arc length of the release / target vertex on the line, NaN otherwise

    def __len__(self) -> int:
        return len(self.angle)

    @property
    def direction(self) -> np.ndarray:
        return np.column_stack([np.cos(self.angle), np.sin(self.angle)])

    def counts(self) -> dict[str, int]:
        return {KIND_NAMES[k]: int(np.count_nonzero(self.kind == k)) for k in KIND_NAMES}


def _clip_through(area: shapely.Geometry, pts: np.ndarray, ang: np.ndarray, *, forward_only: bool = False,
                  backward_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Extent (s_min, s_max) along each line through ``pts`` of the area piece containing the point.

    Arc length is measured from the given point; ``forward_only`` starts the piece at the point,
    ``backward_only`` ends it there.
    """
    x0, y0, x1, y1 = area.bounds
    big = 2.0 * float(np.hypot(x1 - x0, y1 - y0)) + 1.0
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    a = pts - big * d
    b = pts + big * d
    segs = shapely.linestrings(np.stack([a, b], axis=1))
    inter = intersection(area, segs)
    smin = np.zeros(len(pts))
    smax = np.zeros(len(pts))
    for k, g in enumerate(inter):
        parts = shapely.get_parts(g)
        best = None
        for p in parts:
            if p.is_empty or p.geom_type != "LineString":
                continue
            c = np.asarray(p.coords)
            s = (c - pts[k]) @ d[k]
            lo, hi = float(s.min()), float(s.max())
            if lo - 1e-6 <= 0.0 <= hi + 1e-6:
                best = (lo, hi)
                break
        if best is None:
            best = (0.0, 0.0)
        smin[k], smax[k] = best
    if forward_only:
        smin[:] = 0.0
    if backward_only:
        smax[:] = 0.0
    return smin, smax


def random_lines(area: shapely.Geometry, n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """``n`` directed lines uniform in position (inside the area) and direction, clipped to the area."""
    if n <= 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    x0, y0, x1, y1 = area.bounds
    pts = np.zeros((0, 2))
    while len(pts) < n:
        m = 2 * (n - len(pts)) + 16
        cand = np.column_stack([rng.uniform(x0, x1, m), rng.uniform(y0, y1, m)])
        inside = shapely.contains_xy(area, cand[:, 0], cand[:, 1])
        pts = np.vstack([pts, cand[inside]])
    pts = pts[:n]
    ang = rng.uniform(0.0, 2.0 * np.pi, n)
    smin, smax = _clip_through(area, pts, ang)
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    p0 = pts + smin[:, None] * d
    return p0, ang, smax - smin


# ----------------------------------------------------------------------------- tangents
def _support(shape, n: np.ndarray) -> np.ndarray:
    """Support function h(n) = max over the shape of n . x, for unit normals n (M, 2)."""
    if shape[0] == "circle":
        c, r = shape[1], shape[2]
        return n @ c + r
    v = shape[1]
    return (n @ v.T).max(axis=1)


def _support_point(shape, n: np.ndarray) -> np.ndarray:
    if shape[0] == "circle":
        return shape[1] + shape[2] * n
    v = shape[1]
    return v[int(np.argmax(v @ n))]


def _roots(f, samples: int = 1440, iters: int = 36) -> np.ndarray:
    phi = np.linspace(0.0, 2 * np.pi, samples + 1)
    val = f(phi)
    sgn = np.signbit(val)
    idx = np.nonzero(sgn[:-1] != sgn[1:])[0]
    lo, hi = phi[idx], phi[idx + 1]
    flo = val[idx]
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        left = np.signbit(fm) == np.signbit(flo)
        lo = np.where(left, mid, lo)
        flo = np.where(left, fm, flo)
        hi = np.where(left, hi, mid)
    return 0.5 * (lo + hi)


def tangent_segments(shapes: list) -> list[tuple[np.ndarray, np.ndarray, int, int]]:
    """Common tangents of every pair of convex shapes: (touch point on A, touch point on B, ia, ib).

    Shapes are ("poly", vertices) or ("circle", centre, radius). External tangents keep both
    shapes on one side, internal ones separate them.
    """
    out = []
    for ia in range(len(shapes)):
        for ib in range(ia + 1, len(shapes)):
            A, B = shapes[ia], shapes[ib]

            def nv(phi):
                return np.column_stack([np.cos(phi), np.sin(phi)])

            def f_ext(phi, A=A, B=B):
                n = nv(np.atleast_1d(phi))
                return _support(A, n) - _support(B, n)

            def f_int(phi, A=A, B=B):
                n = nv(np.atleast_1d(phi))
                return _support(A, n) + _support(B, -n)

            for f, internal in ((f_ext, False), (f_int, True)):
                for phi in _roots(f):
                    n = np.array([np.cos(phi), np.sin(phi)])
                    pa = _support_point(A, n)
                    pb = _support_point(B, -n if internal else n)
                    if np.hypot(*(pb - pa)) > 1.0:
                        out.append((pa, pb, ia, ib))
    return out


def tangent_lines(sc: Scenario, free: shapely.Geometry, cap: int) -> tuple[np.ndarray, ...]:
    """Directed tangent lines between pairs of obstacles/threats (both directions), capped.

    Each tangent touches two obstacles (convex hulls inflated by clearance + margin) or threat
    circles (radius + clearance + margin) and its segment between the touch points is free. The
    line is kept over the free piece that contains that segment. At most ``cap`` directed lines
    are kept, shortest touch segments first (the gaps between neighbouring obstacles).
    """
    grow = sc.mission.clearance_m + TANGENT_MARGIN_M
    shapes = []
    for o in sc.obstacles:
        for poly in shapely.get_parts(o.polygon):
            hull = poly.convex_hull.buffer(grow, quad_segs=4)
            shapes.append(("poly", np.asarray(hull.exterior.coords)[:-1]))
    for t in sc.threats:
        shapes.append(("circle", np.asarray(t.xy), t.radius_m + grow))
    if len(shapes) < 2 or cap <= 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    segs = tangent_segments(shapes)
    if not segs:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    pa = np.array([s[0] for s in segs])
    pb = np.array([s[1] for s in segs])
    # the touch segment must lie in the free space
    lines = shapely.linestrings(np.stack([pa, pb], axis=1))
    ok = shapely.covered_by(lines, free)
    pa, pb = pa[ok], pb[ok]
    seglen = np.hypot(*(pb - pa).T)
    order = np.argsort(seglen, kind="stable")
    pa, pb, seglen = pa[order], pb[order], seglen[order]
    # free piece around the touch segment, both directions
    mid = 0.5 * (pa + pb)
    ang = np.arctan2(pb[:, 1] - pa[:, 1], pb[:, 0] - pa[:, 0])
    smin, smax = _clip_through(free, mid, ang)
    keep = (smax - smin) > 1.0
    mid, ang, smin, smax = mid[keep], ang[keep], smin[keep], smax[keep]
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    p_fwd = mid + smin[:, None] * d
    p_bwd = mid + smax[:, None] * d
    L = smax - smin
    p0 = np.empty((2 * len(mid), 2))
    p0[0::2], p0[1::2] = p_fwd, p_bwd
    a = np.empty(2 * len(mid))
    a[0::2], a[1::2] = ang, ang + np.pi
    ln = np.repeat(L, 2)
    return p0[:cap], np.mod(a[:cap], 2 * np.pi), ln[:cap]


def release_line(area: shapely.Geometry, xy: tuple[float, float], angle: float) -> tuple[np.ndarray, float, float]:
    """Release line: from the release point along the release heading to the area's edge."""
    p = np.array([xy])
    _, smax = _clip_through(area, p, np.array([angle]), forward_only=True)
    return p[0], angle, float(smax[0])


def approach_line(area: shapely.Geometry, xy: tuple[float, float], angle: float) -> tuple[np.ndarray, float, float,
                                                                                         float]:
    """Approach line through the target on its approach heading, continued past it as the exit leg.

    Returns start point, angle, length and the arc length of the target on the line.
    """
    p = np.array([xy])
    smin, smax = _clip_through(area, p, np.array([angle]))
    d = np.array([np.cos(angle), np.sin(angle)])
    return p[0] + smin[0] * d, angle, float(smax[0] - smin[0]), float(-smin[0])
