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
        grown = o.polygon.buffer(margin_m, join_style="mitre", mitre_limit=2.0).simplify(SIMPLIFY_M)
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
        lat = np.array([p[0] for p in ring])
        lon = np.array([p[1] for p in ring])
        x, y = frame.to_xy(lon, lat)
        return Polygon(np.column_stack([x, y]))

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


