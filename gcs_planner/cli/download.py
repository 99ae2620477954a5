"""`gcs-planner download`: one vehicle's mission into a .plan or .waypoints file."""

from __future__ import annotations

from pathlib import Path

from ..errors import UsageError
from ..outcome import CommandResult
from .links import (
    add_transport_options,
)


def cmd_download(args, out) -> CommandResult:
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
    return CommandResult()


def register(add) -> None:
    sp = add("download", "download the mission of one vehicle into a .plan or .waypoints file", cmd_download)
    sp.add_argument("--link", required=True, metavar="URL", help="pymavlink connection string")
    sp.add_argument("--sysid", type=int, help="system id to talk to (default: the first vehicle heartbeat)")
    sp.add_argument("--out", required=True, metavar="FILE", help="FILE.plan or FILE.waypoints")
    add_transport_options(sp, fleet=False)
