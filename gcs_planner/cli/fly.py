"""`gcs-planner fly`: time-on-target control of a fleet in flight."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from ..errors import UsageError
from ..outcome import CommandResult, Outcome
from .common import column_width
from .links import (
    add_transport_options,
    links_of,
    missions_of,
    sysids_of,
    write_atomic,
    write_flown_page,
)


def _fly_row(st, start: float | None, frame, w: int = 10) -> str:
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
    return (f"{st.vid:<{w}} {st.status:<10} {'' if to_go is None else f'{to_go:7.2f}':>7} {err:>9} {cmd:>7}{auth:<9} "
            f"{wind:<18} {st.error[:40]}")


START_RECORD_SLACK_S = 300.0  # a start.json whose flight ended (its last landing) longer ago is not this flight's


def _start_time(args, d: Path, out, quiet: bool = False) -> float | None:
    """The mission clock's start: --start-time, else (a plan from a runway) the one `start` recorded in
    DIR/start.json, else None (the first release crossing starts it; from a runway `fly` waits for
    start.json instead, see _watch_start_record)."""
    if args.start_time is not None:
        return args.start_time
    rec = d / "start.json"
    if not rec.exists():
        return None
    try:
        zero = float(json.loads(rec.read_text())["mission_clock_zero_unix_s"])
    except (ValueError, KeyError, TypeError):
        out.warn(f"{rec} is unreadable: the mission clock starts at the first release crossing")
        return None
    try:
        sched = json.loads((d / "summary.json").read_text()).get("schedule") or {}
        last = float(sched.get("last_landing_s") or 0.0)
    except (OSError, ValueError):
        last = 0.0
    factor = float(args.time_factor)
    if time.time() - zero > (last + START_RECORD_SLACK_S) / factor:
        if quiet:
            return None
        out.warn(f"{rec} records a mission clock started {time.time() - zero:.0f} s ago, whose flight would be over: "
                 "not this flight's, ignored (give --start-time to set the clock)")
        return None
    out.text(f"mission clock from {rec.name}: T+0 at Unix {zero:.3f} (the take-off schedule's start)")
    return zero


def _watch_start_record(args, d: Path, out, clock, stop) -> None:
    """A plan from a runway without its mission clock yet: wait for `start` to write DIR/start.json (nothing
    is commanded until then), polling twice a second."""
    import threading

    def watch() -> None:
        while not stop.wait(0.5):
            zero = _start_time(args, d, out, quiet=True)
            if zero is not None:
                clock.try_start((zero - clock.u0) * clock.factor, "start.json")
                return

    out.text(f"waiting for `start` to record the mission clock in {d / 'start.json'} (nothing is commanded "
             "before it)")
    threading.Thread(target=watch, daemon=True, name="fly-start-record").start()


SHUTDOWN_DEADLINE_S = 1.9  # after SIGINT or SIGTERM the process ends within this long, whatever it waits for
JOURNAL = "fly.journal"


def _orderly_signals():
    """SIGINT raises KeyboardInterrupt and SIGTERM outcome.Terminated in the main thread, at any moment: `fly`
    stops commanding, journals the end, writes fly.json and exits 130 / 143. Further signals are ignored, and
    should that shutdown be stuck, the process ends SHUTDOWN_DEADLINE_S after the first one regardless."""
    import faulthandler
    import os
    import signal
    import threading

    from ..outcome import Terminated

    if threading.current_thread() is not threading.main_thread():
        return None

    owner = os.getpid()

    def on_signal(signum, frame):
        if os.getpid() != owner:  # a forked process: the signal's default
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        code = 143 if signum == signal.SIGTERM else 130

        def deadline():
            os.write(2, f"fly: still not stopped {SHUTDOWN_DEADLINE_S:g} s after the signal; ending now (exit "
                        f"{code}). Where it was (please report this):\n".encode())
            faulthandler.dump_traceback(all_threads=True)
            os._exit(code)

        t = threading.Timer(SHUTDOWN_DEADLINE_S, deadline)
        t.daemon = True
        t.start()
        _SIGNALLED.append(signum)
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    _SIGNALLED.clear()
    return {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}


_SIGNALLED: list[int] = []  # the signal _orderly_signals' handler took, once it has


def _raise_if_signalled() -> None:
    """The signal's exception raised again: in case the one its handler raised was swallowed by whatever ran
    at that moment (seen: `fly` going on after a SIGINT, until the deadline ended it without its end record)."""
    import signal

    from ..outcome import Terminated

    if _SIGNALLED:
        raise Terminated() if _SIGNALLED[0] == signal.SIGTERM else KeyboardInterrupt()


def cmd_fly(args, out) -> CommandResult:
    import signal

    from ..outcome import work_begins

    if args.report:
        work_begins()
        return _report_only(args, out)
    prev: dict = {}
    try:
        return _fly(args, out, prev)
    finally:
        for sig, h in prev.items():
            signal.signal(sig, h)


# run from the console, `fly` reads its inputs and loads its modules with SIGINT and SIGTERM ending it at once
# (outcome.exit_at_once_on_signals: nothing is written yet); from its journal's first record on they stop it in
# order (_orderly_signals)
cmd_fly.ends_start_up_itself = True


def _load_flight_modules() -> None:
    """Every module a flight needs, loaded before the journal opens: an interrupt during an import can come out
    as another error (seen: numpy's C extensions failing to import), and once the journal is open an interrupt
    must end the run in order. scipy.optimize is the controller's airspeed solve (wind.py imports it on first
    use, which keeps it off `plan`'s start-up): loaded here, its 0.2-0.4 s under the GIL cannot stall the
    follower threads just as the vehicle clocks are being measured (seen: vehicles seconds apart)."""
    import scipy.optimize  # noqa: F401

    from ..mavlink import follow, link, replay, shared  # noqa: F401
    from . import fly_live  # noqa: F401


def _pid_alive(pid) -> bool:
    import os

    try:
        os.kill(int(pid), 0)
    except (OSError, TypeError, ValueError):
        return False
    try:
        cmd = Path(f"/proc/{int(pid)}/cmdline").read_bytes()
    except OSError:
        return True
    return b"fly" in cmd or b"gcs" in cmd


def _journal_choice(args, d: Path, out, mission_s: float):
    """The journal's records when this run goes on with a killed one (--resume), else None; refuses to guess
    when the journal holds an unfinished run whose flight may still be going."""
    from ..journal import read_journal, unfinished

    jp = d / JOURNAL
    try:
        recs = read_journal(jp) if jp.exists() else []
    except (OSError, ValueError) as e:
        if args.resume:
            raise UsageError(f"--resume: {e}") from None
        out.warn(f"{e}: kept as {JOURNAL}.1, a new record begins")
        return None
    unf = unfinished(recs) if recs else None
    if unf is not None and _pid_alive(unf.get("pid")):
        raise UsageError(f"{jp}: run {unf['run']} is still going (process {unf['pid']}): one `fly` per plan directory")
    if args.resume:
        if unf is None:
            raise UsageError(f"--resume: {jp} holds no unfinished run (nothing was killed mid-flight)"
                             if recs else f"--resume: no {jp} to resume from")
        out.text(f"resuming run {unf['run']} of {jp}: started {time.time() - unf['u']:.0f} s ago by process "
                 f"{unf['pid']}, which ended without its end record (killed)")
        return recs
    if unf is not None and not args.new:
        over = time.time() - unf["u"] > (2.0 * mission_s + 600.0) / float(unf.get("factor") or 1.0)
        if not over:
            raise UsageError(
                f"{jp}: run {unf['run']}, started {time.time() - unf['u']:.0f} s ago by process {unf['pid']}, "
                "ended without its end record (killed?) and its flight may still be going: give --resume to go "
                f"on with it, or --new to begin a new record (the old journal is kept as {JOURNAL}.1)")
        out.warn(f"{jp}: run {unf['run']} was killed {time.time() - unf['u']:.0f} s ago and its flight is over: "
                 f"kept as {JOURNAL}.1, a new record begins")
    return None


def _new_record(d: Path) -> None:
    """A new flight's record: the old journal kept as fly.journal.1, the old run's fly.json and fly.html gone
    (a crash of this run must not leave them looking like its result)."""
    import os

    jp = d / JOURNAL
    if jp.exists():
        os.replace(jp, d / f"{JOURNAL}.1")
    for name in ("fly.json", "fly.html"):
        (d / name).unlink(missing_ok=True)


def _fly(args, out, prev_signals: dict) -> CommandResult:
    """``prev_signals`` is filled with the signal handlers this replaced, for the caller to put back."""
    import os
    import threading

    from ..journal import Journal
    from ..mavlink.follow import FleetClock
    from ..outcome import Terminated

    d, sc, tracks, links = _fly_inputs(args, out)
    mission_s = max(tr.required_s for tr in tracks.values())
    prior = _journal_choice(args, d, out, mission_s)
    _load_flight_modules()
    if prior is None:
        _new_record(d)
    journal = Journal(d / JOURNAL)
    clock = FleetClock(args.time_factor, journal=journal)
    run = 1 + max((r["run"] for r in prior or () if r.get("k") == "run"), default=0)
    states: dict = {}
    crashes: list = []
    interrupted: BaseException | None = None
    error: Exception | None = None
    prev_signals.update(_orderly_signals() or {})  # from here on a signal ends the run in order, its end journalled
    try:
        journal.write("run", run=run, u0=clock.u0, factor=clock.factor, pid=os.getpid(),
                      resume=run - 1 if prior is not None else None, vehicles=links, tolerance=args.tolerance)
        _fly_live(args, out, d, sc, tracks, links, journal, clock, prior, states)
    except KeyboardInterrupt as e:  # also outcome.Terminated (SIGTERM)
        interrupted = e
    except Exception as e:  # noqa: BLE001 - journalled, the report written, then raised again
        error = e
    finally:
        reason = ("terminated (SIGTERM)" if isinstance(interrupted, Terminated) else
                  "interrupted (SIGINT)" if interrupted is not None else
                  f"internal error: {type(error).__name__}: {error}" if error is not None else "done")
        journal.end(reason)  # the last record: a follower still running writes nothing after it
        crashes = [st.crash for st in states.values()]
    if error is not None:
        try:
            _write_report(d, sc, tracks, True)
        finally:
            raise error
    doc, missed, lost = _write_report(d, sc, tracks, interrupted is not None)
    _print_report(args, out, doc)
    if interrupted is not None:
        print(f"{'terminated' if isinstance(interrupted, Terminated) else 'interrupted'}: stopped commanding (the "
              "vehicles keep their last commanded airspeed); the journal and fly.json are written", file=sys.stderr)
        if threading.active_count() > 1:
            sys.stdout.flush()
            sys.stderr.flush()
        return CommandResult.of(False, Outcome.TERMINATED if isinstance(interrupted, Terminated)
                                else Outcome.INTERRUPTED, crashes)
    for m in lost:
        print(f"FAIL link: {m}", file=sys.stderr)
    for m in missed:
        print(f"FAIL {m} (tolerance {args.tolerance:g} s)", file=sys.stderr)
    if doc["separation_failure"]:
        print(f"FAIL separation: {doc['separation_failure']}", file=sys.stderr)
    ok = not lost and not missed and not doc["separation_failure"]
    return CommandResult.of(ok, Outcome.LINK if lost else Outcome.INFEASIBLE, crashes)


def _fly_live(args, out, d: Path, sc, tracks, links, journal, clock, prior, states: dict) -> None:
    """Connect, follow and command until every vehicle arrived or is gone; ``states`` filled in as it goes."""
    import threading

    from ..mavlink.follow import VehicleFollow, follower_threads, resumed_status
    from ..mavlink.link import read_signing_key
    from ..mavlink.replay import rebase, replay
    from ..mavlink.shared import LinkPool
    from ..wind import local_wind_vector

    wind_xy = local_wind_vector(sc.mission.wind, sc.frame)
    resume = None
    if prior is not None:
        rp = replay(prior, tracks, wind_xy)
        rebase(rp, clock.u0)
        for vid in links:
            st = rp.states[vid]
            st.url, st.error, st.status = links[vid], "", resumed_status(st)
            states[vid] = st
        resume = rp.resume
        if rp.clock.start is not None:
            clock.try_start(rp.clock.start, f"the journal ({rp.clock.started_by})")
        for note in rp.notes:
            out.text(f"journal: {note}")
    else:
        states.update({vid: VehicleFollow(vid=vid, url=url, track=tracks[vid]) for vid, url in links.items()})
    for st in states.values():
        st.journal = journal
    key = read_signing_key(args.signing_key) if args.signing_key else None
    pool = LinkPool(links, sysids_of(args), key, dialect="ardupilotmega")
    expect = {vid: items for vid, _, items, _ in missions_of(d, links)}  # DIR checked by _fly_inputs
    if clock.start is None:
        zero = _start_time(args, d, out)
        if zero is not None:
            clock.try_start((zero - clock.u0) * clock.factor, "--start-time" if args.start_time is not None
                            else "start.json")
    stop = threading.Event()
    threads = follower_threads(states, clock, sc, sysids=sysids_of(args), signing_key=key,
                               heartbeat_s=args.heartbeat_timeout, restore=args.restore, stop=stop,
                               planned_wind_xy=wind_xy, open_link=pool.open, expect=expect, journal=journal,
                               resume=resume)
    if clock.start is None and any(tr.from_runway for tr in tracks.values()):
        _watch_start_record(args, d, out, clock, stop)
    from .fly_live import LiveServer, Operator, live_page_html, parse_serve, snapshot, terminal_controls

    op = Operator(states, journal, say=out.text)
    closest = [(math.inf, None)]
    server = None
    if args.serve:
        host, port = parse_serve(args.serve)
        server = LiveServer(host, port, live_page_html(d, sc), lambda: snapshot(sc, states, clock, closest[0]), op)
        journal.write("serve", host=server.host, port=server.port)
        # printed even with -q: without the token the page's controls cannot be used
        print(f"live page: {server.url} (its controls need the token in that address)", file=sys.stderr, flush=True)
        if host not in ("127.0.0.1", "localhost", "::1"):
            out.warn(f"--serve {args.serve}: the live page listens beyond this machine; its controls still need "
                     "the token")
    for t in threads:
        t.start()
    if server is not None:
        server.start()
    terminal_controls(op, stop)
    mission_s = max(tr.required_s for tr in tracks.values())
    timeout = args.timeout if args.timeout else 2.0 * mission_s + 600.0  # fleet seconds
    try:
        _fly_watch(args, out, sc, states, clock, timeout, journal, op, closest)
    finally:
        if server is not None:
            server.close()
        stop.set()
        deadline = time.monotonic() + 0.5  # polled, never joined: a follower stuck in a read must not hold the exit
        while any(t.is_alive() for t in threads) and time.monotonic() < deadline:
            time.sleep(0.02)
        pool.close()


def _write_report(d: Path, sc, tracks, interrupted: bool):
    """fly.json and fly.html from the journal (every run of this flight): (doc, missed, lost)."""
    import numpy as np

    from ..journal import read_journal
    from ..mavlink.replay import replay
    from ..wind import local_wind_vector

    recs = read_journal(d / JOURNAL)
    rp = replay(recs, tracks, local_wind_vector(sc.mission.wind, sc.frame))
    head = recs[0]
    tol = float(head.get("tolerance") or 1.0)
    doc, missed, lost = _fly_report(tol, float(head["factor"]), d, sc, rp.states, rp.clock, interrupted,
                                    rp.min_pred)
    start = rp.clock.start

    def rel(t):
        return None if start is None else round(t - start, 3)

    doc["journal"] = str(d / JOURNAL)
    doc["runs"] = [{"run": r["run"], "resume_of": r["resume"], "pid": r["pid"], "from_s": rel(r["from_fleet_s"]),
                    "to_s": rel(r["to_fleet_s"]), "end": r["end"]} for r in rp.runs]
    doc["gaps"] = [{"from_s": rel(g["from_fleet_s"]), "to_s": rel(g["to_fleet_s"]), "length_s": g["length_s"]}
                   for g in rp.gaps]
    doc["operator"] = rp.ops
    doc["journal_notes"] = rp.notes
    if any(r["end"] != "done" for r in rp.runs[:-1]) or len(rp.runs) > 1:
        doc["ok"] = doc["ok"] and all(r["end"] == "done" for r in rp.runs[-1:])
    write_atomic(d / "fly.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    if start is not None:
        arrays = {v: np.array(st.flown) for v, st in rp.states.items() if len(st.flown) > 1}
        flown = {v: (a[:, 0] - start, a[:, 1], a[:, 2]) for v, a in arrays.items()}
        errors = {v: r["arrival_error_s"] for v, r in doc["vehicles"].items()}
        write_flown_page(d, sc, flown, errors, "fly.html", "flown")
    return doc, missed, lost


def _print_report(args, out, doc: dict) -> None:
    out.emit_json(doc)
    w = column_width(doc["vehicles"])
    out.text(f"{'vehicle':<{w}} {'required s':>10} {'arrived s':>10} {'error s':>8} {'commands':>8}  state")
    for vid, r in doc["vehicles"].items():
        arr = f"{r['measured_arrival_s']:>10.2f}" if r["measured_arrival_s"] is not None else f"{'-':>10}"
        err = f"{r['arrival_error_s']:>+8.2f}" if r["arrival_error_s"] is not None else f"{'-':>8}"
        out.text(f"{vid:<{w}} {r['required_arrival_s']:>10.2f} {arr} {err} {len(r['commands']):>8}  {r['status']}")
    for g in doc.get("gaps") or ():
        out.text(f"gap in the record: {g['length_s']:.1f} s from mission time {g['from_s']} s (no `fly` running)")
    out.text(f"wrote {Path(doc['dir']) / 'fly.json'}")
    factor = doc["time_factor"]
    for vid, r in doc["vehicles"].items():
        rate = r["clock_rate"]
        if rate is not None and abs(rate / factor - 1.0) > CLOCK_RATE_WARN:
            out.warn(f"{vid}'s clock ran {rate:.3g} times as fast as the host's (--time-factor {factor:g}): "
                     "its times are on its own clock; the live table's mission clock was off by as much")


def _report_only(args, out) -> CommandResult:
    """`fly --report DIR`: fly.json and fly.html rebuilt from DIR/fly.journal."""
    from ..fly import load_tracks
    from ..scenario import load_scenario

    d = Path(args.dir)
    if not (d / JOURNAL).exists():
        raise UsageError(f"{d}: no {JOURNAL} (`fly` writes it while it runs)")
    sc = load_scenario(d / "scenario.geojson")
    tracks = load_tracks(d, sc, json.loads((d / "summary.json").read_text()))
    try:
        doc, missed, lost = _write_report(d, sc, tracks, interrupted=False)
    except ValueError as e:
        raise UsageError(str(e)) from None
    _print_report(args, out, doc)
    return CommandResult.of(doc["ok"], Outcome.LINK if lost else Outcome.INFEASIBLE)


def _fly_inputs(args, out):
    """The plan directory, its scenario and tracks, and the links, every argument checked."""
    from ..fly import load_tracks
    from ..manifest import checked_dir
    from ..scenario import load_scenario

    d = Path(args.dir)
    for name in ("scenario.geojson", "summary.json", "paths.geojson"):
        if not (d / name).exists():
            raise UsageError(f"{d}: no {name} (give a directory written by `gcs-planner plan`)")
    links = links_of(args)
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


PREDICT_EVERY_S = 0.25  # host seconds between predictions of the closest pair (20 s ahead, in 1 s steps)


def _fly_watch(args, out, sc, states: dict, clock, timeout: float, journal, op=None, closest=None) -> None:
    """Watch the followers until every vehicle arrived or is gone (or the timeout): warn about predicted
    conflicts, show the live table; the closest predicted pair is journalled ("pred") as it gets closer."""
    from ..mavlink.follow import DONE_STATES, FollowState, predicted_min_separation

    dsafe = sc.mission.safety_distance_m
    rule = sc.mission.separation_rule
    t_begin = clock.now()
    live = sys.stdout.isatty() and not args.quiet and not args.json
    next_print = 0.0
    warned: set = set()
    journalled = math.inf
    next_pred = 0.0
    done_at = None
    while True:
        time.sleep(0.05)
        _raise_if_signalled()
        now = clock.now()
        if op is not None:
            for line in op.answers():
                out.text(line)
        done = all(((st.status == FollowState.ARRIVED and not st.restore_pending)
                    or st.status in DONE_STATES
                    or (st.status == FollowState.LOST and st.link_lost)) and not st.requests and not st.op_waiting
                   for st in states.values())
        if done and done_at is None:
            done_at = time.monotonic()
            if args.linger > 0:
                out.text(f"every aircraft arrived or is gone: following on for {args.linger:g} s (--linger)")
        elif not done:
            done_at = None
        if (done and time.monotonic() - done_at >= args.linger) or now - t_begin > timeout:
            return
        if time.monotonic() < next_pred:
            continue
        next_pred = time.monotonic() + PREDICT_EVERY_S
        sep, pair = predicted_min_separation(states, rule)
        if closest is not None:
            closest[0] = (sep, pair)
        if sep < journalled - 0.5:
            journalled = sep
            journal.write("pred", sep=sep, pair=list(pair) if pair else None)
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
    w = column_width(states)
    lines = [head, f"{'vehicle':<{w}} {'state':<10} {'to go km':>7} {'err s':>9} {'cmd EAS':>7}"
                   f"{'':<9} {'wind from/m/s':<18} note"]
    lines += [_fly_row(st, start, sc.frame, w) for st in states.values()]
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
           "mission_check": st.mission_check,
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


def _fly_report(tolerance: float, time_factor: float, d: Path, sc, states: dict, clock, interrupted: bool,
                min_pred: list):
    """fly.json's content, and the vehicles that missed their time or lost their link."""
    import numpy as np

    from ..fly import GROUND_ALT_M, measured_distance_3d, measured_separation
    from ..mavlink.follow import FollowState

    start = clock.start
    vehicles, missed, lost = {}, [], []
    for vid, st in states.items():
        rec = vehicles[vid] = _fly_vehicle_record(st, start, sc)
        if st.status == FollowState.ABORTED and rec["arrival_error_s"] is None:  # sent home before its arrival
            missed.append(f"{vid} did not arrive: aborted by the operator")
        elif rec["arrival_error_s"] is not None:
            if abs(rec["arrival_error_s"]) > tolerance:
                missed.append(f"{vid} {rec['arrival_error_s']:+.2f} s")
        elif st.status in (FollowState.LOST, FollowState.FAILED):
            lost.append(f"{vid}: {st.error or st.status}")
        elif st.status == FollowState.MISSED:
            missed.append(f"{vid} missed its target: {st.error}")
        elif st.status == FollowState.HANDED_BACK:
            missed.append(f"{vid} did not arrive: handed back by the operator")
        else:
            missed.append(f"{vid} did not arrive")
    flown = {v: np.array(st.flown) for v, st in states.items() if st.flown}
    arrivals = {v: st.arrival_t for v, st in states.items()}
    rule = sc.mission.separation_rule
    ground = GROUND_ALT_M if any(st.track.from_runway for st in states.values()) else None
    sep, sep_pair, sep_t = measured_separation(flown, arrivals, {v: st.track.target_xy for v, st in states.items()},
                                               rule, ground_below_m=ground)
    d3, d3_pair = measured_distance_3d(flown, arrivals, ground_below_m=ground)
    conflict = None
    if sep is not None and sep < rule.horizontal_m:
        conflict = (f"{sep_pair[0]} and {sep_pair[1]} came {sep:.0f} m apart horizontally with less than the "
                    f"{rule.vertical_m:g} m vertical spacing between them (safety distance {rule.horizontal_m:g} m)")
    doc = {"dir": str(d), "tolerance_s": tolerance, "time_factor": time_factor,
           "clock": {"started_by": clock.started_by or None,
                     "start_unix_s": None if start is None else round(clock.to_unix(start), 3),
                     "zero_unix_s": round(clock.u0, 3)},
           "interrupted": interrupted, "vehicles": vehicles,
           "predicted_min_separation_m": None if not math.isfinite(min_pred[0]) else round(min_pred[0], 1),
           "measured_min_separation_m": None if sep is None else round(sep, 1),
           "measured_min_separation_pair": list(sep_pair) if sep_pair else None,
           "measured_min_separation_at_s": None if sep_t is None or start is None else round(sep_t - start, 2),
           "measured_min_distance_3d_m": None if d3 is None else round(d3, 1),
           "measured_min_distance_3d_pair": list(d3_pair) if d3_pair else None,
           "vertical_spacing_m": rule.vertical_m,
           "shared_target_separation": sc.mission.shared_target_separation,
           "safety_distance_m": sc.mission.safety_distance_m,
           "separation_failure": conflict,
           "ok": not missed and not lost and not interrupted and conflict is None}
    return doc, missed, lost


def register(add) -> None:
    sp = add("fly", "follow a fleet flying its missions and command each aircraft's airspeed so that it arrives "
                    "at its planned time (time-on-target control); writes DIR/fly.json and DIR/fly.html", cmd_fly)
    sp.add_argument("dir", metavar="DIR", help="the plan directory the vehicles are flying")
    add_transport_options(sp, fleet=True, protocol=False)
    sp.add_argument("--start-time", type=float, metavar="UNIX_S",
                    help="the mission clock's start (host clock, Unix seconds); default: the one `start` recorded "
                         "in DIR/start.json for a plan from a runway, else when the first vehicle crosses its "
                         "release line")
    sp.add_argument("--tolerance", type=float, default=1.0, metavar="S",
                    help="allowed arrival error for exit 0 (default 1 s)")
    sp.add_argument("--restore", action="store_true",
                    help="once a vehicle has passed its target, command its planned airspeed again")
    sp.add_argument("--timeout", type=float, metavar="S",
                    help="give up after this long (default: twice the mission time + 600 s)")
    sp.add_argument("--time-factor", type=float, default=1.0, metavar="K",
                    help="the vehicles' clock runs K times the host clock (simulators faster than real time; "
                         "1 for aircraft and SITL at speed-up 1)")
    sp.add_argument("--resume", action="store_true",
                    help="go on with the run DIR/fly.journal shows was killed mid-flight: its mission clock, each "
                         "vehicle's clock (checked against the vehicle's own; a rebooted one is measured again) "
                         "and state; nothing is commanded to a vehicle before its clock is established")
    sp.add_argument("--new", action="store_true",
                    help="begin a new flight record although DIR/fly.journal holds an unfinished run (kept as "
                         "fly.journal.1)")
    sp.add_argument("--report", action="store_true",
                    help="only rebuild DIR/fly.json and DIR/fly.html from DIR/fly.journal; no link is opened")
    sp.add_argument("--serve", metavar="[HOST:]PORT",
                    help="serve the live page (the mission page with the aircraft's live positions, errors, commanded "
                         "airspeeds and the controls) on this port, on loopback unless HOST is given; its address "
                         "with the controls' token is printed on stderr")
    sp.add_argument("--linger", type=float, default=0.0, metavar="S",
                    help="once every aircraft has arrived or is gone, follow (and serve the live page, take the "
                         "operator's controls) for S more host seconds before writing fly.json (default 0)")
