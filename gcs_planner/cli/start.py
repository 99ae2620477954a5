"""`gcs-planner start`: start every vehicle's mission together."""

from __future__ import annotations

import sys
import time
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
    schedule = _takeoff_schedule(args, links, out)
    all_checked = threading.Event()  # set once, by the last vehicle through the barrier, before any goes on
    checked = threading.Barrier(len(links), action=all_checked.set)  # every mission checked before any is armed
    clock: dict = {}  # the mission clock's zero, set once every vehicle is ready (and armed)

    def zero() -> None:
        clock["mono"] = time.monotonic() + (args.countdown if schedule else 0.0)
        clock["unix"] = time.time() + (args.countdown if schedule else 0.0)
        if schedule:  # at once, so that `fly` has the mission clock before the first take-off
            _write_start_record(Path(args.dir), clock["unix"], args.time_factor, schedule, {})

    barrier = threading.Barrier(len(links), action=zero)
    abort = threading.Event()

    def when(vid):
        if not schedule:
            return None
        return lambda: clock["mono"] + schedule[vid] / args.time_factor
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
                                         checked=checked, fence=fence.get(vid), when=when(vid), abort=abort)
        except (LinkError, threading.BrokenBarrierError) as e:
            fail(vid, str(e) or "not started: another vehicle failed before the start")
        except Exception as e:  # noqa: BLE001 - a crashed worker is a failed vehicle, never a silent success
            crashes[vid] = Crash.of(f"start {vid}", e)
            fail(vid, f"internal error: {crashes[vid].summary}")
        finally:
            link.close()

    ths = [threading.Thread(target=run, args=(v, u), daemon=True) for v, u in links.items()]
    interrupted = False
    try:
        for t in ths:
            t.start()
        _count_down(ths, schedule, clock, args.time_factor, results, out)
    except KeyboardInterrupt:  # what has not taken off yet is not started; say which are on their way
        interrupted = True
        abort.set()
        _wait_alive(ths, ABORT_WAIT_S)
    finally:
        pool.close()
    if schedule and "unix" in clock:
        _write_start_record(Path(args.dir), clock["unix"], args.time_factor, schedule, results)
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
    if interrupted:
        order = sorted(results, key=lambda v: (schedule.get(v, 0.0), v))
        up = [v for v in order if results[v].get("started")]
        print("interrupted: " + (f"started (taking off or airborne): {', '.join(up)}; " if up else "")
              + "not started: " + (", ".join(v for v in order if v not in up) or "none"), file=sys.stderr)
        raise KeyboardInterrupt
    return CommandResult.of(all(r.get("ok") for r in results.values()), Outcome.LINK, crashes.values())


def _takeoff_schedule(args, links: dict[str, str], out) -> dict[str, float]:
    """Each vehicle's take-off time (mission clock, s) from DIR's summary.json when the plan flies from a
    runway; empty otherwise (then every vehicle starts at once)."""
    import json

    if not args.dir or not (Path(args.dir) / "summary.json").exists():
        return {}
    summary = json.loads((Path(args.dir) / "summary.json").read_text())
    if "schedule" not in summary:
        return {}
    times = {vid: summary["vehicles"][vid]["takeoff_time_s"] for vid in links if vid in summary["vehicles"]}
    if args.countdown < 0:
        raise UsageError(f"--countdown {args.countdown:g}: give a number of seconds >= 0")
    if args.time_factor <= 0:
        raise UsageError(f"--time-factor {args.time_factor:g}: give a factor > 0")
    out.text("take-off schedule (mission clock): " + ", ".join(f"{v} T+{t:.1f} s" for v, t in
                                                                sorted(times.items(), key=lambda kv: kv[1])))
    return times


ABORT_WAIT_S = 15.0  # after Ctrl-C, how long the workers get to stop (each checks the abort every 0.2 s)


def _wait_alive(ths, limit_s: float) -> None:
    end = time.monotonic() + limit_s
    while any(t.is_alive() for t in ths) and time.monotonic() < end:
        time.sleep(0.05)


def _count_down(ths, schedule: dict, clock: dict, factor: float, results: dict, out) -> None:
    """Wait for the workers; with a schedule, say once a second how long to the next take-off and each start."""
    said: set[str] = set()
    last = None
    while any(t.is_alive() for t in ths):
        time.sleep(0.25)  # not Thread.join: a Ctrl-C inside a join can leave the thread's lock held (a join hangs)
        if not schedule or "mono" not in clock:
            continue
        now = (time.monotonic() - clock["mono"]) * factor
        for vid, r in list(results.items()):
            if r.get("started") and vid not in said:
                said.add(vid)
                out.text(f"T{now:+.1f} s: {vid} started (take-off planned at T+{schedule[vid]:.1f} s)")
        waiting = sorted((t, v) for v, t in schedule.items() if v not in results)
        if waiting and (last is None or now - last >= 1.0):
            last = now
            t_next, v_next = waiting[0]
            out.progress(f"mission clock T{now:+.0f} s: next take-off {v_next} at T+{t_next:.1f} s "
                         f"({len(waiting)} to go; Ctrl-C stops those not started)")


def _write_start_record(d: Path, zero_unix: float, factor: float, schedule: dict, results: dict) -> None:
    """DIR/start.json: when the mission clock started (Unix s; `fly` reads it) and each vehicle's start."""
    import json

    from .links import write_atomic

    doc = {"mission_clock_zero_unix_s": round(zero_unix, 3), "time_factor": factor,
           "vehicles": {v: {"takeoff_time_s": schedule.get(v), "started": bool(results.get(v, {}).get("started")),
                            "started_unix_s": results.get(v, {}).get("started_unix_s"),
                            "ok": bool(results.get(v, {}).get("ok"))} for v in schedule}}
    write_atomic(d / "start.json", json.dumps(doc, indent=2) + "\n")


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
                      "once ArduPilot: mode AUTO and MAV_CMD_MISSION_START; others: MAV_CMD_MISSION_START. A plan "
                      "from a runway starts each vehicle at its take-off time (a countdown is shown; Ctrl-C stops "
                      "the vehicles not started yet and names those on their way). Reports each acknowledgement; if "
                      "any vehicle fails before the start, none is started", cmd_start)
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
    sp.add_argument("--countdown", type=float, default=10.0, metavar="S",
                    help="a plan from a runway: the mission clock starts this long after every vehicle is ready "
                         "(and armed); each vehicle is then started at its take-off time of DIR's schedule, and "
                         "DIR/start.json records the clock for `fly` (default 10 s)")
    sp.add_argument("--time-factor", type=float, default=1.0, metavar="K",
                    help="the vehicles' clocks run K times faster than the host's (simulators): the schedule's "
                         "seconds are divided by K (default 1)")
    add_transport_options(sp, fleet=True)
