"""Plans from a runway (missions/sitl4-runway.geojson): the scenario's airfield, the take-off schedule, the
departure and recovery, the mission items around the timed path, and the checks of the files."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from gcs_planner.coordinate import plan_mission
from gcs_planner.errors import InfeasibleError, ScenarioError
from gcs_planner.export import ExportOptions, export_plan
from gcs_planner.geodesy import GEOD
from gcs_planner.items import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_LAND_START,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
)
from gcs_planner.mavlink.encode import compare_readback
from gcs_planner.mavlink.files import read_plan
from gcs_planner.mission import fleet_missions
from gcs_planner.runway import dubins, whole_flight_separation
from gcs_planner.scenario import parse_scenario
from gcs_planner.separation import SeparationRule
from gcs_planner.sim.flight import simulate_dir
from gcs_planner.verify import verify_dir

from .conftest import ROOT

RUNWAY = ROOT / "missions" / "sitl4-runway.geojson"


def doc():
    return json.loads(RUNWAY.read_text())


@pytest.fixture(scope="module")
def plan():
    return plan_mission(parse_scenario(doc(), str(RUNWAY)))


@pytest.fixture(scope="module")
def exported(plan, tmp_path_factory):
    d = tmp_path_factory.mktemp("runway") / "out"
    export_plan(plan, d, ExportOptions(plots=False, scenario_file=RUNWAY))
    return d


def test_dubins_reaches_the_pose_and_is_no_longer_than_turn_straight_turn_alternatives():
    for p1, a1 in (((4000.0, 2500.0), math.pi / 2), ((-3000.0, 0.0), 0.0), ((500.0, -2000.0), -2.0)):
        length, pieces = dubins((0.0, 0.0), 0.0, p1, a1, 300.0)
        p, a = np.zeros(2), 0.0
        for kind, v in pieces:
            if kind == "S":
                p = p + v * np.array([math.cos(a), math.sin(a)])
            else:
                sg = 1.0 if kind == "L" else -1.0
                c = p + 300.0 * sg * np.array([-math.sin(a), math.cos(a)])
                a += sg * v
                p = c + 300.0 * sg * np.array([math.sin(a), -math.cos(a)])
        assert np.hypot(*(p - np.asarray(p1))) < 1e-6
        assert abs((a - a1 + math.pi) % (2 * math.pi) - math.pi) < 1e-9
        assert length >= np.hypot(*p1) - 1e-9


def test_airfield_errors_name_the_field():
    bad = doc()
    bad["mission"]["airfield"] = {"heading_deg": 400, "takeoff_interval": 30}
    with pytest.raises(ScenarioError) as e:
        parse_scenario(bad)
    text = str(e.value)
    assert "mission.airfield.threshold' is missing" in text
    assert "mission.airfield.heading_deg' = 400" in text
    assert "unknown key 'takeoff_interval' (did you mean 'takeoff_interval_s'?)" in text
    bad = doc()
    bad["mission"]["airfield"]["recovery"] = "rtl"
    with pytest.raises(ScenarioError, match="recovery' must be 'land'"):
        parse_scenario(bad)
    bad = doc()
    del bad["mission"]["airfield"]
    bad["features"][1]["properties"]["launch"] = {"takeoff_time_s": 5}
    with pytest.raises(ScenarioError, match="gives no runway .* and the mission has no 'airfield'"):
        parse_scenario(bad)
    bad = doc()
    del bad["mission"]["airfield"]
    bad["features"][1]["properties"]["launch"] = {"threshold": [8.21, 47.40], "heading_deg": 90}
    with pytest.raises(ScenarioError, match="1 of 4 vehicles have a launch .p1.: either every vehicle"):
        parse_scenario(bad)
    bad = doc()
    bad["mission"]["airfield"]["threshold"] = [8.5, 47.40]  # outside the area
    with pytest.raises(ScenarioError, match="runway threshold of its launch .* lies outside the operating area"):
        parse_scenario(bad)


def test_interval_too_short_for_the_separation_is_refused():
    bad = doc()
    bad["mission"]["airfield"]["takeoff_interval_s"] = 3
    with pytest.raises(InfeasibleError, match="takeoff_interval_s = 3 s .* raise mission.airfield.takeoff_interval_s "
                                              "to at least 4 s"):
        plan_mission(parse_scenario(bad))


def test_takeoff_schedule_keeps_the_interval_and_the_longest_flights_go_first(plan):
    deps = sorted((p.departure.takeoff_time_s, p) for p in plan.vehicles)
    times = [t for t, _ in deps]
    assert times[0] == pytest.approx(0.0, abs=0.5)
    assert all(b - a >= 30.0 - 1e-9 for a, b in zip(times, times[1:]))
    for p in plan.vehicles:
        d = p.departure
        assert d.release_time_s / 0.5 == pytest.approx(round(d.release_time_s / 0.5), abs=1e-9)
        assert d.release_time_s == pytest.approx(d.takeoff_time_s + d.leg.duration_s, abs=1e-9)
    # each arrives at one instant on the mission clock, the flight fitted to T - its release
    arr = [p.arrival_clock_s for p in plan.vehicles]
    assert max(arr) - min(arr) < 1e-6
    assert plan.mission_time_s == pytest.approx(arr[0])


def test_departure_from_threshold_along_the_runway_to_the_release(plan):
    sc = plan.scenario
    for p in plan.vehicles:
        veh = sc.vehicle(p.vehicle_id)
        leg = p.departure.leg
        assert np.hypot(leg.x[0] - veh.launch.xy[0], leg.y[0] - veh.launch.xy[1]) < 1e-6
        ci = p.departure.climb_end_index
        assert np.allclose(np.unwrap(leg.angle[: ci + 1]), veh.launch.angle_rad)  # straight along the runway
        assert leg.z[ci] == pytest.approx(veh.altitude_m)
        assert np.hypot(leg.x[-1] - veh.xy[0], leg.y[-1] - veh.xy[1]) < 1e-6
        assert abs((leg.angle[-1] - veh.angle_rad + math.pi) % (2 * math.pi) - math.pi) < 1e-9


def test_recovery_lands_in_slots_at_their_own_altitudes(plan):
    sc = plan.scenario
    recs = sorted((p.recovery.landing_time_s, p) for p in plan.vehicles)
    land = [t for t, _ in recs]
    assert all(b - a >= 45.0 - 0.05 for a, b in zip(land, land[1:]))
    alts = [p.recovery.return_alt_m for _, p in recs]
    assert alts == sorted(alts) and len(set(alts)) == len(alts)  # the first to land flies lowest
    for _, p in recs:
        leg = p.recovery.leg
        la = sc.vehicle(p.vehicle_id).launch
        assert leg.z[-1] == 0.0
        touchdown = np.asarray(la.xy) + 150.0 * np.array([math.cos(la.landing_angle_rad),
                                                           math.sin(la.landing_angle_rad)])
        assert np.hypot(leg.x[-1] - touchdown[0], leg.y[-1] - touchdown[1]) < 1e-6
        assert abs((leg.angle[-1] - la.landing_angle_rad + math.pi) % (2 * math.pi) - math.pi) < 1e-9


def test_whole_flight_kept_apart_horizontally(plan):
    sc = plan.scenario
    d, pair, _ = whole_flight_separation(sc, list(plan.vehicles),
                                         SeparationRule(horizontal_m=sc.mission.safety_distance_m))
    assert d >= sc.mission.required_separation_m
    assert plan.min_separation_m == pytest.approx(whole_flight_separation(sc, list(plan.vehicles))[0])


def test_items_from_the_runway_and_back(plan):
    sc = plan.scenario
    for vm, vp in zip(fleet_missions(plan), plan.vehicles):
        items = list(vm.items)
        veh = sc.vehicle(vp.vehicle_id)
        assert items[0].command == MAV_CMD_NAV_TAKEOFF and items[0].z == veh.altitude_m and items[0].param1 == 10.0
        assert items[1].command == MAV_CMD_DO_CHANGE_SPEED
        ri, ti = vm.release_index, vm.target_index
        assert (items[ri].command, items[ri].x, items[ri].y) == (MAV_CMD_NAV_WAYPOINT, veh.lat_deg, veh.lon_deg)
        assert items[ri + 1].command == MAV_CMD_DO_CHANGE_SPEED and items[ri + 1].param2 == vm.commanded_speed_mps
        tgt = sc.target(vp.target_id)
        assert (items[ti].x, items[ti].y) == (tgt.lat_deg, tgt.lon_deg)
        assert items[ti + 1].command == MAV_CMD_DO_CHANGE_SPEED  # the recovery's speed from the target on
        # the exit waypoint on the climb (or descent) from the target's altitude to the return altitude
        rate = plan.scenario.mission.climb_rate_mps / veh.type.speed_mps
        climb = min(abs(vp.recovery.return_alt_m - items[ti].z), vp.recovery.exit_m * rate)
        assert abs(items[ti + 2].z - items[ti].z) == pytest.approx(climb, abs=0.5)
        assert items[-1].command == MAV_CMD_NAV_LAND and items[-1].z == 0.0
        assert not any(it.command == MAV_CMD_DO_LAND_START for it in items)  # not asked for: ArduPlane's pre-arm
        # the gate at the return altitude, the final fix 40 m high on the glide path, the landing
        assert items[-3].command == MAV_CMD_NAV_WAYPOINT and items[-3].z == vp.recovery.return_alt_m
        assert items[-2].command == MAV_CMD_NAV_WAYPOINT and items[-2].z == 40.0
        gate_to_land = GEOD.inv(items[-3].y, items[-3].x, items[-1].y, items[-1].x)[2]
        fix_to_land = GEOD.inv(items[-2].y, items[-2].x, items[-1].y, items[-1].x)[2]
        assert fix_to_land == pytest.approx(gate_to_land * 40.0 / vp.recovery.return_alt_m, rel=1e-3)
        # no steeper than 5 deg: PX4 refuses a landing steeper than its FW_LND_ANG (5 deg as shipped)
        assert math.degrees(math.atan2(items[-3].z, gate_to_land)) <= 5.0 + 1e-6
        # the departure at the mission altitude, the return at its own
        navs = [it for it in items if it.command == MAV_CMD_NAV_WAYPOINT]
        assert navs[0].z == veh.altitude_m
        assert vm.home[:2] == (veh.launch.lat_deg, veh.launch.lon_deg)


def test_land_start_when_asked():
    d = doc()
    d["mission"]["airfield"]["land_start"] = True
    plan = plan_mission(parse_scenario(d))
    for vm in fleet_missions(plan):
        cmds = [it.command for it in vm.items]
        assert cmds[-4:] == [MAV_CMD_DO_LAND_START, MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND]


def test_arduplane_nav_land_param4_read_back_as_a_sign(plan):
    vm = fleet_missions(plan)[0]
    land = vm.items[-1]
    import dataclasses

    stored = dataclasses.replace(land, param4=1.0)  # ArduPlane hands NAV_LAND's param4 back as +-1
    assert compare_readback([land], [stored], "ardupilot") == []
    assert compare_readback([land], [dataclasses.replace(land, param4=-1.0)], "ardupilot") != []


def test_files_verify_and_summary_schedule(exported, plan):
    res = verify_dir(plan.scenario, exported)
    assert res["failures"] == []
    s = json.loads((exported / "summary.json").read_text())
    sched = s["schedule"]["runways"]["airfield"]
    order = sorted(plan.vehicles, key=lambda p: p.departure.takeoff_time_s)
    assert [t["vehicle"] for t in sched["takeoffs"]] == [p.vehicle_id for p in order]
    for v in s["vehicles"].values():
        assert v["arrival_time_s"] == pytest.approx(v["release_time_s"] + v["flight_time_s"], abs=1e-3)
        assert v["takeoff_time_s"] < v["release_time_s"] < v["arrival_time_s"] < v["landing_time_s"]
    paths = json.loads((exported / "paths.geojson").read_text())
    legs = [f["properties"].get("leg") for f in paths["features"]]
    assert legs.count("departure") == legs.count("recovery") == 4 and legs.count(None) == 4
    timed = [f for f in paths["features"] if f["properties"].get("leg") is None]
    for f in timed:  # the timed path's times on the mission clock: from the release
        v = s["vehicles"][f["properties"]["vehicle"]]
        assert f["properties"]["times_s"][0] == pytest.approx(v["release_time_s"], abs=1e-3)
        assert f["properties"]["times_s"][-1] == pytest.approx(v["arrival_time_s"], abs=1e-3)


def test_files_timing_read_independently(exported, plan):
    """From the .plan alone: the legs from the release waypoint to the target at the speed in force take the
    plan's flight time (still air: geodesic length / TAS of the commanded EAS)."""
    sc = plan.scenario
    s = json.loads((exported / "summary.json").read_text())
    for vp in plan.vehicles:
        _, items, _ = read_plan(exported / f"{vp.vehicle_id}.plan")
        veh = sc.vehicle(vp.vehicle_id)
        tgt = sc.target(vp.target_id)
        k0 = next(k for k, it in enumerate(items) if it.command == MAV_CMD_NAV_WAYPOINT
                  and GEOD.inv(it.y, it.x, veh.lon_deg, veh.lat_deg)[2] < 5.0)
        k1 = next(k for k, it in enumerate(items) if k > k0 and it.command == MAV_CMD_NAV_WAYPOINT
                  and GEOD.inv(it.y, it.x, tgt.lon_deg, tgt.lat_deg)[2] < 1.0)
        speed = items[k0 + 1].param2
        wps = [it for it in items[k0:k1 + 1] if it.command == MAV_CMD_NAV_WAYPOINT]
        t = 0.0
        for a, b in zip(wps, wps[1:]):
            dist = GEOD.inv(a.y, a.x, b.y, b.x)[2]
            t += math.hypot(dist, b.z - a.z) / sc.mission.atmosphere.eas_to_tas(speed, sc.mission.home_alt_amsl_m + b.z)
        info = s["vehicles"][vp.vehicle_id]
        assert info["release_time_s"] + t == pytest.approx(info["arrival_time_s"], abs=0.05)


