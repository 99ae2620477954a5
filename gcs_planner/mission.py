"""Neutral mission items from timed trajectories (no MAVLink library in here).

Per vehicle: home = release point; DO_CHANGE_SPEED (in force from the release point on);
NAV_WAYPOINT at the release point; waypoints sampled from the trajectory (straight pieces as
single legs, curves sampled so the polyline stays within a cross-track tolerance of the planned
curve and no waypoint turns more than 10 deg); the target waypoint exactly on the target; an exit
waypoint along the approach heading. The commanded speed is derived from the polyline actually
flown (its length over the planned arrival time), so the planned arrival time holds for it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .coordinate import FleetPlan, VehiclePlan
from .geodesy import GEOD
from .items import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_LAND_START,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_MISSION,
    NAN,
    MissionItem,
    VehicleMission,
)
from .runway import DEFAULT_EXIT_M, exit_leg_clear, fit_exit_leg  # noqa: F401 (exit_leg_clear: part of the API)
from .wind import PathTiming, ground_speed_true

DEFAULT_XTRACK_TOL_M = 2.0
MAX_TURN_PER_WAYPOINT_DEG = 10.0
# the sampler aims below the limit: chords of a curve whose curvature changes along them (clothoids),
# the exact target point and the lon/lat rounding can add a few hundredths of a degree, and a file
# turning 10.03 deg at one waypoint fails `verify` (seen at 25 m/s)
SAMPLING_TURN_DEG = 9.5
ACCEPT_RADIUS_M = 0.0  # p2 = 0 on straight-leg waypoints: the autopilot's own WP_RADIUS / turn scaling applies
MIN_WAYPOINT_SPACING_M = 1.0
# Turn anticipation: ArduPlane's L1 controller steers at a point on the *current* leg's line, so on a
# densely sampled curve it lags outwards by about L1^2 * kappa / 2 and arrives late. Curve waypoints
# therefore carry an acceptance radius (NAV_WAYPOINT param2, which in ArduPlane replaces the
# turn-scaled WP_RADIUS) of 0.7 L1: the autopilot moves on to the next leg early and flies the curve.
# ArduPlane stores that radius in one byte, so it is capped at 255 m.
ANTICIPATION_FACTOR = 0.7
MAX_ACCEPT_RADIUS_M = 255.0
DEFAULT_L1_PERIOD_S = 17.0  # ArduPlane NAVL1_PERIOD default
DEFAULT_L1_DAMPING = 0.75  # ArduPlane NAVL1_DAMPING default
TAKEOFF_PITCH_DEG = 10.0  # NAV_TAKEOFF param1: ArduPlane's minimum pitch while it climbs out
# the landing itself (NAV_LAND's leg) begins on the glide path at this height: PX4 aborts a landing whose terrain
# estimate it does not have within a timeout, and the SIH airplane's range finder does not see the ground from
# 130 m (measured: the aircraft returning at 130 and 160 m held "above landing waypoint", the one at 100 m landed)
FINAL_FIX_ALT_M = 40.0


def anticipation_radius(speed_mps: float, l1_period_s: float = DEFAULT_L1_PERIOD_S,
                        l1_damping: float = DEFAULT_L1_DAMPING) -> float:
    """Acceptance radius for curve waypoints: 0.7 x the L1 distance at the speed, at most 255 m (whole metres)."""
    l1 = l1_damping * l1_period_s * speed_mps / math.pi
    return float(min(MAX_ACCEPT_RADIUS_M, round(ANTICIPATION_FACTOR * l1)))
# airspeed window the autopilots accept at all (ArduPlane AIRSPEED_MAX is limited to 100 m/s;
# PX4 and smaller airframes set lower limits): outside it only a warning
AIRSPEED_WARN_RANGE = (5.0, 100.0)


END_CHORD_TURN_DEG = 1.0  # a curve right at the release point or the target: heading change of its end chord


def sample_curve_points(traj_s: np.ndarray, traj_k: np.ndarray, tol_m: float,
                        traj_h: np.ndarray | None = None) -> np.ndarray:
    """Arc lengths of the waypoints along a dense trajectory.

    Every dense point where a straight piece meets a curve is kept; each curved run between two
    such points is split evenly with a step h satisfying kmax*h^2/8 <= tol (chord error) and
    kmax*h <= 10 deg. When a curve begins right at the release point (or ends right at the
    target) the first (last) chord would leave (arrive) off the release (approach) heading; with
    the headings ``traj_h`` given, an extra waypoint where the heading has turned
    END_CHORD_TURN_DEG keeps that chord within about half of it.
    """
    k = np.abs(traj_k)
    n = len(traj_s)
    straight = (k[:-1] == 0) & (k[1:] == 0)
    # run boundaries: indices where the segment type changes
    change = np.nonzero(straight[1:] != straight[:-1])[0] + 1
    bounds = np.concatenate([[0], change, [n - 1]])
    out = [float(traj_s[0])]
    for a, b in zip(bounds[:-1], bounds[1:]):
        if straight[a]:
            out.append(float(traj_s[b]))
            continue
        kmax = float(k[a:b + 1].max())
        span = float(traj_s[b] - traj_s[a])
        h = min(math.sqrt(8.0 * tol_m / kmax), math.radians(SAMPLING_TURN_DEG) / kmax)
        m = max(1, math.ceil(span / h))
        out.extend(np.linspace(traj_s[a], traj_s[b], m + 1)[1:].tolist())
    s = np.array(out)
    keep = np.concatenate([[True], np.diff(s) > MIN_WAYPOINT_SPACING_M])
    keep[-1] = True
    s = s[keep]
    # the dropped near-duplicate before the end point must not leave a tiny last leg either
    if len(s) > 2 and s[-1] - s[-2] <= MIN_WAYPOINT_SPACING_M:
        s = np.delete(s, -2)
    if traj_h is not None and len(s) > 2:
        s = _end_chords(s, np.asarray(traj_s, float), np.asarray(traj_h, float))
    return s


def _end_chords(s: np.ndarray, ts: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Add a waypoint where the heading has turned END_CHORD_TURN_DEG when the first chord (from the
    release point) or the last (into the target) spans more than twice that turn."""
    lim = math.radians(END_CHORD_TURN_DEG)
    extra = []
    if abs(np.interp(s[1], ts, h) - h[0]) > 2 * lim:
        k0 = int(np.argmax(np.abs(h - h[0]) > lim))
        extra.append(float(np.interp(lim, np.abs(h[: k0 + 1] - h[0]), ts[: k0 + 1])))
    if abs(np.interp(s[-2], ts, h) - h[-1]) > 2 * lim:
        rh = np.abs(h[::-1] - h[-1])
        k1 = int(np.argmax(rh > lim))
        extra.append(float(np.interp(lim, rh[: k1 + 1], ts[::-1][: k1 + 1])))
    extra = [e for e in extra if np.min(np.abs(s - e)) > MIN_WAYPOINT_SPACING_M]
    return np.sort(np.concatenate([s, extra])) if extra else s


