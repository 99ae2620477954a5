"""The planning commands: validate, network, plan, verify."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from pathlib import Path

from ..errors import EXIT_INFEASIBLE, EXIT_OK, UsageError
from .common import Output, add_l1_options, add_wind_option, load_scenario_of, wind_arg


# ----------------------------------------------------------------------------- commands
def cmd_validate(args, out: Output) -> int:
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
    for v in s["vehicle_list"]:
        out.text(f"  vehicle {v['id']:<10} {v['lat_lon_deg'][0]:.6f}, {v['lat_lon_deg'][1]:.6f}  heading "
                 f"{v['heading_deg']:g}°  {v['speed_mps']:g} m/s")
    for t in s["target_list"]:
        out.text(f"  target  {t['id']:<10} {t['lat_lon_deg'][0]:.6f}, {t['lat_lon_deg'][1]:.6f}  approach "
                 + ", ".join(f"{h:g}°" for h in t["approach_headings_deg"])
                 + ("" if t["vehicles"] == 1 else f"  ({t['vehicles']} vehicles)"))
    for w in s["warnings"]:
        out.warn(w)
    if s["warnings"] and args.strict:
        raise UsageError(f"{plural(len(s['warnings']), 'warning')} and --strict")
    return EXIT_OK


def cmd_network(args, out: Output) -> int:
    import numpy as np

    from ..network import build_network
    from ..scenario import with_overrides

    sc = with_overrides(load_scenario_of(args), lines=args.lines, seed=args.seed)
    rng = np.random.default_rng(sc.mission.seed)
    stats = []
    for vt in sc.vehicle_types():
        net = build_network(sc, vt, rng, progress=out.progress)
        stats.append(net.stats | {"speed_mps": vt.speed_mps, "max_lateral_accel_mps2": vt.max_lateral_accel_mps2})
    doc = stats[0] if len(stats) == 1 else {"networks": stats}
    print(json.dumps(doc, indent=2))
    return EXIT_OK


def _print_plan_table(out: Output, plan, summary: dict) -> None:
    out.text(f"{plan.scenario.mission.name}: {plan.arrival} arrival, mission time {plan.mission_time_s:.2f} s, "
             f"min separation {plan.min_separation_m:.0f} m (safety {plan.scenario.mission.safety_distance_m:.0f} m), "
             f"{len(plan.attempts)} attempt(s), {summary['timings_s']['total']:.2f} s")
    out.text(f"{'vehicle':<10} {'target':<10} {'length m':>10} {'dev m':>8} {'speed m/s':>10} {'cmd EAS':>8} "
             f"{'arrival s':>10}")
    for vid, v in summary["vehicles"].items():
        mark = " *" if v["critical"] else ""
        out.text(f"{vid:<10} {v['target']:<10} {v['length_m']:>10.1f} {v['deviation_m']:>8.2f} {v['speed_mps']:>10.3f} "
                 f"{v['commanded_speed_mps']:>8.3f} {v['arrival_time_s']:>10.2f}{mark}")
    out.text("(* critical path; dev = length deviation before speed adaptation)")


def cmd_plan(args, out: Output) -> int:
    t0 = time.perf_counter()
    sc, wind = _plan_scenario(args)
    from ..painter import Painter

    # the pictures' process is forked before the planning, so that it prepares the map while the
    # mission is planned
    with Painter(sc) if not (args.no_plots or args.network_in_map) else contextlib.nullcontext() as painter:
        return _plan_and_write(args, out, painter, t0, sc, wind)


def _plan_scenario(args):
    """The scenario as planned (with the command line's overrides) and the --wind given, if any."""
    from ..scenario import with_overrides

    margin = args.tracking_margin
    if margin is not None and not (0 <= margin <= 1000):
        raise UsageError(f"--tracking-margin {margin:g}: must be in [0, 1000] m")
    sc = load_scenario_of(args)
    if margin is None and args.timing_model == "arduplane" and sc.mission.tracking_margin_m == 0:
        from ..sim.timing import ARDUPLANE_TRACKING_MARGIN_M

        margin = ARDUPLANE_TRACKING_MARGIN_M
    wind = wind_arg(args.wind)
    return with_overrides(sc, lines=args.lines, seed=args.seed, tracking_margin_m=margin, wind=wind), wind


def _plan_and_write(args, out: Output, painter, t0: float, sc, wind) -> int:
    from ..coordinate import plan_mission
    from ..export import export_plan

    if not sc.mission.wind.calm:
        out.progress(f"planning in the {sc.mission.wind.describe()}")
    plan = plan_mission(sc, fallback=not args.no_fallback, progress=out.progress)
    out.progress("planned; writing files")
    summary = export_plan(plan, args.out, firmware=args.firmware, speed_as_true=args.speed_as_true,
                          xtrack_tol_m=args.xtrack_tol, exit_m=args.exit_distance, l1_period_s=args.l1_period,
                          l1_damping=args.l1_damping, kml=args.kml,
                          plots=not args.no_plots, network_in_map=args.network_in_map,
                          scenario_file=Path(args.scenario), fence_file=Path(args.fence) if args.fence else None,
                          timing_model=args.timing_model, wp_radius_m=args.wp_radius,
                          wind_override=wind is not None, painter=painter)
    for w in summary.get("warnings", []):
        out.warn(w)
    summary["timings_s"]["command"] = round(time.perf_counter() - t0, 4)
    out.emit_json(summary)
    _print_plan_table(out, plan, summary)
    out.text(f"wrote {args.out}/")
    return EXIT_OK


def cmd_verify(args, out: Output) -> int:
    from ..scenario import load_scenario
    from ..verify import verify_dir

    d = Path(args.dir)
    scen = Path(args.scenario) if args.scenario else d / "scenario.geojson"
    if not d.is_dir():
        raise UsageError(f"{d} is not a directory")
    if not scen.exists():
        raise UsageError(f"no scenario: give --scenario (no {scen})")
    from ..manifest import checked_dir
    from ..scenario import with_overrides

    check = checked_dir(d, "verify", warn=out.warn)
    sc = with_overrides(load_scenario(scen), wind=wind_arg(args.wind))
    res = verify_dir(sc, d)
    res["figures"]["manifest"] = ("none" if check.manifest is None else
                                  {"files": len(check.manifest["files"]), "changed": list(check.changed)})
    out.emit_json(res)
    for vid, r in res["vehicles"].items():
        out.text(f"{vid}: " + ", ".join(f"{k}={v}" for k, v in r.items()))
    out.text("figures: " + json.dumps(res["figures"]))
    for f in res["failures"]:
        print(f"FAIL {f}", file=sys.stderr)
    from ..scenario import plural

    out.text(plural(len(res["failures"]), "failure"))
    return EXIT_OK if not res["failures"] else EXIT_INFEASIBLE


def add_planning_commands(add) -> None:
    """validate, network, plan, verify."""
    sp = add("validate", "check a scenario file and print a short summary", cmd_validate)
    sp.add_argument("scenario", help="scenario GeoJSON file (see docs/scenario-format.md)")
    sp.add_argument("--fence", metavar="FILE.plan", help="add a QGC plan's geofence exclusions as obstacles/threats")
    sp.add_argument("--strict", action="store_true",
                    help="exit 2 when there are warnings (headings that look like radians, approach headings under "
                         "10 deg apart, a turn radius large against the area, a point in an obstacle's hole or too "
                         "close to an obstacle to be approached)")

    sp = add("network", "build the flight network and print its statistics as JSON", cmd_network)
    sp.add_argument("scenario")
    sp.add_argument("--lines", type=int, help="random lines (default: the scenario's network.lines)")
    sp.add_argument("--seed", type=int, help="random seed (default: the scenario's network.seed)")
    sp.add_argument("--fence", metavar="FILE.plan", help="add a QGC plan's geofence exclusions as obstacles/threats")

    sp = add("plan", "plan the mission and write per-vehicle .plan/.waypoints, summary.json, paths.geojson, "
                     "map.png, timeline.png into DIR", cmd_plan)
    sp.add_argument("scenario")
    sp.add_argument("--out", required=True, metavar="DIR", help="output directory (created; files replaced "
                                                                "only when everything succeeded)")
    sp.add_argument("--lines", type=int, help="random lines (default: the scenario's network.lines)")
    sp.add_argument("--seed", type=int, help="random seed (default: the scenario's network.seed)")
    sp.add_argument("--firmware", choices=["ardupilot", "px4"], default="ardupilot",
                    help="firmwareType written into .plan files (default ardupilot)")
    sp.add_argument("--speed-as-true", action="store_true",
                    help="write DO_CHANGE_SPEED as the planned true airspeed instead of the equivalent airspeed")
    sp.add_argument("--xtrack-tol", type=float, default=2.0, metavar="M",
                    help="max distance of the waypoint polyline from the planned curves (default 2 m)")
    sp.add_argument("--exit-distance", type=float, default=1000.0, metavar="M",
                    help="exit waypoint distance past the target along the approach heading (default 1000 m)")
    add_l1_options(sp)
    sp.add_argument("--timing-model", choices=["geometric", "arduplane"], default="geometric",
                    help="how flight time is predicted when setting each vehicle's speed: geometric (polyline "
                         "length / airspeed, the default) or arduplane (fly the items in the fixed-wing model "
                         "calibrated against ArduPlane SITL, which flies turns wide and slower, and scale each "
                         "speed until it arrives on time; also a 10 m tracking margin)")
    sp.add_argument("--wp-radius", type=float, default=90.0, metavar="M",
                    help="the autopilot's WP_RADIUS for --timing-model arduplane (default 90, ArduPlane's)")
    add_wind_option(sp, "plan for")
    sp.add_argument("--tracking-margin", type=float, metavar="M",
                    help="plan paths safety_distance + 2 M apart (default: the scenario's "
                         "mission.tracking_margin_m)")
    sp.add_argument("--fence", metavar="FILE.plan", help="add a QGC plan's geofence exclusions as obstacles/threats")
    sp.add_argument("--no-plots", action="store_true", help="do not write map.png, timeline.png and mission.html")
    sp.add_argument("--network-in-map", action="store_true", help="draw the straight network edges faintly")
    sp.add_argument("--kml", action="store_true", help="also write fleet.kml (KML 2.2)")
    sp.add_argument("--no-fallback", action="store_true", help="try only the first network and assignment")

    sp = add("verify", "re-read the mission files in DIR and check them against the scenario and plan", cmd_verify)
    sp.add_argument("dir", metavar="DIR")
    sp.add_argument("--scenario", help="scenario file (default: DIR/scenario.geojson written by plan)")
    add_wind_option(sp, "time the files in")
