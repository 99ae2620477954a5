"""CLI commands of the MAVLink transport and the simulation (registered by cli.build_parser)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .errors import EXIT_INFEASIBLE, EXIT_OK


def cmd_simulate(args, out) -> int:
    from .sim import AutopilotParams, simulate_dir

    params = AutopilotParams(l1_period_s=args.l1_period, l1_damping=args.l1_damping, wp_radius_m=args.wp_radius,
                             speed_time_constant_s=args.speed_tau, dt_s=args.dt,
                             wind_mps=(args.wind[0], args.wind[1]) if args.wind else (0.0, 0.0))
    d = Path(args.dir)
    res, sc = simulate_dir(d, args.scenario, params, args.arrival_tol, args.format)
    (d / "flight.json").write_text(json.dumps(res.doc, indent=2, allow_nan=False) + "\n")
    if not args.no_plots:
        from .plot import plot_flight
        from .sim.flight import planned_paths_of

        plot_flight(sc, planned_paths_of(d, sc), res.doc, res.tracks, d / "flight.png")
    out.emit_json(res.doc)
    out.text(f"{'vehicle':<10} {'target':<10} {'planned s':>10} {'flown s':>10} {'error s':>8} {'xtrack m':>9} "
             f"{'clearance m':>12}")
    for vid, v in res.doc["vehicles"].items():
        def f(x, w, p):
            return f"{x:>{w}.{p}f}" if x is not None else f"{'-':>{w}}"
        out.text(f"{vid:<10} {v['target']:<10} {f(v['planned_arrival_s'], 10, 2)} {f(v['flown_arrival_s'], 10, 2)} "
                 f"{f(v['error_s'], 8, 2)} {f(v['max_cross_track_m'], 9, 1)} {f(v['min_clearance_m'], 12, 1)}")
    fl = res.doc["fleet"]
    if "arrival_spread_s" in fl:
        out.text(f"arrival spread {fl['arrival_spread_s']:.2f} s, min separation {fl['min_separation_m']:.0f} m")
    else:
        out.text(f"arrival gaps {fl['gaps_s']} s (asked {fl['delays_s']}, {fl['delay_mode']}), "
                 f"min separation {fl['min_separation_m']:.0f} m")
    for fmsg in res.doc["failures"]:
        print(f"FAIL {fmsg}", file=sys.stderr)
    out.text(f"wrote {d / 'flight.json'}")
    return EXIT_OK if res.ok else EXIT_INFEASIBLE


def add_link_commands(add) -> None:
    """Register simulate, upload, download and start."""
    sp = add("simulate", "fly the missions in DIR with a fixed-wing autopilot model and check timing and "
                         "separation; writes DIR/flight.json and DIR/flight.png", cmd_simulate)
    sp.add_argument("dir", metavar="DIR")
    sp.add_argument("--scenario", help="scenario file (default: DIR/scenario.geojson written by plan)")
    sp.add_argument("--format", choices=["plan", "waypoints"], default="plan", help="which files to fly")
    sp.add_argument("--arrival-tol", type=float, default=1.0, metavar="S",
                    help="allowed flown-minus-planned arrival error (default 1 s)")
    sp.add_argument("--l1-period", type=float, default=17.0, metavar="S", help="NAVL1_PERIOD (default 17)")
    sp.add_argument("--l1-damping", type=float, default=0.75, metavar="D", help="NAVL1_DAMPING (default 0.75)")
    sp.add_argument("--wp-radius", type=float, default=90.0, metavar="M", help="WP_RADIUS (default 90)")
    sp.add_argument("--speed-tau", type=float, default=2.0, metavar="S",
                    help="time constant of the airspeed response (default 2 s)")
    sp.add_argument("--dt", type=float, default=0.05, metavar="S", help="integration step (default 0.05 s)")
    sp.add_argument("--wind", type=float, nargs=2, metavar=("EAST", "NORTH"),
                    help="constant wind in m/s (default none) to show its effect")
    sp.add_argument("--no-plots", action="store_true", help="do not write flight.png")