def vehicle_mission(plan: FleetPlan, vp: VehiclePlan, *, xtrack_tol_m: float = DEFAULT_XTRACK_TOL_M,
                    exit_m: float = DEFAULT_EXIT_M, speed_as_true: bool = False,
                    l1_period_s: float = DEFAULT_L1_PERIOD_S, l1_damping: float = DEFAULT_L1_DAMPING,
                    anticipation_m: float | None = None) -> VehicleMission:
    sc = plan.scenario
    veh = sc.vehicle(vp.vehicle_id)
    tgt = sc.target(vp.target_id)
    tr = vp.trajectory
    s = sample_curve_points(tr.s, tr.curvature, xtrack_tol_m, tr.heading)
    if vp.altitude is not None:  # the climb to a layer begins and ends on a waypoint
        s = _with_points(s, (vp.altitude.climb_from_s, vp.altitude.climb_to_s))
    px = np.interp(s, tr.s, tr.x)
    py = np.interp(s, tr.s, tr.y)
    lon, lat = sc.frame.to_lonlat(px, py)
    lon = np.asarray(lon, float).copy()
    lat = np.asarray(lat, float).copy()
    # exact release point and target
    lon[0], lat[0] = veh.lon_deg, veh.lat_deg
    lon[-1], lat[-1] = tgt.lon_deg, tgt.lat_deg
    az, _, seg = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    poly_len = float(np.sum(seg))
    t_arr = vp.arrival_time_s
    wind = sc.mission.wind
    if wind.calm:
        v_true = poly_len / t_arr
    else:  # the one true airspeed that flies the waypoint legs (their geodesic courses) in t_arr in the wind
        v_true = PathTiming(np.asarray(seg), np.asarray(az), wind=wind).airspeed_for(
            t_arr, wind.speed_mps * 1.0001 + 1e-3, 10.0 * veh.type.speed_mps)
    alt = veh.altitude_m
    alt_amsl = sc.mission.home_alt_amsl_m + alt
    # a climb's waypoints at whole metres: ArduPilot stores altitudes in whole centimetres, cutting off what
    # a float's tenths and hundredths leave below them (129.85 m is held as 129.84 m)
    z = np.full(len(s), float(alt)) if vp.altitude is None else np.round(vp.altitude.at(s))
    if vp.altitude is None:
        v_cmd = v_true if speed_as_true else sc.mission.atmosphere.tas_to_eas(v_true, alt_amsl)
    else:
        v_true, v_cmd, poly_len = _layered_speed(sc, np.asarray(seg), np.asarray(az), z, t_arr, speed_as_true,
                                                 veh.type.speed_mps)
    if vp.recovery is not None:  # from a runway: the exit leg the recovery was planned with
        exit_used, exit_note = vp.recovery.exit_m, None
    else:
        exit_used, exit_note = fit_exit_leg(sc, tgt, vp.approach_heading_deg, exit_m)
    elon, elat, _ = GEOD.fwd(tgt.lon_deg, tgt.lat_deg, vp.approach_heading_deg, exit_used)
    items = [MissionItem(command=MAV_CMD_DO_CHANGE_SPEED, frame=MAV_FRAME_MISSION, param1=0.0, param2=v_cmd,
                         param3=-1.0)]
    k_at = np.abs(np.interp(s, tr.s, tr.curvature))
    on_curve = k_at > 0
    on_curve[0] = on_curve[-1] = False
    rho = anticipation_radius(v_true, l1_period_s, l1_damping) if anticipation_m is None else anticipation_m
    for la, lo, c, zk in zip(lat, lon, on_curve, z):
        items.append(MissionItem(command=MAV_CMD_NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, param1=0.0,
                                 param2=rho if c else ACCEPT_RADIUS_M, param3=0.0, param4=NAN, x=float(la),
                                 y=float(lo), z=float(zk)))
    target_index = len(items) - 1
    items.append(MissionItem(command=MAV_CMD_NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, param1=0.0,
                             param2=ACCEPT_RADIUS_M, param3=0.0, param4=NAN, x=float(elat), y=float(elon),
                             z=float(z[-1])))
    release_index = 1
    if vp.departure is not None:  # from a runway: take-off, departure, the timed path, recovery
        head = _departure_items(sc, vp, xtrack_tol_m, l1_period_s, l1_damping, anticipation_m)
        timed = items[1:]
        speed = items[0]
        # the timed speed from the release point on: after its waypoint
        items = head + timed[:1] + [speed] + timed[1:]
        release_index = len(head)
        target_index += len(head)
        # the exit and the return at the recovery's speed (the nominal one, or a little off it to keep apart)
        items.insert(target_index + 1, _nominal_speed_item(sc, veh, None if vp.recovery is None
                                                           else vp.recovery.speed_mps,
                                                           None if vp.recovery is None else vp.recovery.return_alt_m))
        if vp.recovery is not None:  # the climb (or descent) to the return altitude begins at the target
            items[target_index + 2] = dataclasses.replace(
                items[target_index + 2], z=float(np.round(vp.recovery.leg.z[vp.recovery.exit_index])))
        items += _recovery_items(sc, vp, xtrack_tol_m, l1_period_s, l1_damping, anticipation_m, target_index)
    warnings = [f"{vp.vehicle_id}: {exit_note}"] if exit_note else []
    if not AIRSPEED_WARN_RANGE[0] <= v_cmd <= AIRSPEED_WARN_RANGE[1]:
        warnings.append(f"{vp.vehicle_id}: commanded airspeed {v_cmd:.1f} m/s is outside the usual autopilot "
                        f"airspeed window {AIRSPEED_WARN_RANGE[0]:g}..{AIRSPEED_WARN_RANGE[1]:g} m/s "
                        "(check AIRSPEED_MIN/MAX or FW_AIRSPD_MIN/MAX)")
    home = (veh.lat_deg, veh.lon_deg) if veh.launch is None else (veh.launch.lat_deg, veh.launch.lon_deg)
    return VehicleMission(vehicle_id=vp.vehicle_id, home=(*home, sc.mission.home_alt_amsl_m),
                          items=tuple(items), planned_speed_mps=vp.speed_mps, commanded_true_speed_mps=v_true,
                          commanded_speed_mps=v_cmd, polyline_length_m=poly_len, planned_length_m=vp.length_m,
                          arrival_time_s=t_arr, altitude_m=alt, target_index=target_index, warnings=tuple(warnings),
                          release_index=release_index)


