"""Re-reading exported mission files and checking them against the scenario and the summary."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry import LineString

from .checks import arrival_checks, clearance_m, leg_conflict, min_separation, nearest_target, separation_failure
from .errors import MissionFormatError
from .geodesy import GEOD, Atmosphere
from .geofence import fence_problem
from .items import MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT, mission_legs
from .mavlink.encode import compare_missions
from .mavlink.fencing import plan_fence
from .mavlink.files import read_plan, read_waypoints
from .scenario import Scenario
from .wind import ground_speed_true

LOITER_LIKE = {17, 18, 19, 31, 93, 112, 177}  # LOITER_*, NAV_DELAY, CONDITION_DELAY, DO_JUMP


def flight_of(items: list, home_alt: float | Atmosphere, speed_as_true: bool) -> tuple[list, np.ndarray, list[str]]:
    """(lon, lat) waypoints, the true speed in force on each leg (DO_CHANGE_SPEED read as EAS at the leg's
    end altitude) and the items a loiter-free mission must not have."""
    wps, eas = mission_legs(items)
    air = home_alt if isinstance(home_alt, Atmosphere) else Atmosphere(home_alt_amsl_m=home_alt)
    home_alt = air.home_alt_amsl_m
    if speed_as_true:
        speeds = np.array(eas)
    else:
        speeds = np.array([v if math.isnan(v) else air.eas_to_tas(v, home_alt + w[2]) for v, w in zip(eas, wps[1:])])
    bad = [f"item {k}: command {it.command} is not allowed in a loiter-free mission"
           for k, it in enumerate(items) if it.command in LOITER_LIKE]
    return [(w[1], w[0]) for w in wps], speeds, bad


@dataclass(frozen=True)
class _Context:
    """What the summary says about how the files were made."""

    summary: dict | None
    speed_as_true: bool
    xtrack_tol_m: float
    geo_factor: dict  # vehicle -> geometric / commanded speed of a timing-model plan

    @staticmethod
    def of(summary: dict | None) -> _Context:
        s = summary or {}
        tm = s.get("timing_model") or {}
        geo = {vid: r["geometric_commanded_speed_mps"] / r["commanded_speed_mps"]
               for vid, r in (tm.get("vehicles") or {}).items()
               if r.get("commanded_speed_mps") and r.get("geometric_commanded_speed_mps")}
        return _Context(summary, bool(s.get("export", {}).get("speed_as_true")),
                        float(s.get("export", {}).get("xtrack_tol_m", 2.0)), geo)

    def info(self, vid: str) -> dict:
        return (self.summary or {}).get("vehicles", {}).get(vid, {})


def verify_dir(sc: Scenario, out_dir: str | Path, *, time_tol_s: float = 0.05) -> dict:
    """Check every vehicle's files; returns {"vehicles": {...}, "failures": [...], "figures": {...}}."""
    out_dir = Path(out_dir)
    res: dict = {"vehicles": {}, "failures": [], "figures": {}}
    fail = res["failures"].append
    summary = None
    sp = out_dir / "summary.json"
    if sp.exists():
        try:
            summary = json.loads(sp.read_text())
        except ValueError:
            fail("summary.json is not valid JSON")
    ctx = _Context.of(summary)
    if ctx.geo_factor:
        res["figures"]["timing_model"] = ((summary or {}).get("timing_model") or {}).get("model")
    res["figures"]["wind"] = sc.mission.wind.as_dict()
    arrivals, tracks = {}, {}
    for veh in sc.vehicles:
        rec: dict = {}
        res["vehicles"][veh.id] = rec
        read = _read_files(out_dir, veh.id, fail)
        if read is None:
            continue
        items, doc = read
        got = _check_vehicle(sc, veh, items, ctx, rec, fail, time_tol_s, plan_fence(doc))
        if got is not None:
            arrivals[veh.id], tracks[veh.id] = got
    figs, fails = arrival_checks(sc, arrivals, 2 * time_tol_s, spread_tol_s=2 * time_tol_s, decimals=3)
    res["figures"].update(figs)
    res["failures"].extend(fails)
    _separation(sc, tracks, res)
    return res


def _read_files(out_dir: Path, vid: str, fail) -> tuple[list, dict] | None:
    """The vehicle's items from its .plan, which its .waypoints must match, and the .plan document."""
    try:
        _, items, doc = read_plan(out_dir / f"{vid}.plan")
        _, items_w = read_waypoints(out_dir / f"{vid}.waypoints")
    except MissionFormatError as e:
        fail(str(e))
        return None
    except FileNotFoundError as e:
        fail(f"{vid}: missing file {e.filename}")
        return None
    diff = compare_missions(items, items_w)
    if diff:
        fail(f"{vid}: .plan and .waypoints differ: {diff[0]}")
    return items, doc


