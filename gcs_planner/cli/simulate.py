"""`gcs-planner simulate`: fly a plan directory's missions in the fixed-wing model."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from ..outcome import CommandResult, Outcome
from .common import add_l1_options, add_wind_option, column_width, wind_arg
from .links import write_atomic, write_flown_page


def cmd_simulate(args, out) -> CommandResult:
    from ..sim import AutopilotParams, simulate_dir
    from ..sim.timing import px4_params

    base = px4_params() if args.autopilot == "px4" else AutopilotParams()
    given = {"l1_period_s": args.l1_period, "l1_damping": args.l1_damping, "wp_radius_m": args.wp_radius}
    params = dataclasses.replace(base, speed_time_constant_s=args.speed_tau, dt_s=args.dt,
                                 **{k: v for k, v in given.items() if v is not None})
    d = Path(args.dir)
    if d.is_dir():
        from ..manifest import checked_dir

        checked_dir(d, "simulate", warn=out.warn)
    res, sc = simulate_dir(d, args.scenario, params, args.arrival_tol, args.format, wind=wind_arg(args.wind))
    into = d if args.out is None else Path(args.out)
    into.mkdir(parents=True, exist_ok=True)
    write_atomic(into / "flight.json", json.dumps(res.doc, indent=2, allow_nan=False) + "\n")
    if not args.no_plots:
        from ..plot import plot_flight
        from ..sim.flight import planned_paths_of

        plot_flight(sc, planned_paths_of(d, sc), res.doc, res.tracks, into / "flight.png")
        write_flown_page(d, sc, res.tracks, {v: r["error_s"] for v, r in res.doc["vehicles"].items()}, "flight.html",
                         "simulated", into)
    out.emit_json(res.doc)
    w = column_width(res.doc["vehicles"])
    wt = column_width(v["target"] for v in res.doc["vehicles"].values())
    out.text(f"{'vehicle':<{w}} {'target':<{wt}} {'planned s':>10} {'flown s':>10} {'error s':>8} {'xtrack m':>9} "
             f"{'clearance m':>12}")
    for vid, v in res.doc["vehicles"].items():
        def f(x, w, p):
            return f"{x:>{w}.{p}f}" if x is not None else f"{'-':>{w}}"
        out.text(f"{vid:<{w}} {v['target']:<{wt}} {f(v['planned_arrival_s'], 10, 2)} {f(v['flown_arrival_s'], 10, 2)} "
                 f"{f(v['error_s'], 8, 2)} {f(v['max_cross_track_m'], 9, 1)} {f(v['min_clearance_m'], 12, 1)}")
    fl = res.doc["fleet"]
    if "arrival_spread_s" in fl:
        out.text(f"arrival spread {fl['arrival_spread_s']:.2f} s, min separation {fl['min_separation_m']:.0f} m")
    else:
        out.text(f"arrival gaps {fl['gaps_s']} s (asked {fl['delays_s']}, {fl['delay_mode']}), "
                 f"min separation {fl['min_separation_m']:.0f} m")
    for fmsg in res.doc["failures"]:
        print(f"FAIL {fmsg}", file=sys.stderr)
    out.text(f"wrote {into / 'flight.json'}")
    return CommandResult.of(res.ok, Outcome.INFEASIBLE)


def register(add) -> None:
    sp = add("simulate", "fly the missions in DIR with a fixed-wing autopilot model and check timing and "
                         "separation; writes DIR/flight.json, DIR/flight.png and DIR/flight.html", cmd_simulate)
    sp.add_argument("dir", metavar="DIR")
    sp.add_argument("--scenario", help="scenario file (default: DIR/scenario.geojson written by plan)")
    sp.add_argument("--format", choices=["plan", "waypoints"], default="plan", help="which files to fly")
    sp.add_argument("--arrival-tol", type=float, default=1.0, metavar="S",
                    help="allowed flown-minus-planned arrival error (default 1 s)")

    sp.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot",
                    help="whose path following to model: ardupilot (L1 17 s, 0.75, WP_RADIUS 90) or px4 "
                         "(fitted to PX4 SITL flights: period 12 s, damping 0.7, acceptance radius 10 m, faster roll)")
    add_l1_options(sp, preset=True)
    sp.add_argument("--wp-radius", type=float, default=None, metavar="M",
                    help="WP_RADIUS / NAV_ACC_RAD (default: the --autopilot's, 90 for ArduPlane)")
    sp.add_argument("--speed-tau", type=float, default=2.0, metavar="S",
                    help="time constant of the airspeed response (default 2 s)")
    sp.add_argument("--dt", type=float, default=0.05, metavar="S", help="integration step (default 0.05 s)")

    add_wind_option(sp, "fly in")
    sp.add_argument("--no-plots", action="store_true", help="do not write flight.png and flight.html")
    sp.add_argument("--out", metavar="RUN_DIR",
                    help="write flight.json, flight.png and flight.html into RUN_DIR (created) instead of DIR, "
                         "so that runs in other winds or settings do not replace each other; DIR is not changed")
