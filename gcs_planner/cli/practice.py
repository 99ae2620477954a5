"""`gcs-planner practice`: simulated aircraft behind MAVLink endpoints."""

from __future__ import annotations

import math
import time
from pathlib import Path

from ..errors import LinkError, UsageError
from ..outcome import CommandResult
from .common import wind_arg


def cmd_practice(args, out) -> CommandResult:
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
    router = None
    if args.shared_port is not None:
        from ..mavlink.router import UdpRouter

        if args.shared_port in ports.values():
            raise UsageError(f"--shared-port {args.shared_port} is one of the vehicles' own ports "
                             f"{args.port}..{args.port + len(vids) - 1} (--port)")
        try:
            router = UdpRouter(args.shared_port, list(ports.values()))
        except OSError as e:
            raise LinkError(f"cannot open --shared-port {args.shared_port}: {e}") from None
    params = None
    wind = wind_arg(args.wind)
    if wind is not None:
        import dataclasses

        from ..sim.model import AutopilotParams
        from ..wind import local_wind_vector

        params = dataclasses.replace(AutopilotParams(), wind_mps=tuple(float(x) for x in
                                                                      local_wind_vector(wind, sc.frame)))
    late = _late_of(args, vids)
    reboots = _late_of(args, vids, "reboot")
    if args.telemetry_hz <= 0:
        raise UsageError("--telemetry-hz must be > 0")
    try:
        # --duration is host seconds; the fleet counts simulated ones
        fleet = LiveFleet(sc, ports, sysids, time_factor=args.time_factor,
                          duration_s=(args.duration or 3600.0) * args.time_factor,
                          params=params, late_s=late, reboot_s=reboots, telemetry_hz=args.telemetry_hz)
    except OSError as e:
        if router is not None:
            router.sock.close()
        raise LinkError(f"cannot open the practice vehicles' UDP ports {args.port}..{args.port + len(vids) - 1}: "
                        f"{e}") from None
    if router is not None:
        router.start()
    fleet.start()
    urls = {v: f"udpout:127.0.0.1:{args.shared_port if router else p}" for v, p in ports.items()}
    links = " ".join(f"--link {v}={urls[v]}" + (f" --sysid {v}={sysids[v]}" if router else "") for v in vids)
    out.emit_json({"vehicles": {v: {"url": urls[v], "sysid": sysids[v]} for v in vids},
                   "shared_port": args.shared_port, "time_factor": args.time_factor})
    out.text(f"{len(vids)} simulated aircraft listening (system ids {args.sysid}..{args.sysid + len(vids) - 1}, "
             f"time x{args.time_factor:g}" + (f", all behind UDP port {args.shared_port}" if router else "")
             + "); in another terminal:")
    out.text(f"  gcs-planner upload {d} {links}")
    out.text(f"  gcs-planner start {d} {links}")
    if fleet.ground:
        out.text("They sit disarmed on their runways; each takes off when it is started (`start --arm` starts them "
                 "on the plan's take-off schedule), flies the mission it received and lands. Ctrl-C stops them.")
    else:
        out.text("They fly the missions they received once every one of them has been started. Ctrl-C stops them.")
    t_end = time.monotonic() + args.duration if args.duration else float("inf")
    try:
        while time.monotonic() < t_end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        fleet.stop()
        if router is not None:
            router.stop()
    return CommandResult()


def _late_of(args, vids: list[str], option: str = "late") -> dict[str, float]:
    """--late VEHICLE=S: that vehicle takes off S simulated seconds after it is started (--reboot VEHICLE=S: it
    reboots at simulated time S)."""
    out = {}
    for spec in getattr(args, option) or []:
        vid, sep, val = spec.partition("=")
        try:
            s = float(val)
        except ValueError:
            s = math.nan
        if not sep or vid not in vids or not math.isfinite(s) or s < 0:
            raise UsageError(f"--{option} {spec!r}: use VEHICLE=S with a vehicle of the plan ({', '.join(vids)}) and "
                             "S >= 0 seconds")
        out[vid] = s
    return out


def register(add) -> None:
    sp = add("practice", "start simulated aircraft behind MAVLink endpoints, one per vehicle of a planned DIR "
                         "(UDP ports PORT, PORT+1, ... on 127.0.0.1), to try upload, download, start and fly without "
                         "hardware; they accept missions and fly what they received with the project's fixed-wing "
                         "model, streaming GLOBAL_POSITION_INT. A plan from a runway: they sit disarmed on their "
                         "runway, each takes off (NAV_TAKEOFF) when started and lands (NAV_LAND); otherwise they are "
                         "airborne (armed) at their release points and fly once all are started", cmd_practice)
    sp.add_argument("dir", metavar="DIR")
    sp.add_argument("--port", type=int, default=14561, help="UDP port of the first vehicle (default 14561)")
    sp.add_argument("--sysid", type=int, default=1, help="system id of the first vehicle (default 1)")
    sp.add_argument("--time-factor", type=float, default=1.0, metavar="K",
                    help="simulated seconds per real second (default 1: real time)")
    sp.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: at Ctrl-C)")
    sp.add_argument("--wind", type=float, nargs=2, metavar=("FROM_DEG", "SPEED"),
                    help="the air the aircraft fly in: a constant wind blowing FROM_DEG (true direction it comes "
                         "from) at SPEED m/s, whatever the plan assumed (default: still air)")
    sp.add_argument("--late", action="append", metavar="VEHICLE=S",
                    help="that vehicle takes off S (simulated) seconds after it is started: a late release to "
                         "rehearse (repeatable)")
    sp.add_argument("--shared-port", type=int, metavar="P",
                    help="put every vehicle behind the one UDP port P (as a router or a multipoint radio does): "
                         "connect with --link VEHICLE=udpout:127.0.0.1:P --sysid VEHICLE=N for each; several "
                         "commands (start, fly) may be connected at once")
    sp.add_argument("--telemetry-hz", type=float, default=50.0, metavar="HZ",
                    help="GLOBAL_POSITION_INT and VFR_HUD rate of each vehicle (default 50)")
    sp.add_argument("--reboot", action="append", metavar="VEHICLE=S",
                    help="that vehicle reboots at simulated second S of the flight: silent for a second, then its "
                         "clock (time_boot_ms) counts from 0 again while it flies on (rehearses `fly` with an "
                         "autopilot that rebooted)")
