"""The uploaded geofence acting in PX4 SITL (SIH airplane). A small scenario around SIH's start point: an
obstacle "block" 2.6 km north of it, planned with 55 m of clearance and a 45 m fence margin. `upload` sends the
plan's fence (area inclusion, the obstacle's exclusion grown 45 m) and rally point with a mission that — for
this test only — takes off north and then flies straight across the block; `start --arm --enable-fence` sets
GF_ACTION to Return. PX4 must switch to Return (AUTO.RTL in its HEARTBEAT) before the aircraft is inside the
obstacle itself.

Skipped with a reason unless PX4_SITL names the binary (.ci/run sets it). Instance 6.
"""

from __future__ import annotations

import json
import threading
import time

from shapely.geometry import Point

from gcs_planner.cli import main
from gcs_planner.geodesy import GEOD
from gcs_planner.items import MissionItem
from gcs_planner.manifest import write_manifest
from gcs_planner.mavlink.files import plan_document, plan_text, read_plan, write_waypoints
from gcs_planner.mavlink.link import Link
from gcs_planner.scenario import load_scenario

from .conftest import free_udp_port
from .px4 import PX4Fleet, requires_px4, set_params
from .px4_flight import PX4_PARAMS

pytestmark = requires_px4

HOME = (8.545594, 47.397742)  # SIH's start point (lon, lat); it starts heading north
PX4_RTL = (4 << 16) | (5 << 24)  # custom_mode AUTO.RTL
# the fence 45 m outside the block (planned with 55 m of clearance): PX4's HEARTBEAT comes once a second, so the
# Return is seen up to 25 m after the switch (measured with a 30 m fence: seen 8 m before the block)
MARGIN_M = 45.0


def _north(m: float, east: float = 0.0) -> list[float]:
    lon, lat, _ = GEOD.fwd(HOME[0], HOME[1], 0.0, m)
    if east:
        lon, lat, _ = GEOD.fwd(lon, lat, 90.0, east)
    return [round(float(lon), 7), round(float(lat), 7)]


def _scenario() -> dict:
    def box(n0, n1, e0, e1):
        ring = [_north(n0, e0), _north(n0, e1), _north(n1, e1), _north(n1, e0)]
        return [ring + [ring[0]]]

    feats = [
        {"type": "Feature", "properties": {"kind": "area"}, "geometry": {"type": "Polygon",
                                                                         "coordinates": box(-2500, 6000, -3500, 3500)}},
        {"type": "Feature", "properties": {"kind": "vehicle", "id": "x1", "heading_deg": 0},
         "geometry": {"type": "Point", "coordinates": _north(1200)}},
        {"type": "Feature", "properties": {"kind": "target", "id": "t1", "approach_heading_deg": 0},
         "geometry": {"type": "Point", "coordinates": _north(4500)}},
        {"type": "Feature", "properties": {"kind": "obstacle", "id": "block"},
         "geometry": {"type": "Polygon", "coordinates": box(2300, 2900, -300, 300)}},
        {"type": "Feature", "properties": {"kind": "rally", "id": "r0"},
         "geometry": {"type": "Point", "coordinates": _north(-1000, -1000)}},
    ]
    return {"type": "FeatureCollection", "features": feats, "mission": {
        "name": "px4 fence", "arrival": "simultaneous", "safety_distance_m": 90, "altitude_m": 100,
        "home_alt_amsl_m": 489, "vehicle": {"speed_mps": 25, "speed_tolerance": 0.1, "max_lateral_accel_mps2": 2.5,
                                            "maneuver_lateral_accels_mps2": [2.0, 1.0], "roll_rate_dps": 20},
        "network": {"lines": 60, "seed": 1, "clearance_m": 55}}}


