"""The MAVLink side of ``gcs-planner fly``: one thread per vehicle reads its telemetry, tracks its
progress along the plan and commands its airspeed (logic in :mod:`gcs_planner.fly`).

Never uploads, arms or changes modes: it sends heartbeats, asks for telemetry streams
(SET_MESSAGE_INTERVAL), reads AIRSPEED_MIN / AIRSPEED_MAX, and sends MAV_CMD_DO_CHANGE_SPEED.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from .. import control
from ..errors import LinkError
from ..fly import (
    AIRSPEED_RESPONSE_S,
    ARRIVAL_LATERAL_M,
    ARRIVAL_PROGRESS_M,
    GROUND_ALT_M,
    PlannedTrack,
    Progress,
    SpeedCommander,
    WindEstimate,
    lead_progress,
    line_coords,
    wind_from_ned,
    wind_xy_from_message,
)
from ..outcome import Crash
from ..separation import SeparationRule
from .link import Link, autopilot_family, onboard_mission_problem, result_text

MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
REBOOT_DROP_HOST_S = 2.0  # a time_boot this many host seconds (x --time-factor) back: the vehicle rebooted
OP_ACK_TIMEOUT_S = 3.0  # host seconds for the answer to an operator's command
MISSION_CHECK_ATTEMPTS = 3  # downloads of the onboard mission before a vehicle is failed as unreadable
MAV_CMD_SET_MESSAGE_INTERVAL = 511
STREAMS_HZ = {33: 10.0, 74: 4.0, 168: 1.0, 231: 1.0}  # GLOBAL_POSITION_INT, VFR_HUD, WIND (ArduPilot), WIND_COV (PX4)
AIRSPEED_PARAMS = {"AIRSPEED_MIN": "lo", "AIRSPEED_MAX": "hi", "ARSPD_FBW_MIN": "lo", "ARSPD_FBW_MAX": "hi",
                   "FW_AIRSPD_MIN": "lo", "FW_AIRSPD_MAX": "hi"}  # ArduPlane's (new, old names) and PX4's
ACK_TIMEOUT_S = 1.5  # host seconds; an ACK after it is still taken for the last command
# host seconds of a vehicle's first timestamps from which its clock's rate and offset are measured; the
# offset is fixed after them, so that the vehicle's times run on its own clock (VehicleFollower._time)
OFFSET_SETTLE_S = 1.0  # host seconds after the first message before the clock is measured ...
OFFSET_WINDOW_S = 3.0  # ... over this long
# a clock measured again (a vehicle that rebooted): its rate is known by then, only its reading is new, from the
# least delayed timestamp of a short window; every host second without a clock is a second not commanded
REMEASURE_SETTLE_S = 0.2
REMEASURE_WINDOW_S = 0.6
OFFSET_AGREE_S = 0.02  # host seconds: the lines of a window's two halves meet this close (steady_line) ...
OFFSET_WINDOWS = 4  # ... or the clock is measured again over the next window, this many at most
NOMINAL_RATE_TOL = 0.02  # a clock within this of --time-factor runs at it: placed by its least delayed timestamp
RELEASE_LATERAL_M = 500.0
RUN_IN_M = 800.0  # from a runway: a release crossing counts only this close to the end of the departure
AIRBORNE_FRACTION = 0.8  # from a runway: commanded once this high (share of its planned altitude)
MAX_BATCH = 500  # messages read at once from a link that has fallen behind (VehicleFollower._batch)


def clock_line(host: np.ndarray, vehicle: np.ndarray, nominal: float | None = None,
               max_dev: float = 0.25) -> tuple[float, float]:
    """(rate, reading at host 0) of a vehicle clock from timestamps ``vehicle`` received at ``host``.

    A message stamped v arrives after a delay d >= 0, so v = rate (h - d) + reading <= rate h + reading:
    every point lies on or below the clock's line, the least delayed on it. Each edge of the points'
    upper convex hull gives a line above all of them; the estimate is the one closest to all points on
    average (the line above all points with the least mean gap: a linear programme whose optimum is a
    hull edge). Delays only push points down, so stalls barely move it, and it rests on the whole window,
    not on two neighbouring fixes. A least-squares slope did not hold: on the closed-loop test's four
    simulated aircraft at --time-factor 20 (one clock, rate 20) it measured 12.7-21.6 over 3 s and put
    the vehicles seconds apart on the fleet clock. A rate more than ``max_dev`` off ``nominal`` (the
    --time-factor) is not believed: then the nominal rate through the least delayed point."""
    order = np.argsort(host, kind="stable")
    h, v = np.asarray(host, float)[order], np.asarray(vehicle, float)[order]
    hull: list[int] = []
    for i in range(len(h)):  # upper hull, monotone chain
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (h[b] - h[a]) * (v[i] - v[a]) - (v[b] - v[a]) * (h[i] - h[a]) >= 0.0:
                hull.pop()  # b lies on or below the chord a-i
            else:
                break
        hull.append(i)
    rate, reading, best = None, 0.0, math.inf
    hm, vm = float(np.mean(h)), float(np.mean(v))
    for a, b in zip(hull[:-1], hull[1:]):
        if h[b] - h[a] <= 1e-9:
            continue
        r = float((v[b] - v[a]) / (h[b] - h[a]))
        c = float(v[a] - r * h[a])
        gap = r * hm + c - vm  # mean distance of the points below this line
        if gap < best:
            rate, reading, best = r, c, gap
    if rate is None or (nominal is not None and abs(rate / nominal - 1.0) > max_dev):
        rate = float(nominal) if nominal is not None else 0.0
        reading = float(np.max(v - rate * h))
    return rate, reading


def steady_line(host: np.ndarray, vehicle: np.ndarray, nominal: float | None = None,
                agree_s: float = OFFSET_AGREE_S) -> tuple[float, float, bool]:
    """``clock_line`` of a window of timestamps, and whether the clock ran steadily through it: the lines of
    the window's two halves (split at its middle host time) meet there within ``agree_s`` host seconds
    (times the rate) and their rates are within 10 % of each other.

    A clock that lagged through one half and caught up in the other (a simulator short of CPU while `fly`
    starts up) is not steady: the hull edge over the window's mean then joins a lagging point to a
    caught-up one, and its slope, extrapolated to the fleet clock's zero, put the reading seconds off (the
    closed-loop test's model aircraft at --time-factor 20: a 0.3 s lag in the first half gave rate 24 and a
    reading 12 s early, one aircraft commanded at full speed and 6.5 s late). A steady clock at any rate,
    a simulator's own included, passes."""
    h, v = np.asarray(host, float), np.asarray(vehicle, float)
    rate, reading = clock_line(h, v, nominal)
    mid = 0.5 * (float(h.min()) + float(h.max()))
    first = h < mid
    if first.sum() < 5 or (~first).sum() < 5:
        return rate, reading, True  # too few timestamps to tell
    r1, c1 = clock_line(h[first], v[first], nominal)
    r2, c2 = clock_line(h[~first], v[~first], nominal)
    steady = abs((r1 - r2) * mid + c1 - c2) <= agree_s * abs(rate) and abs(r1 - r2) <= 0.1 * abs(rate)
    return rate, reading, steady


