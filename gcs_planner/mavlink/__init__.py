"""The MAVLink edge: encoding (pymavlink), QGroundControl .plan, Mission Planner .waypoints,
transport (upload / download / start) and the MAVSDK backend. pymavlink and mavsdk are imported
only inside this package."""

from .files import read_mission_file, read_plan, read_waypoints, write_plan, write_waypoints

__all__ = ["read_mission_file", "read_plan", "read_waypoints", "write_plan", "write_waypoints"]
