"""Flying a directory of exported missions and measuring timing, tracking and separation."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Point

from ..checks import arrival_checks, clearance_m, min_separation, nearest_target, separation_failure
from ..errors import MissionFormatError, UsageError
from ..items import MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF, MissionItem, mission_legs
from ..mavlink.files import read_mission_file
from ..scenario import Scenario, load_scenario, with_overrides
from ..wind import Wind, local_wind_vector, wind_from_local
from .model import AutopilotParams, FleetSim

RECORD_DT_S = 0.25


@dataclass(frozen=True, slots=True, kw_only=True)
class FlightResult:
    doc: dict  # flight.json content
    tracks: dict  # vehicle id -> (t, x, y) flown until the end of the run
    ok: bool


def in_scenario_wind(params: AutopilotParams, sc: Scenario, force: bool = False) -> AutopilotParams:
    """The params flying the scenario's wind, unless they already carry a wind of their own (a caller's
    local-frame vector) and ``force`` is not set."""
    if any(params.wind_mps) and not force:
        return params
    return dataclasses.replace(params, wind_mps=tuple(float(x) for x in local_wind_vector(sc.mission.wind, sc.frame)))


def fleet_sim_for(sc: Scenario, missions: dict[str, list[MissionItem]], params: AutopilotParams,
                  takeoff_s: dict[str, float] | None = None
                  ) -> tuple[FleetSim, list[str], list[np.ndarray], list[np.ndarray]]:
    """A FleetSim of every vehicle's mission items (waypoints projected into the scenario's frame).

    A mission beginning with NAV_TAKEOFF starts on its runway threshold (a first waypoint at altitude 0)
    and waits there until its take-off time (``takeoff_s``); the take-off is modelled as a straight climb-out
    to the first waypoint at the speed the mission commands first (no ground roll)."""
    vids = [v.id for v in sc.vehicles if v.id in missions]
    wps_xy, speeds, alts, headings, amax, accept, wp_alt = [], [], [], [], [], [], []
    starts = np.zeros(len(vids))
    for n_v, vid in enumerate(vids):
        veh = sc.vehicle(vid)
        wps, sp = mission_legs(missions[vid])
        if len(wps) < 2 or any(math.isnan(s) for s in sp):
            raise MissionFormatError(f"{vid}: mission needs a speed command and at least two waypoints")
        if missions[vid][0].command == MAV_CMD_NAV_TAKEOFF and veh.launch is not None:
            la = veh.launch
            wps = [(la.lat_deg, la.lon_deg, 0.0, 0.0)] + list(wps)
            sp = [sp[0]] + list(sp)
            starts[n_v] = (takeoff_s or {}).get(vid, 0.0)
        lat = np.array([w[0] for w in wps])
        lon = np.array([w[1] for w in wps])
        x, y = sc.frame.to_xy(lon, lat)
        wps_xy.append(np.column_stack([x, y]))
        accept.append(np.array([w[3] for w in wps]))
        speeds.append(np.array(sp))
        alts.append(sc.mission.home_alt_amsl_m + wps[0][2])
        wp_alt.append(np.array([w[2] for w in wps]))
        headings.append(veh.angle_rad)
        amax.append(veh.type.max_lateral_accel_mps2)
    headings = np.array(headings)
    for n_v, vid in enumerate(vids):  # from a runway: the first leg's course (the runway heading)
        if missions[vid][0].command == MAV_CMD_NAV_TAKEOFF and sc.vehicle(vid).launch is not None:
            d = wps_xy[n_v][1] - wps_xy[n_v][0]
            headings[n_v] = math.atan2(d[1], d[0])
    w = np.asarray(params.wind_mps, float)
    if w.any():  # released crabbing into the wind, so that the ground course is the release heading
        tas = np.array([s[0] for s in speeds]) / np.sqrt(sc.mission.atmosphere.density_ratio(np.array(alts)))
        cross = -w[0] * np.sin(headings) + w[1] * np.cos(headings)
        headings = headings - np.arcsin(np.clip(cross / tas, -1.0, 1.0))
    sim = FleetSim(wps_xy, speeds, np.array(alts), headings, np.array(amax), params, accept,
                   sc.mission.atmosphere, wp_alt)
    sim.start_s = starts
    sim.lands = np.array([bool(missions[v]) and missions[v][-1].command == MAV_CMD_NAV_LAND for v in vids])
    return sim, vids, wps_xy, speeds


def _fly_until_arrived(sim: FleetSim, wps_xy: list, speeds: list, tgt_xy: np.ndarray, params: AutopilotParams,
                       to_the_end: bool = False):
    """Step the fleet until every vehicle has crossed the line through its target (perpendicular to its
    last leg into it, within 1 km of it, on that leg or later) and 5 s more (``to_the_end``: until every
    vehicle has also reached its last waypoint, a landing's touchdown). Returns the crossing times
    (nan: never) and the positions recorded every RECORD_DT_S."""
    n = len(wps_xy)
    target_leg = []
    for i in range(n):
        d = np.hypot(wps_xy[i][:, 0] - tgt_xy[i, 0], wps_xy[i][:, 1] - tgt_xy[i, 1])
        on = np.nonzero(d < 1.0)[0]
        target_leg.append(int(on[0] if to_the_end else on[-1]) if len(on) else len(d) - 2)
    target_leg = np.array(target_leg)
    # approach direction: the vehicle's last leg into the target waypoint
    app = np.array([wps_xy[i][target_leg[i]] - wps_xy[i][target_leg[i] - 1] for i in range(n)])
    app /= np.hypot(app[:, 0], app[:, 1])[:, None]
    arrival = np.full(n, np.nan)
    prev_along = ((sim.pos - tgt_xy) * app).sum(1)
    rec_every = max(1, int(round(RECORD_DT_S / params.dt_s)))
    t_rec, p_rec, z_rec = [0.0], [sim.pos.copy()], [sim.z.copy()]
    t_max = 4.0 * max(float(np.sum(np.hypot(*np.diff(w, axis=0).T)) / np.min(s)) for w, s in zip(wps_xy, speeds)) \
        + 60.0 + float(np.max(sim.start_s))
    k = 0
    while not np.all(sim.done) and sim.t < t_max:
        sim.step()
        k += 1
        along = ((sim.pos - tgt_xy) * app).sum(1)
        lateral = np.abs((sim.pos - tgt_xy)[:, 0] * app[:, 1] - (sim.pos - tgt_xy)[:, 1] * app[:, 0])
        cross = np.isnan(arrival) & (prev_along < 0) & (along >= 0) & (sim.leg >= target_leg) & (lateral < 1000.0)
        if cross.any():
            frac = -prev_along[cross] / (along[cross] - prev_along[cross])
            arrival[cross] = sim.t - params.dt_s + frac * params.dt_s
        prev_along = along
        if k % rec_every == 0:
            t_rec.append(sim.t)
            p_rec.append(sim.pos.copy())
            z_rec.append(sim.z.copy())
        if np.all(~np.isnan(arrival)) and sim.t > np.nanmax(arrival) + 5.0 and (not to_the_end or np.all(sim.done)):
            break
    return arrival, np.array(t_rec), np.array(p_rec), np.array(z_rec)  # p_rec: (T, n, 2), z_rec: (T, n)


def _vehicle_figures(sc: Scenario, vid: str, target: str, arrival: float, t_rec: np.ndarray, pos: np.ndarray,
                     planned: dict | None, planned_paths: dict | None, arrival_tol_s: float, failures: list,
                     release_s: float = 0.0) -> dict:
    """One vehicle's flown arrival against the plan, cross-track error and clearance (from its release until it
    arrives)."""
    alive = (t_rec <= (arrival if not np.isnan(arrival) else t_rec[-1])) & (t_rec >= release_s)
    track = LineString(pos[alive]) if alive.sum() > 1 else None
    clear = None if track is None else clearance_m(sc, track)
    xt = None
    if planned_paths and vid in planned_paths and track is not None:
        ref = LineString(planned_paths[vid])
        xt = float(max(ref.distance(Point(q)) for q in pos[alive][::4]))
    rec = {"target": target, "flown_arrival_s": None if np.isnan(arrival) else round(float(arrival), 3),
           "planned_arrival_s": None, "error_s": None, "max_cross_track_m": None if xt is None else round(xt, 2),
           "min_clearance_m": None if clear is None else round(clear, 1)}
    if planned and vid in planned:
        rec["planned_arrival_s"] = round(float(planned[vid]), 3)
        if rec["flown_arrival_s"] is not None:
            rec["error_s"] = round(rec["flown_arrival_s"] - rec["planned_arrival_s"], 3)
            if abs(rec["error_s"]) > arrival_tol_s:
                failures.append(f"{vid}: arrives {rec['error_s']:+.2f} s off the plan (tolerance "
                                f"{arrival_tol_s:g} s)")
    if rec["flown_arrival_s"] is None:
        failures.append(f"{vid}: never crossed the line through {target}")
    if clear is not None and clear <= 0.0:
        failures.append(f"{vid}: flies into an obstacle or threat ({clear:.1f} m)")
    return rec


def _min_distance_3d(p_rec: np.ndarray, z_rec: np.ndarray, until: dict, vids: list[str],
                     air: dict | None = None) -> float:
    """The least straight-line (3D) distance between two aircraft at one recorded instant, each until it arrives
    (``air``: only at instants where both are airborne)."""
    best = math.inf
    for a in range(len(vids)):
        for b in range(a + 1, len(vids)):
            k = min(until[vids[a]], until[vids[b]])
            if k:
                d = np.sqrt(((p_rec[:k, a] - p_rec[:k, b]) ** 2).sum(1) + (z_rec[:k, a] - z_rec[:k, b]) ** 2)
                if air is not None:
                    d = np.where(air[vids[a]][:k] & air[vids[b]][:k], d, np.inf)
                best = min(best, float(d.min()))
    return best


def simulate_missions(sc: Scenario, missions: dict[str, list[MissionItem]], assigned: dict[str, str],
                      params: AutopilotParams | None = None, planned: dict | None = None,
                      planned_paths: dict | None = None, arrival_tol_s: float = 1.0,
                      takeoff_s: dict[str, float] | None = None, release_s: dict[str, float] | None = None
                      ) -> FlightResult:
    """Fly every vehicle's items together from t = 0 and measure the flight.

    From runways (``takeoff_s``: each vehicle's take-off on the mission clock) the whole flight is flown, to
    the touchdowns, and the separation is measured over all of it while both aircraft are airborne.

    ``assigned``: vehicle -> target id; ``planned``: vehicle -> planned arrival time (s);
    ``planned_paths``: vehicle -> (N, 2) local planned path for the cross-track figure.
    """
    params = params or AutopilotParams()
    sim, vids, wps_xy, speeds = fleet_sim_for(sc, missions, params, takeoff_s)
    tgt_xy = np.array([sc.target(assigned[v]).xy for v in vids])
    runway = bool(np.any(sim.start_s > 0)) or any(missions[v][0].command == MAV_CMD_NAV_TAKEOFF for v in vids)
    arrival, t_rec, p_rec, z_rec = _fly_until_arrived(sim, wps_xy, speeds, tgt_xy, params, to_the_end=runway)
    per, failures = {}, []
    for i, vid in enumerate(vids):
        per[vid] = _vehicle_figures(sc, vid, assigned[vid], arrival[i], t_rec, p_rec[:, i], planned, planned_paths,
                                    arrival_tol_s, failures, (release_s or {}).get(vid, 0.0))
    dsafe = sc.mission.safety_distance_m
    n = len(vids)
    until = {vids[i]: int(np.searchsorted(t_rec, arrival[i] if not np.isnan(arrival[i]) else t_rec[-1], "right"))
             for i in range(n)}
    rule = sc.mission.separation_rule
    if runway:  # the whole flight, each aircraft between its take-off and its touchdown
        landed = np.where(np.isnan(sim.done_at), np.inf, sim.done_at)
        air = {v: (t_rec >= sim.start_s[i]) & (t_rec <= landed[i]) for i, v in enumerate(vids)}
        until = {v: len(t_rec) for v in vids}
        dmin, pair = min_separation({v: (p_rec[:, i], tgt_xy[i], z_rec[:, i], air[v]) for i, v in enumerate(vids)},
                                    rule)
    else:
        dmin, pair = min_separation({v: (p_rec[:until[v], i], tgt_xy[i], z_rec[:until[v], i])
                                     for i, v in enumerate(vids)}, rule)
    fleet: dict = {"min_separation_m": round(dmin, 2) if np.isfinite(dmin) else None,
                   "min_separation_pair": list(pair) if pair else None, "safety_distance_m": dsafe}
    if len(vids) > 1:
        fleet["min_distance_3d_m"] = round(_min_distance_3d(p_rec, z_rec, until, vids,
                                                            air if runway else None), 2)
    if runway:
        fleet["landings_s"] = {v: None if np.isnan(sim.done_at[i]) else round(float(sim.done_at[i]), 2)
                               for i, v in enumerate(vids)}
    problem = separation_failure(dmin, pair, dsafe, rule)
    if problem:
        failures.append(problem)
    arr = {v: per[v]["flown_arrival_s"] for v in vids if per[v]["flown_arrival_s"] is not None}
    figs, fails = arrival_checks(sc, arr, arrival_tol_s, decimals=2)
    fleet.update(figs)
    failures.extend(fails)
    doc = {"vehicles": per, "fleet": fleet, "failures": failures,
           "settings": {"dt_s": params.dt_s, "l1_period_s": params.l1_period_s, "l1_damping": params.l1_damping,
                        "wp_radius_m": params.wp_radius_m, "speed_time_constant_s": params.speed_time_constant_s,
                        "max_roll_rate_dps": params.max_roll_rate_dps,
                        "wind": wind_from_local(params.wind_mps, sc.frame).as_dict(),
                        "wind_local_mps": [round(float(x), 4) for x in params.wind_mps],
                        "arrival_tolerance_s": arrival_tol_s}}
    tracks = {vid: (t_rec, p_rec[:, i, 0], p_rec[:, i, 1]) for i, vid in enumerate(vids)}
    return FlightResult(doc=doc, tracks=tracks, ok=not failures)


def planned_paths_of(d: Path, sc: Scenario) -> dict:
    """Planned paths (local frame) from DIR/paths.geojson, if present."""
    paths = {}
    pg = Path(d) / "paths.geojson"
    if pg.exists():
        for f in json.loads(pg.read_text())["features"]:
            if f["properties"].get("leg") is not None:  # a runway's departure or recovery
                continue
            c = np.array(f["geometry"]["coordinates"])
            x, y = sc.frame.to_xy(c[:, 0], c[:, 1])
            paths[f["properties"]["vehicle"]] = np.column_stack([x, y])
    return paths


def simulate_dir(out_dir: str | Path, scenario: str | Path | None = None, params: AutopilotParams | None = None,
                 arrival_tol_s: float = 1.0, fmt: str = "plan", wind: Wind | None = None
                 ) -> tuple[FlightResult, Scenario]:
    """Fly DIR's files in the scenario's wind, or in ``wind`` when given.

    A library caller may instead pass ``params`` with a non-zero ``wind_mps`` (a local-frame vector);
    it is kept when ``wind`` is None."""
    d = Path(out_dir)
    scen = Path(scenario) if scenario else d / "scenario.geojson"
    if not scen.exists():
        raise UsageError(f"no scenario: give --scenario (no {scen})")
    sc = with_overrides(load_scenario(scen), wind=wind)
    params = in_scenario_wind(params or AutopilotParams(), sc, force=wind is not None)
    summary = json.loads((d / "summary.json").read_text()) if (d / "summary.json").exists() else {}
    missions, assigned, planned, takeoff, release = {}, {}, {}, {}, {}
    for v in sc.vehicles:
        f = d / f"{v.id}.{fmt}"
        if not f.exists():
            raise MissionFormatError(f"{f}: missing (every vehicle of the scenario needs its mission file)")
        _, items = read_mission_file(f)
        missions[v.id] = items
        info = summary.get("vehicles", {}).get(v.id)
        if info:
            assigned[v.id] = info["target"]
            planned[v.id] = info["arrival_time_s"]
            if info.get("takeoff_time_s") is not None:
                takeoff[v.id] = float(info["takeoff_time_s"])
                release[v.id] = float(info["release_time_s"])
        else:  # no summary: the scenario target some waypoint comes closest to
            wps, _ = mission_legs(items)
            assigned[v.id] = nearest_target(sc, sc.frame.points_xy(np.array([(w[1], w[0]) for w in wps])))[1].id
    paths = planned_paths_of(d, sc)
    res = simulate_missions(sc, missions, assigned, params, planned or None, paths or None, arrival_tol_s,
                            takeoff or None, release or None)
    return res, sc
