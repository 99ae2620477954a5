"""The geofence and rally points as the mission protocol carries them (MAV_MISSION_TYPE_FENCE and _RALLY):
the items, how a QGroundControl plan holds them, and how a read-back is compared. No geometry library
here (the wire layer); building the fence from a scenario is geofence.py's."""

from __future__ import annotations

from dataclasses import dataclass

from ..items import MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT, MissionItem
from .encode import deg_to_int

MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION = 5004
MAV_CMD_NAV_RALLY_POINT = 5100
MAV_MISSION_TYPE_FENCE = 1
MAV_MISSION_TYPE_RALLY = 2


@dataclass(frozen=True, slots=True)
class Geofence:
    """Polygons as [(lat, lon), ...] (open rings); circles as (lat, lon, radius m)."""

    inclusion: tuple[tuple[tuple[float, float], ...], ...]
    exclusion: tuple[tuple[tuple[float, float], ...], ...]
    circles: tuple[tuple[float, float, float], ...]
    margin_m: float

    @property
    def empty(self) -> bool:
        return not (self.inclusion or self.exclusion or self.circles)


def plan_fence(doc: dict, margin_m: float = 0.0) -> Geofence | None:
    """The geofence of a QGroundControl plan document (None when it has none): its polygons ([lat, lon]
    lists, by their inclusion flag) and its circles (exclusion only; inclusion circles are not read)."""
    gf = doc.get("geoFence") if isinstance(doc, dict) else None
    if not isinstance(gf, dict):
        return None
    inc, exc = [], []
    for p in gf.get("polygons") or []:
        ring = tuple((float(a), float(b)) for a, b in p.get("polygon", []))
        (inc if p.get("inclusion") else exc).append(ring)
    circles = tuple((float(c["circle"]["center"][0]), float(c["circle"]["center"][1]), float(c["circle"]["radius"]))
                    for c in gf.get("circles") or [] if not c.get("inclusion"))
    fence = Geofence(inclusion=tuple(inc), exclusion=tuple(exc), circles=circles, margin_m=margin_m)
    return None if fence.empty else fence


def fence_items(fence: Geofence) -> list[MissionItem]:
    """The fence as the mission protocol's fence items (MAV_MISSION_TYPE_FENCE): one vertex item per polygon
    corner (param1 = the polygon's vertex count), one item per circle (param1 = radius), frame GLOBAL,
    autocontinue off (as MAVSDK's importer reads them from the .plan)."""
    out = []
    for cmd, rings in ((MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, fence.inclusion),
                       (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, fence.exclusion)):
        for ring in rings:
            out += [MissionItem(command=cmd, frame=MAV_FRAME_GLOBAL, param1=float(len(ring)), x=lat, y=lon,
                                autocontinue=False) for lat, lon in ring]
    out += [MissionItem(command=MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, frame=MAV_FRAME_GLOBAL, param1=r, x=lat, y=lon,
                        autocontinue=False) for lat, lon, r in fence.circles]
    return out


def plan_rally_items(doc: dict) -> list[MissionItem]:
    """A QGroundControl plan's rally points ([lat, lon, alt above home]) as MAV_CMD_NAV_RALLY_POINT items."""
    pts = (doc.get("rallyPoints") or {}).get("points") or [] if isinstance(doc, dict) else []
    return [MissionItem(command=MAV_CMD_NAV_RALLY_POINT, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, x=float(p[0]),
                        y=float(p[1]), z=float(p[2]), autocontinue=False) for p in pts]


def compare_geofence(sent: list[MissionItem], got: list[MissionItem]) -> list[str]:
    """Differences between fence or rally items sent and read back, as the autopilots store them: the
    command, the position (1e-7 degrees), a polygon's vertex count or a circle's radius (0.5 m) and a rally
    point's altitude (1 cm); frame and autocontinue are not kept by every autopilot."""
    if len(sent) != len(got):
        return [f"the vehicle holds {len(got)} items, {len(sent)} were sent"]
    out = []
    for k, (a, b) in enumerate(zip(sent, got)):
        if a.command != b.command or deg_to_int(a.x) != deg_to_int(b.x) or deg_to_int(a.y) != deg_to_int(b.y) \
                or abs(a.param1 - b.param1) > 0.5 or (a.command == MAV_CMD_NAV_RALLY_POINT and abs(a.z - b.z) > 0.011):
            out.append(f"item {k} differs: command {a.command} at ({a.x:.7f}, {a.y:.7f}) p1 {a.param1:g} z {a.z:g} "
                       f"sent, command {b.command} at ({b.x:.7f}, {b.y:.7f}) p1 {b.param1:g} z {b.z:g} read back")
    return out
