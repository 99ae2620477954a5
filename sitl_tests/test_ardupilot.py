"""The CLI against real ArduPlane SITL instances (ArduPilot 4.7): readiness, refusals, fleet upload with
read-back, download, the MAVSDK backend, signing, start (arm + AUTO) and uploads through a lossy link.
(Flight fidelity: test_ardupilot_flight.py.)

Skipped with a reason unless ARDUPILOT_SITL names the binary (.ci/run sets it). Instances 0-2 form the
fleet, 3-5 the signed fleet, 5 before that the freshly booting vehicle; each runs in its own temporary
directory and is stopped by its PID when its test or the module ends, whatever happened.
"""

from __future__ import annotations

import json
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs_planner.cli import main
from gcs_planner.mavlink.encode import ARDUPILOT, compare_readback
from gcs_planner.mavlink.files import read_plan, read_waypoints

from .ardupilot import ArduPlane, ArduPlaneFleet, requires_sitl
from .conftest import ROOT

pytestmark = requires_sitl

HOMES = [(47.40, 8.20, 500.0, 90.0), (47.41, 8.20, 500.0, 90.0), (47.42, 8.20, 500.0, 90.0)]


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    """sitl4 with two rally points (they change no path): its .plan files carry mission, fence and rally."""
    base = tmp_path_factory.mktemp("sitl4")
    doc = json.loads((ROOT / "missions" / "sitl4.geojson").read_text())
    doc["features"] += [{"type": "Feature", "properties": {"kind": "rally", "id": f"r{k}", "altitude_m": 120 + 10 * k},
                         "geometry": {"type": "Point", "coordinates": xy}}
                        for k, xy in enumerate([[8.215, 47.39], [8.29, 47.425]])]
    (base / "sitl4.geojson").write_text(json.dumps(doc))
    d = base / "out"
    assert main(["plan", str(base / "sitl4.geojson"), "--out", str(d), "--no-plots", "-q",
                 "--l1-period", "15", "--wp-radius", "50", "--timing-model", "arduplane"]) == 0
    return d


@pytest.fixture(scope="module")
def fleet():
    with ArduPlaneFleet(HOMES, first=0, sysid0=11) as f:
        f.boot(gps=True, timeout_s=90)
        yield f


def links_for(fleet, vids, serial=1):
    return [f"--link={v}={p.url(serial)}" for v, p in zip(vids, fleet.planes)]


def run_json(capsys, argv):
    rc = main([*argv, "--json"])
    out = capsys.readouterr()
    return rc, json.loads(out.out) if out.out.strip() else None, out.err


def test_upload_to_a_vehicle_that_is_still_booting(plan_dir, capsys):
    """The upload connects to SERIAL0 itself, so SITL boots only then: the client waits until the vehicle
    can take a mission instead of failing with MAV_MISSION_NO_SPACE."""
    p = ArduPlane(5, HOMES[0], sysid=25).start()
    try:
        t0 = time.monotonic()
        rc, doc, err = run_json(capsys, ["upload", str(plan_dir), f"--link=p1={p.url(0)}"])
        took = time.monotonic() - t0
        assert rc == 0, err
        v = doc["vehicles"][0]
        assert v["verified"] and v["sysid"] == 25 and v["autopilot"] == 3
        assert v["ready_wait_s"] > 0  # it did have to wait for the boot
        print(f"upload to a booting ArduPlane: waited {v['ready_wait_s']:.1f} s for readiness, {took:.1f} s in all")
    finally:
        p.stop()


def test_fleet_uploads_through_a_lossy_link_with_default_options(fleet, tmp_path, capsys):
    """30 % of MAVLink frames dropped each way, 5 % duplicated, 10 % delayed 5-80 ms, between the CLI (UDP) and
    three ArduPlanes (TCP): a fleet upload with the default options, each vehicle read back equal through
    a clean link afterwards. (bench/bench_lossy_link.py runs ten with ~100 items each: docs/results.md.)
    It runs first on the fleet, on ports no test has used yet: run after the others, it failed twice in about
    ten runs (once in CI) with one vehicle's heartbeat missing for 8 s. The cause was not found; SITL takes a
    new TCP client on a port only after it notices the last one leave. The proxies now report how long the
    vehicle side stayed silent, and raise if it is silent for 30 s."""
    from .conftest import free_udp_port
    from .harness import FrameFaultProxy

    d = tmp_path / "small"
    assert main(["plan", str(ROOT / "missions" / "sitl3seq.geojson"), "--out", str(d), "--no-plots", "-q"]) == 0
    vids = ["s1", "s2", "s3"]
    proxies, links = [], []
    try:
        for k, (vid, p) in enumerate(zip(vids, fleet.planes)):
            port = free_udp_port()
            proxies.append(FrameFaultProxy(port, p.port(1), drop=0.3, dup=0.05, delay=0.1, seed=100 + k).start())
            links.append(f"--link={vid}=udpout:127.0.0.1:{port}")
        rc, doc, err = run_json(capsys, ["upload", str(d), *links])
        assert rc == 0, (err, [s.stats for s in proxies])
        for vid, p in zip(vids, fleet.planes):
            _, items, _ = read_plan(d / f"{vid}.plan")
            assert compare_readback(items, p.mission(), ARDUPILOT) == [], vid
        assert all(s.stats["dropped"] > 100 and s.stats["duplicated"] > 0 and s.stats["delayed"] > 0
                   for s in proxies)
    finally:
        for s in proxies:
            s.stop()