def _check_vehicle(sc: Scenario, veh, items: list, ctx: _Context, rec: dict, fail, time_tol_s: float,
                   fence=None):
    """Every check of one vehicle's flight; returns (arrival time, track for the separation check) or None."""
    vid = veh.id
    wps, speeds, bad = flight_of(items, sc.mission.atmosphere, ctx.speed_as_true)
    for b in bad:
        fail(f"{vid}: {b}")
    if len(wps) < 3:
        fail(f"{vid}: fewer than three waypoints")
        return None
    ll = np.array(wps)
    fr = sc.frame
    info = ctx.info(vid)
    z_all = np.array([it.z for it in items if it.command in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND)])
    launched = any(it.command == MAV_CMD_NAV_TAKEOFF for it in items)
    # the release: the first waypoint on the vehicle's point (after a take-off and departure: not the first)
    ri = 0
    if launched:
        _, _, d_rel = GEOD.inv(ll[:, 0], ll[:, 1], np.full(len(ll), veh.lon_deg), np.full(len(ll), veh.lat_deg))
        near = np.nonzero(np.asarray(d_rel) <= RELEASE_MATCH_M)[0]
        ri = int(near[0]) if len(near) else 0
    # target: the waypoint on the assigned target (last but one: the last is the exit waypoint; from a runway
    # the first on the target after the release)
    if info.get("target") is None:
        ti, tgt = nearest_target(sc, fr.points_xy(ll))
    elif launched:
        tgt = sc.target(info["target"])
        _, _, d_t = GEOD.inv(ll[ri:, 0], ll[ri:, 1], np.full(len(ll) - ri, tgt.lon_deg),
                             np.full(len(ll) - ri, tgt.lat_deg))
        ti = ri + int(np.argmin(d_t))
    else:
        tgt, ti = sc.target(info["target"]), len(ll) - 2
    az, _, seg = GEOD.inv(ll[ri:ti, 0], ll[ri:ti, 1], ll[ri + 1:ti + 1, 0], ll[ri + 1:ti + 1, 1])
    z = z_all[ri:]
    dz = np.diff(z[: ti - ri + 1])
    if np.any(dz != 0.0):  # a climb to a layer: the legs' slant lengths are flown
        seg = np.hypot(seg, dz)
    v = speeds[ri:ti]
    # a timing model scaled the commanded speed so that the autopilot's corners take the planned time:
    # the geometric timing of the files is that of the geometric speed it started from
    vg = v * ctx.geo_factor.get(vid, 1.0)
    # ground speed on every leg's course in the scenario's wind (= the airspeed in still air)
    wind = sc.mission.wind
    gs = vg if wind.calm else ground_speed_true(vg, np.asarray(az), wind)
    t_arr = float(np.sum(seg / gs))
    release_s = float(info.get("release_time_s", 0.0)) if launched else 0.0
    _check_ends(veh, tgt, ll[ri:], ti - ri, rec, fail)
    rec.update(polyline_length_m=round(float(seg.sum()), 3), arrival_s=round(t_arr, 4),
               speed_min=round(float(v.min()), 4), speed_max=round(float(v.max()), 4))
    vt = veh.type
    if not np.all(np.isfinite(v)) or v.min() < vt.min_speed_mps - 1e-6 or v.max() > vt.max_speed_mps + 1e-6:
        fail(f"{vid}: speed {v.min():.3f}..{v.max():.3f} m/s outside {vt.min_speed_mps:.2f}.."
             f"{vt.max_speed_mps:.2f}")
    if info and abs(release_s + t_arr - info["arrival_time_s"]) > time_tol_s:
        fail(f"{vid}: files give arrival {release_s + t_arr:.3f} s, the plan {info['arrival_time_s']:.3f} s")
    xy = fr.points_xy(ll[ri: ti + 1])
    _check_turns(vid, vt, xy, gs, rec, fail)
    _check_clearance(sc, vid, LineString(xy), ctx.xtrack_tol_m, rec, fail)
    if launched:
        return _check_runway_flight(sc, veh, items, ll, z_all, speeds, ri, ti, release_s, t_arr, tgt, ctx, rec,
                                    fail, fence)
    if fence is not None:  # the .plan's own geofence: the whole flight (exit leg too) inside it
        problem = fence_problem(sc, fence, fr.points_xy(ll))
        rec["inside_fence"] = problem is None
        if problem:
            fail(f"{vid}: the flight {problem} of its .plan file")
    if len(ll) > ti + 1:  # the exit leg past the target (to the last waypoint)
        problem = leg_conflict(sc, LineString(fr.points_xy(ll[ti:])))
        if problem == "leaves the operating area":
            fail(f"{vid}: the exit leg past {tgt.id} leaves the operating area")
        elif problem is not None:
            fail(f"{vid}: the exit leg past {tgt.id} enters an obstacle or threat ({problem})")
    return t_arr, (np.concatenate([[0.0], np.cumsum(seg / gs)]), xy, np.asarray(tgt.xy), z[: ti + 1])


