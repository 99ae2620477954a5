"""Fly a planned mission directory in PX4 SITL (SIH airplane), one instance per vehicle, and measure it.

The counterpart of sitl_flight.py for PX4. Every SIH instance starts at the same point (its SIH_LOC_*
default), so each aircraft takes off there, flies to a point ``lead_m`` behind its release point on
the release line, runs in along the release heading at the plan's speed, then flies the plan's own
items (uploaded with the project's client and read back). All are armed, then started together with
MAV_CMD_MISSION_START. Telemetry (GLOBAL_POSITION_INT, VFR_HUD) comes from each instance's onboard
MAVLink link (127.0.0.1:14580 + N), beside the ground-station link the commands use; times are the
vehicle's own ``time_boot_ms`` (lockstep simulation: ``speedup`` does not change them).

The SIH airplane as PX4 ships it (6 N of thrust, FW_AIRSPD_MAX 20) tops out near 14 m/s; for 25 m/s
plans it flies with SIH_T_MAX 20 and the airspeed limits raised (PX4_PARAMS). The measurement (release
and target crossings on the vehicle clock, cross-track, aligned separation) is sitl_flight.measure.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gcs_planner.geodesy import GEOD
from gcs_planner.items import MissionItem
from gcs_planner.mavlink.files import read_plan
from gcs_planner.mavlink.follow import clock_line
from gcs_planner.mavlink.link import Link, fleet_upload
from gcs_planner.mavlink.protocol import ProtocolConfig
from gcs_planner.scenario import load_scenario
from gcs_planner.sim.flight import planned_paths_of

from .conftest import free_udp_port
from .px4 import SITL_ONBOARD_STREAMS, PX4Fleet, get_params, quiet_streams, set_params
from .sitl_flight import _aligned_separation, _arrival, _msg_interval, measure, start_all, wait_for_arrivals

PX4_HOME = (8.545594, 47.397742, 489.0)  # lon, lat, m AMSL: where every SIH instance starts
PX4_PARAMS: dict[str, int | float] = {
    "MIS_TKO_LAND_REQ": 0,  # missions end in an exit leg, not a landing
    "SIH_T_MAX": 20.0,  # N; 6 as shipped cannot hold 25 m/s
    "FW_AIRSPD_MAX": 32.0,
    "FW_AIRSPD_TRIM": 25.0,
    "FW_AIRSPD_MIN": 12.0,
}
PATH_PARAMS = ["NAV_ACC_RAD", "NPFG_PERIOD", "NPFG_DAMPING", "FW_R_LIM", "FW_AIRSPD_TRIM"]  # recorded with each flight
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
GLOBAL_POSITION_INT_ID = 33
VFR_HUD_ID = 74
MISSION_CURRENT_ID = 42


def px4_flown_mission(items: list[MissionItem], release: tuple[float, float], heading_deg: float, alt_m: float,
                      lead_m: float, lead_in_m: float, start: tuple[float, float] = PX4_HOME[:2]) -> list[MissionItem]:
    """Take-off from ``start`` (the SIH airplane starts heading north and climbs straight ahead, towards
    a point 800 m north), the plan's speed, a waypoint COMMON_POINT_M north of the start point (for a
    common start, the same for every aircraft), an entry waypoint beside the release line
    (``run_in_entry``), two lead-in waypoints on the line (``lead_m`` and ``lead_in_m`` before the
    release point), then the plan's items."""
    speed = next(it for it in items if it.command == 178)
    near = GEOD.fwd(release[0], release[1], heading_deg + 180.0, lead_in_m)
    far = GEOD.fwd(release[0], release[1], heading_deg + 180.0, lead_m)
    common = top_of(start)
    entry, _ = run_in_entry(far[:2], heading_deg, common)
    # PX4 stores NAV_TAKEOFF's param1 (pitch) as 0 for fixed-wing: send 0 so the read-back compares equal
    tko = GEOD.fwd(start[0], start[1], 0.0, 800.0)
    return [MissionItem(command=MAV_CMD_NAV_TAKEOFF, frame=3, param1=0.0, z=alt_m, x=float(tko[1]), y=float(tko[0])),
            speed, *[MissionItem(command=16, frame=3, x=float(p[1]), y=float(p[0]), z=alt_m)
                     for p in (common, entry, far, near)], *items]


def top_of(start: tuple[float, float]) -> tuple[float, float]:
    """The first waypoint after the take-off from ``start`` (lon, lat): COMMON_POINT_M north of it."""
    lon, lat, _ = GEOD.fwd(start[0], start[1], 0.0, COMMON_POINT_M)
    return float(lon), float(lat)