class FleetClock:
    """Fleet time in seconds: host monotonic time x ``time_factor`` (1 for real aircraft and SITL at
    speed-up 1). ``start`` is the fleet-clock time at which the mission clock starts."""

    def __init__(self, time_factor: float = 1.0, start_unix: float | None = None, by: str = "--start-time",
                 journal=None) -> None:
        self.factor = float(time_factor)
        self.m0 = time.monotonic()
        self.u0 = time.time()
        self.lock = threading.Lock()
        self.start: float | None = None
        self.started_by = ""
        self.journal = journal  # gets a "clock" record when the mission clock starts
        if start_unix is not None:
            self.start = (float(start_unix) - self.u0) * self.factor
            self.started_by = by
            self._journal_start()

    def _journal_start(self) -> None:
        if self.journal is not None:
            self.journal.write("clock", start_unix=self.to_unix(self.start), by=self.started_by)

    def now(self) -> float:
        return (time.monotonic() - self.m0) * self.factor

    def to_unix(self, t: float) -> float:
        return self.u0 + t / self.factor

    def try_start(self, t: float, by: str) -> None:
        with self.lock:
            if self.start is None:
                self.start, self.started_by = t, by
                self._journal_start()


class FollowState(StrEnum):
    """Where a followed vehicle is: connecting, waiting for its release, released, arrived (or missed its
    target), lost (no telemetry for the heartbeat timeout; may come back) or failed (nothing more is
    commanded to it)."""

    CONNECTING = "connecting"
    WAITING = "waiting"
    RELEASED = "released"
    ARRIVED = "arrived"
    MISSED = "missed"
    LOST = "lost"
    FAILED = "failed"
    ABORTED = "aborted"  # the operator sent it home (RTL): nothing more is commanded to it
    HANDED_BACK = "handed back"  # the operator took it back: its planned airspeed restored, nothing more commanded


OPERATOR_STATES = (FollowState.ABORTED, FollowState.HANDED_BACK)
DONE_STATES = (FollowState.MISSED, FollowState.FAILED, FollowState.ABORTED, FollowState.HANDED_BACK)
# a VehicleFollow's fields journalled on every change ("set" records); those holding fleet-clock times marked
JOURNALLED = frozenset({"status", "error", "release_t", "arrival_t", "mission_check", "sysid", "window_eas",
                        "airspeed_lag_s", "refusals", "link_lost", "cmd_eas", "authority"})
TIME_FIELDS = frozenset({"release_t", "arrival_t"})


