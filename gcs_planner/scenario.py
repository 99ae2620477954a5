"""Reading and validating geodetic scenarios (GeoJSON) into a frozen :class:`Scenario`.

This is the only module that touches the raw JSON. Every problem of a file is collected and
raised at once as one :class:`~gcs_planner.errors.ScenarioError` whose lines name the feature
(index and id) and the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon, box
from shapely.validation import explain_validity

from .errors import ScenarioError
from .geodesy import Atmosphere, LocalFrame, densify_lonlat
from .separation import SeparationRule
from .wind import CALM, Wind

ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
KINDS = ("vehicle", "target", "obstacle", "threat", "area", "rally")
MAX_ABS_LAT = 80.0
DEFAULT_AREA_MARGIN_M = 5000.0

VEHICLE_DEFAULTS: dict[str, Any] = {
    "speed_mps": 100.0,
    "speed_tolerance": 0.05,
    "max_lateral_accel_mps2": 10.0,
    "maneuver_lateral_accels_mps2": [10.0, 5.0],
    "roll_rate_dps": 10.0,
    "climb_rate_mps": 2.5,
}
NETWORK_DEFAULTS: dict[str, Any] = {"lines": 300, "seed": 1, "clearance_m": 25.0, "max_turn_deg": 150.0}
MISSION_DEFAULTS: dict[str, Any] = {
    "name": "",
    "arrival": "simultaneous",
    "delays_s": [],
    "delay_mode": "tight",
    "safety_distance_m": 350.0,
    "altitude_m": 300.0,
    "home_alt_amsl_m": 0.0,
    "air_temperature_c": None,
    "air_pressure_hpa": None,
    "tracking_margin_m": 0.0,
    "wind": None,
    "shared_target_separation": "layers",
    "vertical_spacing_m": 30.0,
    "fence_action": "rtl",
    "airfield": None,
    "vehicle": VEHICLE_DEFAULTS,
    "network": NETWORK_DEFAULTS,
}
VEHICLE_PROPS = {"kind", "id", "heading_deg", "speed_mps", "max_lateral_accel_mps2", "altitude_m", "name", "launch"}
# a runway (mission.airfield, or a vehicle's own launch): where and how the aircraft take off and land
AIRFIELD_DEFAULTS: dict[str, Any] = {
    "threshold": None,  # [lon, lat] of the runway threshold: take-off starts and landing ends here (required)
    "heading_deg": None,  # runway heading: take-off along it (required)
    "landing_heading_deg": None,  # landing along it, onto the threshold (None: the runway heading)
    "takeoff_interval_s": 30.0,  # least time between two take-offs from this runway
    "first_takeoff_s": 0.0,  # mission clock of the first take-off
    "climb_out_m": None,  # straight climb-out along the runway heading (None: from the climb rate and altitude)
    "recovery": "land",  # what each aircraft does after its exit leg: "land" back on the runway
    "landing_interval_s": 60.0,  # least time between two touchdowns on this runway
    "approach_m": None,  # final approach from its gate to the threshold (None: a 4 deg glide from the return altitude)
    # mark the landing with DO_LAND_START (an RTL may then land by it; ArduPlane refuses to arm with one unless
    # RTL_AUTOLAND is set)
    "land_start": False,
}
LAUNCH_PROPS = {"threshold", "heading_deg", "takeoff_time_s", "climb_out_m"}
RECOVERIES = ("land",)
TARGET_PROPS = {"kind", "id", "approach_heading_deg", "vehicles", "name"}
OBSTACLE_PROPS = {"kind", "id", "name"}
THREAT_PROPS = {"kind", "id", "radius_m", "name"}
AREA_PROPS = {"kind", "id", "name"}
RALLY_PROPS = {"kind", "id", "name", "altitude_m"}


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleType:
    """Performance of a vehicle type; vehicles of one type share one flight network."""

    speed_mps: float
    speed_tolerance: float
    max_lateral_accel_mps2: float
    maneuver_lateral_accels_mps2: tuple[float, ...]
    roll_rate_dps: float

    @property
    def min_speed_mps(self) -> float:
        return self.speed_mps * (1.0 - self.speed_tolerance)

    @property
    def max_speed_mps(self) -> float:
        return self.speed_mps * (1.0 + self.speed_tolerance)

    @property
    def max_curvature(self) -> float:
        """kappa_max = a / v^2 at the nominal speed (1/m)."""
        return self.max_lateral_accel_mps2 / self.speed_mps**2


@dataclass(frozen=True, slots=True, kw_only=True)
class Launch:
    """Where and how a vehicle takes off and lands: a runway threshold and heading (local frame too)."""

    runway: str  # "airfield" (mission.airfield, shared) or "vehicle ID" (a runway of its own)
    lon_deg: float
    lat_deg: float
    xy: tuple[float, float]
    heading_deg: float
    angle_rad: float  # runway heading in the local frame (CCW from +x)
    landing_heading_deg: float
    landing_angle_rad: float
    takeoff_time_s: float | None  # fixed on the mission clock; None: the take-off schedule decides
    takeoff_interval_s: float
    first_takeoff_s: float
    climb_out_m: float | None
    recovery: str
    landing_interval_s: float
    approach_m: float | None
    land_start: bool = False  # DO_LAND_START before the final approach


@dataclass(frozen=True, slots=True, kw_only=True)
class Vehicle:
    id: str
    feature_index: int
    lon_deg: float
    lat_deg: float
    heading_deg: float
    altitude_m: float
    type: VehicleType
    xy: tuple[float, float]
    angle_rad: float  # release heading in the local frame (CCW from +x)
    launch: Launch | None = None  # None: airborne over the release point at t = 0


@dataclass(frozen=True, slots=True, kw_only=True)
class Target:
    id: str
    feature_index: int
    lon_deg: float
    lat_deg: float
    approach_headings_deg: tuple[float, ...]
    vehicles: int
    xy: tuple[float, float]
    approach_angles_rad: tuple[float, ...]


@dataclass(frozen=True, slots=True, kw_only=True)
class Threat:
    feature_index: int
    id: str | None
    lon_deg: float
    lat_deg: float
    radius_m: float
    xy: tuple[float, float]
    name: str | None = None  # the feature's 'name' property

    @property
    def label(self) -> str:
        return feature_label("threat", self)


@dataclass(frozen=True, slots=True, kw_only=True)
class RallyPoint:
    """A rally point (kind "rally"): uploaded with the mission; ArduPilot's and PX4's RTL may head for the
    nearest one instead of home."""

    feature_index: int
    id: str | None
    lon_deg: float
    lat_deg: float
    altitude_m: float  # above home
    xy: tuple[float, float]


@dataclass(frozen=True, slots=True, kw_only=True)
class Obstacle:
    feature_index: int
    id: str | None
    rings_lonlat: tuple[tuple[np.ndarray, ...], ...]  # per polygon: exterior, holes (lon, lat)
    polygon: shapely.Geometry  # local frame, Polygon or MultiPolygon
    name: str | None = None  # the feature's 'name' property

    @property
    def label(self) -> str:
        return feature_label("obstacle", self)


def feature_label(kind: str, f) -> str:
    """How messages name an obstacle or threat: by its id, else by its name, else by its feature index."""
    if f.id:
        return f"{kind} {f.id!r}"
    return f"{kind} {f.name!r}" if f.name else f"{kind} feature {f.feature_index}"


@dataclass(frozen=True, slots=True, kw_only=True)
class Mission:
    name: str
    arrival: str
    delays_s: tuple[float, ...]
    delay_mode: str
    safety_distance_m: float
    altitude_m: float
    home_alt_amsl_m: float
    vehicle: VehicleType
    lines: int
    seed: int
    clearance_m: float
    max_turn_deg: float
    air_temperature_c: float | None = None  # at home; None: ISA
    air_pressure_hpa: float | None = None  # static pressure at home (a barometer on the airfield); None: ISA
    tracking_margin_m: float = 0.0  # how far an autopilot may fly off the planned track
    wind: Wind = CALM  # constant wind over the area (meteorological: the direction it blows from)
    # aircraft converging on one target at one instant: "layers" (each its own altitude over it) or "none"
    # (converging at one altitude is intended: exempt from the separation check near the target)
    shared_target_separation: str = "layers"
    vertical_spacing_m: float = 30.0  # two aircraft this far apart vertically are separated
    climb_rate_mps: float = 2.5  # the climb rate the layers' altitude changes are planned with
    fence_action: str = "rtl"  # what the autopilot does on a geofence breach: "rtl" or "report"

    @property
    def separation_rule(self) -> SeparationRule:
        """When two aircraft count as separated: the safety distance apart horizontally, or the vertical spacing
        apart; near a shared target also at one altitude when the scenario says that is intended."""
        return SeparationRule(horizontal_m=self.safety_distance_m, vertical_m=self.vertical_spacing_m,
                              shared_target_exempt=self.shared_target_separation == "none")

    @property
    def required_separation_m(self) -> float:
        """Planned separation: the safety distance plus both aircraft's tracking margins."""
        return self.safety_distance_m + 2.0 * self.tracking_margin_m

    @property
    def atmosphere(self) -> Atmosphere:
        return Atmosphere(home_alt_amsl_m=self.home_alt_amsl_m, home_temp_c=self.air_temperature_c,
                          home_pressure_hpa=self.air_pressure_hpa)


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    source: str
    mission: Mission
    frame: LocalFrame
    vehicles: tuple[Vehicle, ...]
    targets: tuple[Target, ...]
    obstacles: tuple[Obstacle, ...]
    threats: tuple[Threat, ...]
    area: Polygon  # local frame
    area_lonlat: np.ndarray = field(repr=False)  # (N, 2) exterior ring lon/lat
    area_given: bool = True
    rally_points: tuple[RallyPoint, ...] = ()  # where an aircraft returning (RTL) may go instead of home

    def vehicle(self, vid: str) -> Vehicle:
        for v in self.vehicles:
            if v.id == vid:
                return v
        raise KeyError(vid)

    def target(self, tid: str) -> Target:
        for t in self.targets:
            if t.id == tid:
                return t
        raise KeyError(tid)

    def vehicle_types(self) -> list[VehicleType]:
        """Distinct vehicle types in first-seen order."""
        out: list[VehicleType] = []
        for v in self.vehicles:
            if v.type not in out:
                out.append(v.type)
        return out


