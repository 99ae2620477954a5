"""PX4 SITL (SIH fixed-wing) as the second autopilot: its landing requirement found before upload, fleet
upload with read-back, download and start of three instances, every command from one local port."""

from __future__ import annotations

import json

import pytest

from gcs_planner.cli import main
from gcs_planner.mavlink.encode import PX4 as PX4_FAMILY
from gcs_planner.mavlink.encode import compare_readback
from gcs_planner.mavlink.files import read_mission_file

from .conftest import ROOT, free_udp_port
from .px4 import PX4Fleet, requires_px4, set_int_param
from .px4_flight import _shift

pytestmark = requires_px4
PX4_HOME = (8.545594, 47.397742)  # the SIH model's default start point (SIH_LOC_LON0/LAT0)


@pytest.fixture(scope="module")
def px4_plan(tmp_path_factory):
    """uav25 (three 25 m/s aircraft) moved next to the SIH start point, planned for PX4."""
    doc = json.loads((ROOT / "missions" / "uav25.geojson").read_text())
    lon0, lat0 = next(f["geometry"]["coordinates"] for f in doc["features"] if f["properties"]["kind"] == "vehicle")
    for f in doc["features"]:
        f["geometry"]["coordinates"] = _shift(f["geometry"]["coordinates"], PX4_HOME[0] + 0.01 - lon0,
                                              PX4_HOME[1] - lat0)
    # a rally point (it changes no path): the .plan files carry mission, fence and rally
    doc["features"].append({"type": "Feature", "properties": {"kind": "rally", "id": "r0"},
                            "geometry": {"type": "Point", "coordinates": [PX4_HOME[0] + 0.02, PX4_HOME[1]]}})
    d = tmp_path_factory.mktemp("px4")
    src = d / "uav25-px4.geojson"
    src.write_text(json.dumps(doc))
    out = d / "plan"
    assert main(["plan", str(src), "--out", str(out), "--firmware", "px4", "--no-plots", "-q"]) == 0
    return out


@pytest.fixture(scope="module")
def px4_fleet():
    with PX4Fleet(3) as fleet:
        yield fleet


@pytest.fixture(scope="module")
def local_ports(px4_fleet):
    return [free_udp_port() for _ in px4_fleet.vehicles]


def run_json(capsys, argv):
    rc = main([*argv, "--json"])
    out = capsys.readouterr()
    return rc, json.loads(out.out) if out.out.strip() else None, out.err


def test_landing_requirement_is_reported_before_anything_is_uploaded(px4_plan, px4_fleet, local_ports, capsys,
                                                                   tmp_path):
    v = px4_fleet.vehicles[0]
    rc, doc, err = run_json(capsys, ["upload", str(px4_plan), f"--link=a1={v.url(local_ports[0])}"])
    assert rc == 4
    r = doc["vehicles"][0]
    assert r["stage"] == "preflight" and not r["verified"]
    assert "MIS_TKO_LAND_REQ is 2" in r["error"] and "Set MIS_TKO_LAND_REQ to 0" in r["error"]
    # nothing went to the vehicle, and a second command from the same local port is answered
    rc, _, err = run_json(capsys, ["download", "--link", v.url(local_ports[0]), "--out", str(tmp_path / "m.plan")])
    assert rc == 0, err
    assert read_mission_file(tmp_path / "m.plan")[1] == []


def test_fleet_upload_readback_download_and_start(px4_plan, px4_fleet, local_ports, capsys, tmp_path):
    vids = ["a1", "a2", "a3"]
    urls = [v.url(p) for v, p in zip(px4_fleet.vehicles, local_ports)]
    for v, url in zip(px4_fleet.vehicles, urls):
        assert set_int_param(url, v.sysid, "MIS_TKO_LAND_REQ", 0) == 0
    links = [f"--link={vid}={url}" for vid, url in zip(vids, urls)]
    rc, doc, err = run_json(capsys, ["upload", str(px4_plan), *links])
    assert rc == 0, err
    assert [r["sysid"] for r in doc["vehicles"]] == [1, 2, 3]
    assert all(r["verified"] and r["autopilot"] == 12 for r in doc["vehicles"])
    from gcs_planner.mavlink.fencing import fence_items, plan_fence

    n_fence = len(fence_items(plan_fence(json.loads((px4_plan / "a1.plan").read_text()))))
    # PX4 took the geofence and the rally point after each mission, read back equal
    assert all(r["fence"] == f"verified ({n_fence} items)" and r["rally"] == "verified (1 item)"
               for r in doc["vehicles"]), doc["vehicles"]
    for vid, url in zip(vids, urls):
        # PX4 has no home item; it stores waypoints in frame 6 where frame 3 was sent: equal as PX4 stores them
        _, sent = read_mission_file(px4_plan / f"{vid}.plan")
        rc, _, err = run_json(capsys, ["download", "--link", url, "--out", str(tmp_path / f"{vid}.plan")])
        assert rc == 0, err
        _, got = read_mission_file(tmp_path / f"{vid}.plan")
        assert len(got) == len(sent)
        assert compare_readback(sent, got, PX4_FAMILY) == []
        assert {it.frame for it in got if it.command == 16} == {6}
    rc, doc, err = run_json(capsys, ["start", str(px4_plan), *links, "--arm"])
    assert rc == 0, err
    for vid in vids:
        assert doc[vid]["ok"] and doc[vid]["sysid"] == vids.index(vid) + 1
        assert doc[vid]["acks"] == {"ARM": "MAV_RESULT_ACCEPTED", "MISSION_START": "MAV_RESULT_ACCEPTED"}