def test_refusal_from_ardupilot_names_its_result_code(plan_dir, tmp_path, capsys, fleet):
    """ArduPilot refuses NaN in a waypoint's param1 (hold time): exit 4, the MAV_MISSION_RESULT named."""
    doc = json.loads((plan_dir / "p1.plan").read_text())
    doc["mission"]["items"][2]["params"][0] = None
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "p1.plan").write_text(json.dumps(doc))
    rc, out, err = run_json(capsys, ["upload", str(bad), f"--link=p1={fleet.planes[0].url(1)}"])
    assert rc == 4
    v = out["vehicles"][0]
    assert not v["verified"] and v["stage"] == "upload"
    assert "upload rejected by the vehicle: MAV_MISSION_INVALID_PARAM1 (6)" in v["error"], v["error"]
    assert "FAIL p1" in err


def test_fleet_upload_readback_and_download(plan_dir, fleet, tmp_path, capsys):
    vids = ["p1", "p2", "p3"]
    rc, doc, err = run_json(capsys, ["upload", str(plan_dir), *links_for(fleet, vids)])
    assert rc == 0, err
    assert [v["sysid"] for v in doc["vehicles"]] == [11, 12, 13]
    assert all(v["verified"] and v["autopilot"] == 3 for v in doc["vehicles"])
    # the geofence and the rally points went up after each mission and were read back equal
    from gcs_planner.mavlink.fencing import compare_geofence, fence_items, plan_fence, plan_rally_items
    from gcs_planner.mavlink.link import Link
    from gcs_planner.mavlink.protocol import MissionClient, ProtocolConfig

    _, _, pdoc = read_plan(plan_dir / "p1.plan")
    fence, rally = fence_items(plan_fence(pdoc)), plan_rally_items(pdoc)
    assert len(rally) == 2 and {i.command for i in fence} == {5001, 5002, 5004}
    assert all(v["fence"] == f"verified ({len(fence)} items)" and v["rally"] == "verified (2 items)"
               for v in doc["vehicles"])
    link = Link(fleet.planes[0].url(2))  # and read once more, through another port, by a client of its own
    try:
        hb = link.heartbeat(10)
        for mtype, want in ((1, fence), (2, rally)):
            got = MissionClient(link.send, link.recv, hb.get_srcSystem(), hb.get_srcComponent(),
                                ProtocolConfig(mission_type=mtype)).download()
            assert compare_geofence(want, got) == [], mtype
    finally:
        link.close()
    for vid, p in zip(vids, fleet.planes):
        out = tmp_path / f"{vid}.waypoints"
        assert main(["download", "--link", p.url(2), "--out", str(out), "-q"]) == 0
        _, got = read_waypoints(out)
        _, items, _ = read_plan(plan_dir / f"{vid}.plan")
        assert compare_readback(items, got, ARDUPILOT) == [], vid
        # the vehicle's normalisations are real: the read-back is not byte-identical
        assert any(a.frame != b.frame for a, b in zip(items, got) if a.command == 178)


def test_mavsdk_backend_against_ardupilot(plan_dir, fleet, capsys):
    vids = ["p2", "p3", "p4"]
    rc, doc, err = run_json(capsys, ["upload", str(plan_dir), *links_for(fleet, vids), "--backend", "mavsdk"])
    assert rc == 0, err
    assert all(v["verified"] and v["autopilot"] == "ardupilot" for v in doc["vehicles"])


def test_signed_fleet_upload_to_ardupilot(plan_dir, tmp_path, capsys):
    """SETUP_SIGNING gives three instances of their own a key (ArduPilot keeps it in its eeprom); then a
    signed fleet upload verifies, and an unsigned one fails on every vehicle."""
    key = bytes(range(1, 33))
    kf = tmp_path / "key"
    kf.write_text(key.hex())
    vids = ["p1", "p2", "p3"]
    with ArduPlaneFleet(HOMES, first=3, sysid0=14) as signed:
        signed.boot(gps=False, timeout_s=60)
        for p in signed.planes:
            conn = mavutil.mavlink_connection(p.url(2), source_system=255, source_component=190, dialect="common")
            try:
                conn.wait_heartbeat(timeout=10)
                conn.mav.send(mavlink2.MAVLink_setup_signing_message(p.sysid, 1, key, int(time.time() * 1e5)))
                time.sleep(0.3)
            finally:
                conn.close()
        rc, doc, err = run_json(capsys, ["upload", str(plan_dir), *links_for(signed, vids), "--signing-key", str(kf)])
        assert rc == 0, err
        assert all(v["verified"] for v in doc["vehicles"])
        rc, doc, err = run_json(capsys, ["upload", str(plan_dir), *links_for(signed, vids), "--heartbeat-timeout", "3",
                                         "--retries", "3", "--attempts", "1"])
        assert rc == 4 and not any(v["verified"] for v in doc["vehicles"])


def test_start_arms_and_switches_every_vehicle_to_auto(plan_dir, fleet, capsys):
    vids = ["p1", "p2", "p3"]
    rc, doc, err = run_json(capsys, ["upload", str(plan_dir), *links_for(fleet, vids)])
    assert rc == 0, err
    rc, doc, err = run_json(capsys, ["start", str(plan_dir), *links_for(fleet, vids)])
    assert rc == 4 and all("disarmed" in doc[v]["error"] for v in vids), doc  # nothing armed without --arm
    rc, doc, err = run_json(capsys, ["start", str(plan_dir), *links_for(fleet, vids), "--arm"])
    assert rc == 0, (doc, err)
    for v in vids:
        assert doc[v]["acks"] == {"ARM": "MAV_RESULT_ACCEPTED", "DO_SET_MODE AUTO": "MAV_RESULT_ACCEPTED",
                                  "MISSION_START": "MAV_RESULT_ACCEPTED"}
    time.sleep(1.5)
    for p in fleet.planes:
        hb = p.last_hb
        assert int(hb.base_mode) & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED and int(hb.custom_mode) == 10
