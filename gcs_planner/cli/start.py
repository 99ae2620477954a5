"""`gcs-planner start`: start every vehicle's mission together."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import UsageError
from ..outcome import CommandResult, Crash, Outcome
from .links import (
    add_transport_options,
    fleet_jobs,
    links_of,
    sysids_of,
)


def cmd_start(args, out) -> CommandResult:
    import threading

    from ..errors import LinkError
    from ..mavlink.link import read_signing_key, start_mission
    from ..mavlink.shared import LinkPool

    links = links_of(args)
    if not links:
        raise UsageError("give at least one --link VEHICLE=URL")
    key = read_signing_key(args.signing_key) if args.signing_key else None
    sysids = sysids_of(args)
    pool = LinkPool(links, sysids, key, dialect="common")
    expect = _planned_missions(args, links, out)
    fence = _fence_checks(args, links)
    all_checked = threading.Event()  # set once, by the last vehicle through the barrier, before any goes on
    checked = threading.Barrier(len(links), action=all_checked.set)  # every mission checked before any is armed
    barrier = threading.Barrier(len(links))
    results: dict = {}
    crashes: dict[str, Crash] = {}

    def fail(vid, text):
        results[vid] = {"ok": False, "error": text}
        if not all_checked.is_set():  # once every vehicle is through, breaking it would stop the others there
            checked.abort()
        barrier.abort()

    def run(vid, url):
        try:
            link = pool.open(vid)
        except LinkError as e:
            fail(vid, str(e))
            return
        try:
            results[vid] = start_mission(link, sysids.get(vid), args.heartbeat_timeout, barrier, args.arm,
                                         args.ready_timeout, expect=expect.get(vid) if expect else None,
                                         checked=checked, fence=fence.get(vid))
        except (LinkError, threading.BrokenBarrierError) as e:
            fail(vid, str(e) or "not started: another vehicle failed before the start")
        except Exception as e:  # noqa: BLE001 - a crashed worker is a failed vehicle, never a silent success
            crashes[vid] = Crash.of(f"start {vid}", e)
            fail(vid, f"internal error: {crashes[vid].summary}")
        finally:
            link.close()

    ths = [threading.Thread(target=run, args=(v, u)) for v, u in links.items()]
    try:
        for t in ths:
            t.start()
        for t in ths:
            t.join()
    finally:
        pool.close()
    for vid in links:
        results.setdefault(vid, {"ok": False, "error": "no result (worker did not finish)"})
    out.emit_json(results)
    for vid, r in results.items():
        out.text(f"{vid}: " + (", ".join(f"{k}: {v}" for k, v in r.get("acks", {}).items()) or r.get("error", ""))
                 + (f"; fence {r['fence']}" if r.get("fence") else ""))
        if str(r.get("fence", "")).startswith("NOT enabled"):
            out.warn(f"{vid}: fence {r['fence']}")
    for vid, r in results.items():
        if not r.get("ok"):
            print(f"FAIL {vid}: {r.get('error') or r.get('acks')}", file=sys.stderr)
    return CommandResult.of(all(r.get("ok") for r in results.values()), Outcome.LINK, crashes.values())


def _planned_missions(args, links: dict[str, str], out) -> dict | None:
    """Every vehicle's mission in DIR (checked against what it holds before anything is started), or None
    without DIR (then nothing is checked, and a warning says so)."""
    if not args.dir:
        out.warn("no DIR given: the missions on board are not checked against a plan before the start")
        return None
    jobs = fleet_jobs(Path(args.dir), links, out, allow_changed=True, command="start")
    return {vid: items for vid, _, items, _ in jobs}


def _fence_checks(args, links: dict[str, str]) -> dict[str, tuple[str, bool]]:
    """Per vehicle whose .plan in DIR has a geofence: (the scenario's breach action, --enable-fence)."""
    if not args.dir or args.no_fence:
        return {}
    import json

    from ..mavlink.fencing import plan_fence
    from ..mavlink.files import read_plan

    d = Path(args.dir)
    action = "rtl"
    if (d / "scenario.geojson").exists():
        action = (json.loads((d / "scenario.geojson").read_text()).get("mission") or {}).get("fence_action", "rtl")
    out = {}
    for vid in links:
        p = d / f"{vid}.plan"
        if p.exists() and plan_fence(read_plan(p)[2]) is not None:
            out[vid] = (action, args.enable_fence)
    return out


def register(add) -> None:
    sp = add("start", "start all missions together: every vehicle ready (and armed, with --arm) first, then all at "
                      "once ArduPilot: mode AUTO and MAV_CMD_MISSION_START; others: MAV_CMD_MISSION_START. Reports "
                      "each acknowledgement; if any vehicle fails before the start, none is started", cmd_start)
    sp.add_argument("dir", metavar="DIR", nargs="?",
                    help="the plan directory: before anything is started, every vehicle's mission is downloaded and "
                         "compared with DIR's; a vehicle holding another mission stops the start of all (exit 4). "
                         "Without DIR nothing is checked")
    sp.add_argument("--arm", action="store_true",
                    help="arm disarmed vehicles (retrying pre-arm refusals for up to 30 s); without it a disarmed "
                         "vehicle is an error and nothing is started")
    sp.add_argument("--enable-fence", action="store_true",
                    help="set the autopilot's fence parameters so that it acts on a breach of the uploaded geofence "
                         "with the scenario's mission.fence_action (ArduPlane FENCE_ENABLE 1, FENCE_TYPE polygon bit, "
                         "FENCE_ACTION; PX4 GF_ACTION); without it start reports whether the fence is enabled")
    sp.add_argument("--no-fence", action="store_true", help="do not check the fence parameters")
    add_transport_options(sp, fleet=True)