def _leg_waypoints(sc, leg, a: int, b: int, tol: float, rho: float, zs=None) -> list[MissionItem]:
    """NAV_WAYPOINTs along the dense runway leg ``leg`` from dense point ``a`` to ``b`` (both included)."""
    s = sample_curve_points(leg.s[a:b + 1], leg.curvature[a:b + 1], tol, leg.angle[a:b + 1])
    x = np.interp(s, leg.s, leg.x)
    y = np.interp(s, leg.s, leg.y)
    z = np.round(np.interp(s, leg.s, leg.z)) if zs is None else np.full(len(s), float(zs))
    lon, lat = sc.frame.to_lonlat(x, y)
    k_at = np.abs(np.interp(s, leg.s, leg.curvature))
    out = []
    for la, lo, zk, kk in zip(np.atleast_1d(lat), np.atleast_1d(lon), z, k_at):
        out.append(MissionItem(command=MAV_CMD_NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, param1=0.0,
                               param2=rho if kk > 0 else ACCEPT_RADIUS_M, param3=0.0, param4=NAN, x=float(la),
                               y=float(lo), z=float(zk)))
    return out


def _nominal_speed_item(sc, veh, v: float | None = None, alt_m: float | None = None) -> MissionItem:
    """DO_CHANGE_SPEED to the vehicle's nominal airspeed (the departure is flown at it), or to the true airspeed
    ``v`` (a recovery's) at ``alt_m`` above home (its return altitude; default the vehicle's)."""
    v = veh.type.speed_mps if v is None else v
    alt = veh.altitude_m if alt_m is None else alt_m
    eas = sc.mission.atmosphere.tas_to_eas(v, sc.mission.home_alt_amsl_m + alt)
    return MissionItem(command=MAV_CMD_DO_CHANGE_SPEED, frame=MAV_FRAME_MISSION, param1=0.0, param2=float(eas),
                       param3=-1.0)