def run_in_entry(far: tuple[float, float], heading_deg: float,
                 top: tuple[float, float] | None = None) -> tuple[tuple[float, float], float]:
    """The waypoint from which an aircraft coming from ``top`` (its first waypoint after the take-off; by
    default the common one, COMMON_POINT_M north of SIH's start point) joins its release line at ``far``
    (lon, lat) square to it, and the length of that run-in from ``top`` to ``far``. It lies beside
    ``far`` on ``top``'s side of the line, half its distance from the line (300-800 m): the turns are
    then at most about 90 deg, not a turn back along the line."""
    top = top_of(PX4_HOME[:2]) if top is None else top
    az, _, dist = GEOD.inv(far[0], far[1], top[0], top[1])
    rel = (az - heading_deg + 180.0) % 360.0 - 180.0  # > 0: the top is right of the line
    off = float(np.clip(dist * abs(np.sin(np.radians(rel))) / 2.0, 300.0, 800.0))
    lon, lat, _ = GEOD.fwd(far[0], far[1], heading_deg + (90.0 if rel >= 0 else -90.0), off)
    return (float(lon), float(lat)), float(GEOD.inv(top[0], top[1], lon, lat)[2]) + off


OWN_START_SIDE_M = 1600.0  # own starts: the first waypoint this far beside the run-in's start on the release line


def own_start(release: tuple[float, float], heading_deg: float, lead_m: float) -> tuple[float, float]:
    """A start point (lon, lat) of one aircraft's own, so that it flies a short run-in: its first waypoint
    (COMMON_POINT_M north of it) lies OWN_START_SIDE_M square beside the point ``lead_m`` behind the
    release point on the release line, on the side from which the way from that waypoint to the line
    turns least away from north (the take-off heading). Every aircraft's run-in then has the same shape
    (``run_in_entry``: entry 800 m from the line), and all are as long: 4.6 km from the start to the
    release for 1.5 km of lead, where uav25's from SIH's one start point are 8.9 km."""
    far = GEOD.fwd(release[0], release[1], heading_deg + 180.0, lead_m)[:2]

    def turn(side: float) -> float:  # from north to the way from the waypoint to the line, deg
        return abs((heading_deg + side + 180.0 + 180.0) % 360.0 - 180.0)

    side = min((90.0, -90.0), key=turn)
    top = GEOD.fwd(far[0], far[1], heading_deg + side, OWN_START_SIDE_M)
    lon, lat, _ = GEOD.fwd(top[0], top[1], 180.0, COMMON_POINT_M)
    return float(lon), float(lat)


# every aircraft's first waypoint after the take-off, straight ahead (north) of the common start point.
# The SIH airplane starts heading north; some instances climb straight ahead for ~500 m, others turn
# towards the next waypoint soon after lift-off (measured: a 27 s earlier release from that alone), so
# the run-ins are made equal from a point every one of them flies over.
COMMON_POINT_M = 1500.0


def planned_tas(sc, summary: dict) -> dict[str, float]:
    """Every vehicle's planned true airspeed (its commanded EAS at its altitude)."""
    air = sc.mission.atmosphere
    return {v.id: air.eas_to_tas(float(summary["vehicles"][v.id]["commanded_speed_mps"]),
                                 sc.mission.home_alt_amsl_m + v.altitude_m) for v in sc.vehicles}


def equal_run_ins(sc, summary: dict, lead_m: float, lead_in_m: float,
                  starts: dict[str, tuple[float, float]] | None = None) -> dict[str, float]:
    """Run-in lengths (distance of the first lead-in waypoint behind the release point) with which every
    vehicle flies the same distance from the common waypoint (COMMON_POINT_M north of the common
    start) to its release point: over the entry waypoint (``run_in_entry``) to the first lead-in
    waypoint, then along the release line. Every instance takes off from the same point, so with
    equal run-ins the vehicles whose release points are farther away are released tens of seconds late
    (measured: 49 and 92 s on uav25). The stagger is RunInPacer's; the releases are measured, not
    assumed (``measure_common``). ``starts``: each vehicle's start point, its first waypoint
    COMMON_POINT_M north of it (default: SIH's one start point for all)."""
    from scipy.optimize import brentq

    tas = planned_tas(sc, summary)

    def run_in_s(v, lead: float) -> float:
        far = GEOD.fwd(v.lon_deg, v.lat_deg, v.heading_deg + 180.0, lead)[:2]
        top = None if starts is None else top_of(starts[v.id])
        return (run_in_entry(far, v.heading_deg, top)[1] + lead) / tas[v.id]

    goal = max(run_in_s(v, lead_m) for v in sc.vehicles)
    lo = min(lead_in_m + 500.0, lead_m)
    out = {}
    for v in sc.vehicles:
        if abs(run_in_s(v, lo) - goal) < 1e-6:  # the vehicle that sets the goal, at the shortest run-in
            out[v.id] = lo
            continue
        if run_in_s(v, lo) > goal:
            raise ValueError(f"{v.id}: its run-in would be shorter than {lo:g} m")
        out[v.id] = float(brentq(lambda x, v=v: run_in_s(v, x) - goal, lo, 200_000.0, xtol=0.1))
    return out


