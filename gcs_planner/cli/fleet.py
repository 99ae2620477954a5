"""The commands that fly missions or talk to vehicles: simulate, upload, download, start, practice, fly."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path

from ..errors import EXIT_INFEASIBLE, EXIT_OK, UsageError
from .common import add_l1_options, add_wind_option, wind_arg


def cmd_simulate(args, out) -> int:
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
    (d / "flight.json").write_text(json.dumps(res.doc, indent=2, allow_nan=False) + "\n")
    if not args.no_plots:
        from ..plot import plot_flight
        from ..sim.flight import planned_paths_of

        plot_flight(sc, planned_paths_of(d, sc), res.doc, res.tracks, d / "flight.png")
        _flown_page(d, sc, res.tracks, {v: r["error_s"] for v, r in res.doc["vehicles"].items()}, "flight.html",
                    "simulated")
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


def _links(args) -> dict[str, str]:
    links = {}
    for spec in args.link or []:
        vid, sep, url = spec.partition("=")
        if not sep or not vid or not url:
            raise UsageError(f"--link {spec!r}: use VEHICLE=URL, e.g. uav1=udpout:127.0.0.1:14550")
        links[vid] = url
    return links


def _sysids(args) -> dict[str, int]:
    out = {}
    for spec in args.sysid or []:
        vid, sep, num = spec.partition("=")
        if not sep or not num.isdigit():
            raise UsageError(f"--sysid {spec!r}: use VEHICLE=N")
        out[vid] = int(num)
    return out


def _fleet_jobs(d: Path, links: dict[str, str], out=None, allow_changed: bool = False):
    from ..manifest import checked_dir
    from ..mavlink.files import read_mission_file

    if not d.is_dir():
        raise UsageError(f"{d} is not a directory")
    files = {}
    for vid in links:
        f = d / f"{vid}.plan"
        if not f.exists():
            f = d / f"{vid}.waypoints"
        files[vid] = f
    checked_dir(d, "upload", vehicles=list(links), warn=out.warn if out is not None else None,
                refuse_changed=() if allow_changed else tuple(f.name for f in files.values()))
    jobs = []
    for vid, url in links.items():
        f = files[vid]
        if not f.exists():
            raise UsageError(f"no mission file for vehicle {vid!r} in {d} (expected {vid}.plan or {vid}.waypoints)")
        home, items = read_mission_file(f)
        jobs.append((vid, url, items, home or (items[1].x, items[1].y, 0.0)))
    return jobs


class _Progress:
    def __init__(self, out) -> None:
        self.out = out
        self.last: dict[str, float] = {}

    def __call__(self, vid: str, stage: str, k: int, n: int) -> None:
        now = time.monotonic()
        if k == n or now - self.last.get(vid, 0.0) > 0.5:
            self.last[vid] = now
            self.out.progress(f"{vid}: {stage} {k}/{n}")

    def note(self, vid: str, text: str) -> None:
        now = time.monotonic()
        if now - self.last.get(vid + "#note", 0.0) > 2.0:
            self.last[vid + "#note"] = now
            self.out.progress(f"{vid}: {text}")


def cmd_upload(args, out) -> int:
    from ..errors import EXIT_LINK
    from ..mavlink.link import fleet_upload, read_signing_key
    from ..mavlink.protocol import ProtocolConfig

    d = Path(args.dir)
    links = _links(args)
    if not links:
        raise UsageError("give at least one --link VEHICLE=URL")
    jobs = _fleet_jobs(d, links, out, args.allow_changed)
    key = read_signing_key(args.signing_key) if args.signing_key else None
    if args.backend == "mavsdk":
        if key is not None:
            raise UsageError("--signing-key is supported by the pymavlink backend only")
        import threading

        from ..mavlink.mavsdk_backend import upload_mavsdk

        results: dict = {}
        def run(j):
            try:
                results[j[0]] = upload_mavsdk(j[0], j[1], j[2], args.heartbeat_timeout, j[3])
            except Exception as e:  # noqa: BLE001 - a crashed worker is a failed vehicle, never a silent success
                from ..mavlink.link import VehicleResult

                results[j[0]] = VehicleResult(j[0], j[1], error=f"internal error: {type(e).__name__}: {e}")

        ths = [threading.Thread(target=run, args=(j,)) for j in jobs]
        for t in ths:
            t.start()
        for t in ths:
            t.join()
        res = [results[j[0]] for j in jobs]
    else:
        cfg = ProtocolConfig(ack_timeout_s=args.ack_timeout, item_timeout_s=args.item_timeout, retries=args.retries)
        res = fleet_upload(jobs, cfg, _sysids(args), key, args.heartbeat_timeout, args.attempts,
                           progress=_Progress(out), ready_s=args.ready_timeout)
    doc = {"backend": args.backend, "vehicles": [r.as_dict() for r in res], "ok": all(r.ok for r in res)}
    out.emit_json(doc)
    out.text(f"{'vehicle':<10} {'sysid':>5} {'items':>5} {'upload s':>9} {'read-back s':>11} {'retries':>7}  result")
    for r in res:
        out.text(f"{r.vehicle_id:<10} {r.sysid if r.sysid is not None else '-':>5} {r.items:>5} {r.upload_s:>9.2f} "
                 f"{r.readback_s:>11.2f} {r.retries:>7}  {'verified' if r.ok else 'FAILED at ' + r.stage}")
    for r in res:
        if not r.ok:
            print(f"FAIL {r.vehicle_id} ({r.url}): {r.error}", file=sys.stderr)
    return EXIT_OK if doc["ok"] else EXIT_LINK


def cmd_download(args, out) -> int:
    from ..mavlink.files import write_plan, write_waypoints
    from ..mavlink.link import MAV_AUTOPILOT_ARDUPILOTMEGA, Link, read_signing_key
    from ..mavlink.protocol import MissionClient, ProtocolConfig

    dest = Path(args.out)
    if dest.suffix not in (".plan", ".waypoints"):
        raise UsageError(f"--out {dest}: the file must end in .plan or .waypoints")
    key = read_signing_key(args.signing_key) if args.signing_key else None
    link = Link(args.link, key)
    try:
        hb = link.heartbeat(args.heartbeat_timeout, args.sysid)
        cfg = ProtocolConfig(ack_timeout_s=args.ack_timeout, item_timeout_s=args.item_timeout, retries=args.retries)
        client = MissionClient(link.send, link.recv, hb.get_srcSystem(), hb.get_srcComponent(), cfg)
        items = client.download()
    finally:
        link.close()
    home = (0.0, 0.0, 0.0)
    if int(hb.autopilot) == MAV_AUTOPILOT_ARDUPILOTMEGA and items:
        home, items = (items[0].x, items[0].y, items[0].z), items[1:]
    else:
        first = next((it for it in items if it.command == 16), None)
        if first is not None:
            home = (first.x, first.y, 0.0)
    tmp = dest.with_name(f".{dest.name}.tmp")
    if dest.suffix == ".plan":
        speed = next((it.param2 for it in items if it.command == 178), 0.0)
        write_plan(tmp, items, home, cruise_speed=speed,
                   firmware="ardupilot" if int(hb.autopilot) == MAV_AUTOPILOT_ARDUPILOTMEGA else "px4")
    else:
        write_waypoints(tmp, items, home)
    tmp.replace(dest)
    out.emit_json({"items": len(items), "file": str(dest), "sysid": hb.get_srcSystem()})
    out.text(f"downloaded {len(items)} items from system {hb.get_srcSystem()} into {dest}")
    return EXIT_OK


def cmd_start(args, out) -> int:
    import threading

    from ..errors import EXIT_LINK, LinkError
    from ..mavlink.link import Link, read_signing_key, start_mission

    links = _links(args)
    if not links:
        raise UsageError("give at least one --link VEHICLE=URL")
    key = read_signing_key(args.signing_key) if args.signing_key else None
    sysids = _sysids(args)
    barrier = threading.Barrier(len(links))
    results: dict = {}

    def run(vid, url):
        try:
            link = Link(url, key)
        except LinkError as e:
            results[vid] = {"ok": False, "error": str(e)}
            barrier.abort()
            return
        try:
            results[vid] = start_mission(link, sysids.get(vid), args.heartbeat_timeout, barrier, args.arm,
                                         args.ready_timeout)
        except (LinkError, threading.BrokenBarrierError) as e:
            results[vid] = {"ok": False, "error": str(e) or "not started: another vehicle failed before the start"}
            barrier.abort()
        except Exception as e:  # noqa: BLE001 - a crashed worker is a failed vehicle, never a silent success
            results[vid] = {"ok": False, "error": f"internal error: {type(e).__name__}: {e}"}
            barrier.abort()
        finally:
            link.close()

    ths = [threading.Thread(target=run, args=(v, u)) for v, u in links.items()]
    for t in ths:
        t.start()
    for t in ths:
        t.join()
    for vid in links:
        results.setdefault(vid, {"ok": False, "error": "no result (worker did not finish)"})
    out.emit_json(results)
    for vid, r in results.items():
        out.text(f"{vid}: " + (", ".join(f"{k}: {v}" for k, v in r.get("acks", {}).items()) or r.get("error", "")))
    for vid, r in results.items():
        if not r.get("ok"):
            print(f"FAIL {vid}: {r.get('error') or r.get('acks')}", file=sys.stderr)
    return EXIT_OK if all(r.get("ok") for r in results.values()) else EXIT_LINK


def cmd_practice(args, out) -> int:
    """Simulated aircraft behind MAVLink endpoints, one per vehicle of a planned directory."""
    from ..scenario import load_scenario
    from ..sim.live import LiveFleet

    d = Path(args.dir)
    scen = d / "scenario.geojson"
    if not scen.exists():
        raise UsageError(f"{d}: no scenario.geojson (give a directory written by `gcs-planner plan`)")
    sc = load_scenario(scen)
    vids = [v.id for v in sc.vehicles]
    ports = {v: args.port + k for k, v in enumerate(vids)}
    sysids = {v: args.sysid + k for k, v in enumerate(vids)}
    try:
        fleet = LiveFleet(sc, ports, sysids, time_factor=args.time_factor, duration_s=args.duration or 3600.0)
    except OSError as e:
        from ..errors import LinkError

        raise LinkError(f"cannot open the practice vehicles' UDP ports {args.port}..{args.port + len(vids) - 1}: "
                        f"{e}") from None
    fleet.start()
    links = " ".join(f"--link {v}=udpout:127.0.0.1:{p}" for v, p in ports.items())
    out.emit_json({"vehicles": {v: {"url": f"udpout:127.0.0.1:{p}", "sysid": sysids[v]} for v, p in ports.items()},
                   "time_factor": args.time_factor})
    out.text(f"{len(vids)} simulated aircraft listening (system ids {args.sysid}..{args.sysid + len(vids) - 1}, "
             f"time x{args.time_factor:g}); in another terminal:")
    out.text(f"  gcs-planner upload {d} {links}")
    out.text(f"  gcs-planner start {d} {links}")
    out.text("They fly the missions they received once every one of them has been started. Ctrl-C stops them.")
    t_end = time.monotonic() + args.duration if args.duration else float("inf")
    try:
        while time.monotonic() < t_end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        fleet.stop()
    return EXIT_OK


def _transport_options(sp, fleet: bool, protocol: bool = True) -> None:
    if fleet:
        sp.add_argument("--link", action="append", metavar="VEHICLE=URL",
                        help="vehicle id and pymavlink connection string, e.g. uav1=udpout:127.0.0.1:14550, "
                             "uav2=tcp:10.0.0.2:5760, uav3=/dev/ttyUSB0,57600 (repeat per vehicle)")
        sp.add_argument("--sysid", action="append", metavar="VEHICLE=N",
                        help="only talk to system N on that link (default: the first vehicle heartbeat)")
    sp.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (32 bytes: 64 hex digits or raw)")
    sp.add_argument("--heartbeat-timeout", type=float, default=8.0, metavar="S",
                    help="wait this long for a vehicle heartbeat (default 8 s: at 30 %% loss all of 5 s of 1 Hz "
                         "heartbeats were once lost; a dead link still fails within 10 s)")
    if not protocol:
        return
    sp.add_argument("--ready-timeout", type=float, default=30.0, metavar="S",
                    help="wait this long for a vehicle that is still booting (heartbeat MAV_STATE_BOOT/"
                         "CALIBRATING, ArduPilot's 'Only 0 items are supported'; default 30 s)")
    sp.add_argument("--ack-timeout", type=float, default=0.5, metavar="S",
                    help="mission protocol timeout for COUNT/requests/ACK (default 0.5 s)")
    sp.add_argument("--item-timeout", type=float, default=0.25, metavar="S",
                    help="per-item timeout when reading back (default 0.25 s)")
    sp.add_argument("--retries", type=int, default=15,
                    help="consecutive timeouts of one protocol step before it fails (default 15)")


def add_fleet_commands(add) -> None:
    """Register simulate, upload, download and start."""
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

    add_fly_command(add)

    sp = add("upload", "upload every vehicle's mission in DIR over its MAVLink link concurrently, read each back "
                       "and compare item for item; exit 0 only if all are verified, else 4", cmd_upload)
    sp.add_argument("dir", metavar="DIR")
    _transport_options(sp, fleet=True)
    sp.add_argument("--backend", choices=["pymavlink", "mavsdk"], default="pymavlink",
                    help="mission protocol implementation (default: the project's pymavlink client)")
    sp.add_argument("--attempts", type=int, default=3,
                    help="whole-transfer attempts per vehicle when a transfer breaks off or reads back wrong; a "
                         "refusal with a result code is not retried (default 3)")
    sp.add_argument("--allow-changed", action="store_true",
                    help="upload mission files edited since `plan` wrote them (manifest.json's SHA-256 differs); "
                         "without it such files are refused, since nothing verified them")

    sp = add("practice", "start simulated aircraft behind MAVLink endpoints, one per vehicle of a planned DIR "
                         "(UDP ports PORT, PORT+1, ... on 127.0.0.1), to try upload, download and start without "
                         "hardware; they are airborne (armed) at their release points, accept missions, and once "
                         "all are started fly what they received with the project's fixed-wing model, streaming "
                         "GLOBAL_POSITION_INT", cmd_practice)
    sp.add_argument("dir", metavar="DIR")
    sp.add_argument("--port", type=int, default=14561, help="UDP port of the first vehicle (default 14561)")
    sp.add_argument("--sysid", type=int, default=1, help="system id of the first vehicle (default 1)")
    sp.add_argument("--time-factor", type=float, default=1.0, metavar="K",
                    help="simulated seconds per real second (default 1: real time)")
    sp.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: at Ctrl-C)")

    sp = add("download", "download the mission of one vehicle into a .plan or .waypoints file", cmd_download)
    sp.add_argument("--link", required=True, metavar="URL", help="pymavlink connection string")
    sp.add_argument("--sysid", type=int, help="system id to talk to (default: the first vehicle heartbeat)")
    sp.add_argument("--out", required=True, metavar="FILE", help="FILE.plan or FILE.waypoints")
    _transport_options(sp, fleet=False)

    sp = add("start", "start all missions together: every vehicle ready (and armed, with --arm) first, then all at "
                      "once ArduPilot: mode AUTO and MAV_CMD_MISSION_START; others: MAV_CMD_MISSION_START. Reports "
                      "each acknowledgement; if any vehicle fails before the start, none is started", cmd_start)
    sp.add_argument("dir", metavar="DIR", nargs="?", help="mission directory (only for the record)")
    sp.add_argument("--arm", action="store_true",
                    help="arm disarmed vehicles (retrying pre-arm refusals for up to 30 s); without it a disarmed "
                         "vehicle is an error and nothing is started")
    _transport_options(sp, fleet=True)


# ----------------------------------------------------------------------------- fly
def _fly_row(st, start: float | None, frame) -> str:
    if st.release_t is not None:
        to_go = (st.track.length_m - st.s) / 1000.0
    elif st.xy is not None:  # still on the way to the release point
        to_go = (math.dist(st.track.release_xy, st.xy) + st.track.length_m) / 1000.0
    else:
        to_go = None
    err = "" if st.predicted_error_s is None else f"{st.predicted_error_s:+7.2f}"
    if st.arrival_t is not None and start is not None:
        err = f"{st.arrival_t - start - st.track.required_s:+7.2f}*"
    cmd = f"{st.cmd_eas:6.2f}" if st.cmd_eas is not None else "  plan"
    auth = {"slowest": " (at min)", "fastest": " (at max)"}.get(st.authority or "", "")
    wind = st.wind.describe(frame) if st.wind is not None else ""
    return (f"{st.vid:<10} {st.status:<10} {'' if to_go is None else f'{to_go:7.2f}':>7} {err:>9} {cmd:>7}{auth:<9} "
            f"{wind:<18} {st.error[:40]}")


def cmd_fly(args, out) -> int:
    import threading

    # the controller's airspeed solve needs scipy.optimize (wind.py imports it on first use, which keeps
    # it off `plan`'s start-up): import it before the follower threads start, or its 0.2-0.4 s under the
    # GIL stalls every link just as the vehicle clocks are being measured (seen: vehicles seconds apart)
    import scipy.optimize  # noqa: F401

    from ..errors import EXIT_INFEASIBLE, EXIT_LINK
    from ..mavlink.follow import FleetClock, VehicleFollow, follower_threads
    from ..mavlink.link import read_signing_key
    from ..wind import local_wind_vector

    d, sc, tracks, links = _fly_inputs(args, out)
    key = read_signing_key(args.signing_key) if args.signing_key else None
    clock = FleetClock(args.time_factor, args.start_time)
    states = {vid: VehicleFollow(vid=vid, url=url, track=tracks[vid]) for vid, url in links.items()}
    stop = threading.Event()
    threads = follower_threads(states, clock, sc, sysids=_sysids(args), signing_key=key,
                               heartbeat_s=args.heartbeat_timeout, restore=args.restore, stop=stop,
                               planned_wind_xy=local_wind_vector(sc.mission.wind, sc.frame))
    for t in threads:
        t.start()
    mission_s = max(tr.required_s for tr in tracks.values())
    timeout = args.timeout if args.timeout else 2.0 * mission_s + 600.0  # fleet seconds
    interrupted, min_pred = False, [math.inf, None]  # kept up to date by _fly_watch, also on Ctrl-C
    try:
        _fly_watch(args, out, sc, states, clock, timeout, min_pred)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=3)
    doc, missed, lost = _fly_report(args, d, sc, states, clock, interrupted, min_pred)
    _write_atomic(d / "fly.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    if clock.start is not None:
        import numpy as np

        tracks = {v: np.array(st.flown) for v, st in states.items() if len(st.flown) > 1}
        flown = {v: (a[:, 0] - clock.start, a[:, 1], a[:, 2]) for v, a in tracks.items()}
        _flown_page(d, sc, flown, {v: r["arrival_error_s"] for v, r in doc["vehicles"].items()}, "fly.html", "flown")
    out.emit_json(doc)
    out.text(f"{'vehicle':<10} {'required s':>10} {'arrived s':>10} {'error s':>8} {'commands':>8}  state")
    for vid, r in doc["vehicles"].items():
        arr = f"{r['measured_arrival_s']:>10.2f}" if r["measured_arrival_s"] is not None else f"{'-':>10}"
        err = f"{r['arrival_error_s']:>+8.2f}" if r["arrival_error_s"] is not None else f"{'-':>8}"
        out.text(f"{vid:<10} {r['required_arrival_s']:>10.2f} {arr} {err} {len(r['commands']):>8}  {r['status']}")
    out.text(f"wrote {d / 'fly.json'}")
    for vid, r in doc["vehicles"].items():
        rate = r["clock_rate"]
        if rate is not None and abs(rate / args.time_factor - 1.0) > CLOCK_RATE_WARN:
            out.warn(f"{vid}'s clock ran {rate:.3g} times as fast as the host's (--time-factor {args.time_factor:g}): "
                     "its times are on its own clock; the live table's mission clock was off by as much")
    if interrupted:
        print("interrupted: stopped commanding (the vehicles keep their last commanded airspeed)", file=sys.stderr)
        return 130
    for m in lost:
        print(f"FAIL link: {m}", file=sys.stderr)
    for m in missed:
        print(f"FAIL {m} (tolerance {args.tolerance:g} s)", file=sys.stderr)
    if lost:
        return EXIT_LINK
    return EXIT_INFEASIBLE if missed else EXIT_OK


def _flown_page(d: Path, sc, tracks: dict, errors: dict, name: str, label: str) -> None:
    """DIR/flight.html or DIR/fly.html: the mission page with what was flown beside the plan."""
    if not all((d / f).exists() for f in ("scenario.geojson", "summary.json", "paths.geojson")):
        return
    from ..page import flown_tracks, page_data, render

    _write_atomic(d / name, render(page_data(d, flown_tracks(sc, tracks, errors), label, sc)))


def _write_atomic(path: Path, text: str) -> None:
    import os

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _fly_inputs(args, out):
    """The plan directory, its scenario and tracks, and the links, every argument checked."""
    from ..fly import load_tracks
    from ..manifest import checked_dir
    from ..scenario import load_scenario

    d = Path(args.dir)
    for name in ("scenario.geojson", "summary.json", "paths.geojson"):
        if not (d / name).exists():
            raise UsageError(f"{d}: no {name} (give a directory written by `gcs-planner plan`)")
    links = _links(args)
    if not links:
        raise UsageError("give at least one --link VEHICLE=URL")
    if args.tolerance <= 0 or args.time_factor <= 0:
        raise UsageError("--tolerance and --time-factor must be > 0")
    checked_dir(d, "fly", vehicles=list(links), warn=out.warn)
    sc = load_scenario(d / "scenario.geojson")
    tracks = load_tracks(d, sc, json.loads((d / "summary.json").read_text()))
    unknown = [v for v in links if v not in tracks]
    if unknown:
        raise UsageError(f"--link names vehicles the plan does not have: {', '.join(unknown)} "
                         f"(the plan has {', '.join(tracks)})")
    return d, sc, tracks, links


def _fly_watch(args, out, sc, states: dict, clock, timeout: float, min_pred: list) -> None:
    """Watch the followers until every vehicle arrived or is gone (or the timeout): warn about predicted
    conflicts, show the live table; ``min_pred`` gets the closest predicted separation and its pair."""
    from ..mavlink.follow import predicted_min_separation

    dsafe = sc.mission.safety_distance_m
    t_begin = clock.now()
    live = sys.stdout.isatty() and not args.quiet and not args.json
    next_print = 0.0
    warned: set = set()
    while True:
        time.sleep(0.05)
        now = clock.now()
        done = all((st.status == "arrived" and not st.restore_pending) or st.status in ("failed", "missed")
                   or (st.status == "lost" and st.link_lost) for st in states.values())
        if done or now - t_begin > timeout:
            return
        sep, pair = predicted_min_separation(states, dsafe)
        if sep < min_pred[0]:
            min_pred[:] = [sep, pair]
        if pair and sep < dsafe and pair not in warned:
            warned.add(pair)
            out.warn(f"predicted: {pair[0]} and {pair[1]} {sep:.0f} m apart within 20 s (safety {dsafe:g} m)")
        if time.monotonic() >= next_print and (live or args.verbose):
            next_print = time.monotonic() + 1.0
            text = _fly_table(sc, states, clock, now, sep, pair)
            if live:
                print("\x1b[H\x1b[J" + text, flush=True)
            else:
                print(text, file=sys.stderr, flush=True)


def _fly_table(sc, states: dict, clock, now: float, sep: float, pair) -> str:
    start = clock.start
    head = "clock not started (waiting for the first release)" if start is None else \
        f"mission clock {now - start:7.1f} s ({clock.started_by})"
    lines = [head, f"{'vehicle':<10} {'state':<10} {'to go km':>7} {'err s':>9} {'cmd EAS':>7}"
                   f"{'':<9} {'wind from/m/s':<18} note"]
    lines += [_fly_row(st, start, sc.frame) for st in states.values()]
    if pair:
        lines.append(f"closest predicted pair: {pair[0]}-{pair[1]} {sep:.0f} m")
    return "\n".join(lines)


CLOCK_RATE_WARN = 0.03  # a vehicle clock this far off --time-factor is reported


def _fly_vehicle_record(st, start: float | None, sc) -> dict:
    def rel(t):
        return None if t is None or start is None else round(t - start, 3)

    rec = {"target": st.track.target_id, "sysid": st.sysid, "status": st.status, "error": st.error or None,
           "required_arrival_s": st.track.required_s, "release_crossing_s": rel(st.release_t),
           "measured_arrival_s": None, "arrival_error_s": None,
           "commands": [{k: (round(v - start, 3) if k == "t_s" and start is not None else v)
                         for k, v in c.items() if k != "host_t"} for c in st.commands],
           "refusals": st.refusals, "link_lost": st.link_lost, "telemetry_samples": st.samples,
           "window_eas_mps": [round(x, 3) for x in st.window_eas] if st.window_eas else None,
           "clock_rate": None if st.clock_rate is None else round(st.clock_rate, 4),
           "clock_windows": st.clock_windows,
           "airspeed_lag_s": st.airspeed_lag_s,
           "wind_estimate": st.wind.describe(sc.frame) if st.wind else None}
    if st.arrival_t is not None and start is not None:
        rec["measured_arrival_s"] = rel(st.arrival_t)
        rec["arrival_error_s"] = round(st.arrival_t - start - st.track.required_s, 3)
    return rec


def _fly_report(args, d: Path, sc, states: dict, clock, interrupted: bool, min_pred: list):
    """fly.json's content, and the vehicles that missed their time or lost their link."""
    import numpy as np

    from ..fly import measured_separation

    start = clock.start
    vehicles, missed, lost = {}, [], []
    for vid, st in states.items():
        rec = vehicles[vid] = _fly_vehicle_record(st, start, sc)
        if rec["arrival_error_s"] is not None:
            if abs(rec["arrival_error_s"]) > args.tolerance:
                missed.append(f"{vid} {rec['arrival_error_s']:+.2f} s")
        elif st.status in ("lost", "failed"):
            lost.append(f"{vid}: {st.error or st.status}")
        elif st.status == "missed":
            missed.append(f"{vid} missed its target: {st.error}")
        else:
            missed.append(f"{vid} did not arrive")
    sep, sep_pair, sep_t = measured_separation(
        {v: np.array(st.flown) for v, st in states.items() if st.flown},
        {v: st.arrival_t for v, st in states.items()}, {v: st.track.target_xy for v in states},
        sc.mission.safety_distance_m)
    doc = {"dir": str(d), "tolerance_s": args.tolerance, "time_factor": args.time_factor,
           "clock": {"started_by": clock.started_by or None,
                     "start_unix_s": None if start is None else round(clock.to_unix(start), 3),
                     "zero_unix_s": round(clock.u0, 3)},
           "interrupted": interrupted, "vehicles": vehicles,
           "predicted_min_separation_m": None if not math.isfinite(min_pred[0]) else round(min_pred[0], 1),
           "measured_min_separation_m": None if sep is None else round(sep, 1),
           "measured_min_separation_pair": list(sep_pair) if sep_pair else None,
           "measured_min_separation_at_s": None if sep_t is None or start is None else round(sep_t - start, 2),
           "safety_distance_m": sc.mission.safety_distance_m,
           "ok": not missed and not lost and not interrupted}
    return doc, missed, lost


def add_fly_command(add) -> None:
    sp = add("fly", "follow a fleet flying its missions and command each aircraft's airspeed so that it arrives "
                    "at its planned time (time-on-target control); writes DIR/fly.json and DIR/fly.html", cmd_fly)
    sp.add_argument("dir", metavar="DIR", help="the plan directory the vehicles are flying")
    _transport_options(sp, fleet=True, protocol=False)
    sp.add_argument("--start-time", type=float, metavar="UNIX_S",
                    help="the mission clock's start (host clock, Unix seconds); default: when the first vehicle "
                         "crosses its release line")
    sp.add_argument("--tolerance", type=float, default=1.0, metavar="S",
                    help="allowed arrival error for exit 0 (default 1 s)")
    sp.add_argument("--restore", action="store_true",
                    help="once a vehicle has passed its target, command its planned airspeed again")
    sp.add_argument("--timeout", type=float, metavar="S",
                    help="give up after this long (default: twice the mission time + 600 s)")
    sp.add_argument("--time-factor", type=float, default=1.0, metavar="K",
                    help="the vehicles' clock runs K times the host clock (simulators faster than real time; "
                         "1 for aircraft and SITL at speed-up 1)")
