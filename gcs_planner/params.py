"""Aircraft parameter files, in the formats ground stations write them, for ArduPlane and PX4.

- **Mission Planner** (``.param``): ``NAME,VALUE`` a line; ``#`` comments.
- **QGroundControl** (``.params``): ``#`` header comments, then
  ``VEHICLE_ID<TAB>COMPONENT_ID<TAB>NAME<TAB>VALUE<TAB>TYPE`` a line (TYPE: MAV_PARAM_TYPE, 9 a float, 6 an int32).
- **MAVProxy** (``param save``, also ArduPilot's ``.parm`` defaults files): ``NAME VALUE`` a line, whitespace
  between; ``#`` comments.

:func:`read_params` tells the format from the file's first parameter line and reads every line in it; a line
that is not a parameter of that format is an error naming the file and the line number. :func:`write_params`
writes any of the three.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from .errors import UsageError

FORMATS = ("mission-planner", "qgroundcontrol", "mavproxy")
NAME_RE = re.compile(r"^[A-Za-z0-9_]{1,16}$")
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
G_MPS2 = 9.80665


class ParamFileError(UsageError):
    """A parameter file that cannot be read: exit 2, naming the file and the line."""


@dataclass(frozen=True)
class ParamFile:
    path: Path
    format: str
    values: dict[str, float] = field(default_factory=dict)
    vehicle_id: int | None = None  # QGroundControl's files name the vehicle and component
    component_id: int | None = None

    @property
    def firmware(self) -> str | None:
        """"ardupilot" or "px4" by the names it holds, None when it cannot tell."""
        return firmware_of(self.values)


def firmware_of(values: dict[str, float]) -> str | None:
    names = set(values)
    if names & {"NAVL1_PERIOD", "WP_RADIUS", "AIRSPEED_MIN", "ARSPD_FBW_MIN", "SYSID_THISMAV", "ROLL_LIMIT_DEG",
                "LIM_ROLL_CD"}:
        return "ardupilot"
    if names & {"FW_AIRSPD_TRIM", "FW_AIRSPD_MIN", "NPFG_PERIOD", "NAV_ACC_RAD", "MAV_SYS_ID", "FW_R_LIM"}:
        return "px4"
    return None


def _number(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(text)
    return v


def _format_of(line: str) -> str:
    if "\t" in line and len(line.split("\t")) >= 4:
        return "qgroundcontrol"
    if "," in line:
        return "mission-planner"
    return "mavproxy"


def parse_params(text: str, path: Path | str = "<text>") -> ParamFile:
    path = Path(path)
    fmt = None
    values: dict[str, float] = {}
    ids: tuple[int, int] | None = None
    for no, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fmt = fmt or _format_of(raw.strip("\r\n "))
        try:
            if fmt == "qgroundcontrol":
                parts = raw.strip("\r\n").split("\t")
                if len(parts) < 4:
                    raise ValueError
                vid, cid, name, value = int(parts[0]), int(parts[1]), parts[2].strip(), _number(parts[3])
                ids = ids or (vid, cid)
            elif fmt == "mission-planner":
                name, sep, value = line.partition(",")
                if not sep:
                    raise ValueError
                name, value = name.strip(), _number(value.strip())
            else:
                parts = line.split()
                if len(parts) != 2:
                    raise ValueError
                name, value = parts[0], _number(parts[1])
        except ValueError:
            want = {"qgroundcontrol": "VEHICLE_ID<TAB>COMPONENT_ID<TAB>NAME<TAB>VALUE<TAB>TYPE",
                    "mission-planner": "NAME,VALUE", "mavproxy": "NAME VALUE"}[fmt]
            raise ParamFileError(f"{path}:{no}: not a parameter line of a {fmt} file ({want}): {line[:60]!r}") from None
        if not NAME_RE.match(name):
            raise ParamFileError(f"{path}:{no}: {name!r} is not a parameter name (up to 16 letters, digits, _)")
        values[name] = value
    if not values:
        raise ParamFileError(f"{path}: no parameters in it")
    return ParamFile(path, fmt or "mavproxy", values, *(ids or (None, None)))


def read_params(path: Path | str) -> ParamFile:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise ParamFileError(f"{path}: {e.strerror or e}") from None
    return parse_params(text, path)


def _value_text(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 2**31 else repr(float(v))


def write_params(path: Path | str, values: dict[str, float], fmt: str = "mavproxy", *, vehicle_id: int = 1,
                 component_id: int = 1, types: dict[str, int] | None = None, header: str = "") -> None:
    """Write ``values`` in format ``fmt``, names sorted (as the three ground stations write them)."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown parameter file format {fmt!r}")
    types = types or {}
    lines = []
    if fmt == "qgroundcontrol":
        lines += [f"# Onboard parameters for Vehicle {vehicle_id}", "#",
                  "# Vehicle-Id Component-Id Name Value Type"]
        for n in sorted(values):
            t = types.get(n, MAV_PARAM_TYPE_INT32 if float(values[n]).is_integer() else MAV_PARAM_TYPE_REAL32)
            lines.append(f"{vehicle_id}\t{component_id}\t{n}\t{_value_text(values[n])}\t{t}")
    else:
        if header:
            lines += [f"# {h}" for h in header.splitlines()]
        sep = "," if fmt == "mission-planner" else " "
        lines += [f"{n}{sep}{_value_text(values[n])}" for n in sorted(values)]
    Path(path).write_text("\n".join(lines) + "\n")


