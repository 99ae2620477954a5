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
from pathlib import Path

from gcs_planner.geodesy import GEOD
from gcs_planner.mavlink.files import read_plan
from gcs_planner.mavlink.link import Link, fleet_upload
from gcs_planner.mavlink.protocol import ProtocolConfig
from gcs_planner.mission import MissionItem
from gcs_planner.scenario import load_scenario
from gcs_planner.sim.flight import planned_paths_of

from .conftest import free_udp_port
from .px4 import PX4Fleet, get_params, quiet_streams, set_params
from .sitl_flight import _msg_interval, measure, start_all, wait_for_arrivals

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
GLOBAL_POSITION_INT_ID = 33
VFR_HUD_ID = 74


def px4_flown_mission(items: list[MissionItem], release: tuple[float, float], heading_deg: float, alt_m: float,
                      lead_m: float, lead_in_m: float) -> list[MissionItem]:
    """Take-off from the common start point, the plan's speed, two lead-in waypoints on the release line
    (``lead_m`` and ``lead_in_m`` before the release point), then the plan's items."""
    speed = next(it for it in items if it.command == 178)
    far = GEOD.fwd(release[0], release[1], heading_deg + 180.0, lead_m)
    near = GEOD.fwd(release[0], release[1], heading_deg + 180.0, lead_in_m)
    # PX4 stores NAV_TAKEOFF's param1 (pitch) as 0 for fixed-wing: send 0 so the read-back compares equal
    tko = GEOD.fwd(PX4_HOME[0], PX4_HOME[1], 0.0, 800.0)
    return [MissionItem(command=MAV_CMD_NAV_TAKEOFF, frame=3, param1=0.0, z=alt_m, x=float(tko[1]), y=float(tko[0])),
            speed, MissionItem(command=16, frame=3, x=float(far[1]), y=float(far[0]), z=alt_m),
            MissionItem(command=16, frame=3, x=float(near[1]), y=float(near[0]), z=alt_m), *items]


def fly_dir_px4(d: Path, speedup: float = 5.0, lead_m: float = 2500.0, lead_in_m: float = 1000.0,
                params: dict[str, int | float] | None = None, first_instance: int = 0, timeout_s: float = 600.0,
                log=print) -> dict:
    """Fly a plan directory (planned with ``--firmware px4``) in PX4 SITL; see the module docstring."""
    d = Path(d)
    sc = load_scenario(d / "scenario.geojson")
    summary = json.loads((d / "summary.json").read_text())
    vids = [v.id for v in sc.vehicles]
    jobs = []
    for v in sc.vehicles:
        _, items, _ = read_plan(d / f"{v.id}.plan")
        jobs.append((v.id, px4_flown_mission(items, (v.lon_deg, v.lat_deg), v.heading_deg, v.altitude_m, lead_m,
                                             lead_in_m)))
    samples: dict[str, list] = {vid: [] for vid in vids}
    hud: dict[str, list] = {vid: [] for vid in vids}
    stop = threading.Event()
    with PX4Fleet(len(vids), first=first_instance, speedup=speedup) as fleet:
        gcs = {vid: v.url(free_udp_port()) for vid, v in zip(vids, fleet.vehicles)}
        confirmed = {vid: set_params(gcs[vid], v.sysid, params or PX4_PARAMS) for vid, v in zip(vids, fleet.vehicles)}
        path_params = get_params(gcs[vids[0]], fleet.vehicles[0].sysid, PATH_PARAMS)
        for vid, v in zip(vids, fleet.vehicles):
            quiet_streams(gcs[vid], v.sysid)
        t0 = time.monotonic()
        up = fleet_upload([(vid, gcs[vid], items, (PX4_HOME[1], PX4_HOME[0], PX4_HOME[2])) for vid, items in jobs],
                          ProtocolConfig(), {}, None, heartbeat_s=10)
        bad = [r for r in up if not r.ok]
        if bad:
            raise RuntimeError(f"upload failed: {[r.as_dict() for r in bad]}")
        log(f"uploaded and read back {sum(r.items for r in up)} items in {time.monotonic() - t0:.1f} s")

        def record(vid, v):
            link = Link(v.onboard_url(free_udp_port()), source_system=254)
            try:
                link.heartbeat(10, v.sysid)
                link.send(_msg_interval(v.sysid, GLOBAL_POSITION_INT_ID, 10.0))  # on the vehicle clock
                link.send(_msg_interval(v.sysid, VFR_HUD_ID, 5.0))
                while not stop.is_set():
                    m = link.conn.recv_match(type=["GLOBAL_POSITION_INT", "VFR_HUD"], blocking=True, timeout=0.2)
                    if m is None or m.get_srcSystem() != v.sysid:
                        continue
                    if m.get_type() == "GLOBAL_POSITION_INT":
                        samples[vid].append((m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7, m.relative_alt / 1e3))
                    elif samples[vid]:
                        hud[vid].append((samples[vid][-1][0], float(m.airspeed), float(m.groundspeed)))
            finally:
                link.close()

        starts = start_all({vid: (gcs[vid], v.sysid) for vid, v in zip(vids, fleet.vehicles)})
        log(f"started: {starts}")
        # recording starts after the start: its parsing would delay the start links past their COMMAND_ACKs
        # (at 5x the ground-station link alone brings ~1,700 messages a second per vehicle); the release
        # points are minutes of flight away
        recorders = [threading.Thread(target=record, args=a, daemon=True) for a in zip(vids, fleet.vehicles)]
        for t in recorders:
            t.start()
        wait_for_arrivals(sc, summary, samples, timeout_s)
        stop.set()
        for t in recorders:
            t.join(timeout=2)
        wall = time.monotonic() - t0
    res = measure(sc, summary, planned_paths_of(d, sc), samples, hud)
    return res | {"wall_s": round(wall, 1), "speedup": speedup, "params": confirmed, "path_params": path_params,
                  "tracks": samples}


def _shift(obj, dlon: float, dlat: float):
    if isinstance(obj, list) and obj and isinstance(obj[0], (int, float)):
        return [round(obj[0] + dlon, 7), round(obj[1] + dlat, 7), *obj[2:]]
    if isinstance(obj, list):
        return [_shift(o, dlon, dlat) for o in obj]
    return obj


def near_px4_home(doc: dict, lead_m: float = 2500.0) -> dict:
    """A scenario moved so that the mean of its vehicles' lead-in start points (``lead_m`` behind each
    release point) is 1 km north of the SIH start point, with the ground there as home altitude (489 m
    AMSL: the EAS the plan commands depends on it)."""
    doc = json.loads(json.dumps(doc))
    starts = []
    for f in doc["features"]:
        if f["properties"]["kind"] == "vehicle":
            lon, lat = f["geometry"]["coordinates"][:2]
            starts.append(GEOD.fwd(lon, lat, f["properties"]["heading_deg"] + 180.0, lead_m)[:2])
    lon0, lat0 = (sum(s[0] for s in starts) / len(starts), sum(s[1] for s in starts) / len(starts))
    lon1, lat1, _ = GEOD.fwd(PX4_HOME[0], PX4_HOME[1], 0.0, 1000.0)
    for f in doc["features"]:
        f["geometry"]["coordinates"] = _shift(f["geometry"]["coordinates"], lon1 - lon0, lat1 - lat0)
    doc["mission"]["home_alt_amsl_m"] = PX4_HOME[2]
    doc["mission"]["name"] = doc["mission"].get("name", "") + " (moved next to the PX4 SIH start point)"
    return doc