class RunInPacer:
    """Paces the run-ins so that the releases come ``stagger_s`` apart as designed (a harness's job: the
    aircraft are not released yet and `gcs-planner fly` has not started its clock).

    Every instance takes off from the same point (or from its own, of the same shape: ``own_start``) and
    flies the same kind of route, yet their releases
    came up to 19 s apart with equal run-ins (measured, from take-offs and turns). So once every
    aircraft is past the common waypoint, the pacer sets one goal on the fleet clock for reaching the
    last run-in waypoint ("near", ``lead_in_m`` before the release on the release line), that the
    slowest can make at the plan's speed, and commands each aircraft's airspeed (DO_CHANGE_SPEED on
    its onboard link, every ``period_s`` host seconds) so that it gets there at the goal plus its
    stagger: the remaining route length over the remaining time, within ``ratio`` of the plan's
    speed. At "near" it commands the plan's speed again; the straight ``lead_in_m`` to the release
    are flown as planned. ``report`` has what happened."""

    def __init__(self, sc, summary: dict, routes: dict[str, list], speed_items: dict, stagger_s: dict[str, float],
                 samples: dict[str, list], current: dict[str, int], epochs: dict[str, float], links: dict,
                 sysids: dict[str, int], period_s: float = 0.5, ratio: tuple[float, float] = (0.75, 1.2)) -> None:
        self.frame, self.samples, self.epochs, self.links, self.sysids = sc.frame, samples, epochs, links, sysids
        self.current = current
        self.items, self.stagger = speed_items, {vid: float(stagger_s.get(vid, 0.0)) for vid in routes}
        self.period_s, self.ratio = period_s, ratio
        self.tas = planned_tas(sc, summary)
        self.wps = {vid: np.array([self.frame.to_xy(lon, lat) for lon, lat in r], dtype=float)
                    for vid, r in routes.items()}
        self.goal: float | None = None
        self.report: dict = {"goal_s": None, "vehicles": {vid: {"commands": 0, "ratios": [], "near_error_s": None,
                                                                 "trace": []} for vid in routes}}

    def _next(self, vid: str) -> int | None:
        """Index into the route of the waypoint the vehicle flies to, from its MISSION_CURRENT (mission
        items: take-off, speed, common, entry, far, near, then the plan's)."""
        seq = self.current.get(vid)
        return None if seq is None else (0 if seq <= 1 else min(seq - 1, len(self.wps[vid])))

    def _state(self, vid: str) -> tuple[float, float] | None:
        """(fleet-clock time, remaining route length to "near") of the latest fix: to the waypoint the
        autopilot flies to, then along the legs after it (the autopilot's turns cut the corners, so this
        is a little long; the pacing closes on it)."""
        j = self._next(vid)
        if not self.samples[vid] or j is None:
            return None
        t, lat, lon = self.samples[vid][-1][:3]
        p = np.array(self.frame.to_xy(lon, lat), dtype=float)
        w = self.wps[vid]
        if j == len(w) or (j == len(w) - 1 and float(np.dot(p - w[j], w[j] - w[j - 1])) >= 0.0):
            return t - self.epochs[vid], 0.0  # past "near" (the autopilot reports the next item only later)
        rest = float(np.sum(np.hypot(*np.diff(w[j:], axis=0).T))) if j < len(w) - 1 else 0.0
        return t - self.epochs[vid], float(np.hypot(*(p - w[j]))) + rest

    def _command(self, vid: str, ratio: float) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        it = self.items[vid]
        self.links[vid].send(mavlink2.MAVLink_command_long_message(
            self.sysids[vid], 1, MAV_CMD_DO_CHANGE_SPEED, 0, it.param1, it.param2 * ratio, it.param3, 0, 0, 0, 0))
        rep = self.report["vehicles"][vid]
        rep["commands"] += 1
        rep["ratios"].append(round(ratio, 3))

    def run(self, stop: threading.Event) -> None:
        active = set(self.wps)
        last: dict[str, tuple[float, float]] = {}  # vehicle -> (ratio, host time) of its last command
        while active and not stop.wait(self.period_s):
            states = {vid: self._state(vid) for vid in active}
            if any(st is None for st in states.values()) or any(vid not in self.links for vid in active):
                continue
            if self.goal is None and all(self._next(vid) >= 2 for vid in active):
                self.goal = max(t + rem / self.tas[vid] - self.stagger[vid] for vid, (t, rem) in states.items())
                self.report["goal_s"] = round(self.goal, 2)
            for vid, (t, rem) in states.items():
                tr = self.report["vehicles"][vid]["trace"]
                if not tr or t - tr[-1][0] >= 5.0:  # (fleet s, route index, remaining m, s to its goal)
                    tr.append((round(t, 1), self._next(vid), round(rem), None if self.goal is None else
                               round(self.goal + self.stagger[vid] - t, 1)))
                if self.goal is None:
                    continue
                due = self.goal + self.stagger[vid]
                if rem == 0.0:  # at "near": the plan's speed for the last straight to the release
                    self._command(vid, 1.0)
                    self.report["vehicles"][vid]["near_error_s"] = round(t - due, 2)
                    active.discard(vid)
                    continue
                ratio = float(np.clip(rem / max(due - t, 1.0) / self.tas[vid], *self.ratio))
                prev = last.get(vid)
                if prev is None or abs(ratio - prev[0]) > 0.004 or time.monotonic() - prev[1] > 2.0:
                    self._command(vid, ratio)
                    last[vid] = (ratio, time.monotonic())


