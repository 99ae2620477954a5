"""The geofence a plan gives the autopilots: the operating area as an inclusion polygon, every obstacle as
exclusion polygons and every threat as an exclusion circle, each grown by a margin so that an aircraft
pushed off its path breaches the fence before it reaches the zone itself.

The mission protocol's fence items cannot describe a polygon with a hole: an obstacle with holes is cut
into hole-free pieces along north-south lines through its holes (together they exclude exactly the
obstacle, hole left free). Geometry over the scenario; the items and the .plan form are mavlink/fencing.py's.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.ops import split

from .geodesy import densify_lonlat
from .mavlink.fencing import Geofence

DEFAULT_FENCE_MARGIN_M = 5.0  # without a scenario to size it (fence_margin_for does)
REACTION_S = 0.5  # ArduPlane SITL said "fence breached" 5-11 m past the fence line at 25 m/s (docs/results.md)


def fence_margin_for(sc, xtrack_tol_m: float) -> tuple[float, str | None]:
    """The default fence margin: half a second of flight at the fastest vehicle's top speed, as far as the
    paths' clearance allows (1 m inside clearance_m less the waypoints' cross-track tolerance), and a note
    when that is less than the half second."""
    want = REACTION_S * max(vt.max_speed_mps for vt in sc.vehicle_types())
    room = sc.mission.clearance_m - xtrack_tol_m - 1.0
    margin = round(max(0.0, min(want, room)), 1)
    if margin < want:
        return margin, (f"geofence: {margin:g} m outside the obstacles and threats, as far as network.clearance_m "
                        f"({sc.mission.clearance_m:g} m) allows; half a second of flight is {want:.0f} m, and an "
                        "autopilot may begin its breach action that late (raise clearance_m for more)")
    return margin, None


FENCE_QUAD_SEGS = 2  # chords per quarter circle of a grown corner (few fence items)
SIMPLIFY_M = 0.5  # grown polygons are simplified by this much (fewer fence items, within the margin's rounding)


def hole_free(poly: Polygon) -> list[Polygon]:
    """``poly`` as polygons without holes covering the same area (cut north-south through each hole)."""
    todo, out = [poly], []
    while todo:
        p = todo.pop()
        if not p.interiors:
            out.append(p)
            continue
        hx = float(np.mean(np.asarray(p.interiors[0].coords)[:, 0]))
        _, y0, _, y1 = p.bounds
        pieces = split(p, LineString([(hx, y0 - 1.0), (hx, y1 + 1.0)]))
        todo.extend(g for g in pieces.geoms if g.area > 1e-6)
    return out


def _ring_lonlat(frame, poly: Polygon) -> tuple[tuple[float, float], ...]:
    ext = np.asarray(poly.exterior.coords)[:-1]
    lon, lat = frame.to_lonlat(ext[:, 0], ext[:, 1])
    return tuple((round(float(a), 7), round(float(b), 7)) for a, b in zip(np.atleast_1d(lat), np.atleast_1d(lon)))


def grown_exclusion(poly: Polygon, margin_m: float):
    """An obstacle grown by ``margin_m`` for the fence: round corners (a few chords each, their ends on the
    circle), so that no point of the fence is more than the margin (and SIMPLIFY_M) from the obstacle. A mitred
    corner reaches out to twice the margin, into the room a path keeps from the obstacle's corner: a flight
    29 m from a corner, with 25 m of clearance, would breach a 22 m mitred fence there."""
    return poly.buffer(margin_m, quad_segs=FENCE_QUAD_SEGS, join_style="round").simplify(SIMPLIFY_M)


def scenario_fence(sc, margin_m: float = DEFAULT_FENCE_MARGIN_M) -> Geofence:
    """The scenario's geofence with every exclusion grown by ``margin_m``."""
    frame = sc.frame
    # the area as the file gives it (lon/lat vertices, not the planner's densified ring)
    ring = np.asarray(sc.area_lonlat, float)
    if np.allclose(ring[0], ring[-1]):
        ring = ring[:-1]
    inclusion = (tuple((round(float(lat), 7), round(float(lon), 7)) for lon, lat in ring),)
    exclusion = []
    for o in sc.obstacles:
        grown = grown_exclusion(o.polygon, margin_m)
        for part in shapely.get_parts(grown):
            for piece in hole_free(part):
                exclusion.append(_ring_lonlat(frame, shapely.geometry.polygon.orient(piece)))
    circles = tuple((round(t.lat_deg, 7), round(t.lon_deg, 7), round(t.radius_m + margin_m, 2)) for t in sc.threats)
    return Geofence(inclusion=inclusion, exclusion=tuple(exclusion), circles=circles, margin_m=margin_m)


def fence_problem(sc, fence: Geofence, line_xy: np.ndarray) -> str | None:
    """What a flown polyline (local frame) does against the fence: None when it stays inside every inclusion
    polygon and outside every exclusion polygon and circle."""
    frame = sc.frame
    line = LineString(line_xy)

    def local(ring):
        # autopilots take a fence edge as straight in latitude and longitude (PX4's ring test runs on them,
        # ArduPilot's on north/east offsets scaled by latitude): an edge along a parallel is that parallel, not
        # the local frame's chord between its ends (79 km of it at 47.45 deg: 134 m apart in the middle)
        lonlat = np.array([(p[1], p[0]) for p in ring] + [(ring[0][1], ring[0][0])], float)
        return Polygon(frame.points_xy(densify_lonlat(lonlat)))

    for k, ring in enumerate(fence.inclusion):
        if not local(ring).buffer(1.0).contains(line):
            return f"leaves inclusion fence {k}"
    for k, ring in enumerate(fence.exclusion):
        if line.intersects(local(ring)):
            return f"enters exclusion fence polygon {k}"
    for k, (lat, lon, r) in enumerate(fence.circles):
        x, y = frame.to_xy(lon, lat)
        if line.distance(shapely.geometry.Point(float(x), float(y))) < r:
            return f"enters exclusion fence circle {k}"
    return None


