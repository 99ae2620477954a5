"""`gcs-planner start`: start every vehicle's mission together."""

from __future__ import annotations

import sys

from ..errors import UsageError
from ..outcome import CommandResult, Crash, Outcome
from .links import (
    add_transport_options,
    links_of,
    sysids_of,
)


def cmd_start(args, out) -> CommandResult:
    import threading

    from ..errors import LinkError
    from ..mavlink.link import Link, read_signing_key, start_mission

    links = links_of(args)
    if not links:
        raise UsageError("give at least one --link VEHICLE=URL")
    key = read_signing_key(args.signing_key) if args.signing_key else None
    sysids = sysids_of(args)
    barrier = threading.Barrier(len(links))
    results: dict = {}
    crashes: dict[str, Crash] = {}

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
            crashes[vid] = Crash.of(f"start {vid}", e)
            results[vid] = {"ok": False, "error": f"internal error: {crashes[vid].summary}"}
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
    return CommandResult.of(all(r.get("ok") for r in results.values()), Outcome.LINK, crashes.values())


def register(add) -> None:
    sp = add("start", "start all missions together: every vehicle ready (and armed, with --arm) first, then all at "
                      "once ArduPilot: mode AUTO and MAV_CMD_MISSION_START; others: MAV_CMD_MISSION_START. Reports "
                      "each acknowledgement; if any vehicle fails before the start, none is started", cmd_start)
    sp.add_argument("dir", metavar="DIR", nargs="?", help="mission directory (only for the record)")
    sp.add_argument("--arm", action="store_true",
                    help="arm disarmed vehicles (retrying pre-arm refusals for up to 30 s); without it a disarmed "
                         "vehicle is an error and nothing is started")
    add_transport_options(sp, fleet=True)