# --------------------------------------------------------------------------- helpers
class _Collector:
    def __init__(self) -> None:
        self.problems: list[str] = []

    def add(self, where: str, msg: str) -> None:
        self.problems.append(f"{where}: {msg}" if where else msg)


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_number(c: _Collector, where: str, name: str, v: Any, *, lo: float | None = None,
                  hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
                  integer: bool = False) -> float | None:
    if not _num(v):
        c.add(where, f"field '{name}' must be a number, got {json.dumps(v) if _jsonable(v) else type(v).__name__}")
        return None
    if integer and (not float(v).is_integer()):
        c.add(where, f"field '{name}' must be an integer, got {v}")
        return None
    if not math.isfinite(v):
        c.add(where, f"field '{name}' must be finite, got {v}")
        return None
    bad = (lo is not None and (v < lo or (lo_open and v == lo))) or \
        (hi is not None and (v > hi or (hi_open and v == hi)))
    if bad:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        los = "-inf" if lo is None else f"{lo:g}"
        his = "inf" if hi is None else f"{hi:g}"
        rng = f"{lb}{los}, {his}{rb}"
        c.add(where, f"field '{name}' = {v:g} is out of range {rng}")
        return None
    return float(v)


def _jsonable(v: Any) -> bool:
    try:
        json.dumps(v)
        return True
    except (TypeError, ValueError):
        return False


def _unknown_keys(c: _Collector, where: str, got: dict, allowed: set[str] | dict) -> None:
    for k in got:
        if k not in allowed:
            sugg = difflib.get_close_matches(str(k), list(allowed), n=1)
            hint = f" (did you mean '{sugg[0]}'?)" if sugg else f" (allowed: {', '.join(sorted(allowed))})"
            c.add(where, f"unknown key '{k}'{hint}")


def _position(c: _Collector, where: str, coords: Any) -> tuple[float, float] | None:
    if not isinstance(coords, list) or len(coords) not in (2, 3):
        c.add(where, "field 'geometry.coordinates' must be [lon, lat] or [lon, lat, alt]")
        return None
    lon = _check_number(c, where, "geometry.coordinates[0] (longitude)", coords[0], lo=-180, hi=180)
    lat = _check_number(c, where, "geometry.coordinates[1] (latitude)", coords[1], lo=-MAX_ABS_LAT, hi=MAX_ABS_LAT)
    if len(coords) == 3:
        _check_number(c, where, "geometry.coordinates[2] (altitude)", coords[2])
    if lon is None or lat is None:
        return None
    return lon, lat


def _ring(c: _Collector, where: str, ring: Any, name: str) -> np.ndarray | None:
    if not isinstance(ring, list) or len(ring) < 4:
        c.add(where, f"field '{name}' must be a closed ring of at least 4 positions")
        return None
    pts = []
    for k, p in enumerate(ring):
        pos = _position(c, where, p) if isinstance(p, list) else None
        if pos is None:
            if not isinstance(p, list):
                c.add(where, f"field '{name}[{k}]' must be a position [lon, lat]")
            return None
        pts.append(pos)
    a = np.array(pts)
    if not np.allclose(a[0], a[-1], atol=1e-12):
        c.add(where, f"field '{name}' is not closed (first and last positions differ)")
        return None
    return a


def _polygon_rings(c: _Collector, where: str, geom: dict, allow_multi: bool) -> list[list[np.ndarray]] | None:
    gtype = geom.get("type")
    coords = geom.get("coordinates")
    if gtype == "Polygon":
        polys = [coords]
    elif gtype == "MultiPolygon" and allow_multi:
        polys = coords if isinstance(coords, list) else None
    else:
        want = "Polygon or MultiPolygon" if allow_multi else "Polygon"
        c.add(where, f"field 'geometry.type' must be {want}, got {gtype!r}")
        return None
    if not isinstance(polys, list) or not polys:
        c.add(where, "field 'geometry.coordinates' must be a non-empty list of rings")
        return None
    out = []
    for pi, poly in enumerate(polys):
        if not isinstance(poly, list) or not poly:
            c.add(where, f"field 'geometry.coordinates[{pi}]' must be a list of rings")
            return None
        rings = []
        for ri, ring in enumerate(poly):
            r = _ring(c, where, ring, f"geometry.coordinates[{pi}][{ri}]" if gtype == "MultiPolygon"
                      else f"geometry.coordinates[{ri}]")
            if r is None:
                return None
            rings.append(r)
        out.append(rings)
    return out