@dataclass
class VehicleFollow:
    """Everything the controller knows about one vehicle (read by the display, written by its thread)."""

    vid: str
    url: str
    track: PlannedTrack
    status: FollowState = FollowState.CONNECTING
    crash: Crash | None = None  # the follower thread crashed (a bug): its traceback
    mission_check: str | None = None  # what the check of the onboard mission found (None: not checked)
    error: str = ""
    sysid: int | None = None
    xy: np.ndarray | None = None
    t: float | None = None  # fleet-clock time of the last position
    s: float = 0.0
    gs: float = 0.0
    eas: float | None = None  # the vehicle's airspeed (VFR_HUD)
    release_t: float | None = None
    arrival_t: float | None = None
    predicted_error_s: float | None = None
    authority: str | None = None  # "slowest" / "fastest" when the window is not enough
    cmd_eas: float | None = None
    commands: list = field(default_factory=list)
    refusals: int = 0
    link_lost: int = 0
    samples: int = 0
    airspeed_lag_s: float = 0.0  # the lag the controller allows for (AIRSPEED_RESPONSE_S, by autopilot)
    restore_pending: bool = False  # --restore: the planned airspeed is still to be commanded after the arrival
    flown: list = field(default_factory=list)  # (t, x, y, altitude above home) every 0.25 s of fleet time
    window_eas: tuple[float, float] | None = None
    wind: WindEstimate | None = None
    clock_rate: float | None = None  # vehicle clock seconds per host second, measured
    clock_windows: int = 1  # OFFSET_WINDOW_S windows the clock was measured over (more: it was not steady)
    lead_s: float = 0.0  # from a runway: progress along the planned departure
    alt_m: float | None = None  # altitude above home (GLOBAL_POSITION_INT.relative_alt)
    requests: list = field(default_factory=list)  # operator actions waiting for the follower ("rtl", "hand_back")
    op_results: list = field(default_factory=list)  # their outcomes: {"action", "result", "code"}
    op_waiting: bool = False  # an operator's command sent, its answer not yet in
    mode: str | None = None  # the autopilot's flight mode, from its heartbeat
    journal: object = field(default=None, repr=False, compare=False)  # journal.Journal: every change recorded

    def __setattr__(self, name, value) -> None:
        if name == "status" and self.__dict__.get("status") in OPERATOR_STATES and value not in OPERATOR_STATES:
            return  # the operator's decision stands: a crossing, a lost or regained link does not undo it
        j = self.__dict__.get("journal")
        if j is not None and name in JOURNALLED:
            old = self.__dict__.get(name)
            object.__setattr__(self, name, value)
            if value != old:
                j.write("set", v=self.vid, f=name, val=value.value if isinstance(value, FollowState) else value)
            return
        object.__setattr__(self, name, value)