def _departure_items(sc, vp, tol: float, l1_period_s: float, l1_damping: float, anticipation_m) -> list[MissionItem]:
    """NAV_TAKEOFF (to the mission altitude, towards the climb-out's end), the nominal speed, and the
    departure's waypoints from the climb-out's end up to (not including) the release point."""
    veh = sc.vehicle(vp.vehicle_id)
    dep = vp.departure
    leg = dep.leg
    ci = dep.climb_end_index
    rho = anticipation_radius(veh.type.speed_mps, l1_period_s, l1_damping) if anticipation_m is None \
        else anticipation_m
    wps = _leg_waypoints(sc, leg, ci, len(leg.s) - 1, tol, rho, zs=veh.altitude_m)[:-1]
    c = wps[0]
    takeoff = MissionItem(command=MAV_CMD_NAV_TAKEOFF, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, param1=TAKEOFF_PITCH_DEG,
                          param4=NAN, x=c.x, y=c.y, z=float(veh.altitude_m))
    return [takeoff, _nominal_speed_item(sc, veh)] + wps


def _recovery_items(sc, vp, tol: float, l1_period_s: float, l1_damping: float, anticipation_m,
                    target_index: int) -> list[MissionItem]:
    """After the exit waypoint: the return on the vehicle's own altitude to the final approach's gate,
    DO_LAND_START (when the airfield asks for it), the gate, the final fix on the glide path FINAL_FIX_ALT_M
    high, and NAV_LAND on the runway (the nominal speed
    from the target on is inserted after the target waypoint by the caller)."""
    veh = sc.vehicle(vp.vehicle_id)
    rec = vp.recovery
    leg = rec.leg
    rho = anticipation_radius(veh.type.speed_mps, l1_period_s, l1_damping) if anticipation_m is None \
        else anticipation_m
    wps = _leg_waypoints(sc, leg, rec.exit_index, rec.gate_index, tol, rho)[1:]
    gate = wps[-1]
    final = []
    if rec.return_alt_m > FINAL_FIX_ALT_M:  # on the glide path where it is FINAL_FIX_ALT_M high
        f = (rec.return_alt_m - FINAL_FIX_ALT_M) / rec.return_alt_m
        g, t = np.array([leg.x[rec.gate_index], leg.y[rec.gate_index]]), np.array([leg.x[-1], leg.y[-1]])
        fx, fy = g + f * (t - g)
        flon, flat = sc.frame.to_lonlat(fx, fy)
        final = [MissionItem(command=MAV_CMD_NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, param1=0.0,
                             param2=ACCEPT_RADIUS_M, param3=0.0, param4=NAN, x=float(flat), y=float(flon),
                             z=float(FINAL_FIX_ALT_M))]
    lon, lat = sc.frame.to_lonlat(leg.x[-1], leg.y[-1])
    land_start = MissionItem(command=MAV_CMD_DO_LAND_START, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, x=gate.x, y=gate.y,
                             z=0.0)
    land = MissionItem(command=MAV_CMD_NAV_LAND, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, param4=NAN, x=float(lat),
                       y=float(lon), z=0.0)
    return wps[:-1] + ([land_start] if veh.launch.land_start else []) + [gate] + final + [land]