# what the model's timing depends on, by firmware: setting -> (parameter names, newest first; default; scale)
TIMING_PARAMETERS = {
    "ardupilot": {"nav_period_s": (("NAVL1_PERIOD",), 17.0, 1.0), "nav_damping": (("NAVL1_DAMPING",), 0.75, 1.0),
                  "wp_radius_m": (("WP_RADIUS",), 90.0, 1.0),
                  "roll_limit_deg": (("ROLL_LIMIT_DEG", "LIM_ROLL_CD"), 65.0, None),
                  "airspeed_min_mps": (("AIRSPEED_MIN", "ARSPD_FBW_MIN"), None, 1.0),
                  "airspeed_max_mps": (("AIRSPEED_MAX", "ARSPD_FBW_MAX"), None, 1.0)},
    "px4": {"nav_period_s": (("NPFG_PERIOD",), 10.0, 1.0), "nav_damping": (("NPFG_DAMPING",), 0.7, 1.0),
            "wp_radius_m": (("NAV_ACC_RAD",), 10.0, 1.0), "roll_limit_deg": (("FW_R_LIM",), 50.0, 1.0),
            "airspeed_min_mps": (("FW_AIRSPD_MIN",), None, 1.0), "airspeed_max_mps": (("FW_AIRSPD_MAX",), None, 1.0)},
}


@dataclass(frozen=True)
class AutopilotSettings:
    """What a vehicle's timing depends on, read from its parameter file; ``taken`` says from where:
    setting -> {"parameter", "value", "file"} (absent: the firmware's default was used)."""

    firmware: str
    nav_period_s: float
    nav_damping: float
    wp_radius_m: float
    roll_limit_deg: float
    airspeed_min_mps: float | None
    airspeed_max_mps: float | None
    taken: dict = field(default_factory=dict)

    def parameters(self) -> dict[str, float]:
        """parameter name -> the value the plan was made with (what `upload` checks on the vehicle)."""
        return {t["parameter"]: t["value"] for t in self.taken.values()}


def settings_of(pf: ParamFile, firmware: str | None = None) -> AutopilotSettings:
    fw = firmware or pf.firmware
    if fw not in TIMING_PARAMETERS:
        raise ParamFileError(f"{pf.path}: cannot tell ArduPlane's from PX4's parameters (none of NAVL1_PERIOD, "
                             "WP_RADIUS, AIRSPEED_MIN, NPFG_PERIOD, FW_AIRSPD_MIN, ... in it)")
    out, taken = {}, {}
    for setting, (names, default, scale) in TIMING_PARAMETERS[fw].items():
        name = next((n for n in names if n in pf.values), None)
        if name is None:
            out[setting] = default
            continue
        v = pf.values[name]
        out[setting] = v / 100.0 if name == "LIM_ROLL_CD" else v * (scale or 1.0)
        taken[setting] = {"parameter": name, "value": v, "file": str(pf.path)}
    for s in ("nav_period_s", "wp_radius_m", "roll_limit_deg"):
        if not out[s] > 0:
            p = taken.get(s, {}).get("parameter", s)
            raise ParamFileError(f"{pf.path}: {p} = {out[s]:g} must be > 0")
    lo, hi = out["airspeed_min_mps"], out["airspeed_max_mps"]
    if lo is not None and hi is not None and not lo < hi:
        raise ParamFileError(f"{pf.path}: {taken['airspeed_min_mps']['parameter']} = {lo:g} is not below "
                             f"{taken['airspeed_max_mps']['parameter']} = {hi:g}")
    return AutopilotSettings(fw, taken=taken, **out)


