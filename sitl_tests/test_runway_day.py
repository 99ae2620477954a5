"""Runway to runway in real autopilots, missions/sitl4-runway.geojson: take-off on the schedule, the timed
path, the landing (sitl_tests/runway_day.py, sitl_tests/px4_runway_day.py). Both days are flown beside the
rest of the suite (started when the tests are collected, sitl_tests/conftest.py); these tests wait for them
and check what they measured."""

from __future__ import annotations

import json
import time

import pytest

from .ardupilot import SKIP_REASON, requires_sitl
from .conftest import background_day
from .px4 import requires_px4

DAY_TIMEOUT_S = 1500.0


def _result(name: str, file: str) -> dict:
    job = background_day(name)
    if job is None:
        pytest.skip(f"the {name} day was not started (its simulator is not configured: {SKIP_REASON})")
    proc, out = job
    try:
        proc.wait(timeout=DAY_TIMEOUT_S)
    except Exception:  # noqa: BLE001 - reported below with the log
        pass
    log = (out / "log.txt").read_text(errors="replace")[-4000:] if (out / "log.txt").exists() else ""
    assert (out / file).exists(), f"no {file} (exit {proc.poll()}): {log}"
    res = json.loads((out / file).read_text())
    assert "error" not in res, res["error"] + "\n" + log
    return res


@requires_sitl
def test_runway_day_in_arduplane_sitl():
    """Four ArduPlane SITL aircraft on one runway (one home), stock parameters but the SITL file, a 2 m/s wind
    from 200 deg the plan does not know: `start` takes them off on the schedule, `fly` brings each to its
    target on time, all four land back on the runway; no two airborne aircraft come within the safety
    distance in 3D from the first take-off to the last landing."""
    t0 = time.time()
    res = _result("arduplane", "runway_day.json")
    print(f"waited {time.time() - t0:.0f} s for the day ({res['wall_s']} s of flight)")
    assert res["start_exit"] == 0 and res["fly_exit"] == 0, res.get("fly")
    for vid, v in res["vehicles"].items():
        assert v["takeoff_s"] is not None and v["max_altitude_m"] > 90.0, (vid, v)
        # off the ground within 6 s of its take-off time (the ground roll reaches 2 m a few seconds in)
        assert 0.0 <= v["takeoff_s"] - v["planned_takeoff_s"] <= 6.0, (vid, v)
        assert v["arrival_error_s"] is not None and abs(v["arrival_error_s"]) <= 0.5, (vid, v)
        assert v["disarmed"] and v["landed_from_land_point_m"] is not None and v["landed_from_land_point_m"] < 50.0, \
            (vid, v)
    assert res["min_distance_3d_m"] >= res["safety_distance_m"], res
    fly = res["fly"]
    assert fly["clock"]["started_by"] == "start.json" and fly["ok"]


@requires_px4
def test_runway_day_in_px4_sitl_with_its_landing_requirement_as_shipped():
    """Three PX4 SIH aircraft with every parameter as shipped (MIS_TKO_LAND_REQ too): the missions from the
    runway are accepted and started on the schedule, all three take off, cross their targets and land."""
    res = _result("px4", "px4_runway_day.json")
    assert res["upload_exit"] == 0 and res["start_exit"] == 0, res["start_output"]
    assert "MISSION_START: MAV_RESULT_ACCEPTED" in res["start_output"]
    for vid, v in res["vehicles"].items():
        assert v.get("takeoff_s") is not None and v["max_altitude_m"] > 80.0, (vid, v, res["px4_said"][vid])
        assert v["arrival_s"] is not None, (vid, v)
        assert v["landed"] and v["stopped_from_threshold_m"] < 400.0, (vid, v, res["px4_said"][vid])
