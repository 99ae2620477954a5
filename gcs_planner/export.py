"""Writing a fleet plan's files atomically: missions, summary, paths, KML (and plots)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .coordinate import FleetPlan
from .geofence import fence_margin_for, scenario_fence
from .items import VehicleMission
from .layers import layer_summary
from .mission import fleet_missions
from .rounding import rounded


def _round(v: float, n: int = 4) -> float:
    return float(round(float(v), n))


def summary_dict(plan: FleetPlan, missions: list[VehicleMission], export_s: float | None = None) -> dict:
    sc = plan.scenario
    vehicles = {}
    for vp, vm in zip(plan.vehicles, missions):
        vehicles[vp.vehicle_id] = {
            "target": vp.target_id,
            "approach_heading_deg": vp.approach_heading_deg,
            "length_m": _round(vp.length_m, 3),
            "shortest_length_m": _round(vp.shortest_length_m, 3),
            "goal_length_m": _round(vp.goal_length_m, 3),
            "deviation_m": _round(vp.deviation_m, 3),
            "deviation_pct": _round(100 * vp.deviation_m / vp.goal_length_m, 5),
            "speed_mps": _round(vp.speed_mps, 5),
            "arrival_time_s": _round(vp.arrival_clock_s, 4),
            "critical": vp.critical,
            "polyline_length_m": _round(vm.polyline_length_m, 3),
            "commanded_speed_mps": _round(vm.commanded_speed_mps, 5),
            "commanded_true_speed_mps": _round(vm.commanded_true_speed_mps, 5),
            "mission_items": len(vm.items),
        }
        gmin, gmax = vp.trajectory.ground_speed_range()
        vehicles[vp.vehicle_id].update({
            "airspeed_mps": _round(vp.speed_mps, 5),  # true airspeed of the plan (speed_mps, by its name)
            "ground_speed_mps": [_round(gmin, 3), _round(gmax, 3)],
        })
        if not sc.mission.wind.calm:
            vehicles[vp.vehicle_id]["equivalent_length_m"] = _round(vp.equivalent_length_m, 3)
        if vp.departure is not None:
            vehicles[vp.vehicle_id].update(launch_summary(sc, vp))
    nets = plan.networks
    net = {
        "lines": int(sum(n.stats["lines"] for n in nets)),
        "vertices": int(sum(n.n_vertices for n in nets)),
        "edges": int(sum(n.n_edges for n in nets)),
        "per_vehicle_type": [{k: v for k, v in n.stats.items() if k != "timings_s"} |
                             {"speed_mps": n.vtype.speed_mps, "max_lateral_accel_mps2": n.vtype.max_lateral_accel_mps2}
                             for n in nets],
    }
    out = {
        "scenario": sc.mission.name,
        "arrival": plan.arrival,
        "mission_time_s": _round(plan.mission_time_s, 4),
        "critical_vehicle": plan.critical.vehicle_id,
        "critical_length_m": _round(plan.critical.length_m, 3),
        "max_deviation_m": _round(max(abs(v.deviation_m) for v in plan.vehicles), 3),
        "max_deviation_pct": _round(max(abs(v.deviation_m) / v.goal_length_m for v in plan.vehicles) * 100, 5),
        # None for a single aircraft: no pair to measure
        "min_separation_m": _round(plan.min_separation_m, 2) if np.isfinite(plan.min_separation_m) else None,
        "min_separation_pair": list(plan.min_separation_pair) if plan.min_separation_pair else None,
        "safety_distance_m": sc.mission.safety_distance_m,
        "tracking_margin_m": sc.mission.tracking_margin_m,
        "required_separation_m": sc.mission.required_separation_m,
        "wind": sc.mission.wind.as_dict(),
        "seed": plan.seed,
        "vehicles": vehicles,
        "network": net,
        "attempts": list(plan.attempts),
    }
    if plan.vehicles[0].departure is not None:
        out["schedule"] = schedule_summary(sc, list(plan.vehicles))
    shared = layer_summary(sc, list(plan.vehicles))
    if shared is not None:
        out["shared_targets"] = shared
    if plan.arrival == "sequential":
        order = sorted(plan.vehicles, key=lambda v: v.arrival_clock_s)
        out["sequence"] = {
            "order": [v.vehicle_id for v in order],
            "arrival_times_s": [_round(v.arrival_clock_s, 4) for v in order],
            "gaps_s": [_round(b.arrival_clock_s - a.arrival_clock_s, 4) for a, b in zip(order[:-1], order[1:])],
            "delays_s": list(sc.mission.delays_s),
            "delay_mode": sc.mission.delay_mode,
        }
    t = dict(plan.timings_s)
    timings = {k: t.get(k, 0.0) for k in ("network", "search", "assign", "coordinate")}
    timings["export"] = _round(export_s or 0.0, 4)
    timings["total"] = _round(t.get("total_planning", 0.0) + (export_s or 0.0), 4)
    timings["network_phases"] = [n.stats.get("timings_s", {}) for n in nets]
    out["timings_s"] = timings
    return out


def launch_summary(sc, vp) -> dict:
    """What summary.json says of a vehicle flying from a runway (all times on the mission clock)."""
    dep, rec = vp.departure, vp.recovery
    la = sc.vehicle(vp.vehicle_id).launch
    out = {"runway": la.runway, "takeoff_time_s": _round(dep.takeoff_time_s, 3),
           "release_time_s": _round(dep.release_time_s, 3), "flight_time_s": _round(vp.arrival_time_s, 4),
           "departure_length_m": _round(dep.leg.length_m, 1)}
    if rec is not None:
        out.update({"recovery": la.recovery, "landing_time_s": _round(rec.landing_time_s, 3),
                    "landing_slot": rec.landing_slot + 1, "return_altitude_m": rec.return_alt_m,
                    "recovery_length_m": _round(rec.leg.length_m, 1)})
    return out


def schedule_summary(sc, plans: list) -> dict:
    """The take-off and landing order of every runway, with their times."""
    out: dict = {"clock": "mission clock: 0 is the schedule's start; the first take-off at its first_takeoff_s",
                 "runways": {}}
    for p in plans:
        la = sc.vehicle(p.vehicle_id).launch
        r = out["runways"].setdefault(la.runway, {
            "threshold_lon_lat_deg": [round(la.lon_deg, 7), round(la.lat_deg, 7)], "heading_deg": la.heading_deg,
            "landing_heading_deg": la.landing_heading_deg, "takeoff_interval_s": la.takeoff_interval_s,
            "landing_interval_s": la.landing_interval_s, "takeoffs": [], "landings": []})
        r["takeoffs"].append({"vehicle": p.vehicle_id, "time_s": _round(p.departure.takeoff_time_s, 3)})
        if p.recovery is not None:
            r["landings"].append({"vehicle": p.vehicle_id, "time_s": _round(p.recovery.landing_time_s, 3)})
    for r in out["runways"].values():
        r["takeoffs"].sort(key=lambda e: e["time_s"])
        r["landings"].sort(key=lambda e: e["time_s"])
    starts = [p.departure.takeoff_time_s for p in plans]
    ends = [p.recovery.landing_time_s for p in plans if p.recovery is not None]
    out["first_takeoff_s"] = _round(min(starts), 3)
    out["last_landing_s"] = _round(max(ends), 3) if ends else None
    return out


def _leg_feature(sc, vp, leg, kind: str, t0: float) -> dict:
    lon, lat = sc.frame.to_lonlat(leg.x, leg.y)
    return {"type": "Feature", "geometry": {"type": "LineString",
                                            "coordinates": rounded(np.column_stack([lon, lat]), 8)},
            "properties": {"vehicle": vp.vehicle_id, "leg": kind, "length_m": _round(leg.length_m, 3),
                           "times_s": rounded(t0 + leg.t, 3), "altitudes_m": rounded(leg.z, 2)}}


def paths_geojson(plan: FleetPlan) -> dict:
    """Every vehicle's timed path (release to target: ``times_s`` on the mission clock) and, from a runway,
    its departure and recovery as features of their own (``leg``: "departure", "recovery")."""
    sc = plan.scenario
    feats = []
    extra = []
    for vp in plan.vehicles:
        tr = vp.trajectory
        if vp.departure is not None:
            extra.append(_leg_feature(sc, vp, vp.departure.leg, "departure", vp.departure.takeoff_time_s))
            if vp.recovery is not None:
                extra.append(_leg_feature(sc, vp, vp.recovery.leg, "recovery", vp.recovery.start_time_s))
        # straight pieces are exact between their end points; keep the curve samples
        lon, lat = sc.frame.to_lonlat(tr.x, tr.y)
        coords = rounded(np.column_stack([lon, lat]), 8)
        feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
                      "properties": {"vehicle": vp.vehicle_id, "target": vp.target_id,
                                     "length_m": _round(vp.length_m, 3), "speed_mps": _round(vp.speed_mps, 5),
                                     "arrival_time_s": _round(vp.arrival_clock_s, 4), "critical": vp.critical,
                                     # planned time over every coordinate (in the scenario's wind)
                                     "times_s": rounded(tr.t if vp.departure is None else
                                                        vp.release_time_s + tr.t, 3),
                                     # a climb to a layer over a shared target: altitude over every coordinate
                                     **({} if vp.altitude is None else
                                        {"altitudes_m": rounded(vp.altitude.at(tr.s), 2)})}})
    return {"type": "FeatureCollection", "features": feats + extra}


def escape(text: str) -> str:
    """``&``, ``<`` and ``>`` as XML entities (xml.sax.saxutils.escape's rule, whose module imports
    urllib.request and with it http.client, ssl and email: 0.02 s of every plan)."""
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def fleet_kml(plan: FleetPlan) -> str:
    sc = plan.scenario
    parts = ['<?xml version="1.0" encoding="UTF-8"?>', '<kml xmlns="http://www.opengis.net/kml/2.2">', "<Document>",
             f"<name>{escape(sc.mission.name)}</name>"]
    for vp in plan.vehicles:
        tr = vp.trajectory
        lon, lat = sc.frame.to_lonlat(tr.x, tr.y)
        alt = sc.vehicle(vp.vehicle_id).altitude_m
        coords = " ".join(f"{a:.8f},{b:.8f},{alt:.1f}" for a, b in zip(lon, lat))
        parts += ["<Placemark>", f"<name>{escape(vp.vehicle_id)} -&gt; {escape(vp.target_id)}</name>",
                  f"<description>length {vp.length_m:.1f} m, true airspeed {vp.speed_mps:.3f} m/s, arrival "
                  f"{vp.arrival_time_s:.2f} s ({escape(sc.mission.wind.describe())})</description>",
                  "<LineString><altitudeMode>relativeToGround</altitudeMode>",
                  f"<coordinates>{coords}</coordinates></LineString>", "</Placemark>"]
    parts += ["</Document>", "</kml>"]
    return "\n".join(parts) + "\n"


@dataclass(frozen=True, slots=True, kw_only=True)
class ExportOptions:
    """How a plan is written (`plan`'s options): the files' form, the timing model, what else to write.

    ``wind_override``: the plan's wind came from the command line; the copy of the scenario in the
    directory records it as mission.wind, so that verify and simulate fly the same air."""

    firmware: str = "ardupilot"
    speed_as_true: bool = False
    xtrack_tol_m: float = 2.0
    exit_m: float = 1000.0
    l1_period_s: float = 17.0
    l1_damping: float = 0.75
    kml: bool = False
    plots: bool = True
    network_in_map: bool = False
    scenario_file: Path | None = None
    fence_file: Path | None = None
    timing_model: str = "geometric"
    wp_radius_m: float = 90.0
    wind_override: bool = False
    air: dict | None = None  # --air: the air of the day and where it came from (summary "air", recorded in the copy)
    fence_margin_m: float | None = None  # the .plan geofence's exclusions grown by this much (None: fence_margin_for)
    autopilot: dict | None = None  # --params: what was taken from the parameter files (summary "autopilot_parameters")


def export_plan(plan: FleetPlan, out_dir: str | Path, options: ExportOptions = ExportOptions(), *,
                painter=None) -> dict:
    """Write every file into ``out_dir``; nothing (new) is left there if anything fails.

    Files are generated in a temporary directory beside ``out_dir``, checked by `verify`'s checks and
    moved in at the end. ``painter`` (painter.Painter, optional): a forked process that draws the
    pictures while the mission files are written; without it, or when it fails, they are drawn here.
    Returns the summary dict.
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    if out_dir.exists() and not out_dir.is_dir():
        from .errors import UsageError

        raise UsageError(f"--out {out_dir} exists and is not a directory")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=parent))
    opts = options
    try:
        painting = opts.plots and painter is not None and not opts.network_in_map and painter.draw(plan, tmp)
        missions, summary = _write_files(plan, tmp, opts, t0, draw=opts.plots and not painting)
        if opts.plots and (tmp / "scenario.geojson").exists():
            _check_beside_page(tmp, plan.scenario, lambda: _self_check(plan, tmp, summary), summary["timings_s"])
        else:
            _self_check(plan, tmp, summary)
        if painting:
            t_wait = time.perf_counter()
            if not painter.wait():
                _draw(plan, tmp, opts.network_in_map)
            summary["timings_s"]["pictures_wait"] = round(time.perf_counter() - t_wait, 4)
        _write_summary(tmp, summary)
        from .manifest import write_manifest

        write_manifest(tmp, [vm.vehicle_id for vm in missions])
        _move_in(tmp, out_dir)
    finally:
        if painter is not None:
            painter.close()  # it may still be writing into tmp
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return summary


