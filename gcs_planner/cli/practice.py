"""`gcs-planner practice`: simulated aircraft behind MAVLink endpoints."""

from __future__ import annotations

import time
from pathlib import Path

from ..errors import UsageError
from ..outcome import CommandResult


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
    return CommandResult()


def register(add) -> None:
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