def test_px4_returns_before_the_exclusion_zone(tmp_path, capsys):
    src = tmp_path / "px4fence.geojson"
    src.write_text(json.dumps(_scenario()))
    d = tmp_path / "plan"
    assert main(["plan", str(src), "--out", str(d), "--no-plots", "-q", "--fence-margin", str(MARGIN_M),
                 "--firmware", "px4"]) == 0
    sc = load_scenario(d / "scenario.geojson")
    # the test's wrong mission: take off north, then straight on across the block to a point beyond it
    home, _, orig = read_plan(d / "x1.plan")
    tko, beyond = _north(800), _north(3600)
    items = [MissionItem(command=22, frame=3, z=100.0, x=tko[1], y=tko[0]),
             MissionItem(command=178, frame=2, param2=25.0, param3=-1.0),
             MissionItem(command=16, frame=3, x=beyond[1], y=beyond[0], z=100.0)]
    doc = plan_document(items, (HOME[1], HOME[0], 489.0), cruise_speed=25.0, firmware="px4")
    doc["geoFence"], doc["rallyPoints"] = orig["geoFence"], orig["rallyPoints"]
    (d / "x1.plan").write_text(plan_text(doc))
    write_waypoints(d / "x1.waypoints", items, (HOME[1], HOME[0], 489.0))
    write_manifest(d, ["x1"])
    block = next(o for o in sc.obstacles if o.id == "block").polygon
    with PX4Fleet(1, first=6) as fleet:
        v = fleet.vehicles[0]
        lp = free_udp_port()
        url = v.url(lp)
        set_params(url, v.sysid, PX4_PARAMS)
        assert main(["upload", str(d), f"--link=x1={url}", "--json"]) == 0
        up = json.loads(capsys.readouterr().out)["vehicles"][0]
        assert up["fence"].startswith("verified") and up["rally"] == "verified (1 item)", up
        track: list = []  # (host s, x, y, custom_mode)
        said: list = []
        stop = threading.Event()
        tele = Link(v.onboard_url(free_udp_port()), source_system=254)

        def watch():
            mode = None
            while not stop.is_set():
                if not track or time.monotonic() - track[-1][0] > 1.0:
                    tele.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                m = tele.recv(0.2)
                if m is None:
                    continue
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == v.sysid and m.get_srcComponent() == 1:
                    mode = int(m.custom_mode)
                elif m.get_type() == "STATUSTEXT":
                    said.append((time.monotonic(), str(m.text)))
                elif m.get_type() == "GLOBAL_POSITION_INT":
                    x, y = sc.frame.to_xy(m.lon / 1e7, m.lat / 1e7)
                    track.append((time.monotonic(), float(x), float(y), mode))

        th = threading.Thread(target=watch, daemon=True)
        th.start()
        try:
            assert main(["start", str(d), f"--link=x1={url}", "--arm", "--enable-fence", "--json"]) == 0
            st = json.loads(capsys.readouterr().out)["x1"]
            assert st["fence"].startswith("enabled by start, breach action RTL (GF_ACTION 3)"), st
            end = time.monotonic() + 240
            while time.monotonic() < end and not any(t[3] == PX4_RTL for t in track):
                time.sleep(0.2)
        finally:
            stop.set()
            th.join(timeout=2)
            tele.close()
    rtl = next((t for t in track if t[3] == PX4_RTL), None)
    assert rtl is not None, f"no Return after the breach (modes {sorted({t[3] for t in track if t[3]})}; {said[-5:]})"
    d_zone = block.exterior.distance(Point(rtl[1], rtl[2]))
    inside = block.contains(Point(rtl[1], rtl[2]))
    where = "inside" if inside else "outside"
    print(f"PX4 fence breach: Return seen {d_zone:.1f} m {where} the block (fence {MARGIN_M:g} m out); "
          f"{[s for _, s in said if 'ence' in s][-3:]}")
    assert not inside and d_zone > 0.0
    # it was on its way across the block: the fix before the switch is south of it, heading north
    assert rtl[2] < block.bounds[1]
