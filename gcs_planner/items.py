"""The mission model: neutral mission items and a vehicle's mission, with the MAVLink numbers they use.

Nothing here imports the planner, numpy or a MAVLink library, so the wire layer (mavlink/), the
simulation (sim/) and the file checks (verify.py) need only this. The plan -> items conversion is
mission.py's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_LAND_START = 189
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
NAN = float("nan")


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionItem:
    """One mission item; x/y are latitude/longitude in degrees for NAV items, 0 for DO items."""

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True

    @property
    def params(self) -> tuple[float, float, float, float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z)


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleMission:
    vehicle_id: str
    home: tuple[float, float, float]  # lat, lon, alt AMSL
    items: tuple[MissionItem, ...]
    planned_speed_mps: float  # true airspeed of the plan
    commanded_true_speed_mps: float  # from the polyline length
    commanded_speed_mps: float  # DO_CHANGE_SPEED p2 (equivalent airspeed unless speed_as_true)
    polyline_length_m: float
    planned_length_m: float
    arrival_time_s: float
    altitude_m: float
    target_index: int  # index in items of the target waypoint
    warnings: tuple[str, ...] = ()
    release_index: int = 1  # index in items of the release waypoint (after a take-off and departure: later)


def mission_legs(items: list[MissionItem]) -> tuple[list[tuple[float, float, float, float]], list[float]]:
    """NAV waypoints (lat, lon, alt, acceptance radius) and the commanded airspeed on every leg after each one.
    A landing's NAV_LAND counts as the last waypoint (its touchdown point); a NAV_TAKEOFF does not (where it
    ends is the autopilot's: the next waypoint is where the flight is planned from)."""
    wps, leg_speed, speed = [], [], math.nan
    for it in items:
        if it.command == MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0:
            speed = it.param2
        elif it.command in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND):
            if wps:
                leg_speed.append(speed)
            wps.append((it.x, it.y, it.z, it.param2))
    return wps, leg_speed