def _write_files(plan: FleetPlan, tmp: Path, opts: ExportOptions, t0: float, draw: bool
                 ) -> tuple[list[VehicleMission], dict]:
    """The missions, their files, the scenario's copy, paths.geojson (fleet.kml, the pictures when
    ``draw``) and summary.json into ``tmp``; returns the missions and the summary."""
    from .mavlink.files import write_plan, write_waypoints

    missions = fleet_missions(plan, xtrack_tol_m=opts.xtrack_tol_m, exit_m=opts.exit_m,
                              speed_as_true=opts.speed_as_true, l1_period_s=opts.l1_period_s,
                              l1_damping=opts.l1_damping)
    timing = None
    if opts.timing_model in ("arduplane", "px4"):
        roll = (opts.autopilot or {}).get("roll_limit_deg")
        missions, timing = _arduplane_timed(plan, missions, opts.l1_period_s, opts.l1_damping, opts.wp_radius_m,
                                            model=opts.timing_model, roll_limit_deg=roll)
    margin = opts.fence_margin_m
    if margin is None:
        margin = fence_margin_for(plan.scenario, opts.xtrack_tol_m)[0]
    fence = scenario_fence(plan.scenario, margin)
    for vm in missions:
        write_plan(tmp / f"{vm.vehicle_id}.plan", list(vm.items), vm.home, cruise_speed=vm.planned_speed_mps,
                   firmware=opts.firmware, fence_polygons=list(fence.exclusion), fence_circles=list(fence.circles),
                   fence_inclusion=list(fence.inclusion),
                   rally=[(r.lat_deg, r.lon_deg, r.altitude_m) for r in plan.scenario.rally_points])
        write_waypoints(tmp / f"{vm.vehicle_id}.waypoints", list(vm.items), vm.home)
    if opts.scenario_file is not None:
        _write_scenario_copy(plan, tmp / "scenario.geojson", opts.scenario_file, opts.fence_file, opts.wind_override,
                             opts.air is not None)
    (tmp / "paths.geojson").write_text(json.dumps(paths_geojson(plan), allow_nan=False) + "\n")
    if opts.kml:
        (tmp / "fleet.kml").write_text(fleet_kml(plan))
    if draw:
        _draw(plan, tmp, opts.network_in_map)
    summary = summary_dict(plan, missions, time.perf_counter() - t0)
    summary["warnings"] = [w for vm in missions for w in vm.warnings]
    summary["timing_model"] = timing or {"model": "geometric"}
    if opts.autopilot is not None:
        summary["autopilot_parameters"] = opts.autopilot
    if opts.air is not None:
        summary["air"] = opts.air
    summary["export"] = {"firmware": opts.firmware, "speed_as_true": opts.speed_as_true,
                         "xtrack_tol_m": opts.xtrack_tol_m, "exit_m": opts.exit_m, "l1_period_s": opts.l1_period_s,
                         "l1_damping": opts.l1_damping, "fence_margin_m": fence.margin_m,
                         "curve_accept_radius_m": {vm.vehicle_id: next((it.param2 for it in vm.items
                                                                        if it.param2 > 0 and it.command == 16), 0.0)
                                                   for vm in missions}}
    _write_summary(tmp, summary)
    return missions, summary