# --------------------------------------------------------------------------- loading
def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"cannot read {path}: {e}") from None
    return parse_scenario(text, source=str(path))


def parse_scenario(text: str | bytes | dict, source: str = "<scenario>") -> Scenario:
    """Validate a scenario given as JSON text or an already parsed dict."""
    if isinstance(text, dict):
        doc = text
    else:
        try:
            doc = json.loads(text, parse_constant=_reject_constant)
        except (ValueError, RecursionError) as e:
            raise ScenarioError(f"not valid JSON: {e}", source) from None
    # only the validation itself raises ScenarioError: anything else is a bug (exit 1, with the traceback)
    return _build(doc, source)


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not allowed in JSON")


def _mission(c: _Collector, m: Any) -> dict | None:
    """The top-level 'mission' object, every field checked, defaults from MISSION_DEFAULTS."""
    where, d = "mission", MISSION_DEFAULTS
    if m is None:
        m = {}
    if not isinstance(m, dict):
        c.add(where, "top-level 'mission' must be an object")
        return None
    _unknown_keys(c, where, m, MISSION_DEFAULTS)
    out: dict[str, Any] = {}
    name = m.get("name", d["name"])
    if not isinstance(name, str):
        c.add(where, "field 'mission.name' must be a string")
    out["name"] = name if isinstance(name, str) else d["name"]
    out["arrival"] = m.get("arrival", d["arrival"])
    if out["arrival"] not in ("simultaneous", "sequential"):
        c.add(where, f"field 'mission.arrival' must be 'simultaneous' or 'sequential', got {out['arrival']!r}")
    out["delay_mode"] = m.get("delay_mode", d["delay_mode"])
    if out["delay_mode"] not in ("tight", "loose"):
        c.add(where, f"field 'mission.delay_mode' must be 'tight' or 'loose', got {out['delay_mode']!r}")
    out["delays_s"] = _delays(c, where, m.get("delays_s", d["delays_s"]), out["arrival"])
    for key, lo, hi, lo_open in (("safety_distance_m", 0, None, False), ("altitude_m", 0, 10000, True),
                                 ("home_alt_amsl_m", -500, 9000, False), ("tracking_margin_m", 0, 1000, False)):
        out[key] = _check_number(c, where, f"mission.{key}", m.get(key, d[key]), lo=lo, hi=hi, lo_open=lo_open)
    temp = m.get("air_temperature_c", d["air_temperature_c"])
    out["air_temperature_c"] = None if temp is None else _check_number(c, where, "mission.air_temperature_c", temp,
                                                                       lo=-60, hi=60)
    press = m.get("air_pressure_hpa", d["air_pressure_hpa"])
    out["air_pressure_hpa"] = None if press is None else _check_number(c, where, "mission.air_pressure_hpa", press,
                                                                       lo=300, hi=1100)
    out["wind"] = _wind(c, where, m.get("wind", d["wind"]))
    out["shared_target_separation"] = m.get("shared_target_separation", d["shared_target_separation"])
    if out["shared_target_separation"] not in ("layers", "none"):
        c.add(where, "field 'mission.shared_target_separation' must be 'layers' (each aircraft converging on a "
                     "shared target gets its own altitude over it) or 'none' (converging at one altitude is "
                     f"intended), got {out['shared_target_separation']!r}")
    out["fence_action"] = m.get("fence_action", d["fence_action"])
    if out["fence_action"] not in ("rtl", "report"):
        c.add(where, "field 'mission.fence_action' must be 'rtl' (return on a geofence breach) or 'report' (only "
                     f"report it), got {out['fence_action']!r}")
    out["vertical_spacing_m"] = _check_number(c, where, "mission.vertical_spacing_m",
                                              m.get("vertical_spacing_m", d["vertical_spacing_m"]), lo=0,
                                              lo_open=True, hi=1000)
    out |= _vehicle_settings(c, m.get("vehicle", {}))
    out |= _network_settings(c, m.get("network", {}))
    out["airfield"] = _airfield(c, where, "mission.airfield", m.get("airfield"), required=True)
    return out


def _airfield(c: _Collector, where: str, name: str, a: Any, *, required: bool) -> dict | None:
    """A runway object (mission.airfield, or a vehicle's launch with ``required`` False: threshold and
    heading then both given or both left to the airfield); None when absent."""
    if a is None:
        return None
    if not isinstance(a, dict):
        c.add(where, f"field '{name}' must be an object")
        return None
    allowed = AIRFIELD_DEFAULTS if required else LAUNCH_PROPS
    _unknown_keys(c, where, a, allowed)
    out: dict[str, Any] = {}
    has = [k for k in ("threshold", "heading_deg") if a.get(k) is not None]
    if required or has:
        for k in ("threshold", "heading_deg"):
            if a.get(k) is None:
                c.add(where, f"field '{name}.{k}' is missing" + ("" if required else
                                                                 " (give threshold and heading_deg together)"))
    thr = a.get("threshold")
    if thr is not None:
        if not isinstance(thr, list) or len(thr) not in (2, 3):
            c.add(where, f"field '{name}.threshold' must be [lon, lat]")
        else:
            lon = _check_number(c, where, f"{name}.threshold[0] (longitude)", thr[0], lo=-180, hi=180)
            lat = _check_number(c, where, f"{name}.threshold[1] (latitude)", thr[1], lo=-MAX_ABS_LAT, hi=MAX_ABS_LAT)
            if lon is not None and lat is not None:
                out["threshold"] = (lon, lat)
    for k in ("heading_deg", "landing_heading_deg"):
        if a.get(k) is not None and k in allowed:
            out[k] = _check_number(c, where, f"{name}.{k}", a[k], lo=0, hi=360, hi_open=True)
    d = AIRFIELD_DEFAULTS
    for k, lo, hi, lo_open in (("takeoff_interval_s", 0, 3600, False), ("first_takeoff_s", 0, 86400, False),
                               ("landing_interval_s", 0, 3600, False), ("climb_out_m", 0, 100000, True),
                               ("approach_m", 0, 100000, True), ("takeoff_time_s", 0, 86400, False)):
        if k in allowed and a.get(k, d.get(k)) is not None:
            out[k] = _check_number(c, where, f"{name}.{k}", a.get(k, d.get(k)), lo=lo, hi=hi, lo_open=lo_open)
    if required:
        out["land_start"] = a.get("land_start", d["land_start"])
        if not isinstance(out["land_start"], bool):
            c.add(where, f"field '{name}.land_start' must be true or false")
        out["recovery"] = a.get("recovery", d["recovery"])
        if out["recovery"] not in RECOVERIES:
            c.add(where, f"field '{name}.recovery' must be 'land' (back onto the runway, each aircraft in its own "
                         f"landing slot), got {out['recovery']!r}")
    return out