def parse_param_specs(specs: list[str], vehicle_ids: list[str]) -> dict[str, ParamFile]:
    """`--params FILE` (every vehicle) and `--params VEHICLE=FILE` (that one, over the fleet's): vehicle -> file."""
    fleet, own = None, {}
    for spec in specs:
        vid, sep, path = spec.partition("=")
        if sep and vid in vehicle_ids:
            own[vid] = read_params(path)
        elif sep and not Path(spec).exists():
            raise ParamFileError(f"--params {spec!r}: no vehicle {vid!r} in the scenario ({', '.join(vehicle_ids)})")
        elif fleet is not None:
            raise ParamFileError(f"--params {spec!r}: a second file for the whole fleet (give VEHICLE=FILE)")
        else:
            fleet = read_params(spec)
    return {v: own.get(v, fleet) for v in vehicle_ids if own.get(v, fleet) is not None}


def apply_to_scenario(sc, settings: dict[str, AutopilotSettings]):
    """The scenario planned for these autopilots: each vehicle type's speed window narrowed (symmetrically) to fit
    its vehicles' airspeed limits, its lateral accelerations to what the roll limit allows. Returns (scenario,
    notes); a vehicle whose planned speed is outside its limits is an error naming the parameter."""
    import dataclasses

    from .errors import ScenarioError

    air = sc.mission.atmosphere
    types: dict = {}
    notes: list[str] = []
    problems: list[str] = []
    for v in sc.vehicles:
        s = settings.get(v.id)
        if s is None:
            continue
        t = types.get(v.type, v.type)
        alt = sc.mission.home_alt_amsl_m + v.altitude_m
        v0 = v.type.speed_mps
        tol = t.speed_tolerance
        for key, side in (("airspeed_min_mps", -1), ("airspeed_max_mps", 1)):
            lim = getattr(s, key)
            if lim is None:
                continue
            lim_tas = air.eas_to_tas(lim, alt)
            src = s.taken[key]
            if side * (lim_tas - v0) <= 0:
                problems.append(f"{v.id}: its planned speed {v0:g} m/s ({air.tas_to_eas(v0, alt):.2f} m/s equivalent "
                                f"airspeed at {alt:g} m) is {'below' if side < 0 else 'above'} {src['parameter']} = "
                                f"{lim:g} ({src['file']})")
                continue
            room = side * (lim_tas - v0) / v0
            if room < tol:
                notes.append(f"{v.id}: speed window narrowed from "
                             f"±{tol * 100:.1f} % to ±{room * 100:.1f} % by {src['parameter']} = {lim:g} "
                             f"({src['file']})")
                tol = room
        a_max = G_MPS2 * math.tan(math.radians(min(s.roll_limit_deg, 89.0)))
        lat = min(t.max_lateral_accel_mps2, a_max)
        man = tuple(min(a, a_max) for a in t.maneuver_lateral_accels_mps2)
        if lat < t.max_lateral_accel_mps2:
            notes.append(f"{v.id}: lateral acceleration limited to {lat:.2f} m/s² by the roll limit "
                         f"{s.roll_limit_deg:g}°")
        types[v.type] = dataclasses.replace(t, speed_tolerance=tol, max_lateral_accel_mps2=lat,
                                            maneuver_lateral_accels_mps2=man)
    if problems:
        raise ScenarioError(problems, sc.source)
    vehicles = tuple(dataclasses.replace(v, type=types.get(v.type, v.type)) for v in sc.vehicles)
    return dataclasses.replace(sc, vehicles=vehicles), notes