RELEASE_MATCH_M = 5.0  # a waypoint this close to the vehicle's point is its release (as the shared checker reads it)


def _check_runway_flight(sc, veh, items, ll, z_all, speeds, ri: int, ti: int, release_s: float, t_arr: float, tgt,
                         ctx, rec: dict, fail, fence):
    """A flight from a runway: the departure before the release and the recovery after the target, both
    flown at the speeds the files command (not timed against the plan, but clear of obstacles, threats and
    the area, inside the fence, within the turn limits), and the whole flight's track on the mission clock
    for the separation check: on the runway until its take-off (the release less the departure's flight
    time), on the ground again from its touchdown."""
    vid = veh.id
    fr = sc.frame
    la = veh.launch
    wind = sc.mission.wind
    if items[-1].command != MAV_CMD_NAV_LAND:
        fail(f"{vid}: the mission from a runway ends with command {items[-1].command}, not a landing (NAV_LAND)")
    xy_all = fr.points_xy(ll)
    # the take-off roll and climb-out: from the threshold along the runway to the first waypoint
    pts = np.vstack([np.asarray(la.xy, float)[None, :], xy_all])
    z = np.concatenate([[0.0], z_all])
    lon = np.concatenate([[la.lon_deg], ll[:, 0]])
    lat = np.concatenate([[la.lat_deg], ll[:, 1]])
    az, _, seg = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    seg = np.hypot(np.asarray(seg), np.diff(z))
    v_leg = np.concatenate([[speeds[0] if len(speeds) else veh.type.speed_mps], speeds])
    v_leg = np.where(np.isfinite(v_leg), v_leg, veh.type.speed_mps)
    gs = v_leg if wind.calm else ground_speed_true(v_leg, np.asarray(az), wind)
    dt = seg / gs
    t = np.concatenate([[0.0], np.cumsum(dt)])
    # the timed path keeps its planned timing: the clock is anchored at the release (point ri + 1 here)
    t = t - t[ri + 1] + release_s
    takeoff_s, land_s = float(t[0]), float(t[-1])
    rec.update(takeoff_s=round(takeoff_s, 2), landing_s=round(land_s, 2))
    planned = ctx.info(vid)
    if planned.get("takeoff_time_s") is not None and abs(takeoff_s - planned["takeoff_time_s"]) > 1.0:
        fail(f"{vid}: the files' departure takes off at {takeoff_s:.1f} s, the plan at "
             f"{planned['takeoff_time_s']:.1f} s")
    for part, a, b in (("departure", 0, ri + 1), ("recovery", ti + 1, len(pts))):
        if b - a < 2:
            continue
        line = LineString(pts[a:b])
        problem = leg_conflict(sc, line)
        if problem is not None:
            fail(f"{vid}: its {part} {problem}")
        vt = veh.type
        _check_turns(vid, vt, pts[a:b], gs[a:b - 1] if b - 1 > a else gs[a:b], {}, fail)
    if fence is not None:
        problem = fence_problem(sc, fence, pts[1:])
        rec["inside_fence"] = problem is None
        if problem:
            fail(f"{vid}: the flight {problem} of its .plan file")
    return release_s + t_arr, (t, pts, np.asarray(tgt.xy), z, (takeoff_s, land_s))