def _px4_log_tail(v, lines: int = 12) -> str:
    """The last lines of an instance's console output (what it said about a refused upload)."""
    return " | ".join(v.output().strip().splitlines()[-lines:])


def _px4_jobs(d: Path, sc, leads: dict, lead_m: float, lead_in_m: float, starts: dict,
              speed_scale: dict[str, float] | None) -> tuple[list, dict]:
    """Every vehicle's flown mission (px4_flown_mission, its plan's speeds scaled by ``speed_scale``) and its
    route: (lon, lat) of its take-off waypoint and run-in waypoints (common, entry, far, near)."""
    jobs, routes = [], {}
    for v in sc.vehicles:
        _, items, _ = read_plan(d / f"{v.id}.plan")
        mission = px4_flown_mission(items, (v.lon_deg, v.lat_deg), v.heading_deg, v.altitude_m,
                                    leads.get(v.id, lead_m), lead_in_m, starts[v.id])
        routes[v.id] = [(it.y, it.x) for it in (mission[0], *mission[2:6])]
        scale = (speed_scale or {}).get(v.id, 1.0)
        if scale != 1.0:  # the plan's own speed commands, not the run-in's
            k = len(mission) - len(items)
            mission[k:] = [replace(it, param2=it.param2 * scale) if it.command == 178 else it for it in mission[k:]]
        jobs.append((v.id, mission))
    return jobs, routes


def _write_flown(d: Path, sc, jobs: list, starts: dict) -> None:
    """The missions as flown (take-off, run-in, the plan's items, a scaled speed) as DIR's mission files, with
    a manifest of their own: what the vehicles then hold is what DIR says, as `fly` requires."""
    from gcs_planner.manifest import write_manifest
    from gcs_planner.mavlink.files import write_plan, write_waypoints

    speeds = {v.id: v.type.speed_mps for v in sc.vehicles}
    for vid, mission in jobs:
        home = (starts[vid][1], starts[vid][0], PX4_HOME[2])
        write_plan(d / f"{vid}.plan", mission, home, cruise_speed=speeds[vid], firmware="px4")
        write_waypoints(d / f"{vid}.waypoints", mission, home)
    write_manifest(d, [vid for vid, _ in jobs])


def _upload_fleet(fleet, vids: list[str], todo: list, log) -> list:
    """Upload and read back every vehicle's mission; the failed ones once more; raises if any still fails."""
    up = fleet_upload(todo, ProtocolConfig(), {}, None, heartbeat_s=10)
    bad = [r for r in up if not r.ok]
    if bad:
        # seen once in a CI rehearsal on a starved host (PX4 at 5x): MAV_MISSION_ERROR after 22 retries; the
        # flight is what this harness measures (the upload has tests of its own), so once more, said aloud
        log(f"upload failed for {[r.vehicle_id for r in bad]} ({bad[0].error}); once more")
        again = {r.vehicle_id: r for r in fleet_upload([t for t in todo if t[0] in {r.vehicle_id for r in bad}],
                                                    ProtocolConfig(), {}, None, heartbeat_s=10)}
        up = [again.get(r.vehicle_id, r) for r in up]
        bad = [r for r in up if not r.ok]
    if bad:
        said = {r.vehicle_id: _px4_log_tail(fleet.vehicles[vids.index(r.vehicle_id)]) for r in bad}
        raise RuntimeError(f"upload failed: {[r.as_dict() for r in bad]}; PX4 said: {said}")
    return up


@dataclass
class _Recorder:
    """Each vehicle's onboard link, recorded until ``stop``: positions on the vehicle clock, VFR_HUD,
    DO_CHANGE_SPEED ACKs and MISSION_CURRENT, into the dicts given (vehicle -> list / value)."""

    stop: threading.Event
    onboard: dict
    samples: dict
    hud: dict
    rx: dict
    acks: dict
    current: dict

    def run(self, vid, v) -> None:
        link = Link(v.onboard_url(free_udp_port()), source_system=254)
        self.onboard[vid] = link
        try:
            link.heartbeat(10, v.sysid)
            for mid in SITL_ONBOARD_STREAMS.values():
                link.send(_msg_interval(v.sysid, mid, 0.0))  # what the recorder does not read, off
                time.sleep(0.01)
            link.send(_msg_interval(v.sysid, GLOBAL_POSITION_INT_ID, 10.0))  # on the vehicle clock
            link.send(_msg_interval(v.sysid, VFR_HUD_ID, 5.0))
            link.send(_msg_interval(v.sysid, MISSION_CURRENT_ID, 5.0))
            while not self.stop.is_set():
                m = link.conn.recv_match(type=["GLOBAL_POSITION_INT", "VFR_HUD", "COMMAND_ACK", "MISSION_CURRENT"],
                                         blocking=True, timeout=0.2)
                if m is not None and m.get_srcSystem() == v.sysid:
                    self._take(vid, m)
        finally:
            link.close()

    def _take(self, vid, m) -> None:
        if m.get_type() == "MISSION_CURRENT":
            self.current[vid] = int(m.seq)
        elif m.get_type() == "COMMAND_ACK":
            if m.command == MAV_CMD_DO_CHANGE_SPEED:
                self.acks[vid].append(int(m.result))
        elif m.get_type() == "GLOBAL_POSITION_INT":
            self.rx[vid].append((time.monotonic(), m.time_boot_ms / 1000.0))
            self.samples[vid].append((m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7, m.relative_alt / 1e3))
        elif self.samples[vid]:
            self.hud[vid].append((self.samples[vid][-1][0], float(m.airspeed), float(m.groundspeed)))