def test_verify_catches_a_departure_into_an_obstacle(exported, plan, tmp_path):
    import shutil

    d = tmp_path / "bad"
    shutil.copytree(exported, d)
    sc = plan.scenario
    ob = sc.obstacles[0].polygon.centroid
    lon, lat = sc.frame.to_lonlat(ob.x, ob.y)
    p = d / "p1.plan"
    doc_ = json.loads(p.read_text())
    first_wp = next(it for it in doc_["mission"]["items"][1:] if it["command"] == 16)
    first_wp["params"][4], first_wp["params"][5] = float(lat), float(lon)
    p.write_text(json.dumps(doc_))
    w = d / "p1.waypoints"
    from gcs_planner.mavlink.files import read_waypoints, write_waypoints

    items = read_plan(p)[1]
    home, _ = read_waypoints(w)
    write_waypoints(w, items, home)
    res = verify_dir(sc, d)
    assert any("p1: its departure crosses obstacle 'ridge'" in f for f in res["failures"]), res["failures"]


def test_simulate_flies_from_the_runway_to_the_touchdowns(exported):
    res, _ = simulate_dir(exported)
    fleet = res.doc["fleet"]
    assert set(fleet["landings_s"]) == {"p1", "p2", "p3", "p4"}
    assert all(v is not None for v in fleet["landings_s"].values())
    for vid, r in res.doc["vehicles"].items():
        assert abs(r["error_s"]) < 1.0, (vid, r)
    assert fleet["min_separation_m"] >= 90.0


def test_no_launch_no_change():
    d = doc()
    del d["mission"]["airfield"]
    plan = plan_mission(parse_scenario(copy.deepcopy(d)))
    assert all(p.departure is None and p.recovery is None and p.release_time_s == 0.0 for p in plan.vehicles)
    for vm in fleet_missions(plan):
        assert vm.items[0].command == MAV_CMD_DO_CHANGE_SPEED and vm.release_index == 1
        assert not any(it.command in (MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND) for it in vm.items)
