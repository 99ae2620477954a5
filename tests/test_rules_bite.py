"""Rules whose slightest slip must fail a test here (not only in sitl_tests): fly's command rule, the
speed window's signs, the .plan reader's autoContinue, and upload's read-back against a vehicle that
acknowledges a mission but stores another. ``tests/mutations.py`` breaks each of them on purpose and
checks that these tests notice."""

from __future__ import annotations

import json
import math
import socket

import numpy as np
import pytest

from gcs_planner.coordinate import _tolerance_needed, _window, airspeed_window
from gcs_planner.fly import SpeedCommander
from gcs_planner.items import MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT, MissionItem
from gcs_planner.scenario import VehicleType
from gcs_planner.wind import PathTiming


# ----------------------------------------------------------------------------- fly's command rule
def test_a_forced_command_still_waits_for_the_command_interval():
    c = SpeedCommander(lo_eas=15.0, hi_eas=25.0)
    assert c.decide(0.0, 20.0) == 20.0
    assert c.decide(1.0, 24.0, force=True) is None  # force skips the deadband, never the 2 s interval
    assert c.decide(c.min_interval_s, 20.05, force=True) == 20.05  # ... and does skip the deadband


def test_the_deadband_compares_what_would_be_sent():
    c = SpeedCommander(lo_eas=15.0, hi_eas=25.0)
    assert c.decide(0.0, 40.0) == 25.0  # clamped to the window
    # asking for even more is the same command (25 again): nothing to send
    assert c.decide(5.0, 30.0) is None
    assert c.decide(10.0, 24.9) is None  # 0.1 m/s below what is in force: inside the deadband
    assert c.decide(15.0, 24.7) == 24.7


def test_commands_stay_inside_the_window():
    c = SpeedCommander(lo_eas=15.0, hi_eas=25.0)
    assert c.decide(0.0, 5.0) == 15.0
    assert c.decide(3.0, 99.0) == 25.0


# ----------------------------------------------------------------------------- speed window
VT = VehicleType(speed_mps=25.0, speed_tolerance=0.2, max_lateral_accel_mps2=5.0,
                 maneuver_lateral_accels_mps2=(5.0,), roll_rate_dps=60.0)


def test_airspeed_window_lies_strictly_inside_the_vehicles_speeds():
    lo, hi = airspeed_window(VT)
    assert VT.min_speed_mps < lo < VT.speed_mps < hi < VT.max_speed_mps


def test_still_air_length_window_is_the_airspeed_window_times_the_time():
    lo, hi, goal = _window(100.0, VT)
    vlo, vhi = airspeed_window(VT)
    assert lo == pytest.approx(100.0 * vlo) and hi == pytest.approx(100.0 * vhi)
    assert goal == pytest.approx(2500.0) and lo < goal < hi


def _equivalent_length(course_rad: float, length_m: float, va: float, wind_xy: np.ndarray, t_req: float) -> float:
    """A straight path's still-air-equivalent length (nominal airspeed x its flight time at it)."""
    pt = PathTiming(np.array([length_m]), np.array([course_rad]), w=wind_xy)
    return VT.speed_mps * pt.time(VT.speed_mps)


@pytest.mark.parametrize("wind_mps", [3.0, 8.0])
def test_the_wind_window_holds_every_straight_path_flyable_inside_the_airspeed_window(wind_mps):
    t_req = 200.0
    lo, hi, _ = _window(t_req, VT, wind_mps)
    vlo, vhi = airspeed_window(VT)
    wind_xy = np.array([wind_mps, 0.0])  # blowing toward +x
    for course in np.linspace(0.0, 2 * math.pi, 13):
        for va in (vlo, VT.speed_mps, vhi):
            gs = PathTiming(np.array([1.0]), np.array([course]), w=wind_xy).ground_speeds(va)[0]
            length = gs * t_req  # the straight path this airspeed flies in exactly t_req
            lp = _equivalent_length(course, length, va, wind_xy, t_req)
            assert lo * (1 - 1e-9) <= lp <= hi * (1 + 1e-9), (course, va, lp, lo, hi)
    # straight into the wind at the window's edges: exactly its bounds (the widest a length can be)
    for va, bound in ((vlo, lo), (vhi, hi)):
        length = (va - wind_mps) * t_req
        assert _equivalent_length(math.pi, length, va, wind_xy, t_req) == pytest.approx(bound, rel=1e-9)