def _self_check(plan: FleetPlan, tmp: Path, summary: dict) -> None:
    """The same checks as `verify`, on the files themselves, before anything is moved in: a failure is a
    bug in gcs-planner (InternalError, exit 1)."""
    from .verify import verify_dir

    t_check = time.perf_counter()
    found = verify_dir(plan.scenario, tmp)
    if found["failures"]:
        from .errors import InternalError

        n = len(found["failures"])
        raise InternalError(f"the planned files fail {n} of verify's checks, so nothing was written: "
                            + "; ".join(found["failures"][:5]) + (" ..." if n > 5 else "")
                            + ". This is a bug in gcs-planner: please report it with the scenario")
    summary["checked_before_write"] = {"by": "verify", "failures": 0}
    summary["timings_s"]["verify"] = round(time.perf_counter() - t_check, 4)


PAGE_ENV_SWITCH = "GCS_PLANNER_PAGE_FORK"  # "0": mission.html always made in the planning process


def _check_beside_page(d: Path, sc, check, timings: dict) -> None:
    """``check()`` while a forked child writes ``d``/mission.html from the files written so far
    (forked.side_by_side: a child that fails leaves the page to this process, a failing check kills the
    child); both here where forking is not safe (forked.usable) or is switched off. ``timings``: gets
    "page" (made here) or "page_wait" (the wait for the child after the check)."""
    from . import forked
    from .page import write_page

    def page() -> None:
        write_page(d, "mission.html", sc=sc)

    t0 = time.perf_counter()
    if not forked.usable() or os.environ.get(PAGE_ENV_SWITCH, "1") == "0":
        check()
        t_page = time.perf_counter()
        page()
        timings["page"] = round(time.perf_counter() - t_page, 4)
        return
    forked.side_by_side(check, page)
    timings["page_wait"] = round(max(0.0, time.perf_counter() - t0 - timings["verify"]), 4)


