"""Mission items, .plan / .waypoints files, MAVLink round trips, third-party readers, verify."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from shapely.geometry import LineString, Point

from gcs_planner.cli import main
from gcs_planner.coordinate import plan_mission
from gcs_planner.errors import MissionFormatError
from gcs_planner.export import ExportOptions, export_plan
from gcs_planner.geodesy import GEOD
from gcs_planner.items import MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_NAV_WAYPOINT
from gcs_planner.mavlink.encode import compare_missions, deg_to_int, pack_items, parse_items
from gcs_planner.mavlink.fencing import fence_items, plan_fence
from gcs_planner.mavlink.files import read_plan, read_waypoints
from gcs_planner.mavlink.mavsdk_backend import from_mavsdk_item
from gcs_planner.mission import fleet_missions
from gcs_planner.scenario import load_scenario

from .conftest import MISSIONS, ROOT


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Every bundled mission planned and exported (without plots)."""
    out = {}
    for p in MISSIONS:
        plan = plan_mission(load_scenario(p))
        d = tmp_path_factory.mktemp(p.stem)
        export_plan(plan, d, ExportOptions(plots=False, scenario_file=p))
        out[p.stem] = (plan, d, fleet_missions(plan))
    return out


NAMES = [p.stem for p in MISSIONS]


def timed_part(vm) -> tuple[list, int]:
    """The items of the timed flight as a mission without a runway has them: the timed speed, the release to
    the exit waypoint; and the target's index in it. From a runway the mission has more around it (take-off,
    departure, the speed after the release waypoint, the nominal speed after the target, the recovery):
    tests/test_runway.py checks those."""
    items = list(vm.items)
    if vm.release_index == 1:
        return items, vm.target_index
    ri, ti = vm.release_index, vm.target_index
    # the exit waypoint at the target's altitude: from a runway the climb to the return altitude begins at the
    # target (tests/test_runway.py checks it)
    exit_wp = dataclasses.replace(items[ti + 2], z=items[ti].z)
    return [items[ri + 1], items[ri]] + items[ri + 2:ti + 1] + [exit_wp], ti - ri


@pytest.mark.parametrize("name", NAMES)
def test_items_survive_mavlink2_bytes(exported, name):
    _, _, missions = exported[name]
    for vm in missions:
        data = pack_items(list(vm.items), target_system=7)
        assert data[0] == 0xFD  # MAVLink 2 frames
        back = parse_items(data)
        assert compare_missions(list(vm.items), back) == []


@pytest.mark.parametrize("name", NAMES)
def test_files_read_back_equal(exported, name):
    _, d, missions = exported[name]
    for vm in missions:
        home, items, doc = read_plan(d / f"{vm.vehicle_id}.plan")
        assert compare_missions(list(vm.items), items) == []
        assert home == pytest.approx(vm.home)
        home_w, items_w = read_waypoints(d / f"{vm.vehicle_id}.waypoints")
        assert compare_missions(list(vm.items), items_w) == []
        assert home_w == pytest.approx(vm.home, abs=1e-8)


def test_lat_lon_rounded_not_truncated():
    assert deg_to_int(47.12345678) == 471234568
    assert deg_to_int(-8.99999996) == -90000000


@pytest.mark.parametrize("name", NAMES)
def test_item_structure(exported, name):
    plan, _, missions = exported[name]
    sc = plan.scenario
    for vm, vp in zip(missions, plan.vehicles):
        items, target_index = timed_part(vm)
        assert items[0].command == MAV_CMD_DO_CHANGE_SPEED and items[0].frame == 2
        assert items[0].param1 == 0 and items[0].param3 == -1 and items[0].param2 > 0
        navs = [it for it in items if it.command == MAV_CMD_NAV_WAYPOINT]
        assert len(navs) == len(items) - 1  # loiter-free: one speed item, the rest are plain waypoints
        base = sc.vehicle(vp.vehicle_id).altitude_m
        top = base if vp.altitude is None else vp.altitude.top_m
        z = [it.z for it in navs]
        # the mission altitude, or a climb to a layer over a shared target, held from there to the exit waypoint
        assert z[0] == base and z[target_index - 1:] == [top] * (len(z) - target_index + 1)
        assert all(b >= a for a, b in zip(z, z[1:]))
        for it in navs:
            assert it.frame == 3
            assert all(not math.isnan(p) for p in (it.param1, it.param2, it.param3))
            assert math.isnan(it.param4)  # yaw: the only NaN MAVLink allows
        veh, tgt = sc.vehicle(vp.vehicle_id), sc.target(vp.target_id)
        assert (navs[0].x, navs[0].y) == (veh.lat_deg, veh.lon_deg)
        t_item = items[target_index]
        assert (t_item.x, t_item.y) == (tgt.lat_deg, tgt.lon_deg)
        # exit waypoint along the approach heading, 1 km on
        az, _, dist = GEOD.inv(t_item.y, t_item.x, items[-1].y, items[-1].x)
        assert dist == pytest.approx(1000.0, abs=0.01)
        assert abs((az - vp.approach_heading_deg + 180) % 360 - 180) < 1e-6


