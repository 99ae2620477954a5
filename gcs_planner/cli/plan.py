"""`gcs-planner plan`: plan the mission and write the plan directory."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

from ..errors import UsageError
from ..outcome import CommandResult
from .common import Output, add_l1_options, add_wind_option, column_width, load_scenario_of, wind_arg


def _print_plan_table(out: Output, plan, summary: dict) -> None:
    sep = (f"min separation {plan.min_separation_m:.0f} m (safety {plan.scenario.mission.safety_distance_m:.0f} m)"
           if len(plan.vehicles) > 1 else "one aircraft")
    out.text(f"{plan.scenario.mission.name}: {plan.arrival} arrival, mission time {plan.mission_time_s:.2f} s, "
             f"{sep}, {len(plan.attempts)} attempt(s), {summary['timings_s']['total']:.2f} s")
    w = column_width(summary["vehicles"])
    wt = column_width(v["target"] for v in summary["vehicles"].values())
    out.text(f"{'vehicle':<{w}} {'target':<{wt}} {'length m':>10} {'dev m':>8} {'speed m/s':>10} {'cmd EAS':>8} "
             f"{'arrival s':>10}")
    for vid, v in summary["vehicles"].items():
        mark = " *" if v["critical"] else ""
        out.text(f"{vid:<{w}} {v['target']:<{wt}} {v['length_m']:>10.1f} {v['deviation_m']:>8.2f} "
                 f"{v['speed_mps']:>10.3f} {v['commanded_speed_mps']:>8.3f} {v['arrival_time_s']:>10.2f}{mark}")
    out.text("(* critical path; dev = length deviation before speed adaptation)")


def cmd_plan(args, out: Output) -> CommandResult:
    t0 = time.perf_counter()
    sc, wind = _plan_scenario(args)
    from ..painter import Painter
    from ..scenario import warnings

    for w in warnings(sc):  # what `validate` warns about, before the planning that such a mistake would sink
        out.warn(w)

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
    sc = _with_autopilot_parameters(args, sc)
    if margin is None and args.timing_model in ("arduplane", "px4") and sc.mission.tracking_margin_m == 0:
        from ..sim.timing import ARDUPLANE_TRACKING_MARGIN_M

        margin = ARDUPLANE_TRACKING_MARGIN_M
    wind = wind_arg(args.wind)
    pressure, temp = _air_of_the_day(args, sc)
    return with_overrides(sc, lines=args.lines, seed=args.seed, tracking_margin_m=margin, wind=wind,
                          air_pressure_hpa=pressure, air_temperature_c=temp), wind


# ArduPilot takes its barometer's temperature for the air's up to this (the sensor warms with the board)
BARO_TEMPERATURE_CLAMP_C = 35.0
ON_THE_GROUND_M = 15.0


def _barometers_of(spec: str) -> tuple[float, float | None, dict]:
    """--air FILE: the mean pressure and temperature of the barometers `gcs-planner params` read on the ground
    (air.json), and what summary.json lists of them."""
    import json

    path = Path(spec)
    if not path.is_file():
        raise UsageError(f"--air {spec}: neither a pressure in hPa nor a file (air.json of `gcs-planner params`)")
    try:
        readings = json.loads(path.read_text())["vehicles"]
        if not isinstance(readings, dict):
            raise TypeError("'vehicles' is not an object")
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(f"--air {spec}: not an air.json of `gcs-planner params` ({e})") from None
    used, skipped = {}, []
    for vid, r in readings.items():
        if not isinstance(r, dict) or r.get("press_abs_hpa") is None:
            skipped.append(f"{vid} (no barometer reading)")
        elif r.get("relative_alt_m") is not None and abs(r["relative_alt_m"]) > ON_THE_GROUND_M:
            skipped.append(f"{vid} (read {r['relative_alt_m']:g} m above its home, not on the ground)")
        else:
            used[vid] = r
    if not used:
        raise UsageError(f"--air {spec}: no vehicle's barometer was read on the ground: " + ", ".join(skipped))
    temps = [r["temperature_c"] for r in used.values() if r.get("temperature_c") is not None]
    return (sum(r["press_abs_hpa"] for r in used.values()) / len(used), sum(temps) / len(temps) if temps else None,
            {"pressure_from": f"{spec}: the barometers of " + ", ".join(used), "skipped": skipped, "vehicles": used})


def _air_of_the_day(args, sc) -> tuple[float | None, float | None]:
    """--air HPA | FILE (params' air.json) and --air-temperature C: the pressure and temperature at home the
    equivalent airspeeds are planned for; args.air_info gets what summary.json lists. (None, None): the
    scenario's own air."""
    import math

    args.air_info = None
    spec, temp = getattr(args, "air", None), getattr(args, "air_temperature", None)
    if spec is None and temp is None:
        return None, None
    if temp is not None and not -60.0 <= temp <= 60.0:
        raise UsageError(f"--air-temperature {temp:g}: must be in [-60, 60] °C")
    info: dict = {}
    pressure = None
    if spec is not None:
        try:
            pressure = float(spec)
            info["pressure_from"] = "the command line"
        except ValueError:
            pressure, baro_temp, info = _barometers_of(spec)
            if temp is None and baro_temp is not None:
                temp = min(baro_temp, BARO_TEMPERATURE_CLAMP_C)
                info["temperature_from"] = (f"{spec}: the barometers' own temperature {baro_temp:.2f} °C"
                                            + (f", taken as {BARO_TEMPERATURE_CLAMP_C:g} °C as ArduPilot does"
                                               if baro_temp > BARO_TEMPERATURE_CLAMP_C else "")
                                            + " (a sensor on a warm board reads above the air: give "
                                              "--air-temperature with the outside air's)")
        if not 300.0 <= pressure <= 1100.0:
            raise UsageError(f"--air: {pressure:g} hPa at home is not a barometer reading on an airfield "
                             "(300…1100 hPa)")
    if temp is not None and "temperature_from" not in info:
        info["temperature_from"] = "the command line (--air-temperature)"
    from ..geodesy import Atmosphere

    mi = sc.mission
    air = Atmosphere(home_alt_amsl_m=mi.home_alt_amsl_m,
                     home_temp_c=temp if temp is not None else mi.air_temperature_c,
                     home_pressure_hpa=pressure if pressure is not None else mi.air_pressure_hpa)
    alt = mi.home_alt_amsl_m + mi.altitude_m
    args.air_info = {"pressure_hpa": air.home_pressure_hpa, "temperature_c": air.home_temp_c,
                     "home_alt_amsl_m": mi.home_alt_amsl_m, **info,
                     "tas_per_eas_at_mission_altitude": round(1.0 / math.sqrt(float(air.density_ratio(alt))), 5),
                     "described": air.describe()}
    return pressure, temp


def _with_autopilot_parameters(args, sc):
    """--params: the vehicles' parameter files. The timing model (ArduPlane's or PX4's, unless --timing-model is
    given), its navigation period, damping, waypoint radius and roll limit come from them, the speed windows are
    narrowed to the airspeed limits; args.autopilot gets what summary.json lists. Without: the defaults."""
    args.autopilot = None
    if not args.params:
        args.timing_model = args.timing_model or "geometric"
        if args.timing_model == "px4" and (args.l1_period, args.l1_damping, args.wp_radius) == (17.0, 0.75, 90.0):
            # PX4 as shipped: NPFG_PERIOD, NPFG_DAMPING, NAV_ACC_RAD
            args.l1_period, args.l1_damping, args.wp_radius = 10.0, 0.7, 10.0
        return sc
    from ..params import apply_to_scenario, parse_param_specs, settings_of

    files = parse_param_specs(args.params, [v.id for v in sc.vehicles])
    settings = {vid: settings_of(pf) for vid, pf in files.items()}
    fws = {s.firmware for s in settings.values()}
    if len(fws) > 1:
        raise UsageError(f"--params: ArduPlane and PX4 parameter files in one fleet ({', '.join(sorted(fws))}): "
                         "plan each firmware's aircraft apart")
    fw = fws.pop()
    for key in ("nav_period_s", "nav_damping", "wp_radius_m", "roll_limit_deg"):
        vals = {vid: getattr(s, key) for vid, s in settings.items()}
        if len(set(vals.values())) > 1:
            name = next(s.taken[key]["parameter"] for s in settings.values() if key in s.taken)
            raise UsageError(f"--params: {name} differs between the vehicles ("
                             + ", ".join(f"{v} {x:g}" for v, x in vals.items())
                             + "): the timing model flies the fleet with one value; plan them apart")
    one = next(iter(settings.values()))
    args.timing_model = args.timing_model or ("arduplane" if fw == "ardupilot" else "px4")
    args.l1_period, args.l1_damping, args.wp_radius = one.nav_period_s, one.nav_damping, one.wp_radius_m
    args.firmware = fw
    sc, notes = apply_to_scenario(sc, settings)
    args.autopilot = {"firmware": fw, "timing_model": args.timing_model, "roll_limit_deg": one.roll_limit_deg,
                      "vehicles": {vid: {"file": str(files[vid].path), "format": files[vid].format,
                                         "parameters": s.parameters(), "taken": s.taken}
                                   for vid, s in settings.items()},
                      "defaults_used": sorted({k for s in settings.values() for k in
                                               ("nav_period_s", "nav_damping", "wp_radius_m", "roll_limit_deg")
                                               if k not in s.taken}),
                      "notes": notes}
    return sc


def _plan_and_write(args, out: Output, painter, t0: float, sc, wind) -> CommandResult:
    from ..coordinate import plan_mission
    from ..export import ExportOptions, export_plan
    from ..layers import describe as describe_layers

    if not sc.mission.wind.calm:
        out.progress(f"planning in the {sc.mission.wind.describe()}")
    room = sc.mission.clearance_m - args.xtrack_tol
    if args.fence_margin is None:
        from ..geofence import fence_margin_for

        args.fence_margin, args.fence_note = fence_margin_for(sc, args.xtrack_tol)
    if not 0.0 <= args.fence_margin < room:
        raise UsageError(f"--fence-margin {args.fence_margin:g} m: the geofence must stay between the obstacles and "
                         f"the paths, which keep network.clearance_m = {sc.mission.clearance_m:g} m less the "
                         f"{args.xtrack_tol:g} m cross-track tolerance from them: give 0 <= M < {room:g}")
    plan = plan_mission(sc, fallback=not args.no_fallback, progress=out.progress)
    out.progress("planned; writing files")
    options = ExportOptions(firmware=args.firmware, speed_as_true=args.speed_as_true, xtrack_tol_m=args.xtrack_tol,
                            exit_m=args.exit_distance, l1_period_s=args.l1_period, l1_damping=args.l1_damping,
                            kml=args.kml, plots=not args.no_plots, network_in_map=args.network_in_map,
                            scenario_file=Path(args.scenario), fence_file=Path(args.fence) if args.fence else None,
                            timing_model=args.timing_model, wp_radius_m=args.wp_radius,
                            autopilot=args.autopilot, air=args.air_info,
                            wind_override=wind is not None, fence_margin_m=args.fence_margin)
    summary = export_plan(plan, args.out, options, painter=painter)
    for w in summary.get("warnings", []):
        out.warn(w)
    summary["timings_s"]["command"] = round(time.perf_counter() - t0, 4)
    out.emit_json(summary)
    _print_plan_table(out, plan, summary)
    shared = describe_layers(summary.get("shared_targets"))
    if shared:
        out.text(shared)
    for rw, r in (summary.get("schedule") or {}).get("runways", {}).items():
        out.text(f"runway {rw}: take-offs " + ", ".join(f"{e['vehicle']} T+{e['time_s']:.1f} s" for e in r["takeoffs"])
                 + "; landings " + ", ".join(f"{e['vehicle']} T+{e['time_s']:.0f} s" for e in r["landings"])
                 + " (arrival times above on the same mission clock)")
    if getattr(args, "fence_note", None):
        out.text(args.fence_note)
    out.text(f"wrote {args.out}/")
    return CommandResult()


def register(add) -> None:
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
    sp.add_argument("--timing-model", choices=["geometric", "arduplane", "px4"], default=None,
                    help="how flight time is predicted when setting each vehicle's speed: geometric (polyline "
                         "length / airspeed; the default without --params) or arduplane / px4 (fly the items in the "
                         "fixed-wing model calibrated against that autopilot's SITL, which flies turns wide and "
                         "slower, and scale each speed until it arrives on time; also a 10 m tracking margin; the "
                         "default with --params is the files' autopilot's)")
    sp.add_argument("--params", action="append", metavar="[VEHICLE=]FILE",
                    help="the aircraft's parameter file (Mission Planner .param, QGroundControl .params, MAVProxy "
                         "param save; ArduPlane or PX4): FILE for the fleet, VEHICLE=FILE for one vehicle. The "
                         "timing model's navigation period, damping, waypoint radius and roll limit come from it "
                         "(over --l1-period, --l1-damping, --wp-radius), the speed window is narrowed to its airspeed "
                         "limits; summary.json lists what was taken from where, and `upload` checks the vehicles "
                         "hold those values")
    sp.add_argument("--wp-radius", type=float, default=90.0, metavar="M",
                    help="the autopilot's WP_RADIUS for --timing-model arduplane (default 90, ArduPlane's)")
    add_wind_option(sp, "plan for")
    sp.add_argument("--air", metavar="HPA|FILE",
                    help="the air of the day: the static pressure at home in hPa (a barometer on the airfield), or "
                         "the air.json `gcs-planner params` writes (the vehicles' own barometers, read on the "
                         "ground, and their temperature unless --air-temperature is given). The equivalent "
                         "airspeeds commanded for the planned true airspeeds follow from it (over the scenario's "
                         "mission.air_pressure_hpa / air_temperature_c); summary.json lists it as \"air\"")
    sp.add_argument("--air-temperature", type=float, metavar="C",
                    help="the outside air temperature at home in °C (over the scenario's and --air FILE's)")
    sp.add_argument("--tracking-margin", type=float, metavar="M",
                    help="plan paths safety_distance + 2 M apart (default: the scenario's "
                         "mission.tracking_margin_m)")
    sp.add_argument("--fence", metavar="FILE.plan", help="add a QGC plan's geofence exclusions as obstacles/threats")
    sp.add_argument("--fence-margin", type=float, metavar="M",
                    help="the geofence written into the .plan files fences off every obstacle and threat grown by M "
                         "and keeps the area as its inclusion polygon (default: half a second of flight at the top "
                         "speed, as far as network.clearance_m allows: the paths must stay outside the fence)")
    sp.add_argument("--no-plots", action="store_true", help="do not write map.png, timeline.png and mission.html")
    sp.add_argument("--network-in-map", action="store_true", help="draw the straight network edges faintly")
    sp.add_argument("--kml", action="store_true", help="also write fleet.kml (KML 2.2)")
    sp.add_argument("--no-fallback", action="store_true", help="try only the first network and assignment")