def _check_ends(veh, tgt, ll: np.ndarray, ti: int, rec: dict, fail) -> None:
    """Release point and heading, target point and approach heading (1 m, 1 deg)."""
    vid = veh.id
    _, _, dt = GEOD.inv(ll[ti, 0], ll[ti, 1], tgt.lon_deg, tgt.lat_deg)
    _, _, d0 = GEOD.inv(ll[0, 0], ll[0, 1], veh.lon_deg, veh.lat_deg)
    h0, _, _ = GEOD.inv(ll[0, 0], ll[0, 1], ll[1, 0], ll[1, 1])
    _, az_back, _ = GEOD.inv(ll[ti - 1, 0], ll[ti - 1, 1], ll[ti, 0], ll[ti, 1])
    h_arr = (az_back + 180) % 360
    herr0 = abs((h0 - veh.heading_deg + 180) % 360 - 180)
    herr = min(abs((h_arr - h + 180) % 360 - 180) for h in tgt.approach_headings_deg)
    rec.update(target=tgt.id, release_miss_m=round(d0, 3), target_miss_m=round(dt, 3),
               release_heading_err_deg=round(herr0, 3), approach_heading_err_deg=round(herr, 3))
    if d0 > 1.0:
        fail(f"{vid}: first waypoint is {d0:.1f} m from the release point")
    if dt > 1.0:
        fail(f"{vid}: target waypoint is {dt:.1f} m from target {tgt.id}")
    if herr0 > 1.0:
        fail(f"{vid}: leaves {herr0:.2f} deg off its release heading")
    if herr > 1.0:
        fail(f"{vid}: arrives at {tgt.id} {herr:.2f} deg off its approach heading")


def _check_turns(vid: str, vt, xy: np.ndarray, gs: np.ndarray, rec: dict, fail) -> None:
    """At most 10 deg per waypoint, and the lateral acceleration at the ground speed within the limit."""
    d = np.diff(xy, axis=0)
    hd = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(hd) + np.pi) % (2 * np.pi) - np.pi)
    sl = np.hypot(d[:, 0], d[:, 1])
    if not len(turn):
        return
    acc = turn / ((sl[:-1] + sl[1:]) / 2) * gs[1:] ** 2
    rec.update(max_turn_deg=round(math.degrees(float(turn.max())), 3), max_lateral_accel=round(float(acc.max()), 3))
    if acc.max() > vt.max_lateral_accel_mps2 * 1.05:
        fail(f"{vid}: a turn needs {acc.max():.2f} m/s^2 (limit {vt.max_lateral_accel_mps2:g})")
    if math.degrees(turn.max()) > 10.0 + 1e-6:
        fail(f"{vid}: one waypoint turns {math.degrees(turn.max()):.1f} deg (max 10)")


def _check_clearance(sc: Scenario, vid: str, line: LineString, xtrack_tol: float, rec: dict, fail) -> None:
    """Clear of obstacles and threats by the scenario's clearance, less what the waypoint polyline may
    cut inside a curve; inside the area."""
    clear = clearance_m(sc, line)
    rec["clearance_m"] = None if clear is None else round(clear, 2)
    need = sc.mission.clearance_m - xtrack_tol - 0.5
    if clear is not None and clear <= 0:
        fail(f"{vid}: path touches an obstacle or threat ({clear:.1f} m)")
    elif clear is not None and clear < need:
        fail(f"{vid}: path passes {clear:.1f} m from an obstacle or threat; the scenario asks for "
             f"{sc.mission.clearance_m:g} m (network.clearance_m, less the {xtrack_tol:g} m cross-track "
             "tolerance)")
    if not sc.area.buffer(1.0).contains(line):
        fail(f"{vid}: path leaves the operating area")


def _separation(sc: Scenario, tracks: dict, res: dict) -> None:
    """Time-synchronous separation of the polyline flights (each vehicle until it arrives)."""
    if len(tracks) < 2:
        return
    dt = 0.25
    smp = {}
    end = max(tr[0][-1] for tr in tracks.values())
    for vid, tr in tracks.items():
        ct, pts, txy, z = tr[:4]
        if len(tr) > 4:  # from a runway: the whole flight on the mission clock, airborne between its two times
            t = np.arange(0.0, end + 1e-9, dt)
            up, down = tr[4]
            smp[vid] = (np.column_stack([np.interp(t, ct, pts[:, 0]), np.interp(t, ct, pts[:, 1])]), txy,
                        np.interp(t, ct, z), (t >= up) & (t <= down))
            continue
        t = np.arange(0.0, ct[-1] + 1e-9, dt)
        smp[vid] = (np.column_stack([np.interp(t, ct, pts[:, 0]), np.interp(t, ct, pts[:, 1])]), txy,
                    np.interp(t, ct, z))
    dsafe = sc.mission.safety_distance_m
    dmin, worst = min_separation(smp, sc.mission.separation_rule)
    res["figures"]["min_separation_m"] = round(dmin, 2) if np.isfinite(dmin) else None
    problem = separation_failure(dmin, worst, dsafe, sc.mission.separation_rule)
    if problem:
        res["failures"].append(problem)