def _with_points(s: np.ndarray, extra: tuple[float, ...]) -> np.ndarray:
    """Waypoint arc lengths ``s`` with the points ``extra`` added (a near-duplicate is moved onto it)."""
    s = np.array(s, float)
    for e in extra:
        k = int(np.argmin(np.abs(s - e)))
        if abs(s[k] - e) <= MIN_WAYPOINT_SPACING_M:
            if 0 < k < len(s) - 1:
                s[k] = e
        else:
            s = np.sort(np.append(s, e))
    return s


def _layered_speed(sc, seg: np.ndarray, az: np.ndarray, z: np.ndarray, t_arr: float, speed_as_true: bool,
                   v_nominal: float) -> tuple[float, float, float]:
    """(true airspeed at the mission altitude, commanded speed, flown length) of a path that climbs to a layer:
    the one commanded speed with which the legs, read as the autopilot and `verify` read them (their slant
    length; equivalent airspeed flown as the true airspeed of each leg's end altitude), take ``t_arr``."""
    from scipy.optimize import brentq

    slant = np.hypot(seg, np.diff(z))
    air = sc.mission.atmosphere
    ratio = np.ones(len(slant)) if speed_as_true else \
        np.array([air.eas_to_tas(1.0, sc.mission.home_alt_amsl_m + zk) for zk in z[1:]])
    wind = sc.mission.wind

    def flight_time(cmd: float) -> float:
        tas = cmd * ratio
        gs = tas if wind.calm else ground_speed_true(tas, az, wind)
        return float(np.sum(slant / gs))

    lo = (wind.speed_mps * 1.0001 + 1e-3) / float(ratio.min())
    cmd = brentq(lambda c: flight_time(c) - t_arr, lo, 10.0 * v_nominal, xtol=1e-9)
    return float(cmd * ratio[0]), float(cmd), float(slant.sum())


def fleet_missions(plan: FleetPlan, **kwargs) -> list[VehicleMission]:
    return [vehicle_mission(plan, vp, **kwargs) for vp in plan.vehicles]
