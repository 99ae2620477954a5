"""Fly a planned mission directory in ArduPlane SITL, one instance per vehicle, and measure it.

Each aircraft takes off from a home ``lead_m`` behind its release point on the release line (so it
climbs straight along the release heading), flies a lead-in waypoint ``lead_in_m`` before the release
point, then the plan's own items, uploaded with the project's client and read back. ``start --arm``
logic arms all and switches all to AUTO together. GLOBAL_POSITION_INT is recorded at 10 Hz on a
second port; all times are the vehicle's own ``time_boot_ms`` (simulated time, so ``speedup`` does
not change them).

Measured per vehicle: release-line and target-line crossing times, flown release->target time
against the plan, cross-track distance to the planned path between the two crossings. The fleet's
separation is measured on the tracks aligned at each vehicle's release crossing (the plan's t = 0;
in SITL the aircraft reach their release points at different host times because they take off
independently), each vehicle counting until it has crossed its target line.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import shapely

from gcs_planner.geodesy import GEOD
from gcs_planner.items import MissionItem
from gcs_planner.mavlink.files import read_plan
from gcs_planner.mavlink.link import Link, fleet_upload, start_mission
from gcs_planner.mavlink.protocol import ProtocolConfig
from gcs_planner.scenario import load_scenario
from gcs_planner.separation import SeparationRule
from gcs_planner.sim.flight import planned_paths_of
from gcs_planner.sim.live import crossing_time

from .ardupilot import ArduPlaneFleet

MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_SET_MESSAGE_INTERVAL = 511
GLOBAL_POSITION_INT_ID = 33


def flown_mission(items: list[MissionItem], release: tuple[float, float], heading_deg: float, alt_m: float,
                  lead_in_m: float) -> list[MissionItem]:
    """Take-off, the plan's speed, a lead-in waypoint on the release line, then the plan's items."""
    lon, lat, _ = GEOD.fwd(release[0], release[1], heading_deg + 180.0, lead_in_m)
    speed = next(it for it in items if it.command == 178)
    return [MissionItem(command=MAV_CMD_NAV_TAKEOFF, frame=3, param1=10.0, z=alt_m, x=release[1], y=release[0]),
            speed, MissionItem(command=16, frame=3, x=float(lat), y=float(lon), z=alt_m), *items]


def record(vid, plane, stop: threading.Event, samples: dict, airspeed: dict, baro: dict) -> None:
    """GLOBAL_POSITION_INT at 10 Hz and VFR_HUD (with the barometer's reading) on the plane's SERIAL2, on
    the vehicle's own clock, until ``stop``."""
    link = Link(plane.url(2), source_system=254)
    try:
        hb = link.heartbeat(10)
        link.send(_msg_interval(hb.get_srcSystem(), GLOBAL_POSITION_INT_ID, 10.0))
        link.send(_msg_interval(hb.get_srcSystem(), 74, 5.0))  # VFR_HUD
        while not stop.is_set():
            m = link.conn.recv_match(type=["GLOBAL_POSITION_INT", "VFR_HUD", "SCALED_PRESSURE"],
                                     blocking=True, timeout=0.2)
            if m is None:
                continue
            if m.get_type() == "GLOBAL_POSITION_INT":
                samples[vid].append((m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7, m.relative_alt / 1e3))
            elif m.get_type() == "SCALED_PRESSURE":
                baro[vid] = (float(m.press_abs), m.temperature / 100.0)
            elif samples[vid]:
                airspeed[vid].append((samples[vid][-1][0], float(m.airspeed), float(m.groundspeed),
                                      *baro.get(vid, (math.nan, math.nan))))
    finally:
        link.close()


def fly_dir(d: Path, speedup: float = 10.0, lead_m: float = 2500.0, lead_in_m: float = 1200.0,
            params: dict[str, float] | None = None, first_instance: int = 0, timeout_s: float = 300.0,
            log=print, during=None, prepare=None, scenario: Path | None = None) -> dict:
    """Fly a plan directory in ArduPlane SITL (see the module docstring). ``during(fleet)``, when given,
    runs in a thread once every vehicle is started (e.g. `gcs-planner fly` on the vehicles' SERIAL1) and
    is joined before the fleet is stopped. ``prepare(fleet)``, when given, runs once the fleet has booted and
    before anything is read from ``d``: it may make the plan there (e.g. from the parameters it reads from the
    vehicles); the homes then come from ``scenario``, the scenario it plans."""
    d = Path(d)
    sc = load_scenario(scenario or d / "scenario.geojson")
    homes: list = []
    home_alt = sc.mission.home_alt_amsl_m
    for v in sc.vehicles:
        lon, lat, _ = GEOD.fwd(v.lon_deg, v.lat_deg, v.heading_deg + 180.0, lead_m)
        homes.append((float(lat), float(lon), home_alt, v.heading_deg))
    vids = [v.id for v in sc.vehicles]

    def jobs_of() -> list:
        jobs = []
        for v, (lat, lon, alt, _) in zip(sc.vehicles, homes):
            _, items, _ = read_plan(d / f"{v.id}.plan")
            jobs.append((v, flown_mission(items, (v.lon_deg, v.lat_deg), v.heading_deg, v.altitude_m, lead_in_m),
                         (lat, lon, alt)))
        return jobs

    samples: dict[str, list] = {vid: [] for vid in vids}
    airspeed: dict[str, list] = {vid: [] for vid in vids}
    baro: dict[str, tuple[float, float]] = {}
    stop = threading.Event()
    with ArduPlaneFleet(homes, first=first_instance, sysid0=1, speedup=speedup, params=params) as fleet:
        fleet.boot(gps=True, timeout_s=120)
        if prepare is not None:
            prepare(fleet)
            sc = load_scenario(d / "scenario.geojson")
        summary = json.loads((d / "summary.json").read_text())
        jobs = jobs_of()
        t0 = time.monotonic()
        up = fleet_upload([(v.id, p.url(1), items, home) for (v, items, home), p in zip(jobs, fleet.planes)],
                          ProtocolConfig(), {}, None, heartbeat_s=10)
        bad = [r for r in up if not r.ok]
        if bad:
            raise RuntimeError(f"upload failed: {[r.as_dict() for r in bad]}")
        log(f"uploaded and read back {sum(r.items for r in up)} items in {time.monotonic() - t0:.1f} s")

        recorders = [threading.Thread(target=record, args=(vid, p, stop, samples, airspeed, baro), daemon=True)
                     for vid, p in zip(vids, fleet.planes)]
        for t in recorders:
            t.start()
        try:
            starts = start_all({vid: (p.url(1), None) for vid, p in zip(vids, fleet.planes)})
        except RuntimeError:
            stop.set()
            raise
        log(f"started: {starts}")
        side = None
        if during is not None:
            side = threading.Thread(target=during, args=(fleet,), daemon=True)
            side.start()
        end = time.monotonic() + timeout_s
        wait_for_arrivals(sc, summary, samples, timeout_s)
        if side is not None:
            side.join(timeout=max(end - time.monotonic(), 0.0) + 30.0)
        stop.set()
        for t in recorders:
            t.join(timeout=2)
        wall = time.monotonic() - t0
    res = measure(sc, summary, planned_paths_of(d, sc), samples, airspeed)
    return res | {"wall_s": round(wall, 1), "speedup": speedup, "tracks": samples, "hud": airspeed}


def flown_dir(d: Path, out: Path, lead_m: float = 2500.0, lead_in_m: float = 1200.0) -> list[tuple]:
    """A copy of the plan directory ``d`` in ``out`` whose mission files are the ones flown (take-off
    ``lead_m`` behind the release point, a lead-in, then the plan's items; flown_mission), with a manifest of
    its own, so that the CLI uploads, starts and follows them. Returns each vehicle's take-off home
    (lat, lon, heading) in the scenario's order."""
    import shutil

    from gcs_planner.manifest import write_manifest
    from gcs_planner.mavlink.files import plan_document, plan_text, write_waypoints

    shutil.copytree(d, out)
    sc = load_scenario(out / "scenario.geojson")
    homes = []
    for v in sc.vehicles:
        lon, lat, _ = GEOD.fwd(v.lon_deg, v.lat_deg, v.heading_deg + 180.0, lead_m)
        home = (float(lat), float(lon), sc.mission.home_alt_amsl_m)
        _, items, orig = read_plan(d / f"{v.id}.plan")
        items = flown_mission(items, (v.lon_deg, v.lat_deg), v.heading_deg, v.altitude_m, lead_in_m)
        doc = plan_document(items, home, cruise_speed=v.type.speed_mps)
        doc["geoFence"], doc["rallyPoints"] = orig["geoFence"], orig["rallyPoints"]  # the plan's fence and rally
        (out / f"{v.id}.plan").write_text(plan_text(doc))
        write_waypoints(out / f"{v.id}.waypoints", items, home)
        homes.append((home[0], home[1], home[2], v.heading_deg))
    write_manifest(out, [v.id for v in sc.vehicles])
    return homes


def fly_one_port(d: Path, work: Path, port: int, speedup: float = 10.0, params: dict[str, float] | None = None,
                 first_instance: int = 0, timeout_s: float = 300.0, log=print,
                 kill_resume: tuple[float, float] | None = None, resume_extra: tuple[str, ...] = (),
                 during_resume=None) -> dict:
    """The whole fleet on one ground-station UDP port: every instance's SERIAL1 sends to ``port``
    (``--serial1 udpclient:127.0.0.1:PORT``), and `gcs-planner upload`, `start --arm` and `fly` each talk to
    all of them over ``udpin:127.0.0.1:PORT``, every vehicle known by its --sysid. The missions are
    flown_dir's; the harness records each aircraft on its SERIAL2 (TCP) as fly_dir does. Returns fly_dir's
    measurement plus fly's exit code and fly.json. ``kill_resume`` = (after_s, gap_s): `fly` is killed with
    SIGKILL after_s vehicle seconds after the first release crossing its journal records, and started again
    with --resume gap_s vehicle seconds later (the exit code and fly.json are then the resumed run's), with
    ``resume_extra`` arguments; its stderr goes to WORK/fly-resumed.stderr, and ``during_resume(flown_dir,
    stderr_path)`` runs in a thread beside it."""
    import subprocess
    import sys

    from gcs_planner.cli import main

    from .conftest import ROOT

    d = Path(d)
    flown = Path(work) / "flown"
    homes = flown_dir(d, flown)
    sc = load_scenario(flown / "scenario.geojson")
    summary = json.loads((flown / "summary.json").read_text())
    vids = [v.id for v in sc.vehicles]
    sysids = {vid: 31 + k for k, vid in enumerate(vids)}
    links = [f"--link={v}=udpin:127.0.0.1:{port}" for v in vids] + [f"--sysid={v}={n}" for v, n in sysids.items()]
    samples: dict[str, list] = {vid: [] for vid in vids}
    airspeed: dict[str, list] = {vid: [] for vid in vids}
    baro: dict = {}
    stop = threading.Event()
    with ArduPlaneFleet(homes, first=first_instance, sysid0=31, speedup=speedup, params=params,
                        serial1=f"udpclient:127.0.0.1:{port}") as fleet:
        fleet.boot(gps=True, timeout_s=120)
        t0 = time.monotonic()
        assert main(["upload", str(flown), *links]) == 0, "upload over the one port failed"
        log(f"uploaded and read back over one port in {time.monotonic() - t0:.1f} s")
        recorders = [threading.Thread(target=record, args=(vid, p, stop, samples, airspeed, baro), daemon=True)
                     for vid, p in zip(vids, fleet.planes)]
        for t in recorders:
            t.start()
        assert main(["start", str(flown), "--arm", *links, "-q"]) == 0, "start over the one port failed"
        fly_cmd = [sys.executable, "-m", "gcs_planner", "fly", str(flown), *links, "--time-factor", f"{speedup:g}",
                   "--heartbeat-timeout", "10", "--timeout", f"{timeout_s * speedup:g}", "-q"]
        fly = subprocess.Popen(fly_cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        err_path = Path(work) / "fly-resumed.stderr"
        if kill_resume is not None:
            fly = _kill_and_resume(fly, fly_cmd + list(resume_extra), flown, speedup, *kill_resume, log, err_path)
            if during_resume is not None:
                threading.Thread(target=during_resume, args=(flown, err_path), daemon=True).start()
        wait_for_arrivals(sc, summary, samples, timeout_s)
        try:
            _, err = fly.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            fly.kill()
            _, err = fly.communicate()
        if kill_resume is not None:
            err = err_path.read_text()
        log(err)
        stop.set()
        for t in recorders:
            t.join(timeout=2)
        wall = time.monotonic() - t0
    res = measure(sc, summary, planned_paths_of(flown, sc), samples, airspeed)
    doc = json.loads((flown / "fly.json").read_text()) if (flown / "fly.json").exists() else None
    return res | {"wall_s": round(wall, 1), "speedup": speedup, "fly_rc": fly.returncode, "fly": doc,
                  "fly_stderr": err, "tracks": samples}


def _kill_and_resume(fly, cmd: list[str], d: Path, speedup: float, after_s: float, gap_s: float, log,
                     err_path: Path):
    import signal
    import subprocess

    from gcs_planner.journal import read_journal

    from .conftest import ROOT

    end = time.monotonic() + 300.0
    released = None
    while released is None and time.monotonic() < end and fly.poll() is None:
        time.sleep(0.05)
        jp = d / "fly.journal"
        recs = read_journal(jp) if jp.exists() else []
        released = next((r["u"] for r in recs if r["k"] == "set" and r["f"] == "release_t"), None)
    if released is None:
        raise RuntimeError("no release crossing in fly's journal")
    time.sleep(max(released + after_s / speedup - time.time(), 0.0))
    fly.send_signal(signal.SIGKILL)
    fly.communicate()
    log(f"fly killed {time.time() - released:.1f} s after the first release")
    time.sleep(gap_s / speedup)
    with open(err_path, "w") as err:
        return subprocess.Popen(cmd + ["--resume"], cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)


def start_all(links: dict[str, tuple[str, int | None]]) -> dict[str, dict]:
    """Arm every vehicle and start all missions together (one thread per vehicle, ``start_mission``'s
    barrier); ``links``: vehicle -> (url, sysid or None). Raises RuntimeError naming what failed."""
    barrier = threading.Barrier(len(links))
    starts: dict[str, dict] = {}

    def go(vid, url, sysid):
        link = Link(url)
        try:
            starts[vid] = start_mission(link, sysid, 10.0, barrier, arm=True)
        except Exception as e:  # noqa: BLE001 - reported below
            starts[vid] = {"ok": False, "error": str(e)}
            barrier.abort()
        finally:
            link.close()

    th = [threading.Thread(target=go, args=(vid, url, sysid)) for vid, (url, sysid) in links.items()]
    for t in th:
        t.start()
    for t in th:
        t.join()
    if not all(s.get("ok") for s in starts.values()):
        raise RuntimeError(f"start failed: {starts}")
    return starts


def wait_for_arrivals(sc, summary: dict, samples: dict[str, list], timeout_s: float) -> None:
    """Until every vehicle has crossed its target line (vehicle clock) or ``timeout_s`` host seconds pass."""
    end = time.monotonic() + timeout_s
    done: set[str] = set()
    while time.monotonic() < end and len(done) < len(samples):
        time.sleep(0.5)
        for vid in samples:
            if vid not in done and _arrival(sc, summary, vid, list(samples[vid]))[1] is not None:
                done.add(vid)
    time.sleep(1.0)


def _msg_interval(sysid: int, msg_id: int, hz: float):
    """MAV_CMD_SET_MESSAGE_INTERVAL: ``msg_id`` at ``hz`` on the vehicle clock (0: off)."""
    from pymavlink.dialects.v20 import common as mavlink2

    return mavlink2.MAVLink_command_long_message(sysid, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                                 1e6 / hz if hz > 0 else -1, 0, 0, 0, 0, 0)


def _arrival(sc, summary, vid, s):
    v = sc.vehicle(vid)
    info = summary["vehicles"][vid]
    tgt = sc.target(info["target"])
    tr = crossing_time([x[:3] for x in s], (v.lon_deg, v.lat_deg), v.heading_deg)
    if tr is None:
        return None, None
    # within 250 m of the target: the 25 m/s aircraft fly <= 10 m off track, and a path may pass the
    # target's line farther out before it gets there
    tt = crossing_time([x[:3] for x in s if x[0] > tr + 1.0], (tgt.lon_deg, tgt.lat_deg),
                       info["approach_heading_deg"], max_lateral_m=250.0)
    return tr, tt


def measure(sc, summary, paths, samples, airspeed=None) -> dict:
    """Timing, cross-track and aligned separation of recorded SITL tracks."""
    out: dict = {"vehicles": {}, "fleet": {}}
    tracks = {}
    for vid, s in samples.items():
        info = summary["vehicles"][vid]
        tr, tt = _arrival(sc, summary, vid, s)
        rec = {"target": info["target"], "planned_s": info["arrival_time_s"], "release_t": tr, "arrival_t": tt,
               "flown_s": None, "error_s": None, "max_cross_track_m": None, "mean_cross_track_m": None}
        if tr is not None and tt is not None:
            rec["flown_s"] = round(tt - tr, 3)
            rec["error_s"] = round(tt - tr - info["arrival_time_s"], 3)
            a = np.array([x[:3] for x in s if tr <= x[0] <= tt])
            x, y = sc.frame.to_xy(a[:, 2], a[:, 1])
            if vid in paths:
                line = shapely.LineString(paths[vid])
                dist = shapely.distance(shapely.points(np.column_stack([x, y])), line)
                rec["max_cross_track_m"] = round(float(dist.max()), 1)
                rec["mean_cross_track_m"] = round(float(dist.mean()), 1)
            tracks[vid] = (a[:, 0] - tr, np.column_stack([x, y]), tt - tr)
            if airspeed and airspeed.get(vid):
                h = np.array([r for r in airspeed[vid] if tr <= r[0] <= tt])
                if len(h):
                    rec["mean_airspeed_eas"] = round(float(h[:, 1].mean()), 3)
                    rec["mean_groundspeed"] = round(float(h[:, 2].mean()), 3)
        out["vehicles"][vid] = rec
    errs = [abs(r["error_s"]) for r in out["vehicles"].values() if r["error_s"] is not None]
    out["fleet"]["worst_abs_error_s"] = round(max(errs), 3) if len(errs) == len(samples) else None
    targets = {vid: np.asarray(sc.target(summary["vehicles"][vid]["target"]).xy) for vid in tracks}
    out["fleet"]["min_separation_m"], out["fleet"]["min_separation_pair"] = _aligned_separation(
        tracks, targets, sc.mission.safety_distance_m)
    out["fleet"]["safety_distance_m"] = sc.mission.safety_distance_m
    return out


def _aligned_separation(tracks, targets: dict | None = None, dsafe: float = 0.0) -> tuple[float | None, list[str]]:
    """Closest horizontal approach of the tracks aligned at their release crossings. These tracks have no
    altitudes: two vehicles converging on one target point are left out while both are within ``dsafe`` of
    it (a shared target's layers are measured by `fly`, whose tracks have altitudes)."""
    rule = SeparationRule(dsafe, shared_target_exempt=True)
    vids = list(tracks)
    if len(vids) < 2 or len(vids) != len(tracks):
        return None, []
    t_end = max(tr[2] for tr in tracks.values())
    grid = np.arange(0.0, t_end, 0.1)
    pos = {}
    for vid, (t, xy, arr) in tracks.items():
        p = np.column_stack([np.interp(grid, t, xy[:, 0]), np.interp(grid, t, xy[:, 1])])
        p[grid > arr] = np.nan  # a vehicle drops out of the check once it has arrived
        pos[vid] = p
    best, pair = math.inf, []
    for i, a in enumerate(vids):
        for b in vids[i + 1:]:
            dd = np.hypot(*(pos[a] - pos[b]).T)
            ex = rule.exemption(pos[a], pos[b], targets[a], targets[b]) if targets else None
            if ex is not None:
                dd = np.where(ex, np.nan, dd)
            if np.all(np.isnan(dd)):
                continue
            m = float(np.nanmin(dd))
            if m < best:
                best, pair = m, [a, b]
    return round(best, 1), pair