@pytest.mark.parametrize("ratio", [0.7, 0.93, 1.0, 1.07, 1.3])
def test_the_tolerance_advised_is_the_least_that_reaches_the_ratio(ratio):
    tol = _tolerance_needed(ratio)

    def reaches(t):
        vt = VehicleType(speed_mps=20.0, speed_tolerance=t, max_lateral_accel_mps2=5.0,
                         maneuver_lateral_accels_mps2=(5.0,), roll_rate_dps=60.0)
        lo, hi = airspeed_window(vt)
        return lo <= ratio * 20.0 * (1 + 1e-12) and ratio * 20.0 <= hi * (1 + 1e-12)

    assert reaches(tol)
    assert tol == 0.0 or not reaches(tol - 1e-4)


# ----------------------------------------------------------------------------- .plan autoContinue
def _items(autocontinue: bool) -> list[MissionItem]:
    return [MissionItem(command=MAV_CMD_DO_CHANGE_SPEED, frame=2, param1=0, param2=22.0, param3=-1),
            MissionItem(command=MAV_CMD_NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, x=47.1, y=8.2, z=120.0,
                        autocontinue=autocontinue),
            MissionItem(command=MAV_CMD_NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, x=47.2, y=8.3, z=120.0)]


@pytest.mark.parametrize("ext", ["plan", "waypoints"])
def test_autocontinue_false_survives_a_file_round_trip(tmp_path, ext):
    from gcs_planner.mavlink.files import read_mission_file, write_plan, write_waypoints

    f = tmp_path / f"m.{ext}"
    if ext == "plan":
        write_plan(f, _items(False), (47.1, 8.2, 400.0), cruise_speed=22.0)
    else:
        write_waypoints(f, _items(False), (47.1, 8.2, 400.0))
    _, got = read_mission_file(f)
    assert [it.autocontinue for it in got if it.command == MAV_CMD_NAV_WAYPOINT] == [False, True]


def test_the_plan_reader_takes_autocontinue_from_the_file(tmp_path):
    from gcs_planner.mavlink.files import read_plan, write_plan

    f = tmp_path / "m.plan"
    write_plan(f, _items(True), (47.1, 8.2, 400.0), cruise_speed=22.0)
    doc = json.loads(f.read_text())
    doc["mission"]["items"][1]["autoContinue"] = False  # as a user (or QGroundControl) may write it
    f.write_text(json.dumps(doc))
    _, got, _ = read_plan(f)
    assert got[1].autocontinue is False and got[0].autocontinue is True


# ----------------------------------------------------------------------------- upload's read-back
def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("faults, verified", [(set(), True), ({"store_altered"}, False)])
def test_upload_is_verified_only_when_the_read_back_equals_what_was_sent(faults, verified):
    """The project's vehicle endpoint (a real MAVLink peer over UDP; an autopilot cannot be told to store
    something else than it acknowledged)."""
    from gcs_planner.mavlink.link import fleet_upload
    from gcs_planner.mavlink.protocol import ProtocolConfig
    from gcs_planner.mavlink.vehicle import VehicleEndpoint

    port = _free_port()
    items = _items(True)
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 7, faults=faults) as ep:
        [res] = fleet_upload([("uav1", f"udpout:127.0.0.1:{port}", items, (47.1, 8.2, 0.0))],
                             ProtocolConfig(), {}, None, heartbeat_s=5.0, attempts=2)
        assert ep.server.mission  # the vehicle took a mission either way (and acknowledged it)
    assert res.ok is verified
    if verified:
        assert res.stage == "verified" and res.items == len(items)
    else:
        assert res.stage == "read-back" and "read-back differs" in res.error and "item 2" in res.error
        assert res.extra.get("transfer_attempts") is None  # both attempts read back wrong


def test_every_mutation_of_tests_mutations_still_applies():
    """tests/mutations.py names pieces of the current source: each must stand there exactly once, or the
    script would stop (a developer runs it: `python3 tests/mutations.py`)."""
    from pathlib import Path

    from .mutations import MUTATIONS, ROOT

    for m in MUTATIONS:
        assert (ROOT / m.file).read_text().count(m.old) == 1, m.name
        assert all(Path(ROOT / t).exists() for t in m.tests), m.name