@pytest.mark.parametrize("name", NAMES)
def test_polyline_follows_the_curves(exported, name):
    plan, _, missions = exported[name]
    sc = plan.scenario
    for vm, vp in zip(missions, plan.vehicles):
        items, target_index = timed_part(vm)
        navs = [it for it in items if it.command == MAV_CMD_NAV_WAYPOINT][:target_index]
        lat = np.array([it.x for it in navs])
        lon = np.array([it.y for it in navs])
        x, y = sc.frame.to_xy(lon, lat)
        poly = LineString(np.column_stack([x, y]))
        tr = vp.trajectory
        dmax = max(poly.distance(Point(px, py)) for px, py in zip(tr.x[::3], tr.y[::3]))
        assert dmax <= 2.0 + 0.05
        d = np.diff(np.column_stack([x, y]), axis=0)
        hd = np.arctan2(d[:, 1], d[:, 0])
        turn = np.degrees(np.abs((np.diff(hd) + np.pi) % (2 * np.pi) - np.pi))
        assert turn.max() <= 10.0 + 1e-6
        assert abs(vm.polyline_length_m - vp.length_m) / vp.length_m <= 1e-3
        # the commanded speed makes the polyline take exactly the planned time: each leg's slant length at the
        # true airspeed of its end altitude (one altitude but for a climb to a layer)
        _, _, seg = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
        z = np.array([it.z for it in navs])
        slant = np.hypot(seg, np.diff(z))
        air, home = sc.mission.atmosphere, sc.mission.home_alt_amsl_m
        tas = np.array([air.eas_to_tas(items[0].param2, home + zk) for zk in z[1:]])
        assert float(np.sum(slant / tas)) == pytest.approx(vp.arrival_time_s, abs=1e-3)
        assert (vp.altitude is None) == bool(np.all(z == z[0]))
        vt = sc.vehicle(vp.vehicle_id).type
        assert vt.min_speed_mps <= tas.min() and tas.max() <= vt.max_speed_mps


def test_plan_file_keys_and_nulls(exported):
    _, d, _ = exported["fig6"]
    text = (d / "uav1.plan").read_text()
    assert "NaN" not in text
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert doc["fileType"] == "Plan" and doc["version"] == 1 and "groundStation" in doc
    m = doc["mission"]
    for k in ("version", "firmwareType", "vehicleType", "cruiseSpeed", "hoverSpeed", "plannedHomePosition", "items"):
        assert k in m
    assert m["version"] == 2 and m["firmwareType"] == 3 and m["vehicleType"] == 1
    assert doc["geoFence"]["version"] == 2 and doc["rallyPoints"] == {"points": [], "version": 2}
    sc = load_scenario(ROOT / "missions" / "fig6.geojson")
    # the area as the one inclusion polygon, then one exclusion polygon per (hole-free) obstacle
    assert len(doc["geoFence"]["polygons"]) == 1 + len(sc.obstacles)
    assert len(doc["geoFence"]["circles"]) == len(sc.threats)
    assert [p["inclusion"] for p in doc["geoFence"]["polygons"]] == [True] + [False] * len(sc.obstacles)
    for it in m["items"]:
        assert it["type"] == "SimpleItem" and len(it["params"]) == 7
        if it["command"] == 16:
            assert it["params"][3] is None
    assert m["cruiseSpeed"] == pytest.approx(json.loads((d / "summary.json").read_text())["vehicles"]["uav1"]
                                             ["speed_mps"], rel=1e-4)