def _draw(plan: FleetPlan, d: Path, network_in_map: bool) -> None:
    from .plot import plot_map, plot_timeline

    plot_map(plan, d / "map.png", network=network_in_map)
    plot_timeline(plan, d / "timeline.png")


def _arduplane_timed(plan: FleetPlan, missions: list[VehicleMission], l1_period_s: float, l1_damping: float,
                     wp_radius_m: float, model: str = "arduplane", roll_limit_deg: float | None = None
                     ) -> tuple[list[VehicleMission], dict]:
    """`--timing-model arduplane` / `px4`: speeds scaled until that autopilot's model arrives on time."""
    import numpy as np

    from .sim.timing import compensate, model_params

    paths = {vp.vehicle_id: np.column_stack([vp.trajectory.x, vp.trajectory.y]) for vp in plan.vehicles}
    params = model_params(model, l1_period_s, l1_damping, wp_radius_m, roll_limit_deg)
    missions, timing = compensate(plan.scenario, missions, {vp.vehicle_id: vp.target_id for vp in plan.vehicles},
                                  params, paths)
    return missions, {"model": model, "l1_period_s": l1_period_s, "l1_damping": l1_damping,
                      "wp_radius_m": wp_radius_m, "roll_time_constant_s": params.roll_time_constant_s,
                      "roll_limit_deg": params.roll_limit_deg, "turn_speed_loss": params.turn_speed_loss, **timing}