def _ground_links(fleet, vids: list[str], params) -> tuple[dict, dict, dict]:
    """Every vehicle's ground-station URL, its parameters set (and confirmed), the path parameters read
    from the first, and the streams the harness does not read switched off."""
    gcs = {vid: v.url(free_udp_port()) for vid, v in zip(vids, fleet.vehicles)}
    confirmed = {vid: set_params(gcs[vid], v.sysid, params or PX4_PARAMS) for vid, v in zip(vids, fleet.vehicles)}
    path_params = get_params(gcs[vids[0]], fleet.vehicles[0].sysid, PATH_PARAMS)
    for vid, v in zip(vids, fleet.vehicles):
        quiet_streams(gcs[vid], v.sysid)
    return gcs, confirmed, path_params


def _start_pacer(sc, summary, routes, jobs, stagger_s, rec, epochs, fleet, vids):
    """The run-in pacer of a staggered release (RunInPacer), started in its own thread until ``rec.stop``."""
    speeds = {vid: next(it for it in m if it.command == MAV_CMD_DO_CHANGE_SPEED) for vid, m in jobs}
    sysids = {vid: v.sysid for vid, v in zip(vids, fleet.vehicles)}
    pacer = RunInPacer(sc, summary, routes, speeds, stagger_s, rec.samples, rec.current, epochs, rec.onboard, sysids)
    pacing = threading.Thread(target=pacer.run, args=(rec.stop,), daemon=True)
    pacing.start()
    return pacer, pacing