def test_waypoints_format(exported):
    _, d, _ = exported["fig6"]
    lines = (d / "uav1.waypoints").read_text().splitlines()
    assert lines[0] == "QGC WPL 110"
    for ln in lines[1:]:
        cols = ln.split("\t")
        assert len(cols) == 12
        assert len(cols[8].split(".")[1]) >= 8 and len(cols[9].split(".")[1]) >= 8
        assert "," not in ln
    assert lines[1].split("\t")[0] == "0" and lines[1].split("\t")[3] == "16"  # row 0 = home


def test_waypoints_independent_of_locale(exported, tmp_path):
    import locale

    plan, _, _ = exported["fig8"]
    old = locale.setlocale(locale.LC_ALL)
    for name in ("de_DE.UTF-8", "de_DE.utf8", "fr_FR.UTF-8", "C.UTF-8"):
        try:
            locale.setlocale(locale.LC_ALL, name)
            break
        except locale.Error:
            continue
    try:
        export_plan(plan, tmp_path / "loc", ExportOptions(plots=False))
    finally:
        locale.setlocale(locale.LC_ALL, old)
    text = (tmp_path / "loc" / "uav1.waypoints").read_text()
    assert all("," not in ln for ln in text.splitlines())


def test_pymavlink_loader_reads_waypoints(exported):
    from pymavlink import mavwp

    for _, d, missions in exported.values():
        for vm in missions:
            ldr = mavwp.MAVWPLoader()
            n = ldr.load(str(d / f"{vm.vehicle_id}.waypoints"))
            assert n == len(vm.items) + 1  # home row included
            for k, it in enumerate(vm.items, start=1):
                w = ldr.wp(k)
                assert w.command == it.command and w.frame == it.frame
                if it.command == MAV_CMD_NAV_WAYPOINT:
                    assert abs(w.x - it.x) < 1e-7 and abs(w.y - it.y) < 1e-7


def test_mavsdk_importers_read_both_files(exported, mavsdk_ground):
    """MAVSDK's own importers (MissionRaw needs a System: a MAVSDK autopilot on loopback gives one).

    Home: the .plan importer returns the mission items only; the Mission Planner importer keeps the
    file's row 0 (home) as item 0, so its list is compared from item 1 on.
    """
    mr = mavsdk_ground
    for name, (_, d, missions) in exported.items():
        for vm in missions:
            q = mr.import_qgroundcontrol_mission(str(d / f"{vm.vehicle_id}.plan"))
            got = [from_mavsdk_item(m) for m in q.mission_items]
            assert compare_missions(list(vm.items), got) == [], name
            plan_doc = json.loads((d / f"{vm.vehicle_id}.plan").read_text())
            # MAVSDK reads the geofence (the area an inclusion polygon, obstacles hole-free exclusion polygons,
            # threats exclusion circles) as the fence items the project would upload
            fence = [from_mavsdk_item(m) for m in q.geofence_items]
            assert fence and compare_missions(fence_items(plan_fence(plan_doc)), fence) == [], name
            assert fence[0].command == 5001 and {f.command for f in fence} <= {5001, 5002, 5004}
            w = mr.import_mission_planner_mission(str(d / f"{vm.vehicle_id}.waypoints"))
            assert len(w.mission_items) == len(vm.items) + 1
            got_w = [from_mavsdk_item(m) for m in w.mission_items[1:]]
            assert compare_missions(list(vm.items), got_w) == [], name
            assert w.mission_items[0].x == deg_to_int(vm.home[0])


@pytest.fixture(scope="module")
def mavsdk_ground():
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw

    from sitl_tests.conftest import free_udp_port

    port = free_udp_port()
    ap = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    ap.add_any_connection(f"udpin://127.0.0.1:{port}")
    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    gcs.add_any_connection(f"udpout://127.0.0.1:{port}")
    system = gcs.first_autopilot(10.0)
    assert system is not None
    yield MissionRaw(system)
    gcs.destroy()
    ap.destroy()


def test_verify_command(exported, capsys):
    for name, (_, d, _) in exported.items():
        assert main(["verify", str(d)]) == 0, name
    out = capsys.readouterr().out
    assert "0 failures" in out