def _delays(c: _Collector, where: str, delays: Any, arrival: str) -> tuple[float, ...]:
    ds: list[float] = []
    if not isinstance(delays, list):
        c.add(where, "field 'mission.delays_s' must be a list of numbers")
    else:
        for k, x in enumerate(delays):
            v = _check_number(c, where, f"mission.delays_s[{k}]", x, lo=0)
            if v is not None:
                ds.append(v)
    if arrival == "simultaneous" and delays:
        c.add(where, "field 'mission.delays_s' is only allowed with arrival 'sequential'")
    return tuple(ds)


def _vehicle_settings(c: _Collector, veh: Any) -> dict[str, Any]:
    """mission.vehicle: the fleet's vehicle type (VEHICLE_DEFAULTS for what is not given)."""
    where = "mission"
    if not isinstance(veh, dict):
        c.add(where, "field 'mission.vehicle' must be an object")
        veh = {}
    _unknown_keys(c, "mission.vehicle", veh, VEHICLE_DEFAULTS)
    vd = VEHICLE_DEFAULTS | veh
    out: dict[str, Any] = {
        "speed_mps": _check_number(c, where, "mission.vehicle.speed_mps", vd["speed_mps"], lo=1, hi=400),
        "speed_tolerance": _check_number(c, where, "mission.vehicle.speed_tolerance", vd["speed_tolerance"], lo=0,
                                         hi=1, lo_open=True, hi_open=True),
        "max_lateral_accel_mps2": _check_number(c, where, "mission.vehicle.max_lateral_accel_mps2",
                                                vd["max_lateral_accel_mps2"], lo=0, lo_open=True, hi=100),
        "roll_rate_dps": _check_number(c, where, "mission.vehicle.roll_rate_dps", vd["roll_rate_dps"], lo=0,
                                       lo_open=True, hi=360),
        "climb_rate_mps": _check_number(c, where, "mission.vehicle.climb_rate_mps", vd["climb_rate_mps"], lo=0,
                                        lo_open=True, hi=50)}
    man = vd["maneuver_lateral_accels_mps2"]
    mv: list[float] = []
    if not isinstance(man, list) or not man:
        c.add(where, "field 'mission.vehicle.maneuver_lateral_accels_mps2' must be a non-empty list of numbers")
    else:
        for k, a in enumerate(man):
            v = _check_number(c, where, f"mission.vehicle.maneuver_lateral_accels_mps2[{k}]", a, lo=0, lo_open=True,
                              hi=100)
            if v is not None:
                mv.append(v)
    out["maneuver"] = tuple(mv)
    return out


def _network_settings(c: _Collector, net: Any) -> dict[str, Any]:
    """mission.network (NETWORK_DEFAULTS for what is not given)."""
    where = "mission"
    if not isinstance(net, dict):
        c.add(where, "field 'mission.network' must be an object")
        net = {}
    _unknown_keys(c, "mission.network", net, NETWORK_DEFAULTS)
    nd = NETWORK_DEFAULTS | net
    return {
        "lines": _check_number(c, where, "mission.network.lines", nd["lines"], lo=0, hi=20000, integer=True),
        "seed": _check_number(c, where, "mission.network.seed", nd["seed"], lo=0, hi=2**63 - 1, integer=True),
        "clearance_m": _check_number(c, where, "mission.network.clearance_m", nd["clearance_m"], lo=0, hi=1000),
        "max_turn_deg": _check_number(c, where, "mission.network.max_turn_deg", nd["max_turn_deg"], lo=1, hi=170)}


WIND_KEYS = {"from_deg", "speed_mps"}


def _wind(c: _Collector, where: str, w: Any) -> Wind:
    """mission.wind = {"from_deg": D, "speed_mps": S}; absent or null: still air."""
    if w is None:
        return CALM
    if not isinstance(w, dict):
        c.add(where, 'field \'mission.wind\' must be an object {"from_deg": D, "speed_mps": S} (D: the true '
                     'direction the wind blows from)')
        return CALM
    _unknown_keys(c, "mission.wind", w, WIND_KEYS)
    missing = [k for k in sorted(WIND_KEYS) if k not in w]
    if missing:
        c.add(where, f"field 'mission.wind' needs {' and '.join(repr(k) for k in missing)}")
        return CALM
    d = _check_number(c, where, "mission.wind.from_deg", w["from_deg"], lo=0, hi=360, hi_open=True)
    sp = _check_number(c, where, "mission.wind.speed_mps", w["speed_mps"], lo=0, hi=100)
    if d is None or sp is None:
        return CALM
    return Wind(d, sp)


def wind_problems(sc_vehicles, wind: Wind, field: str = "field 'mission.wind.speed_mps'") -> list[tuple[str, str]]:
    """A wind at or above a vehicle's minimum airspeed leaves courses it cannot hold: one problem per vehicle."""
    out = []
    for v in sc_vehicles:
        if wind.speed_mps >= v.type.min_speed_mps:
            out.append((f"feature {v.feature_index} (id {v.id!r})",
                        f"{field} = {wind.speed_mps:g} m/s is not below this vehicle's minimum airspeed "
                        f"{v.type.min_speed_mps:.2f} m/s: it could not hold every course (it would be blown "
                        "backwards flying into the wind)"))
    return out


# --------------------------------------------------------------------------- features, as parsed
@dataclass(frozen=True, slots=True)
class _RawVehicle:
    index: int
    id: str
    where: str
    lonlat: tuple[float, float]
    heading_deg: float
    overrides: dict  # speed_mps / max_lateral_accel_mps2 / altitude_m given on the feature


@dataclass(frozen=True, slots=True)
class _RawTarget:
    index: int
    id: str
    where: str
    lonlat: tuple[float, float]
    headings_deg: tuple[float, ...]
    vehicles: int        # as given ('vehicles' or the heading list's length), 1 when neither
    heading_list: bool   # approach_heading_deg was a list
    vehicles_given: bool  # 'vehicles' or a heading list said how many


@dataclass(frozen=True, slots=True)
class _RawThreat:
    index: int
    id: str | None
    where: str
    lonlat: tuple[float, float]
    radius_m: float
    name: str | None = None


@dataclass(frozen=True, slots=True)
class _RawPolygon:  # an obstacle or the area
    index: int
    id: str | None
    where: str
    rings: list  # per polygon: [exterior, holes...] as (n, 2) lon/lat arrays
    name: str | None = None


@dataclass
class _Features:
    vehicle: list[_RawVehicle] = field(default_factory=list)
    target: list[_RawTarget] = field(default_factory=list)
    threat: list[_RawThreat] = field(default_factory=list)
    obstacle: list[_RawPolygon] = field(default_factory=list)
    area: list[_RawPolygon] = field(default_factory=list)
    rally: list[_RawThreat] = field(default_factory=list)  # radius_m holds the altitude (None: the mission's)
    claimed: set[str] = field(default_factory=set)  # kinds some feature had, valid or not
    unknown_kind: bool = False                       # a feature whose kind was missing or wrong

    def lonlat_points(self) -> np.ndarray:
        # rally points do not move the planning frame: adding one changes no plan
        pts = [np.array([r.lonlat for r in recs]).reshape(-1, 2) for recs in (self.vehicle, self.target, self.threat)]
        for p in self.obstacle + self.area:
            pts += [r for poly in p.rings for r in poly]
        return np.vstack(pts)