def fly_dir_px4(d: Path, speedup: float = 5.0, lead_m: float = 2500.0, lead_in_m: float = 1000.0,
                params: dict[str, int | float] | None = None, first_instance: int = 0, timeout_s: float = 600.0,
                log=print, stagger_s: dict[str, float] | None = None, speed_scale: dict[str, float] | None = None,
                during=None, own_starts: bool = False, prepare=None, scenario: Path | None = None) -> dict:
    """Fly a plan directory (planned with ``--firmware px4``) in PX4 SITL; see the module docstring.
    ``prepare(fleet, gcs)``, when given, runs once the fleet is up and its parameters set, before anything is
    read from ``d`` (it may plan there; ``gcs``: vehicle -> ground-station URL); the starts then come from
    ``scenario``, the scenario it plans.

    Disturbances the plan does not know: ``stagger_s`` releases a vehicle that many seconds after the
    others (its run-in paced by RunInPacer; the result's ``pacing`` says how well); ``speed_scale``
    multiplies the airspeed of the plan's DO_CHANGE_SPEED items in its uploaded mission (the speed commanded
    at the release; the run-in is flown at the plan's speed).
    ``during(fleet, links, rate)``, when given, runs in a thread once every vehicle is started and its
    clock rate measured (``links``: vehicle -> ground-station URL; ``rate``: the mean vehicle-clock seconds
    per host second), e.g. `gcs-planner fly`; it is joined before the fleet stops. The result then also
    has ``common``: the measurement on one fleet clock (see ``measure_common``).
    ``own_starts``: every instance starts at a point of its own near its run-in (``own_start``) instead
    of all at SIH's start point: half the flying before the release (the tests' choice; the benches
    keep the common start their documented figures come from)."""
    d = Path(d)
    sc = load_scenario(scenario or d / "scenario.geojson")
    vids = [v.id for v in sc.vehicles]
    # with a stagger, routes of equal length from the common waypoint, paced to the stagger (RunInPacer)
    starts = ({v.id: own_start((v.lon_deg, v.lat_deg), v.heading_deg, lead_m) for v in sc.vehicles} if own_starts
              else {v.id: PX4_HOME[:2] for v in sc.vehicles})

    def load():
        sc = load_scenario(d / "scenario.geojson")
        summary = json.loads((d / "summary.json").read_text())
        leads = equal_run_ins(sc, summary, lead_m, lead_in_m, starts) if stagger_s is not None else {}
        jobs, routes = _px4_jobs(d, sc, leads, lead_m, lead_in_m, starts, speed_scale)
        if during is not None:  # `fly` checks each vehicle holds DIR's mission: DIR's files become the flown ones
            _write_flown(d, sc, jobs, starts)
        return sc, summary, jobs, routes

    if prepare is None:
        sc, summary, jobs, routes = load()
    samples: dict[str, list] = {vid: [] for vid in vids}
    hud: dict[str, list] = {vid: [] for vid in vids}
    rx: dict[str, list] = {vid: [] for vid in vids}  # (host monotonic s, vehicle clock s) per position message
    onboard: dict[str, Link] = {}
    acks: dict[str, list] = {vid: [] for vid in vids}  # DO_CHANGE_SPEED results on the onboard link
    current: dict[str, int] = {}  # the mission item each vehicle flies to (MISSION_CURRENT)
    stop = threading.Event()
    homes = [(*starts[vid], PX4_HOME[2]) for vid in vids]
    with PX4Fleet(len(vids), first=first_instance, speedup=speedup, homes=homes if own_starts else None) as fleet:
        gcs, confirmed, path_params = _ground_links(fleet, vids, params)
        if prepare is not None:  # e.g. the plan made from the parameters read from the vehicles
            prepare(fleet, gcs)
            sc, summary, jobs, routes = load()
        t0 = time.monotonic()
        todo = [(vid, gcs[vid], items, (home[1], home[0], home[2])) for (vid, items), home in zip(jobs, homes)]
        up = _upload_fleet(fleet, vids, todo, log)
        log(f"uploaded and read back {sum(r.items for r in up)} items in {time.monotonic() - t0:.1f} s")
        rec = _Recorder(stop, onboard, samples, hud, rx, acks, current)

        starts = start_all({vid: (gcs[vid], v.sysid) for vid, v in zip(vids, fleet.vehicles)})
        log(f"started: {starts}")
        # recording starts after the start: its parsing would delay the start links past their COMMAND_ACKs
        # (at 5x the ground-station link alone brings ~1,700 messages a second per vehicle); the release
        # points are minutes of flight away
        recorders = [threading.Thread(target=rec.run, args=a, daemon=True) for a in zip(vids, fleet.vehicles)]
        for t in recorders:
            t.start()
        side, epochs, rates = None, None, None
        if during is not None:
            epochs, rates = _clock_epochs(rx)
            log(f"vehicle clocks run {', '.join(f'{r:.3f}' for r in rates.values())} x host time")
            side = threading.Thread(target=during, args=(fleet, gcs, sum(rates.values()) / len(rates)), daemon=True)
            side.start()
        pacing = pacer = None
        if stagger_s is not None:
            if epochs is None:
                epochs, rates = _clock_epochs(rx)
            pacer, pacing = _start_pacer(sc, summary, routes, jobs, stagger_s, rec, epochs, fleet, vids)
        end = time.monotonic() + timeout_s
        wait_for_arrivals(sc, summary, samples, timeout_s)
        if side is not None:
            side.join(timeout=max(end - time.monotonic(), 0.0) + 30.0)
        stop.set()
        if pacing is not None:
            pacing.join(timeout=5)
        for t in recorders:
            t.join(timeout=2)
        wall = time.monotonic() - t0
    paths = planned_paths_of(d, sc)
    res = measure(sc, summary, paths, samples, hud)
    if epochs is not None:
        res["common"] = measure_common(sc, summary, samples, epochs) | {"clock_rates": rates}
    if pacing is not None:
        res["pacing"] = pacer.report | {"acks": acks}
    return res | {"wall_s": round(wall, 1), "speedup": speedup, "params": confirmed, "path_params": path_params,
                  "tracks": samples, "stagger_s": stagger_s or {}, "speed_scale": speed_scale or {},
                  "clock_samples": rx, "mono_minus_unix": time.monotonic() - time.time()}


def _clock_epochs(rx: dict[str, list], span_s: float = 3.0) -> tuple[dict[str, float], dict[str, float]]:
    """Every vehicle's clock reading at one host instant, and its rate (vehicle s per host s), from its
    position messages' timestamps against their arrival over ``span_s`` host seconds: the upper
    envelope of them (``gcs_planner.mavlink.follow.clock_line``; a least-squares slope is tilted by
    late messages). Each SIH instance keeps its
    own lockstep clock; sped up on two busy cores they run at different rates, so the fleet's one clock is
    each vehicle's own, counted from the same instant."""
    end = time.monotonic() + 60.0
    while time.monotonic() < end and not all(len(r) > 5 and r[-1][0] - r[0][0] >= span_s for r in rx.values()):
        time.sleep(0.1)
    h_c = time.monotonic()
    epochs, rates = {}, {}
    for vid, r in rx.items():
        a = np.array(r[-400:])
        if len(a) < 5:
            raise RuntimeError(f"{vid}: no telemetry from its onboard link")
        # the clock's line through the least delayed messages (a message is never early), as `fly` finds it
        k, reading = clock_line(a[:, 0] - h_c, a[:, 1])
        epochs[vid], rates[vid] = reading, k
    return epochs, rates