class VehicleFollower(threading.Thread):
    def __init__(self, st: VehicleFollow, clock: FleetClock, sc, atmosphere, *, sysid: int | None,
                 signing_key: bytes | None, heartbeat_s: float, restore: bool, stop: threading.Event,
                 planned_wind_xy: np.ndarray, open_link=None, expect: list | None = None, journal=None,
                 resume: dict | None = None) -> None:
        super().__init__(daemon=True, name=f"fly-{st.vid}")
        self.journal = journal
        self.resume = resume  # what the journal of a killed run knew of this vehicle (replay.resume_point)
        self.open_link = open_link
        self.expect = expect  # the plan's mission items: checked on board before anything is commanded
        self.st = st
        self.clock = clock
        self.sc = sc
        self.air = atmosphere
        self.want_sysid = sysid
        self.key = signing_key
        self.hb_s = heartbeat_s
        self.restore = restore
        self.stop_ev = stop
        self.tables = control.TrackTables([st.track])  # the decision's form of the track (control.py)
        self.prog = Progress(st.track, tables=self.tables)
        st.wind = WindEstimate(planned_wind_xy)
        tr = st.track
        self.cmdr = SpeedCommander(lo_eas=atmosphere.tas_to_eas(tr.vmin_tas, tr.alt_amsl_m),
                                   hi_eas=atmosphere.tas_to_eas(tr.vmax_tas, tr.alt_amsl_m))
        st.window_eas = (self.cmdr.lo_eas, self.cmdr.hi_eas)
        self.offset: float | None = None  # fleet clock - vehicle clock (smallest seen in OFFSET_WINDOW_S)
        self.first_rx: tuple[float, float] | None = None  # (host monotonic s, vehicle s) of the first timestamp
        self.window: list | None = []  # (host, vehicle) timestamps of the window being measured; None once fixed
        self.prev_rel: tuple[float, float] | None = None
        self.prev_tgt: tuple[float, float] | None = None
        self.line_lateral: float | None = None  # distance from the target where the target line was last crossed
        self.tas: float | None = None
        self.heading: float | None = None
        self.pending: dict | None = None
        self.sent_eas: float | None = None  # the EAS of the last DO_CHANGE_SPEED sent, unrounded
        self.force_next = False
        self.remeasure = False  # its clock is being measured again (after a reboot): a short window
        self.clock_ok = False  # its clock is established (measured, or resumed from the journal and checked)
        self.last_tv: float | None = None  # its last time_boot seconds (one that goes back: it rebooted)
        self.rx_host = 0.0  # host monotonic s when the batch being handled arrived (a command's latency)
        self.next_wind = 0.0
        self.pending_op: dict | None = None
        if resume:
            self._seed(resume)

    def _seed(self, r: dict) -> None:
        """Go on from a killed run: the vehicle's progress and crossings as the journal left them."""
        st, tr = self.st, self.st.track
        self.prog.s = st.s
        self.prog.t = r["t"]
        if r.get("xy") is not None:
            xy = np.asarray(r["xy"], float)
            self.prev_rel = (r["t"], line_coords(xy, tr.release_xy, tr.release_angle)[0])
            if st.release_t is not None:
                self.prev_tgt = (r["t"], line_coords(xy, tr.target_xy, tr.target_angle)[0])
        if st.cmd_eas is not None:
            self.cmdr.last_eas, self.cmdr.last_t = st.cmd_eas, r["t"]

    def _write(self, kind: str, **fields) -> None:
        if self.journal is not None:
            self.journal.write(kind, v=self.st.vid, **fields)
    # ---------------------------------------------------------------- plumbing
    def _send_cmd(self, cmd: int, params: list[float]) -> None:
        self.link.send(mav.MAVLink_command_long_message(self.ts, self.tc, cmd, 0, *params))

    def run(self) -> None:
        st = self.st
        try:
            self.link = (self.open_link(st.vid) if self.open_link is not None
                         else Link(st.url, self.key, dialect="ardupilotmega"))
        except LinkError as e:
            st.status, st.error = FollowState.FAILED, str(e)
            return
        try:
            try:
                hb = self.link.heartbeat(self.hb_s, self.want_sysid)
            except LinkError as e:
                st.status, st.error = FollowState.FAILED, str(e)
                return
            self.ts, self.tc = hb.get_srcSystem(), hb.get_srcComponent()
            st.sysid = self.ts
            st.airspeed_lag_s = AIRSPEED_RESPONSE_S.get(int(hb.autopilot), 0.0)
            if self.expect is not None and not self._holds_the_plan(hb):
                return
            if st.status not in DONE_STATES and st.arrival_t is None:
                st.status = FollowState.RELEASED if st.release_t is not None else FollowState.WAITING
            self._loop()
        except Exception as e:  # noqa: BLE001 - a crashed follower is a failed vehicle, never silence
            st.crash = Crash.of(f"fly {st.vid}", e)
            st.status, st.error = FollowState.FAILED, f"internal error: {st.crash.summary}"
        finally:
            self.link.close()

    def _holds_the_plan(self, hb) -> bool:
        """Whether the vehicle holds the plan's mission; if not, it is failed and never commanded."""
        st = self.st
        for attempt in range(1, MISSION_CHECK_ATTEMPTS + 1):  # a busy link or autopilot: the download again
            try:
                problem = onboard_mission_problem(self.link, self.ts, self.tc, autopilot_family(hb), self.expect)
                break
            except LinkError as e:
                problem = f"its mission could not be read ({e}; {attempt} attempts)"
                if attempt == MISSION_CHECK_ATTEMPTS or self.stop_ev.wait(1.0):
                    break
        st.mission_check = problem or "holds the plan's mission"
        if problem:
            st.status, st.error = FollowState.FAILED, f"not commanded: {problem}"
        return problem is None

    def _loop(self) -> None:
        st = self.st
        for mid, hz in STREAMS_HZ.items():
            self._send_cmd(MAV_CMD_SET_MESSAGE_INTERVAL, [mid, 1e6 / hz, 0, 0, 0, 0, 0])
        for name in AIRSPEED_PARAMS:
            self.link.send(mav.MAVLink_param_request_read_message(self.ts, self.tc, name.encode(), -1))
        gcs_hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        next_hb = 0.0
        last_rx = time.monotonic()
        while not self.stop_ev.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self.link.send(gcs_hb)
                next_hb = now + 1.0
            batch = self._batch()
            self.rx_host = time.monotonic()
            ours = [m for m in batch if m.get_srcSystem() == self.ts]
            if ours:
                last_rx = time.monotonic()
                if st.status == FollowState.LOST:
                    st.status = FollowState.RELEASED if st.release_t is not None else FollowState.WAITING
            # every message in order, but the airspeed decided only on the newest fix of what was waiting: a
            # ground station that fell behind (a busy host, a fleet's worth of links) catches up at once instead
            # of deciding on stale fixes while COMMAND_ACKs wait behind them past their timeout
            newest = max((k for k, m in enumerate(ours) if m.get_type() == "GLOBAL_POSITION_INT"), default=-1)
            for k, m in enumerate(ours):
                self._handle(m, decide=k == newest)
            if time.monotonic() - last_rx > self.hb_s and st.status not in (
                    FollowState.LOST, FollowState.ARRIVED, FollowState.MISSED):
                st.status = FollowState.LOST
                st.link_lost += 1
                st.error = f"no message for {self.hb_s:g} s"
            if self.pending and time.monotonic() - self.pending["host_t"] > ACK_TIMEOUT_S:
                self.pending["result"] = "no ACK"
                self._write("ack", i=self.st.commands.index(self.pending), cmd=MAV_CMD_DO_CHANGE_SPEED,
                            result="no ACK", code=None)
                self.pending = None
                self.cmdr.last_eas = None  # send it again at the next chance
            self._operator()

    def _batch(self) -> list:
        """The next message (waiting up to 50 ms for it) and every one already waiting behind it."""
        m = self.link.recv(0.05)
        batch = []
        while m is not None:
            batch.append(m)
            if len(batch) >= MAX_BATCH:
                break
            m = self.link.poll()
        return batch

    # ---------------------------------------------------------------- messages
    def _handle(self, m, decide: bool = True) -> None:
        t = m.get_type()
        st = self.st
        if t == "GLOBAL_POSITION_INT":
            self._position(m, decide)
        elif t == "VFR_HUD":
            st.eas = float(m.airspeed)
            self.tas = self.air.eas_to_tas(float(m.airspeed), self.st.track.alt_amsl_m) if m.airspeed > 0 else None
        elif t == "WIND":
            st.wind.from_wind_message(wind_xy_from_message(m.direction, m.speed, self.sc.frame))
        elif t == "WIND_COV":  # PX4's estimate
            w = wind_from_ned(float(m.wind_x), float(m.wind_y))
            if w is not None:
                st.wind.from_wind_message(wind_xy_from_message(*w, self.sc.frame))
        elif t == "COMMAND_ACK" and self.pending_op is not None and int(m.command) == self.pending_op["cmd"]:
            self._op_done(result_text(int(m.result)), int(m.result))
        elif t == "COMMAND_ACK" and int(m.command) == MAV_CMD_DO_CHANGE_SPEED:
            rec, late = self.pending, self.pending is None
            if late:  # after ACK_TIMEOUT_S (a busy link or ground station): it answers the last command, if
                # that one was given up on and nothing has been sent since
                rec = st.commands[-1] if st.commands and st.commands[-1]["result"] == "no ACK" else None
            if rec is not None:
                code = int(m.result)
                rec["result"], rec["result_code"] = result_text(code), code
                if late:
                    rec["late"] = True
                self._write("ack", i=st.commands.index(rec), cmd=MAV_CMD_DO_CHANGE_SPEED, result=rec["result"],
                            code=code, late=late)
                if code != 0:
                    st.refusals += 1
                    st.error = f"DO_CHANGE_SPEED {rec['eas_mps']:.2f} m/s refused: {result_text(code)} ({code})"
                    self.cmdr.last_eas = None
                else:  # the vehicle flies that speed: the exact one sent (the record's is rounded, and a
                    # window end compared against its rounding would be sent again every interval)
                    st.cmd_eas = self.cmdr.last_eas = self.sent_eas if self.sent_eas is not None else rec["eas_mps"]
                self.pending = None
        elif t == "HEARTBEAT" and m.get_srcComponent() == self.tc:
            mode = mode_name(m)
            if mode != st.mode:
                st.mode = mode
                self._write("mode", mode=mode)
        elif t == "PARAM_VALUE":
            name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
            side = AIRSPEED_PARAMS.get(name)
            if side and m.param_value > 0:
                try:
                    self.cmdr.narrow(float(m.param_value) if side == "lo" else None,
                                     float(m.param_value) if side == "hi" else None)
                    st.window_eas = (self.cmdr.lo_eas, self.cmdr.hi_eas)
                except ValueError as e:
                    st.status, st.error = FollowState.FAILED, str(e)  # nothing will be commanded to this vehicle

    def _time(self, boot_ms: int) -> float:
        """A telemetry timestamp on the fleet clock: the vehicle's own clock, counted from its reading at the
        instant `fly` started (the fleet clock's zero, the same instant for every vehicle).

        That reading comes from OFFSET_WINDOW_S host seconds of timestamps, starting OFFSET_SETTLE_S after
        the first: the clock's line (rate in vehicle seconds per host second, reading) is ``clock_line``'s
        upper envelope of them. Until then, the smallest (fleet clock - vehicle clock) seen stands in,
        and it stays when the line's rate is within NOMINAL_RATE_TOL of --time-factor: such a clock is
        placed by its least delayed timestamp, which a window that caught a simulator lagging throughout
        cannot tilt or lower. A window whose clock was not steady (``steady_line``: its two halves
        disagree) is measured again over the next one, on new timestamps, up to OFFSET_WINDOWS; after
        that the smallest offset stays too. After it the offset is fixed: a vehicle whose clock runs at another rate
        than ``--time-factor`` (a simulator slower than its speed-up; every SITL instance keeps its own
        clock) keeps its own clock, on which its flight is consistent; the rate is recorded."""
        tv = boot_ms / 1000.0
        host = time.monotonic()
        if self.last_tv is not None and tv < self.last_tv - REBOOT_DROP_HOST_S * self.clock.factor:
            self._rebooted(self.last_tv, tv)
        self.last_tv = tv
        if self.resume is not None:
            self._resume_clock(tv)
        if self.first_rx is None:
            self.first_rx = (host, tv)
        if self.window is not None:
            settle, window = (REMEASURE_SETTLE_S, REMEASURE_WINDOW_S) if self.remeasure else (OFFSET_SETTLE_S,
                                                                                            OFFSET_WINDOW_S)
            if host - self.first_rx[0] > settle:  # not the first messages: often read late
                self.window.append((host, tv))
            off = self.clock.now() - tv
            if self.offset is None or off < self.offset:
                self.offset = off
            if host - self.first_rx[0] > settle + self.st.clock_windows * window:
                self._fix_offset()
        if host - self.first_rx[0] > 1.0:
            self.st.clock_rate = (tv - self.first_rx[1]) / (host - self.first_rx[0])
        return tv + self.offset

    def _fix_offset(self) -> None:
        self._measure_offset()
        if self.window is None:  # established: commands may follow
            self.clock_ok = True
            self._write("vclock", off=self.offset, rate=self.st.clock_rate, windows=self.st.clock_windows)

    def _measure_offset(self) -> None:
        a = np.array(self.window)
        if len(a) < 5 or a[-1, 0] - a[0, 0] < 1.0:
            self.window = None
            return  # too few timestamps for a rate: keep the smallest offset
        h = a[:, 0] - self.clock.m0
        rate, reading, steady = steady_line(h, a[:, 1], nominal=self.clock.factor)
        if abs(rate / self.clock.factor - 1.0) <= NOMINAL_RATE_TOL:
            # it runs at --time-factor: the least delayed timestamp seen so far (the offset standing in)
            # places it better than a line whose window may have caught the clock lagging throughout
            self.window = None
            return
        if not steady and self.st.clock_windows < OFFSET_WINDOWS:
            self.st.clock_windows += 1  # measure again over the next window, on new timestamps only
            self.window = []
            return
        self.window = None
        if steady:  # a clock of its own rate: its reading at the fleet clock's zero -> 0
            self.offset = -reading

    def _rebooted(self, before: float, after: float) -> None:
        """Its time_boot went back: it rebooted. Nothing is commanded until its clock is measured again."""
        self._write("reboot", tv_before=before, tv_after=after)
        self.st.error = f"rebooted (its clock went from {before:.1f} s back to {after:.1f} s): clock measured again"
        self.first_rx, self.window, self.offset, self.clock_ok = None, [], None, False
        self.st.clock_windows = 1
        self.remeasure = True

    def _resume_clock(self, tv: float) -> None:
        """The first timestamp after a resume: the journal's clock of this vehicle holds if its time_boot has run
        on since the journal's last fix as its clock runs (same boot); otherwise it rebooted in between and
        its clock is measured afresh."""
        r, self.resume = self.resume, None
        if r.get("off") is None or r.get("tv") is None:
            return  # the killed run had not established it: measured as in any run
        gap_host = max(time.time() - r["u"], 0.0)
        rate = r.get("rate") or self.clock.factor
        expected = r["tv"] + gap_host * rate
        if abs(tv - expected) <= 0.5 * self.clock.factor + 0.02 * gap_host * rate:
            self.offset, self.window, self.first_rx = r["off"], None, (time.monotonic(), tv)
            self.clock_ok = True
            self._write("vclock", off=self.offset, rate=rate, windows=self.st.clock_windows, resumed=True)
        else:
            self._rebooted(r["tv"], tv)
            self._write("note", text=f"its clock read {tv:.1f} s where the journal's clock expects {expected:.1f} s")

    def _position(self, m, decide: bool = True) -> None:
        st = self.st
        tr = st.track
        t = self._time(int(m.time_boot_ms))
        lat, lon = m.lat / 1e7, m.lon / 1e7
        x, y = self.sc.frame.to_xy(lon, lat)
        xy = np.array([float(x), float(y)])
        vg = np.array([m.vy / 100.0, m.vx / 100.0])  # east, north
        st.gs = float(np.hypot(*vg))
        st.samples += 1
        if self.tas is not None and m.hdg != 65535:
            ang = float(self.sc.frame.heading_to_angle(lon, lat, m.hdg / 100.0))
            st.wind.from_velocity(vg, self.tas, ang, t)
        if getattr(m, "relative_alt", None) is not None:
            st.alt_m = m.relative_alt / 1000.0
        if tr.from_runway and st.release_t is None:
            st.lead_s = lead_progress(tr, xy, st.lead_s)
        # release crossing: the line through the release point across the release heading (from a runway only
        # on the departure's run-in: its turns may cross that line before)
        if st.release_t is None:
            rel = line_coords(xy, tr.release_xy, tr.release_angle)
            st.release_t = _crossing(self.prev_rel, t, rel, RELEASE_LATERAL_M)
            if st.release_t is not None and tr.from_runway and st.lead_s < tr.lead_s[-1] - RUN_IN_M:
                st.release_t = None
            if st.release_t is not None:
                st.status = FollowState.RELEASED
                if not tr.from_runway:  # from a runway the take-off schedule's clock (start.json) is the mission's
                    self.clock.try_start(st.release_t, f"release of {st.vid}")
                self.force_next = True  # the mission's own DO_CHANGE_SPEED has just run: command again
            self.prev_rel = (t, rel[0])
        if st.release_t is not None:
            self.prog.update(xy, t, float(control.max_ground_speed(tr.vmax_tas, st.wind.w)))
            st.s = self.prog.s
        st.xy, st.t = xy, t
        if self.journal is not None:
            self._write("fix", t=t, tv=m.time_boot_ms / 1000.0, x=float(xy[0]), y=float(xy[1]), z=st.alt_m,
                        s=st.s, gs=st.gs, eas=st.eas, ok=self.clock_ok)
            if t >= self.next_wind:
                self.next_wind = t + 5.0
                self._write("wind", t=t, w=[float(st.wind.w[0]), float(st.wind.w[1])], src=st.wind.source)
        if not st.flown or t - st.flown[-1][0] >= 0.25:
            st.flown.append((t, float(xy[0]), float(xy[1]), float(getattr(m, "relative_alt", math.nan)) / 1000.0))
        # arrival: the target line crossed, the fix after it near the end of the path. The fix before it is
        # whichever came last, however far back: a starved ground station or a lossy link can leave seconds
        # between fixes, and one from before the last ARRIVAL_PROGRESS_M must still count (PX4 SITL, CI)
        # (not for an aircraft the operator sent home: a crossing after that is no arrival)
        if st.release_t is not None and st.arrival_t is None and st.status != FollowState.ABORTED:
            tg = line_coords(xy, tr.target_xy, tr.target_angle)
            if self.prev_tgt is not None and self.prev_tgt[1] < 0 <= tg[0]:
                self.line_lateral = abs(tg[1])  # crossed the target line (anywhere): this far from the target
            if st.s >= tr.length_m - ARRIVAL_PROGRESS_M:
                st.arrival_t = _crossing(self.prev_tgt, t, tg, ARRIVAL_LATERAL_M)
            operator = st.status in (FollowState.ABORTED, FollowState.HANDED_BACK)  # measured, its state kept
            if st.arrival_t is not None and not operator:
                st.status = FollowState.ARRIVED
                st.restore_pending = self.restore
            elif st.arrival_t is None and not operator and st.s >= tr.length_m - 1.0 and tg[0] > ARRIVAL_PROGRESS_M:
                # at the end of its path and well past the target line, never across it near the target:
                # it missed (commanding it on towards a time it can no longer make would only push it on)
                st.status = FollowState.MISSED
                st.error = ("passed the end of its path without crossing its target line" if self.line_lateral is None
                            else f"crossed its target line {self.line_lateral:.0f} m from the target (an arrival "
                                 f"counts within {ARRIVAL_LATERAL_M:g} m)")
            self.prev_tgt = (t, tg[0])
        if st.arrival_t is None and st.status != FollowState.MISSED:
            if decide:
                self._control(t, xy)
                if self.journal is not None and self.clock_ok and self.clock.start is not None:
                    self._write("decided", t=t, lat_ms=(time.monotonic() - self.rx_host) * 1000.0)
        elif st.restore_pending and self.pending is None and t - self.cmdr.last_t >= self.cmdr.min_interval_s:
            st.restore_pending = False  # once, and no sooner than the command interval allows
            self.cmdr.last_t = t
            self._command(t, tr.planned_eas, note="restore")

    # ---------------------------------------------------------------- control
    def _control(self, t: float, xy: np.ndarray) -> None:
        st = self.st
        tr = st.track
        start = self.clock.start
        if start is None or not self.clock_ok or st.status in DONE_STATES:
            return
        t_req = start + tr.required_s
        released = st.release_t is not None
        if tr.from_runway and not released and (st.alt_m is None or st.alt_m < AIRBORNE_FRACTION * tr.base_alt_m):
            return  # on the runway or climbing out: the take-off is the autopilot's
        cur_eas = st.cmd_eas if st.cmd_eas is not None else tr.planned_eas
        cur_tas = self.air.eas_to_tas(cur_eas, tr.alt_amsl_m)
        lo = self.air.eas_to_tas(self.cmdr.lo_eas, tr.alt_amsl_m)
        hi = self.air.eas_to_tas(self.cmdr.hi_eas, tr.alt_amsl_m)
        one = np.zeros(1, int)
        va, side, rem, air = control.decide(
            self.tables, one, np.array([t - start]), np.array([st.s]), xy[None, :], np.array([released]),
            np.asarray(st.wind.w, float)[None, :], np.array([st.lead_s]), np.array([t_req - t]), np.array([lo]),
            np.array([hi]), np.array([math.nan if self.tas is None else self.tas]), np.array([st.airspeed_lag_s]))
        st.predicted_error_s = t + float(air.time(rem, np.array([cur_tas]))[0]) - t_req
        va = float(va[0])
        # the window is short of what the arrival itself needs
        st.authority = {control.FASTEST: "fastest", control.SLOWEST: "slowest"}.get(int(side[0]))
        if self.pending is not None:
            return
        eas = self.air.tas_to_eas(va, tr.alt_amsl_m)
        cmd = self.cmdr.decide(t, eas, force=self.force_next)
        if cmd is not None:
            self.force_next = False
            self._command(t, cmd)

    def _command(self, t: float, eas: float, note: str = "") -> None:
        tas = self.air.eas_to_tas(eas, self.st.track.alt_amsl_m)
        rec = {"t_s": t, "eas_mps": round(eas, 3), "tas_mps": round(tas, 3), "result": "sent",
               "host_t": time.monotonic()}
        if note:
            rec["note"] = note
        self.st.commands.append(rec)
        self.pending, self.sent_eas = rec, float(eas)
        self._send_cmd(MAV_CMD_DO_CHANGE_SPEED, [0.0, float(eas), -1.0, 0.0, 0.0, 0.0, 0.0])
        self._write("cmd", i=len(self.st.commands) - 1, t=t, cmd=MAV_CMD_DO_CHANGE_SPEED, eas=rec["eas_mps"],
                    tas=rec["tas_mps"], note=note or None, lat_ms=(rec["host_t"] - self.rx_host) * 1000.0)

    # ---------------------------------------------------------------- the operator
    def _operator(self) -> None:
        """An operator's action waiting for this vehicle: "rtl" (MAV_CMD_NAV_RETURN_TO_LAUNCH: it flies home and
        nothing more is commanded) or "hand_back" (its planned airspeed commanded once, then nothing more)."""
        st = self.st
        if self.pending_op is not None:
            if time.monotonic() - self.pending_op["host_t"] > OP_ACK_TIMEOUT_S:
                self._op_done("no ACK", None)
            return
        if not st.requests or not hasattr(self, "ts"):
            return
        action = st.requests.pop(0)
        st.op_waiting = True
        if action == "rtl":
            st.status = FollowState.ABORTED
            self.pending_op = {"action": action, "cmd": MAV_CMD_NAV_RETURN_TO_LAUNCH, "host_t": time.monotonic()}
            self._send_cmd(MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0] * 7)
        elif action == "hand_back":
            st.status = FollowState.HANDED_BACK
            self.pending_op = {"action": action, "cmd": MAV_CMD_DO_CHANGE_SPEED, "host_t": time.monotonic()}
            self.pending = None
            self._send_cmd(MAV_CMD_DO_CHANGE_SPEED, [0.0, float(st.track.planned_eas), -1.0, 0.0, 0.0, 0.0, 0.0])
        self._write("op_sent", action=action, cmd=self.pending_op["cmd"] if self.pending_op else None)

    def _op_done(self, result: str, code: int | None) -> None:
        op, self.pending_op = self.pending_op, None
        self.st.op_waiting = False
        self.st.op_results.append({"action": op["action"], "result": result, "code": code})
        self._write("op_ack", action=op["action"], result=result, code=code)