PROPS = {"vehicle": VEHICLE_PROPS, "target": TARGET_PROPS, "obstacle": OBSTACLE_PROPS, "threat": THREAT_PROPS,
         "area": AREA_PROPS, "rally": RALLY_PROPS}


def _feature_head(c: _Collector, i: int, f: Any, ids: dict[str, int], out: _Features):
    """The checks every feature gets: (kind, id, properties, geometry, where), or None when it is unusable."""
    where = f"feature {i}"
    if not isinstance(f, dict) or f.get("type") != "Feature":
        c.add(where, "must be a GeoJSON Feature object")
        return None
    props, geom = f.get("properties"), f.get("geometry")
    if not isinstance(props, dict):
        c.add(where, "field 'properties' must be an object")
        return None
    fid = props.get("id")
    if isinstance(fid, str):
        where = f"feature {i} (id {fid!r})"
    if not isinstance(geom, dict):
        c.add(where, "field 'geometry' must be a geometry object")
        return None
    kind = props.get("kind")
    if kind not in KINDS:
        sugg = difflib.get_close_matches(str(kind), KINDS, n=1)
        hint = f" (did you mean '{sugg[0]}'?)" if sugg else ""
        c.add(where, f"field 'properties.kind' must be one of {', '.join(KINDS)}, got {kind!r}{hint}")
        out.unknown_kind = True
        return None
    out.claimed.add(kind)
    _unknown_keys(c, where, props, PROPS[kind])
    if kind in ("vehicle", "target"):
        if fid is None:
            c.add(where, "field 'properties.id' is missing")
            return None
        if not isinstance(fid, str) or not ID_RE.match(fid):
            c.add(where, f"field 'properties.id' = {fid!r} is not a safe id (1-64 of A-Z a-z 0-9 _ -)")
            return None
    if isinstance(fid, str):
        if fid in ids:
            c.add(where, f"field 'properties.id' = {fid!r} duplicates the id of feature {ids[fid]}")
            return None
        ids[fid] = i
    return kind, fid, props, geom, where


def _point(c: _Collector, where: str, kind: str, geom: dict) -> tuple[float, float] | None:
    if geom.get("type") != "Point":
        c.add(where, f"field 'geometry.type' must be Point for a {kind}, got {geom.get('type')!r}")
        return None
    return _position(c, where, geom.get("coordinates"))


def _parse_vehicle(c: _Collector, i: int, fid: str, where: str, props: dict, pos) -> _RawVehicle | None:
    if "heading_deg" not in props:
        c.add(where, "field 'properties.heading_deg' is missing")
        hdg = None
    else:
        hdg = _check_number(c, where, "properties.heading_deg", props["heading_deg"], lo=0, hi=360, hi_open=True)
    ov = {}
    for key, lo, hi in (("speed_mps", 1, 400), ("max_lateral_accel_mps2", 0, 100), ("altitude_m", 0, 10000)):
        if key in props:
            ov[key] = _check_number(c, where, f"properties.{key}", props[key], lo=lo, hi=hi, lo_open=True)
    if "launch" in props:
        launch = _airfield(c, where, "properties.launch", props["launch"], required=False)
        if launch is None:
            return None
        ov["launch"] = launch
    if hdg is None or None in ov.values():
        return None
    return _RawVehicle(i, fid, where, pos, hdg, ov)


def _approach_headings(c: _Collector, where: str, h: Any) -> list[float] | None:
    """approach_heading_deg: one number or a non-empty list of them."""
    if h is None:
        c.add(where, "field 'properties.approach_heading_deg' is missing")
        return None
    if not isinstance(h, list):
        v = _check_number(c, where, "properties.approach_heading_deg", h, lo=0, hi=360, hi_open=True)
        return None if v is None else [v]
    ok = bool(h)
    if not h:
        c.add(where, "field 'properties.approach_heading_deg' must not be an empty list")
    hs = []
    for k, x in enumerate(h):
        v = _check_number(c, where, f"properties.approach_heading_deg[{k}]", x, lo=0, hi=360, hi_open=True)
        ok = ok and v is not None
        if v is not None:
            hs.append(v)
    return hs if ok else None


def _parse_target(c: _Collector, i: int, fid: str, where: str, props: dict, pos) -> _RawTarget | None:
    h = props.get("approach_heading_deg")
    hs = _approach_headings(c, where, h)
    is_list = isinstance(h, list)
    n = props.get("vehicles")
    if n is None:
        n = len(hs or ()) if is_list else 1
    else:
        nv = _check_number(c, where, "properties.vehicles", n, lo=1, hi=1000, integer=True)
        if nv is None:
            return None
        n = int(nv)
        if is_list and hs is not None and len(hs) != n:
            c.add(where, f"field 'properties.vehicles' = {n} but 'approach_heading_deg' lists {len(hs)} headings")
            return None
    if hs is None:
        return None
    return _RawTarget(i, fid, where, pos, tuple(hs), n, is_list, "vehicles" in props or n != 1)


def _parse_threat(c: _Collector, i: int, fid, where: str, props: dict, pos) -> _RawThreat | None:
    if "radius_m" not in props:
        c.add(where, "field 'properties.radius_m' is missing")
        return None
    r = _check_number(c, where, "properties.radius_m", props["radius_m"], lo=0, lo_open=True, hi=1e6)
    name = props.get("name") if isinstance(props.get("name"), str) else None
    return None if r is None else _RawThreat(i, fid, where, pos, r, name)


def _parse_rally(c: _Collector, i: int, fid, where: str, props: dict, pos) -> _RawThreat | None:
    alt = props.get("altitude_m")
    if alt is not None:
        alt = _check_number(c, where, "properties.altitude_m", alt, lo=0, lo_open=True, hi=10000)
        if alt is None:
            return None
    return _RawThreat(i, fid, where, pos, alt)


def _features(c: _Collector, feats: list) -> _Features:
    """Every feature parsed into its record (or problems in ``c``); nothing projected yet."""
    out = _Features()
    ids: dict[str, int] = {}
    for i, f in enumerate(feats):
        head = _feature_head(c, i, f, ids, out)
        if head is None:
            continue
        kind, fid, props, geom, where = head
        if kind in ("threat", "obstacle", "area", "rally") and not isinstance(fid, str):
            fid = None  # an optional id that is not a string names nothing
        if kind in ("vehicle", "target", "threat", "rally"):
            pos = _point(c, where, kind, geom)
            if pos is None:
                continue
            parse = {"vehicle": _parse_vehicle, "target": _parse_target, "threat": _parse_threat,
                     "rally": _parse_rally}[kind]
            rec = parse(c, i, fid, where, props, pos)
        else:
            rings = _polygon_rings(c, where, geom, allow_multi=kind == "obstacle")
            name = props.get("name") if isinstance(props.get("name"), str) else None
            rec = None if rings is None else _RawPolygon(i, fid, where, rings, name)
            if rec is not None and kind == "area" and out.area:
                c.add(where, "only one 'area' feature is allowed")
                rec = None
        if rec is not None:
            getattr(out, kind).append(rec)
    for kind in ("vehicle", "target"):
        if not getattr(out, kind) and kind not in out.claimed and not out.unknown_kind:
            c.add("", f"the scenario has no {kind} features")
    return out