def clock_epochs_at(rx: dict[str, list], instant: float, span_s: float = 5.0) -> dict[str, float]:
    """Every vehicle's clock reading at the host instant ``instant`` (monotonic), from its own position
    messages' timestamps in the ``span_s`` host seconds on either side of it (``clock_line``: the least
    delayed messages, so a stall while `fly` starts beside it does not move the reading). Vehicle clocks
    that run at different rates make "the same time" depend on the instant their readings are taken at
    (two clocks 0.15 apart in rate drift 0.6 s apart in 4 host seconds), so a measurement compared with
    `fly`'s takes them at fly's own zero (fly.json ``clock.zero_unix_s``), each from this harness's own
    link."""
    epochs = {}
    for vid, r in rx.items():
        a = np.array(r)
        a = a[np.abs(a[:, 0] - instant) <= span_s] if len(a) else a
        if len(a) < 5:
            raise RuntimeError(f"{vid}: no telemetry on the harness's link within {span_s:g} s of {instant:.1f}")
        epochs[vid] = clock_line(a[:, 0] - instant, a[:, 1])[1]
    return epochs


def measure_common(sc, summary: dict, samples: dict[str, list], epochs: dict[str, float]) -> dict:
    """Arrivals and separation on one fleet clock: each vehicle's times counted from its clock's reading
    at the common instant (``epochs``), the mission clock started at the first release crossing (as
    `gcs-planner fly` starts it). Per vehicle: release crossing and arrival on that clock, and the
    arrival's error against the plan's time; the fleet's closest approach at equal times."""
    cross = {vid: _arrival(sc, summary, vid, list(s)) for vid, s in samples.items()}
    rel = {vid: c[0] - epochs[vid] for vid, c in cross.items() if c[0] is not None}
    out: dict = {"vehicles": {}}
    if len(rel) < len(samples):
        return out | {"start_s": None, "worst_abs_error_s": None, "min_separation_m": None}
    start = min(rel.values())
    tracks = {}
    for vid, s in samples.items():
        info = summary["vehicles"][vid]
        tt = cross[vid][1]
        rec = {"release_s": round(rel[vid] - start, 3), "arrival_s": None, "error_s": None,
               "required_s": info["arrival_time_s"]}
        if tt is not None:
            arr = tt - epochs[vid] - start
            rec["arrival_s"] = round(arr, 3)
            rec["error_s"] = round(arr - info["arrival_time_s"], 3)
            a = np.array([x[:3] for x in s if x[0] - epochs[vid] - start >= 0.0 and x[0] <= tt])
            x, y = sc.frame.to_xy(a[:, 2], a[:, 1])
            tracks[vid] = (a[:, 0] - epochs[vid] - start, np.column_stack([x, y]), arr)
        out["vehicles"][vid] = rec
    errs = [abs(r["error_s"]) for r in out["vehicles"].values() if r["error_s"] is not None]
    targets = {vid: np.asarray(sc.target(summary["vehicles"][vid]["target"]).xy) for vid in tracks}
    sep, pair = _aligned_separation(tracks, targets, sc.mission.safety_distance_m)
    return out | {"start_s": 0.0, "worst_abs_error_s": round(max(errs), 3) if len(errs) == len(samples) else None,
                  "min_separation_m": sep, "min_separation_pair": pair}


def _shift(obj, dlon: float, dlat: float):
    if isinstance(obj, list) and obj and isinstance(obj[0], (int, float)):
        return [round(obj[0] + dlon, 7), round(obj[1] + dlat, 7), *obj[2:]]
    if isinstance(obj, list):
        return [_shift(o, dlon, dlat) for o in obj]
    return obj


def near_px4_home(doc: dict, lead_m: float = 2500.0, center: bool = False) -> dict:
    """A scenario moved so that the mean of its vehicles' lead-in start points (``lead_m`` behind each
    release point) is 1 km north of the SIH start point, with the ground there as home altitude (489 m
    AMSL: the EAS the plan commands depends on it) and the standard atmosphere SIH flies in.
    ``center``: so that the common waypoint
    (COMMON_POINT_M north of the start point) is the centre of the smallest circle around those points
    instead, which makes the longest run-in as short as it can be."""
    doc = json.loads(json.dumps(doc))
    starts = []
    for f in doc["features"]:
        if f["properties"]["kind"] == "vehicle":
            lon, lat = f["geometry"]["coordinates"][:2]
            starts.append(GEOD.fwd(lon, lat, f["properties"]["heading_deg"] + 180.0, lead_m)[:2])
    lon0, lat0 = (sum(s[0] for s in starts) / len(starts), sum(s[1] for s in starts) / len(starts))
    lon1, lat1, _ = GEOD.fwd(PX4_HOME[0], PX4_HOME[1], 0.0, 1000.0)
    if center:
        import shapely

        k = np.cos(np.radians(lat0))  # degrees of longitude scaled to degrees of latitude, near the points
        c = shapely.minimum_bounding_circle(shapely.multipoints([((x - lon0) * k, y - lat0) for x, y in starts]))
        cx, cy = c.centroid.x, c.centroid.y
        lon0, lat0 = lon0 + cx / k, lat0 + cy
        lon1, lat1, _ = GEOD.fwd(PX4_HOME[0], PX4_HOME[1], 0.0, COMMON_POINT_M)
    for f in doc["features"]:
        f["geometry"]["coordinates"] = _shift(f["geometry"]["coordinates"], lon1 - lon0, lat1 - lat0)
    doc["mission"]["home_alt_amsl_m"] = PX4_HOME[2]
    doc["mission"].pop("air_temperature_c", None)  # SIH flies in the standard atmosphere
    doc["mission"]["name"] = doc["mission"].get("name", "") + " (moved next to the PX4 SIH start point)"
    return doc