def resumed_status(st: VehicleFollow) -> FollowState:
    """Where a vehicle of a killed run stands when `fly --resume` reconnects: the operator's decisions and a
    missed target stay; otherwise arrived, released or waiting, by the crossings the journal holds (a link
    or vehicle that had failed is tried again)."""
    if st.status in (FollowState.ABORTED, FollowState.HANDED_BACK, FollowState.MISSED):
        return st.status
    if st.arrival_t is not None:
        return FollowState.ARRIVED
    return FollowState.CONNECTING


def mode_name(hb) -> str:
    """The flight mode a HEARTBEAT reports, by its autopilot's names (ArduPilot's custom modes, PX4's)."""
    from pymavlink import mavutil

    return mavutil.mode_string_v10(hb)


def _crossing(prev: tuple[float, float] | None, t: float, now: tuple[float, float], max_lateral_m: float
              ) -> float | None:
    """The time a track crossed a line between the previous fix ``prev`` (t, along) and this one (along,
    lateral), interpolated; None if it did not cross (forwards, within ``max_lateral_m``)."""
    if prev is None or not prev[1] < 0 <= now[0] or abs(now[1]) >= max_lateral_m:
        return None
    f = -prev[1] / (now[0] - prev[1])
    return prev[0] + f * (t - prev[0])