# --------------------------------------------------------------------------- projection
def _vehicle_type(m: dict) -> VehicleType:
    return VehicleType(speed_mps=m["speed_mps"], speed_tolerance=m["speed_tolerance"],
                       max_lateral_accel_mps2=m["max_lateral_accel_mps2"], maneuver_lateral_accels_mps2=m["maneuver"],
                       roll_rate_dps=m["roll_rate_dps"])


def _to_polygon(frame: LocalFrame, rings: list[np.ndarray]) -> Polygon:
    loc = [frame.points_xy(densify_lonlat(r)) for r in rings]
    return Polygon(loc[0], loc[1:])


def _obstacles(c: _Collector, frame: LocalFrame, raw: list[_RawPolygon]) -> list[Obstacle]:
    out = []
    for r in raw:
        polys = [_to_polygon(frame, p) for p in r.rings]
        bad = [explain_validity(p) for p in polys if not p.is_valid]
        if bad:
            c.add(r.where, f"field 'geometry' is not a valid polygon ({bad[0]})")
            continue
        if any(p.area <= 0 for p in polys):
            c.add(r.where, "field 'geometry' has zero area")
            continue
        geom = polys[0] if len(polys) == 1 else shapely.MultiPolygon(polys)
        if not geom.is_valid:
            c.add(r.where, f"field 'geometry' is not a valid multipolygon ({explain_validity(geom)})")
            continue
        out.append(Obstacle(feature_index=r.index, id=r.id, polygon=geom, name=r.name,
                            rings_lonlat=tuple(tuple(ring for ring in poly) for poly in r.rings)))
    return out


def _threats(frame: LocalFrame, raw: list[_RawThreat]) -> list[Threat]:
    out = []
    for r in raw:
        x, y = frame.to_xy(*r.lonlat)
        out.append(Threat(feature_index=r.index, id=r.id, lon_deg=r.lonlat[0], lat_deg=r.lonlat[1],
                          radius_m=r.radius_m, xy=(float(x), float(y)), name=r.name))
    return out


def _launch(frame: LocalFrame, r: _RawVehicle, airfield: dict | None) -> Launch | None:
    """The vehicle's launch: its own runway, or mission.airfield's (a launch may only fix its take-off time)."""
    own = r.overrides.get("launch")
    if own is None and airfield is None:
        return None
    own = own or {}
    base = AIRFIELD_DEFAULTS | (airfield or {})
    mine = "threshold" in own
    lon, lat = own["threshold"] if mine else base["threshold"]
    hdg = own["heading_deg"] if mine else base["heading_deg"]
    x, y = frame.to_xy(lon, lat)
    land = base["landing_heading_deg"] if not mine and base["landing_heading_deg"] is not None else hdg
    return Launch(runway=f"vehicle {r.id}" if mine else "airfield", lon_deg=float(lon), lat_deg=float(lat),
                  xy=(float(x), float(y)), heading_deg=float(hdg),
                  angle_rad=float(frame.heading_to_angle(lon, lat, hdg)), landing_heading_deg=float(land),
                  landing_angle_rad=float(frame.heading_to_angle(lon, lat, land)),
                  takeoff_time_s=own.get("takeoff_time_s"),
                  takeoff_interval_s=float(base["takeoff_interval_s"]), first_takeoff_s=float(base["first_takeoff_s"]),
                  climb_out_m=own.get("climb_out_m", base["climb_out_m"]), recovery=base["recovery"],
                  landing_interval_s=float(base["landing_interval_s"]), approach_m=base["approach_m"],
                  land_start=bool(base["land_start"]))


def _vehicles(frame: LocalFrame, vtype: VehicleType, altitude_m: float, raw: list[_RawVehicle],
              airfield: dict | None = None) -> list[Vehicle]:
    out = []
    for r in raw:
        t, ov = vtype, r.overrides
        if "speed_mps" in ov or "max_lateral_accel_mps2" in ov:
            am = ov.get("max_lateral_accel_mps2", vtype.max_lateral_accel_mps2)
            man = tuple(dict.fromkeys(min(a, am) for a in vtype.maneuver_lateral_accels_mps2))
            t = dataclasses.replace(vtype, speed_mps=ov.get("speed_mps", vtype.speed_mps), max_lateral_accel_mps2=am,
                                    maneuver_lateral_accels_mps2=man)
        lon, lat = r.lonlat
        x, y = frame.to_xy(lon, lat)
        out.append(Vehicle(id=r.id, feature_index=r.index, lon_deg=lon, lat_deg=lat, heading_deg=r.heading_deg,
                           altitude_m=ov.get("altitude_m", altitude_m), type=t, xy=(float(x), float(y)),
                           angle_rad=float(frame.heading_to_angle(lon, lat, r.heading_deg)),
                           launch=_launch(frame, r, airfield)))
    return out


def _approaches_allowed(c: _Collector, arrival: str, r: _RawTarget) -> bool:
    """Simultaneous: n > 1 vehicles need n distinct headings; sequential: one heading for all."""
    hs = r.headings_deg
    if arrival == "simultaneous" and r.vehicles > 1:
        if not r.heading_list:
            c.add(r.where, f"field 'properties.approach_heading_deg' must list {r.vehicles} distinct headings: in a "
                           "simultaneous mission vehicles arriving together on one heading would collide")
            return False
        if len({round(h % 360, 6) for h in hs}) != len(hs):
            c.add(r.where, "field 'properties.approach_heading_deg' must list distinct headings in a "
                           "simultaneous mission")
            return False
    if arrival == "sequential" and len(hs) > 1 and len({round(h, 6) for h in hs}) > 1:
        c.add(r.where, "field 'properties.approach_heading_deg' must be one heading in a sequential mission "
                       "(all vehicles arrive one after another on it)")
        return False
    return True


def _targets(c: _Collector, frame: LocalFrame, arrival: str, raw: list[_RawTarget]) -> list[Target]:
    out = []
    for r in raw:
        if not _approaches_allowed(c, arrival, r):
            continue
        hs = r.headings_deg[:1] if arrival == "sequential" else r.headings_deg
        lon, lat = r.lonlat
        x, y = frame.to_xy(lon, lat)
        angs = np.atleast_1d(frame.heading_to_angle(np.full(len(hs), lon), np.full(len(hs), lat), np.array(hs)))
        out.append(Target(id=r.id, feature_index=r.index, lon_deg=lon, lat_deg=lat, approach_headings_deg=hs,
                          vehicles=r.vehicles, xy=(float(x), float(y)),
                          approach_angles_rad=tuple(float(a) for a in angs)))
    return out