PACED_LEAD_IN_M = 500.0  # with paced run-ins: the straight flown at the plan's speed before the release
FLY_STAGGER_S = (-5.0, 5.0, 0.0)  # by vehicle order: run-ins shortened / lengthened by this many seconds
FLY_SPEED_SCALE = (1.0, 1.0, 1.05)  # by vehicle order: the speed commanded at the release 5 % too high


def fly_with_controller(d: Path, use_fly: bool = True, speedup: float = 5.0, tolerance_s: float = 0.5,
                        stagger_s: dict[str, float] | None = None, speed_scale: dict[str, float] | None = None,
                        lead_m: float = 2500.0, log=print,
                        own_starts: bool = False) -> tuple[dict, int | None, dict | None]:
    """Fly a plan directory in PX4 SITL with disturbances the plan does not know (releases staggered,
    a wrong commanded speed; by default FLY_STAGGER_S and FLY_SPEED_SCALE in vehicle order), with
    `gcs-planner fly` in its own process on every vehicle's ground-station
    link (``--time-factor``: the vehicle clocks' measured mean rate), or without it. Returns the harness
    result (with ``common``), fly's exit code and fly.json (None without `fly`)."""
    import subprocess
    import sys

    d = Path(d)
    vids = [v.id for v in load_scenario(d / "scenario.geojson").vehicles]
    if stagger_s is None:
        stagger_s = {vid: s for vid, s in zip(vids, FLY_STAGGER_S) if s}
    if speed_scale is None:
        speed_scale = {vid: k for vid, k in zip(vids, FLY_SPEED_SCALE) if k != 1.0}
    got: dict = {}

    def during(fleet, links, rate):
        if not use_fly:
            return
        argv = [sys.executable, "-m", "gcs_planner", "fly", str(d), *[f"--link={v}={u}" for v, u in links.items()],
                "-q", "--heartbeat-timeout", "10", "--timeout", "1500", "--tolerance", f"{tolerance_s:g}",
                "--time-factor", f"{rate:.4f}"]
        p = subprocess.run(argv, capture_output=True, text=True)
        got["rc"], got["stderr"] = p.returncode, p.stderr

    # the last run-in waypoint ("near", where the pacing ends) 500 m before the release, so that the leg
    # before it is long and straight: a corner cut where the route joins the release line made the pacer
    # think it had 100-200 m more to go (one aircraft 4.9 s early with 500 m of line before "near")
    res = fly_dir_px4(d, speedup=speedup, lead_m=lead_m, lead_in_m=PACED_LEAD_IN_M, stagger_s=stagger_s,
                      speed_scale=speed_scale, during=during, log=log, own_starts=own_starts)
    doc = json.loads((d / "fly.json").read_text()) if use_fly and (d / "fly.json").exists() else None
    if got.get("stderr"):
        log(got["stderr"].strip())
    zero = (doc or {}).get("clock", {}).get("zero_unix_s")
    if zero is not None:  # the fleet clock as fly defines it, measured on this harness's own links
        sc = load_scenario(d / "scenario.geojson")
        summary = json.loads((d / "summary.json").read_text())
        epochs = clock_epochs_at(res["clock_samples"], zero + res["mono_minus_unix"])
        res["common"] = measure_common(sc, summary, res["tracks"], epochs) | {
            "clock_rates": res["common"].get("clock_rates"), "clock_zero": "fly's (clock.zero_unix_s)"}
    return res, got.get("rc"), doc


def plan_near_px4_home(scenario: Path, d: Path, lead_m: float = 2500.0, center: bool = False) -> Path:
    """Plan ``scenario`` moved next to the SIH start point (``near_px4_home``) with ``--firmware px4``
    into ``d``/plan; returns that plan directory."""
    from gcs_planner.cli import main

    d = Path(d)
    doc = near_px4_home(json.loads(Path(scenario).read_text()), lead_m, center)
    src = d / f"{Path(scenario).stem}-px4.geojson"
    src.write_text(json.dumps(doc))
    if main(["plan", str(src), "--out", str(d / "plan"), "--firmware", "px4", "--no-plots", "-q"]) != 0:
        raise RuntimeError(f"planning {src} failed")
    return d / "plan"