def follower_threads(states: dict[str, VehicleFollow], clock: FleetClock, sc, *, sysids: dict[str, int],
                     signing_key: bytes | None, heartbeat_s: float, restore: bool, stop: threading.Event,
                     planned_wind_xy, open_link=None, expect: dict | None = None, journal=None,
                     resume: dict | None = None) -> list[VehicleFollower]:
    """One follower per vehicle; ``expect`` (vehicle -> the plan's items): each checks its vehicle holds them
    before it commands anything. ``journal``: every fix, command and change recorded; ``resume`` (vehicle ->
    replay.resume_point): go on from where a killed run's journal left each vehicle."""
    return [VehicleFollower(st, clock, sc, sc.mission.atmosphere, sysid=sysids.get(vid), signing_key=signing_key,
                            heartbeat_s=heartbeat_s, restore=restore, stop=stop, planned_wind_xy=planned_wind_xy,
                            open_link=open_link, expect=None if expect is None else expect.get(vid),
                            journal=journal, resume=(resume or {}).get(vid))
            for vid, st in states.items()]


def predicted_min_separation(states: dict[str, VehicleFollow], rule: SeparationRule, horizon_s: float = 20.0,
                             dt: float = 1.0) -> tuple[float, tuple[str, str] | None]:
    """Closest horizontal approach of every pair over the next ``horizon_s`` that ``rule`` does not call
    separated otherwise, each vehicle moving along its remaining planned path at its current ground speed
    and at the plan's altitude there (a layer over a shared target held)."""
    fut, alt = {}, {}
    for vid, st in states.items():
        if st.xy is None or st.status in (FollowState.ARRIVED, FollowState.MISSED, FollowState.FAILED):
            continue
        tr = st.track
        taus = np.arange(0.0, horizon_s + 1e-9, dt)
        if tr.from_runway and st.release_t is None:  # on the departure (on the runway: not counted)
            if st.alt_m is None or st.alt_m < GROUND_ALT_M:
                continue
            s = np.minimum(st.lead_s + taus * st.gs, tr.lead_s[-1])
            p = np.column_stack([np.interp(s, tr.lead_s, tr.lead_xy[:, 0]), np.interp(s, tr.lead_s, tr.lead_xy[:, 1])])
            z = np.full(len(taus), float(st.alt_m))
        elif st.release_t is None:
            d = tr.release_xy - st.xy
            dist = float(np.hypot(*d))
            u = d / max(dist, 1e-9)
            along = np.minimum(taus * st.gs, dist)
            p = st.xy + along[:, None] * u
            z = np.full(len(taus), tr.altitude_at(0.0))
        else:
            s = np.minimum(st.s + taus * st.gs, tr.length_m)
            p = np.column_stack([np.interp(s, tr.s, tr.xy[:, 0]), np.interp(s, tr.s, tr.xy[:, 1])])
            z = tr.altitude_at(s)
        fut[vid], alt[vid] = p, z
    best, pair = math.inf, None
    ids = list(fut)
    if len(ids) < 2:
        return best, pair
    # every pair's closest approach at once; the rule's exemptions (which only ever lengthen a distance) are
    # applied pair by pair in order of that raw distance, until the next raw one is no closer than the best:
    # a fleet of 24 took 24 ms a call pair by pair, most of `fly`'s CPU
    P = np.stack([fut[v] for v in ids])  # (n, T, 2)
    raw = np.hypot(P[:, None, :, 0] - P[None, :, :, 0], P[:, None, :, 1] - P[None, :, :, 1])  # (n, n, T)
    ia, ib = np.triu_indices(len(ids), 1)
    dmin = raw[ia, ib].min(axis=1)
    for k in np.argsort(dmin, kind="stable"):
        if dmin[k] >= best:
            break
        a, b = ids[ia[k]], ids[ib[k]]
        d = raw[ia[k], ib[k]]
        ex = rule.exemption(fut[a], fut[b], states[a].track.target_xy, states[b].track.target_xy, alt[a], alt[b])
        if ex is not None:
            d = np.where(ex, np.inf, d)
        m = float(d.min())
        if m < best:
            best, pair = m, (a, b)
    return best, pair