def _area(c: _Collector, frame: LocalFrame, raw: list[_RawPolygon], vehicles, targets, threats, obstacles):
    """(area polygon, its lon/lat exterior, whether the file gave it); else the features' bounds + 5 km."""
    if raw:
        area = _to_polygon(frame, raw[0].rings[0])
        if not area.is_valid:
            c.add(raw[0].where, f"field 'geometry' is not a valid polygon ({explain_validity(area)})")
        return area, np.asarray(raw[0].rings[0][0]), True
    geoms = [Point(v.xy) for v in vehicles] + [Point(t.xy) for t in targets] + \
            [Point(t.xy).buffer(t.radius_m) for t in threats] + [o.polygon for o in obstacles]
    x0, y0, x1, y1 = shapely.GeometryCollection(geoms).bounds
    g = DEFAULT_AREA_MARGIN_M
    area = box(x0 - g, y0 - g, x1 + g, y1 + g)
    ex = np.asarray(area.exterior.coords)
    lon, lat = frame.to_lonlat(ex[:, 0], ex[:, 1])
    if np.any(np.abs(lat) > MAX_ABS_LAT):
        c.add("", f"the default area (features grown by 5 km) reaches beyond {MAX_ABS_LAT:g} deg latitude")
    return area, np.column_stack([lon, lat]), False


# --------------------------------------------------------------------------- rules over the whole file
def _placement(c: _Collector, area, obstacles, threats, vehicles, targets) -> None:
    """Release points and targets inside the area, outside every obstacle and threat."""
    def place(where: str, what: str, xy: tuple[float, float]) -> None:
        p = Point(xy)
        if area.is_valid and not area.contains(p):
            c.add(where, f"{what} lies outside the operating area")
        for o in obstacles:
            if o.polygon.intersects(p):
                c.add(where, f"{what} lies inside {o.label}")
        for t in threats:
            if p.distance(Point(t.xy)) <= t.radius_m:
                c.add(where, f"{what} lies inside {t.label}")

    for v in vehicles:
        place(f"feature {v.feature_index} (id {v.id!r})", "release point", v.xy)
        if v.launch is not None:
            place(f"feature {v.feature_index} (id {v.id!r})", f"the runway threshold of its launch ({v.launch.runway})",
                  v.launch.xy)
    for t in targets:
        place(f"feature {t.feature_index} (id {t.id!r})", "target", t.xy)


def _rally_points(c: _Collector, frame: LocalFrame, altitude_m: float, raw: list, area, obstacles, threats) -> list:
    """Rally points: inside the area, outside every obstacle and threat; at the mission altitude unless given."""
    out = []
    for r in raw:
        x, y = frame.to_xy(*r.lonlat)
        p = RallyPoint(feature_index=r.index, id=r.id, lon_deg=r.lonlat[0], lat_deg=r.lonlat[1],
                       altitude_m=altitude_m if r.radius_m is None else r.radius_m, xy=(float(x), float(y)))
        pt = Point(p.xy)
        if not area.contains(pt):
            c.add(r.where, "the rally point lies outside the area")
        for o in obstacles:
            if o.polygon.contains(pt):
                c.add(r.where, f"the rally point lies inside {o.label}")
        for t in threats:
            if pt.distance(Point(t.xy)) < t.radius_m:
                c.add(r.where, f"the rally point lies inside {t.label}")
        out.append(p)
    return out


def _fleet_rules(c: _Collector, m: dict, vehicles: list[Vehicle], targets: list[Target],
                 raw_targets: list[_RawTarget]) -> list[Target]:
    """How many vehicles the targets take, the sequential mission's single target and delays; returns the
    targets (a sequential mission's one target takes every vehicle)."""
    n = len(vehicles)
    need = sum(t.vehicles for t in targets)
    if m["arrival"] == "simultaneous" and need != n and targets:
        c.add("", f"targets need {need} vehicles in all (sum of 'vehicles'), the scenario has {n} vehicles")
    if m["arrival"] != "sequential":
        return targets
    if len(raw_targets) != 1:
        c.add("", f"a sequential mission needs exactly one target, the scenario has {len(raw_targets)}")
    if len(targets) == 1:
        raw = next(r for r in raw_targets if r.index == targets[0].feature_index)
        if raw.vehicles_given and raw.vehicles != n:
            c.add(raw.where,
                  f"field 'properties.vehicles' = {raw.vehicles} but the sequential mission has {n} vehicles")
        targets = [dataclasses.replace(targets[0], vehicles=n)]
    if len(m["delays_s"]) != max(n - 1, 0):
        c.add("mission", f"field 'mission.delays_s' must list {max(n - 1, 0)} delays (vehicles - 1), "
                         f"got {len(m['delays_s'])}")
    return targets


def _build(doc: Any, source: str) -> Scenario:
    """Parse, then project, then check placement and the fleet; every problem of a stage at once."""
    c = _Collector()
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise ScenarioError("top level must be a GeoJSON object with \"type\": \"FeatureCollection\"", source)
    feats = doc.get("features")
    if not isinstance(feats, list):
        raise ScenarioError("field 'features' must be a list", source)
    m = _mission(c, doc.get("mission"))
    raw = _features(c, feats)
    if m is None or c.problems:
        raise ScenarioError(c.problems, source)

    frame = LocalFrame.around(raw.lonlat_points())
    vtype = _vehicle_type(m)
    if any(a > vtype.max_lateral_accel_mps2 * (1 + 1e-12) for a in vtype.maneuver_lateral_accels_mps2):
        c.add("mission", "field 'mission.vehicle.maneuver_lateral_accels_mps2' has a value above "
                         f"max_lateral_accel_mps2 = {vtype.max_lateral_accel_mps2:g}")
    obstacles = _obstacles(c, frame, raw.obstacle)
    threats = _threats(frame, raw.threat)
    for r in raw.vehicle:
        own = r.overrides.get("launch")
        if own is not None and "threshold" not in own and m["airfield"] is None:
            c.add(r.where, "field 'properties.launch' gives no runway (threshold and heading_deg) and the mission "
                           "has no 'airfield'")
    if c.problems:
        raise ScenarioError(c.problems, source)
    vehicles = _vehicles(frame, vtype, m["altitude_m"], raw.vehicle, m["airfield"])
    launched = [v for v in vehicles if v.launch is not None]
    if launched and len(launched) != len(vehicles):
        c.add("", f"{len(launched)} of {len(vehicles)} vehicles have a launch ("
                  + ", ".join(v.id for v in launched[:5]) + "): either every vehicle flies from a runway "
                  "(mission.airfield, or a launch with a threshold for each) or none does")
    for where_v, text in wind_problems(vehicles, m["wind"]):
        c.add(where_v, text)
    targets = _targets(c, frame, m["arrival"], raw.target)
    area, area_ll, area_given = _area(c, frame, raw.area, vehicles, targets, threats, obstacles)
    _placement(c, area, obstacles, threats, vehicles, targets)
    targets = _fleet_rules(c, m, vehicles, targets, raw.target)
    rally = _rally_points(c, frame, m["altitude_m"], raw.rally, area, obstacles, threats)
    if c.problems:
        raise ScenarioError(c.problems, source)

    mission = Mission(name=m["name"] or Path(source).stem, arrival=m["arrival"], delays_s=m["delays_s"],
                      delay_mode=m["delay_mode"], safety_distance_m=m["safety_distance_m"],
                      altitude_m=m["altitude_m"], home_alt_amsl_m=m["home_alt_amsl_m"], vehicle=vtype,
                      lines=int(m["lines"]), seed=int(m["seed"]), clearance_m=m["clearance_m"],
                      max_turn_deg=m["max_turn_deg"], air_temperature_c=m["air_temperature_c"],
                      air_pressure_hpa=m["air_pressure_hpa"],
                      tracking_margin_m=m["tracking_margin_m"], wind=m["wind"],
                      shared_target_separation=m["shared_target_separation"],
                      vertical_spacing_m=m["vertical_spacing_m"], climb_rate_mps=m["climb_rate_mps"],
                      fence_action=m["fence_action"])
    return Scenario(source=source, mission=mission, frame=frame, vehicles=tuple(vehicles), targets=tuple(targets),
                    rally_points=tuple(rally),
                    obstacles=tuple(obstacles), threats=tuple(threats), area=area, area_lonlat=area_ll,
                    area_given=area_given)