def _write_scenario_copy(plan: FleetPlan, dest: Path, scenario_file: Path, fence_file: Path | None,
                         wind_override: bool, air_override: bool = False) -> None:
    """DIR/scenario.geojson: the input as planned (the fence merged, a command-line wind and air recorded)."""
    if fence_file is None and not wind_override and not air_override:
        shutil.copyfile(scenario_file, dest)
        return
    if fence_file is not None:
        from .fence import scenario_with_fence

        doc = scenario_with_fence(scenario_file, fence_file)
    else:
        doc = json.loads(Path(scenario_file).read_text())
    if wind_override:
        doc.setdefault("mission", {})["wind"] = plan.scenario.mission.wind.as_dict()
    if air_override:
        mi = plan.scenario.mission
        doc.setdefault("mission", {}).update(air_pressure_hpa=mi.air_pressure_hpa,
                                             air_temperature_c=mi.air_temperature_c)
    dest.write_text(json.dumps(doc, indent=1) + "\n")


def _write_summary(d: Path, summary: dict) -> None:
    """summary.json holds the plan's figures only, so the same input gives byte-identical files;
    how long each phase took goes to timings.json (left out of the manifest)."""
    figures = {k: v for k, v in summary.items() if k != "timings_s"}
    (d / "summary.json").write_text(json.dumps(figures, indent=2, allow_nan=False) + "\n")
    (d / "timings.json").write_text(json.dumps({"timings_s": summary.get("timings_s", {})}, indent=2) + "\n")


def _move_in(tmp: Path, out_dir: Path) -> None:
    """Replace ``out_dir`` by the finished ``tmp`` directory as a whole: no file of an earlier plan
    survives a re-plan (a stale vehicle's mission, flight.json), and a failure leaves the old one."""
    if not out_dir.exists():
        os.replace(tmp, out_dir)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old-", dir=out_dir.parent))
    os.replace(out_dir, old / out_dir.name)
    try:
        os.replace(tmp, out_dir)
    except OSError:
        os.replace(old / out_dir.name, out_dir)
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)
