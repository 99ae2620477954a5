"""`gcs-planner validate`: check a scenario file and print a short summary."""

from __future__ import annotations

from ..errors import UsageError
from ..outcome import CommandResult
from .common import Output, column_width, load_scenario_of


def cmd_validate(args, out: Output) -> CommandResult:
    from ..scenario import plural, summary

    sc = load_scenario_of(args)
    s = summary(sc)
    out.emit_json(s)
    lat, lon = s["centre_lat_lon_deg"]
    out.text(f"{args.scenario}: valid — {plural(s['vehicles'], 'vehicle')}, {plural(s['targets'], 'target')}, "
             f"{plural(s['obstacles'], 'obstacle')}, {plural(s['threats'], 'threat')}, "
             f"area {s['area_km'][0]} x {s['area_km'][1]} km centred at {abs(lat):.5f}°{'N' if lat >= 0 else 'S'} "
             f"{abs(lon):.5f}°{'E' if lon >= 0 else 'W'}, {s['arrival']} arrival"
             + ("" if sc.mission.wind.calm else f", {sc.mission.wind.describe()}"))
    w = column_width([v["id"] for v in s["vehicle_list"]] + [t["id"] for t in s["target_list"]])
    for v in s["vehicle_list"]:
        out.text(f"  vehicle {v['id']:<{w}} {v['lat_lon_deg'][0]:.6f}, {v['lat_lon_deg'][1]:.6f}  heading "
                 f"{v['heading_deg']:g}°  {v['speed_mps']:g} m/s")
    for t in s["target_list"]:
        out.text(f"  target  {t['id']:<{w}} {t['lat_lon_deg'][0]:.6f}, {t['lat_lon_deg'][1]:.6f}  approach "
                 + ", ".join(f"{h:g}°" for h in t["approach_headings_deg"])
                 + ("" if t["vehicles"] == 1 else f"  ({t['vehicles']} vehicles)"))
    for r in s.get("runways", []):
        out.text(f"  runway  {r['runway']:<{w}} {r['lat_lon_deg'][0]:.6f}, {r['lat_lon_deg'][1]:.6f}  take-off "
                 f"{r['heading_deg']:g}°, landing {r['landing_heading_deg']:g}°  ({', '.join(r['vehicles'])})")
    for w in s["warnings"]:
        out.warn(w)
    if s["warnings"] and args.strict:
        raise UsageError(f"{plural(len(s['warnings']), 'warning')} and --strict")
    return CommandResult()


def register(add) -> None:
    sp = add("validate", "check a scenario file and print a short summary", cmd_validate)
    sp.add_argument("scenario", help="scenario GeoJSON file (see docs/scenario-format.md)")
    sp.add_argument("--fence", metavar="FILE.plan", help="add a QGC plan's geofence exclusions as obstacles/threats")
    sp.add_argument("--strict", action="store_true",
                    help="exit 2 when there are warnings (headings that look like radians, approach headings under "
                         "10 deg apart, a turn radius large against the area, a point in an obstacle's hole or too "
                         "close to an obstacle to be approached)")
