"""What the commands that talk to vehicles share: --link/--sysid parsing, the fleet's mission files,
transfer progress, the transport options, files written whole."""

from __future__ import annotations

import time
from pathlib import Path

from ..errors import UsageError


def links_of(args) -> dict[str, str]:
    links = {}
    for spec in args.link or []:
        vid, sep, url = spec.partition("=")
        if not sep or not vid or not url:
            raise UsageError(f"--link {spec!r}: use VEHICLE=URL, e.g. uav1=udpout:127.0.0.1:14550")
        links[vid] = url
    return links


def sysids_of(args) -> dict[str, int]:
    out = {}
    for spec in args.sysid or []:
        vid, sep, num = spec.partition("=")
        if not sep or not num.isdigit():
            raise UsageError(f"--sysid {spec!r}: use VEHICLE=N")
        out[vid] = int(num)
    return out


def fleet_jobs(d: Path, links: dict[str, str], out=None, allow_changed: bool = False, command: str = "upload"):
    """(vehicle, URL, items, home) of every linked vehicle's mission file in DIR, the directory checked
    against its manifest first (files edited since `plan` refused unless ``allow_changed``)."""
    from ..manifest import checked_dir

    if not d.is_dir():
        raise UsageError(f"{d} is not a directory")
    files = _mission_files(d, links)
    checked_dir(d, command, vehicles=list(links), warn=out.warn if out is not None else None,
                refuse_changed=() if allow_changed else tuple(f.name for f in files.values()))
    return missions_of(d, links, files)


def _mission_files(d: Path, links: dict[str, str]) -> dict[str, Path]:
    return {vid: d / f"{vid}.plan" if (d / f"{vid}.plan").exists() else d / f"{vid}.waypoints" for vid in links}


def missions_of(d: Path, links: dict[str, str], files: dict[str, Path] | None = None) -> list:
    """(vehicle, URL, items, home) of every linked vehicle's mission file in DIR (no manifest check: for a
    command that has made it already)."""
    from ..mavlink.files import read_mission_file

    files = files or _mission_files(d, links)
    jobs = []
    for vid, url in links.items():
        f = files[vid]
        if not f.exists():
            raise UsageError(f"no mission file for vehicle {vid!r} in {d} (expected {vid}.plan or {vid}.waypoints)")
        home, items = read_mission_file(f)
        jobs.append((vid, url, items, home or (items[1].x, items[1].y, 0.0)))
    return jobs


def geofence_of(d: Path, vid: str) -> dict[int, list]:
    """The fence and rally items of a vehicle's .plan in DIR, by mission type ({} for a .waypoints file);
    the rally points' list may be empty: an upload of none clears what an earlier mission left."""
    from ..mavlink.fencing import (
        MAV_MISSION_TYPE_FENCE,
        MAV_MISSION_TYPE_RALLY,
        fence_items,
        plan_fence,
        plan_rally_items,
    )
    from ..mavlink.files import read_plan

    p = d / f"{vid}.plan"
    if not p.exists():
        return {}
    _, _, doc = read_plan(p)
    fence = plan_fence(doc)
    out = {} if fence is None else {MAV_MISSION_TYPE_FENCE: fence_items(fence)}
    out[MAV_MISSION_TYPE_RALLY] = plan_rally_items(doc)
    return out


class TransferProgress:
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


def add_transport_options(sp, fleet: bool, protocol: bool = True) -> None:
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


def write_flown_page(d: Path, sc, tracks: dict, errors: dict, name: str, label: str, into: Path | None = None) -> None:
    """DIR/flight.html or DIR/fly.html (or ``into``/name): the mission page with what was flown beside the plan."""
    if not all((d / f).exists() for f in ("scenario.geojson", "summary.json", "paths.geojson")):
        return
    from ..page import flown_tracks, page_data, render

    write_atomic((into or d) / name, render(page_data(d, flown_tracks(sc, tracks, errors), label, sc)))


def write_atomic(path: Path, text: str) -> None:
    import os

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