def test_verify_catches_a_tampered_speed(exported, tmp_path, capsys):
    import shutil

    _, d, _ = exported["fig6"]
    t = tmp_path / "tampered"
    shutil.copytree(d, t)
    doc = json.loads((t / "uav2.plan").read_text())
    doc["mission"]["items"][0]["params"][1] *= 1.02
    (t / "uav2.plan").write_text(json.dumps(doc))
    assert main(["verify", str(t)]) == 3
    err = capsys.readouterr().err
    assert "uav2" in err and ("differ" in err or "arrival" in err)


def test_readers_name_the_bad_line(tmp_path):
    p = tmp_path / "x.waypoints"
    p.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.0\t8.0\t0\t1\n1\t0\t3\t16\t0\t0\t0\tx\t47\t8\t100\t1\n")
    with pytest.raises(MissionFormatError, match="line 3"):
        read_waypoints(p)
    p.write_text("QGC WPL 110\n1\t0\t3\n")
    with pytest.raises(MissionFormatError, match="line 2"):
        read_waypoints(p)
    q = tmp_path / "x.plan"
    q.write_text(json.dumps({"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "params": [1, 2]}]}}))
    with pytest.raises(MissionFormatError, match="mission item 0"):
        read_plan(q)
    q.write_text("{")
    with pytest.raises(MissionFormatError, match="JSON"):
        read_plan(q)


def test_export_is_atomic(exported, tmp_path, monkeypatch):
    import gcs_planner.mavlink.files as files

    plan, _, _ = exported["fig6"]
    calls = {"n": 0}
    orig = files.write_waypoints

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full (simulated)")
        return orig(*a, **k)

    monkeypatch.setattr(files, "write_waypoints", flaky)
    with pytest.raises(OSError):
        export_plan(plan, tmp_path / "new", ExportOptions(plots=False))
    assert not (tmp_path / "new").exists()
    assert [p.name for p in tmp_path.iterdir()] == []  # no temporary directory left either
    # an existing directory keeps its old files
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "uav1.plan").write_text("old")
    calls["n"] = 0
    with pytest.raises(OSError):
        export_plan(plan, tmp_path / "old", ExportOptions(plots=False))
    assert (tmp_path / "old" / "uav1.plan").read_text() == "old"
    assert sorted(p.name for p in (tmp_path / "old").iterdir()) == ["uav1.plan"]


def test_firmware_and_speed_options(tmp_path):
    scen = ROOT / "missions" / "fig8.geojson"
    assert main(["plan", str(scen), "--out", str(tmp_path / "px4"), "--no-plots", "--firmware", "px4",
                 "--speed-as-true", "--exit-distance", "500", "--kml"]) == 0
    doc = json.loads((tmp_path / "px4" / "uav1.plan").read_text())
    assert doc["mission"]["firmwareType"] == 12
    s = json.loads((tmp_path / "px4" / "summary.json").read_text())
    v = s["vehicles"]["uav1"]
    assert doc["mission"]["items"][0]["params"][1] == pytest.approx(v["commanded_true_speed_mps"], rel=1e-6)
    assert "<LineString>" in (tmp_path / "px4" / "fleet.kml").read_text()
    assert main(["verify", str(tmp_path / "px4")]) == 0


def test_fence_from_a_plan_adds_obstacles(exported, tmp_path):
    _, d, _ = exported["fig8"]
    # a fence from another plan: its exclusion zones become obstacles/threats of this scenario
    fence = {"fileType": "Plan", "geoFence": {"version": 2, "circles": [
        {"circle": {"center": [47.3, 8.30], "radius": 500.0}, "inclusion": False, "version": 1}],
        "polygons": [{"inclusion": False, "version": 1, "polygon": [[47.44, 8.25], [47.44, 8.26], [47.45, 8.26]]}]}}
    f = tmp_path / "fence.plan"
    f.write_text(json.dumps(fence))
    out = tmp_path / "fenced"
    assert main(["plan", str(ROOT / "missions" / "fig8.geojson"), "--out", str(out), "--no-plots",
                 "--fence", str(f)]) == 0
    sc = load_scenario(out / "scenario.geojson")
    base = load_scenario(ROOT / "missions" / "fig8.geojson")
    assert len(sc.obstacles) == len(base.obstacles) + 1 and len(sc.threats) == len(base.threats) + 1
    doc = json.loads((out / "uav1.plan").read_text())
    assert len(doc["geoFence"]["circles"]) == len(base.threats) + 1
    assert main(["verify", str(out)]) == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_plan_text_is_json_dumps_byte_for_byte(seed):
    """write_plan's fast writer (plan_text) gives exactly json.dumps(doc, indent=2)'s text: floats of every
    size and sign, NaN params (null), integers, both autocontinue values, with and without fences."""
    from gcs_planner.items import MissionItem
    from gcs_planner.mavlink.files import plan_document, plan_text

    rng = np.random.default_rng(seed)
    vals = [0.0, -0.0, 1e-300, 5e-324, 1e22, 123456789.123, -47.25, 1 / 3, float("nan")]
    names = ("param1", "param2", "param3", "param4", "x", "y", "z")

    def value() -> float:
        return float(rng.choice(vals)) if rng.random() < 0.5 else float(rng.normal() * 10.0 ** rng.integers(-8, 9))

    items = [MissionItem(command=int(rng.integers(0, 65536)), frame=int(rng.integers(0, 12)),
                         autocontinue=bool(rng.random() < 0.8), **{n: value() for n in names}) for _ in range(40)]
    fences = dict(fence_polygons=[[(47.1, 8.2), (47.2, 8.3), (47.15, 8.25)]], fence_circles=[(47.0, 8.0, 350.0)])
    for kw in ({}, fences):
        doc = plan_document(items, (47.0, 8.0, 500.0), cruise_speed=25.0, **kw)
        assert plan_text(doc) == json.dumps(doc, indent=2, allow_nan=False) + "\n"
    empty = plan_document([], (47.0, 8.0, 500.0), cruise_speed=25.0)
    assert plan_text(empty) == json.dumps(empty, indent=2, allow_nan=False) + "\n"


def test_plan_text_refuses_what_json_refuses_and_keeps_unusual_items():
    from gcs_planner.items import MissionItem
    from gcs_planner.mavlink.files import plan_document, plan_text

    doc = plan_document([MissionItem(command=16, frame=3, x=47.0, y=8.0, z=100.0)], (47.0, 8.0, 500.0),
                        cruise_speed=25.0)
    doc["mission"]["items"][0]["params"][2] = float("inf")
    with pytest.raises(ValueError):
        plan_text(doc)
    doc["mission"]["items"][0]["params"][2] = 1
    doc["mission"]["items"][0]["extra"] = {"note": "kept"}  # not the layout plan_document makes
    assert plan_text(doc) == json.dumps(doc, indent=2, allow_nan=False) + "\n"


def test_a_qgroundcontrol_geofence_fixture_is_read_by_the_project_and_by_mavsdk(mavsdk_ground):
    """tests/data/qgc_geofence.plan is laid out as QGroundControl writes a plan (its documented geoFence and
    rallyPoints: an inclusion polygon, an exclusion triangle, an exclusion circle, two rally points). The
    project reads the fence and rally items it would upload; MAVSDK's importer reads the same items."""
    from gcs_planner.mavlink.fencing import plan_rally_items

    path = ROOT / "tests" / "data" / "qgc_geofence.plan"
    _, items, doc = read_plan(path)
    fence = plan_fence(doc)
    assert len(fence.inclusion) == 1 and len(fence.exclusion) == 1 and len(fence.exclusion[0]) == 3
    assert fence.circles == ((47.3859, 8.5441, 250.0),)
    ours = fence_items(fence)
    assert [(i.command, i.param1) for i in ours] == [(5001, 4.0)] * 4 + [(5002, 3.0)] * 3 + [(5004, 250.0)]
    rally = plan_rally_items(doc)
    assert [(r.command, r.x, r.y, r.z) for r in rally] == [(5100, 47.395, 8.55, 120.0), (5100, 47.383, 8.555, 80.0)]
    q = mavsdk_ground.import_qgroundcontrol_mission(str(path))
    assert compare_missions(ours, [from_mavsdk_item(m) for m in q.geofence_items]) == []
    theirs = [from_mavsdk_item(m) for m in q.rally_items]
    assert [(r.command, round(r.x, 7), round(r.y, 7), r.z) for r in theirs] == \
        [(r.command, r.x, r.y, r.z) for r in rally]