def with_overrides(sc: Scenario, *, lines: int | None = None, seed: int | None = None,
                   tracking_margin_m: float | None = None, wind: Wind | None = None,
                   air_pressure_hpa: float | None = None, air_temperature_c: float | None = None) -> Scenario:
    """A copy of the scenario with settings replaced (CLI --lines / --seed / --tracking-margin / --wind / --air /
    --air-temperature).

    A wind override is checked like the file's (ScenarioError naming the vehicle it is too strong for)."""
    mi = sc.mission
    if wind is not None:
        bad = wind_problems(sc.vehicles, wind, "the --wind speed")
        if bad:
            raise ScenarioError([f"{w}: {t}" for w, t in bad], sc.source)
    mi = dataclasses.replace(mi, lines=mi.lines if lines is None else int(lines),
                             seed=mi.seed if seed is None else int(seed),
                             tracking_margin_m=mi.tracking_margin_m if tracking_margin_m is None
                             else float(tracking_margin_m),
                             wind=mi.wind if wind is None else wind,
                             air_pressure_hpa=mi.air_pressure_hpa if air_pressure_hpa is None else air_pressure_hpa,
                             air_temperature_c=mi.air_temperature_c if air_temperature_c is None
                             else air_temperature_c)
    return dataclasses.replace(sc, mission=mi)


def summary(sc: Scenario) -> dict[str, Any]:
    """Short facts about a scenario (``gcs-planner validate``)."""
    x0, y0, x1, y1 = sc.area.bounds
    return {
        "name": sc.mission.name,
        "arrival": sc.mission.arrival,
        "vehicles": len(sc.vehicles),
        "targets": len(sc.targets),
        "obstacles": len(sc.obstacles),
        "threats": len(sc.threats),
        "area_km": [round((x1 - x0) / 1000, 2), round((y1 - y0) / 1000, 2)],
        "area_km2": round(sc.area.area / 1e6, 2),
        "frame_origin_deg": [round(sc.frame.lon0_deg, 6), round(sc.frame.lat0_deg, 6)],
        "centre_lat_lon_deg": [round(float(c), 6) for c in _centre_lat_lon(sc)],
        "wind": sc.mission.wind.as_dict(),
        "vehicle_list": [{"id": v.id, "lat_lon_deg": [round(v.lat_deg, 6), round(v.lon_deg, 6)],
                          "heading_deg": v.heading_deg, "speed_mps": v.type.speed_mps} for v in sc.vehicles],
        "target_list": [{"id": t.id, "lat_lon_deg": [round(t.lat_deg, 6), round(t.lon_deg, 6)],
                         "approach_headings_deg": list(t.approach_headings_deg), "vehicles": t.vehicles}
                        for t in sc.targets],
        "warnings": warnings(sc),
        **({"runways": _runways(sc)} if any(v.launch is not None for v in sc.vehicles) else {}),
    }


def _runways(sc: Scenario) -> list[dict]:
    """Every runway of the scenario's launches and the vehicles flying from it."""
    out: dict[str, dict] = {}
    for v in sc.vehicles:
        la = v.launch
        r = out.setdefault(la.runway, {"runway": la.runway, "lat_lon_deg": [round(la.lat_deg, 6), round(la.lon_deg, 6)],
                                       "heading_deg": la.heading_deg, "landing_heading_deg": la.landing_heading_deg,
                                       "vehicles": []})
        r["vehicles"].append(v.id)
    return list(out.values())


def _centre_lat_lon(sc: Scenario) -> tuple[float, float]:
    c = sc.area.centroid
    lon, lat = sc.frame.to_lonlat(c.x, c.y)
    return float(lat), float(lon)


def plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def warnings(sc: Scenario) -> list[str]:
    """Plausible mistakes that a valid file can still hold (``validate`` prints them; ``--strict`` fails)."""
    out = []
    heads = [v.heading_deg for v in sc.vehicles] + [h for t in sc.targets for h in t.approach_headings_deg]
    if len(heads) >= 2 and max(heads) <= 2 * math.pi + 1e-9 and any(h != int(h) for h in heads):
        out.append(f"every heading is at most {max(heads):.2f}: were they given in radians? headings are degrees "
                   "(true, clockwise from north)")
    for t in sc.targets:
        hs = t.approach_headings_deg
        for i in range(len(hs)):
            for j in range(i + 1, len(hs)):
                d = abs((hs[i] - hs[j] + 180.0) % 360.0 - 180.0)
                if d < 10.0:
                    out.append(f"target {t.id!r}: approach headings {hs[i]:g} and {hs[j]:g} deg are only {d:.1f} deg "
                               "apart: the two aircraft converge side by side on the last leg")
    x0, y0, x1, y1 = sc.area.bounds
    short = min(x1 - x0, y1 - y0)
    for vt in sc.vehicle_types():
        radius = 1.0 / vt.max_curvature
        if 4.0 * radius > short:
            out.append(f"the minimum turn radius {radius:.0f} m (speed {vt.speed_mps:g} m/s, lateral acceleration "
                       f"{vt.max_lateral_accel_mps2:g} m/s^2) is large against the area's {short / 1000:.1f} km side: "
                       "a 180-degree turn needs about 2 radii, few network turns will fit")
    # (what, where, vehicle type, direction of the straight leg it needs: ahead of a release, behind a target)
    points = [(f"release point of {v.id!r}", v.xy, v.type, v.angle_rad) for v in sc.vehicles] + \
        [(f"target {t.id!r}", t.xy, next(iter(sc.vehicle_types())), a + math.pi)
         for t in sc.targets for a in t.approach_angles_rad]
    seen = set()
    for what, xy, vt, back in points:
        p = Point(xy)
        radius = 1.0 / vt.max_curvature
        for o in sc.obstacles:
            name = o.label
            polys = list(getattr(o.polygon, "geoms", [o.polygon]))
            if any(Polygon(pg.exterior).contains(p) for pg in polys) and (what, name) not in seen:
                seen.add((what, name))
                out.append(f"{what} lies in a hole of {name}: it can only be reached through the hole's own gaps")
                continue
            # the straight approach (or departure) leg of one turn radius must be clear
            leg = LineString([xy, (xy[0] + radius * math.cos(back), xy[1] + radius * math.sin(back))])
            if leg.intersects(o.polygon) and (what, name) not in seen:
                seen.add((what, name))
                out.append(f"{what} is closer than one turn radius ({radius:.0f} m) to {name} along its "
                           "heading: the straight leg it needs runs into the obstacle")
    return out
