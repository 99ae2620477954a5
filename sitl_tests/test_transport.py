"""Uploads over real MAVLink stacks on loopback: MAVSDK as the autopilot, faults, signing, MAVSDK client."""

from __future__ import annotations

import contextlib
import io
import json
import time

import pytest

from gcs_planner.cli import main
from gcs_planner.items import MissionItem
from gcs_planner.mavlink.encode import compare_missions
from gcs_planner.mavlink.files import read_plan
from gcs_planner.mavlink.vehicle import VehicleEndpoint

from .conftest import ROOT, free_udp_port
from .harness import LossyProxy
from .mavsdk_rig import LossyRound, MavsdkAutopilot


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fig10")
    assert main(["plan", str(ROOT / "missions" / "fig10.geojson"), "--out", str(d), "--no-plots", "-q"]) == 0
    return d


@pytest.fixture(scope="module")
def small_dir(tmp_path_factory):
    from tests.conftest import small_doc

    d = tmp_path_factory.mktemp("small")
    p = d / "small.geojson"
    p.write_text(json.dumps(small_doc()))
    out = d / "out"
    assert main(["plan", str(p), "--out", str(out), "--no-plots", "-q"]) == 0
    return out


def vehicles_of(d):
    return sorted(p.stem for p in d.glob("*.plan"))


@pytest.fixture
def mavsdk_fleet(fleet_dir):
    vids = vehicles_of(fleet_dir)
    aps = {}
    for k, vid in enumerate(vids):
        port = free_udp_port()
        aps[vid] = (MavsdkAutopilot(20 + k, port), port)
    yield aps
    for ap, _ in aps.values():
        ap.close()


def test_fleet_upload_to_mavsdk_autopilots(fleet_dir, mavsdk_fleet, capsys):
    links = [f"--link={vid}=udpout:127.0.0.1:{port}" for vid, (_, port) in mavsdk_fleet.items()]
    t0 = time.monotonic()
    assert main(["upload", str(fleet_dir), *links, "--json"]) == 0
    took = time.monotonic() - t0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] and len(doc["vehicles"]) == 6
    for r in doc["vehicles"]:
        assert r["verified"] and r["sysid"] == 20 + vehicles_of(fleet_dir).index(r["vehicle"])
    time.sleep(0.3)
    for vid, (ap, _) in mavsdk_fleet.items():
        _, items, _ = read_plan(fleet_dir / f"{vid}.plan")
        assert len(ap.received) == 1
        assert compare_missions(items, ap.received[0]) == [], vid
    assert took < 15
    print(f"fig10 fleet upload to 6 MAVSDK autopilots: {took:.2f} s")


def test_mavsdk_client_backend_against_the_project_vehicle(small_dir, capsys):
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 31) as v:
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--backend", "mavsdk",
                     "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["backend"] == "mavsdk" and doc["vehicles"][0]["verified"]
        _, items, _ = read_plan(small_dir / "a.plan")
        assert compare_missions(items, v.server.mission) == []


RUNS = 3  # fleet uploads through the lossy link (bench/bench_lossy_link.py runs more: docs/results.md)


def test_lossy_link_repeated_fleet_uploads(small_dir):
    """30 % loss, 5 % duplicates, 10 % reordered, both directions, RUNS fleet uploads with read-back.

    The receiving vehicles are the project's endpoints: MAVSDK 4.1's MissionRawServer gives up an
    upload under 30 % loss (measured: no upload completed in 10 attempts), so it cannot be the
    vehicle here; the client under test is the same either way.
    """
    vids = vehicles_of(small_dir)
    eps, proxies, links = [], [], []
    for k, vid in enumerate(vids):
        sport, pport = free_udp_port(), free_udp_port()
        eps.append(VehicleEndpoint(f"udpin:127.0.0.1:{sport}", 40 + k, item_timeout_s=0.05, item_retries=200).start())
        proxies.append(LossyProxy(pport, sport, drop=0.3, dup=0.05, reorder=0.1, seed=k).start())
        links.append(f"--link={vid}=udpout:127.0.0.1:{pport}")
    try:
        t0 = time.monotonic()
        retries = 0
        for run in range(RUNS):
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                rc = main(["upload", str(small_dir), *links, "--ack-timeout", "0.05", "--item-timeout", "0.02",
                           "--retries", "60", "--attempts", "3", "--heartbeat-timeout", "15", "--json"])
            assert rc == 0, f"run {run}: {out.getvalue()}"
            retries += sum(v["retries"] for v in json.loads(out.getvalue())["vehicles"])
        took = time.monotonic() - t0
        for ep, vid in zip(eps, vids):
            _, items, _ = read_plan(small_dir / f"{vid}.plan")
            assert len(ep.server.received_missions) >= RUNS
            assert compare_missions(items, ep.server.mission) == []
        stats = [p.stats for p in proxies]
        assert all(s["dropped"] > 0 and s["duplicated"] > 0 and s["reordered"] > 0 for s in stats)
        print(f"{RUNS} lossy fleet uploads of {len(vids)} vehicles: {took:.1f} s, {retries} client retries, "
              f"proxy stats {stats}")
    finally:
        for p in proxies:
            p.stop()
        for ep in eps:
            ep.stop()


def test_dead_link_fails_with_exit_4_within_10_s(small_dir, capsys):
    port = free_udp_port()  # nothing listens there
    t0 = time.monotonic()
    assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}"]) == 4
    assert time.monotonic() - t0 < 10
    err = capsys.readouterr().err
    assert "FAIL a" in err and "no vehicle heartbeat" in err


def test_nack_names_the_code(small_dir, capsys):
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 32, faults={"error_final_ack"}, error_code=4):
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}"]) == 4
    err = capsys.readouterr().err
    assert "MAV_MISSION_NO_SPACE" in err


def test_transfer_cancelled_by_the_vehicle_is_tried_again(small_dir, capsys):
    """MAV_MISSION_OPERATION_CANCELLED ends a transfer, not the mission (ArduPilot sends it when no item
    reached it for 8 s through a lossy link): the next attempt uploads and verifies."""
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 40, faults={"cancel_first_upload"}) as v:
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--json"]) == 0
        r = json.loads(capsys.readouterr().out)["vehicles"][0]
    assert r["verified"] and r["transfer_attempts"] == 2 and v.server.uploads_cancelled == 1
    assert len(v.server.received_missions) == 1


def test_transfer_cancelled_every_time_fails_after_the_attempts(small_dir, capsys):
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 41, faults={"cancel_uploads"}) as v:
        rc = main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--attempts", "2", "--json"])
        r = json.loads(capsys.readouterr().out)["vehicles"][0]
    assert rc == 4 and not r["verified"] and v.server.uploads_cancelled == 2
    assert "MAV_MISSION_OPERATION_CANCELLED" in r["error"], r["error"]


def test_interrupted_upload_is_never_success(small_dir, capsys):
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 33, faults={"no_request_1"}) as v:
        rc = main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--ack-timeout", "0.2",
                   "--retries", "2", "--json"])
        doc = json.loads(capsys.readouterr().out)
    assert rc == 4 and not doc["ok"] and not doc["vehicles"][0]["verified"]
    assert v.server.mission == []


def test_signed_upload_and_wrong_key(small_dir, tmp_path, capsys):
    key = bytes(range(32))
    good = tmp_path / "good.key"
    good.write_text(key.hex())
    bad = tmp_path / "bad.key"
    bad.write_bytes(bytes(32 - k for k in range(32)))
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 34, signing_key=key) as v:
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--signing-key", str(good)]) == 0
        assert v.server.received_missions and v.conn.mav.signing.goodsig_count > 0
        # unsigned and wrongly signed uploads are refused
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--heartbeat-timeout", "2",
                     "--retries", "2", "--attempts", "1"]) == 4
        err = capsys.readouterr().err
        assert "FAIL a" in err
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--signing-key", str(bad),
                     "--heartbeat-timeout", "2", "--retries", "2", "--attempts", "1"]) == 4
        err = capsys.readouterr().err
        assert "wrong --signing-key" in err
        assert len(v.server.received_missions) == 1


def test_bad_signing_key_file_is_invalid_input(small_dir, tmp_path, capsys):
    k = tmp_path / "short.key"
    k.write_text("abcd")
    assert main(["upload", str(small_dir), "--link=a=udpout:127.0.0.1:9", "--signing-key", str(k)]) == 2
    assert "32 bytes" in capsys.readouterr().err


def test_download_and_start(small_dir, tmp_path, capsys):
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 35) as v:
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "-q"]) == 0
        out = tmp_path / "back.waypoints"
        assert main(["download", "--link", f"udpout:127.0.0.1:{port}", "--out", str(out), "-q"]) == 0
        from gcs_planner.mavlink.files import read_waypoints

        _, got = read_waypoints(out)
        _, items, _ = read_plan(small_dir / "a.plan")
        assert compare_missions(items, got) == []
        assert main(["start", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--json"]) == 4
        doc = json.loads(capsys.readouterr().out)
        assert "disarmed" in doc["a"]["error"] and not v.server.started
        assert main(["start", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--arm", "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["a"]["acks"]["ARM"] == "MAV_RESULT_ACCEPTED" and v.server.armed
        assert doc["a"]["acks"]["MISSION_START"] == "MAV_RESULT_ACCEPTED" and v.server.started


def test_geofence_and_rally_points_follow_the_mission_and_are_read_back(small_dir, capsys):
    """The .plan's geofence (area inclusion, obstacle exclusions, threat circles) goes up as MAV_MISSION_TYPE_FENCE
    after the mission and is read back; the rally list (none in this scenario) clears the vehicle's. A fence the
    vehicle holds otherwise fails the upload at the fence stage; --no-fence sends the mission only."""
    from gcs_planner.mavlink.fencing import fence_items, plan_fence

    _, items, doc = read_plan(small_dir / "a.plan")
    fence = fence_items(plan_fence(doc))
    port = free_udp_port()
    ap = 3  # the project's vehicle says it is ArduPilot: fences go to ArduPilot and PX4 only
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 36, autopilot=ap) as v:
        v.server.stores[2] = [MissionItem(command=5100, frame=3, x=47.4, y=8.3, z=80.0)]  # an earlier mission's
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--json"]) == 0
        res = json.loads(capsys.readouterr().out)["vehicles"][0]
        assert res["fence"] == f"verified ({len(fence)} items)" and res["rally"] == "verified (0 items)"
        assert compare_missions(fence, v.server.stores[1]) == [] and v.server.stores[2] == []
        assert compare_missions(items, v.server.mission[1:]) == []  # after ArduPilot's home item
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 36) as v:  # MAV_AUTOPILOT_GENERIC: said, not sent
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--json"]) == 0
        res = json.loads(capsys.readouterr().out)["vehicles"][0]
        assert res["fence"].startswith("not sent: the autopilot (MAV_AUTOPILOT 0)") and v.server.stores[1] == []
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 36, faults={"fence_altered"}, autopilot=ap) as v:
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--json", "--attempts", "2"]) == 4
        res = json.loads(capsys.readouterr().out)["vehicles"][0]
        assert res["stage"] == "fence" and not res["verified"] and "fence: read-back differs: item 0" in res["error"]
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 36, faults={"fence_error_once"}, autopilot=ap) as v:
        # MAV_MISSION_ERROR (ArduPlane's answer when 30 % loss broke a fence transfer up, seen in CI): tried again
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--json"]) == 0
        res = json.loads(capsys.readouterr().out)["vehicles"][0]
        assert v.server.fence_failed and res["fence"] == f"verified ({len(fence)} items)"
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 36, autopilot=ap) as v:
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--no-fence", "--json"]) == 0
        assert "fence" not in json.loads(capsys.readouterr().out)["vehicles"][0] and v.server.stores[1] == []


def test_start_reports_a_fence_the_autopilot_will_not_act_on_and_enable_fence_sets_it(small_dir, capsys):
    """The project's vehicle as ArduPilot with its fence off: start --arm says so (and warns) and still starts;
    with --enable-fence it sets FENCE_ENABLE, the polygon bit of FENCE_TYPE and FENCE_ACTION (RTL) first."""
    port = free_udp_port()
    link = f"--link=a=udpout:127.0.0.1:{port}"
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 37, autopilot=3) as v:
        v.server.params.update(FENCE_ENABLE=0.0, FENCE_TYPE=2.0, FENCE_ACTION=0.0)
        assert main(["upload", str(small_dir), link, "-q"]) == 0
        capsys.readouterr()
        assert main(["start", str(small_dir), link, "--arm", "--json"]) == 0
        out = capsys.readouterr()
        fence = json.loads(out.out)["a"]["fence"]
        assert fence.startswith("NOT enabled: FENCE_ENABLE 0, FENCE_ACTION 0, FENCE_TYPE 2")
        assert "--enable-fence" in fence
        assert "a: fence NOT enabled" in out.err
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 37, autopilot=3) as v:
        v.server.params.update(FENCE_ENABLE=0.0, FENCE_TYPE=2.0, FENCE_ACTION=0.0)
        assert main(["upload", str(small_dir), link, "-q"]) == 0
        assert main(["start", str(small_dir), link, "--arm", "--enable-fence", "--json"]) == 0
        fence = json.loads(capsys.readouterr().out)["a"]["fence"]
        assert fence == "enabled by start, breach action RTL (FENCE_ENABLE 1, FENCE_ACTION 1)"
        assert v.server.params == {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 6.0, "FENCE_ACTION": 1.0}


def test_lost_final_ack_decided_by_read_back(small_dir, capsys):
    """The vehicle stored the mission but its ACCEPTED was lost: the read-back proves it holds the plan."""
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 36, faults={"lose_final_ack"}) as v:
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["vehicles"][0]["verified"] and doc["vehicles"][0]["final_ack_lost"] == 1
        _, items, _ = read_plan(small_dir / "a.plan")
        assert compare_missions(items, v.server.mission) == []


def test_unacknowledged_and_not_stored_is_a_failure(small_dir, capsys):
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 37, faults={"no_final_ack"}) as v:
        rc = main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--ack-timeout", "0.1",
                   "--retries", "3", "--json"])
        doc = json.loads(capsys.readouterr().out)
    assert rc == 4 and not doc["vehicles"][0]["verified"] and v.server.mission == []
    assert doc["vehicles"][0]["final_ack_lost"] == 3  # all three attempts ended without a verdict


def test_practice_vehicles_take_upload_download_and_start(small_dir, tmp_path, capsys):
    import threading

    port = free_udp_port()
    th = threading.Thread(target=main, args=(["practice", str(small_dir), "--port", str(port), "--duration", "12",
                                              "--time-factor", "20", "-q"],), daemon=True)
    th.start()
    time.sleep(1.0)
    vids = vehicles_of(small_dir)
    links = [f"--link={v}=udpout:127.0.0.1:{port + k}" for k, v in enumerate(vids)]
    assert main(["upload", str(small_dir), *links, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [v["sysid"] for v in doc["vehicles"]] == [1 + k for k in range(len(vids))]
    out = tmp_path / "back.plan"
    assert main(["download", "--link", f"udpout:127.0.0.1:{port}", "--out", str(out), "-q"]) == 0
    _, got, _ = read_plan(out)
    _, items, _ = read_plan(small_dir / f"{vids[0]}.plan")
    assert compare_missions(items, got) == []
    assert main(["start", str(small_dir), *links, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert all(r["acks"]["MISSION_START"] == "MAV_RESULT_ACCEPTED" for r in doc.values())
    th.join(timeout=20)


MAVSDK_ROUNDS = 10


def test_lossy_link_to_mavsdk_autopilots_with_default_options(fleet_dir):
    """10 % of datagrams dropped each way (5 % duplicated, 10 % reordered) between the CLI and fig10's six
    MAVSDK mission servers: every one of MAVSDK_ROUNDS fleet uploads with the *default* options verifies
    (MAVSDK's server gives a download up under loss and then answers no item request: the read-back starts
    again from MISSION_REQUEST_LIST; before it did, 2 rounds of 4 failed 'no item 23 after 15 retries')."""
    from concurrent.futures import ThreadPoolExecutor

    vids = vehicles_of(fleet_dir)
    plans = {vid: read_plan(fleet_dir / f"{vid}.plan")[1] for vid in vids}
    rows = []
    # five rounds at a time, each its own CLI process, autopilots and proxies (the links mostly wait on loss);
    # MAVSDK's instances made and closed on this thread
    results = []
    for first in range(0, MAVSDK_ROUNDS, 5):
        rounds = [LossyRound(vids, seed=r, sysid0=100 + 6 * r) for r in range(first, min(first + 5, MAVSDK_ROUNDS))]
        try:
            with ThreadPoolExecutor(len(rounds)) as pool:
                ups = list(pool.map(lambda rnd: rnd.upload(fleet_dir), rounds))
            results += [u | rnd.results() for u, rnd in zip(ups, rounds)]
        finally:
            for rnd in rounds:
                rnd.close()
    for r, res in enumerate(results):
        doc = res["doc"]
        assert res["rc"] == 0, (r, doc)
        assert all(compare_missions(plans[v], res["received"][v]) == [] for v in vids), r
        assert all(n > 0 for n in res["dropped"])
        rows.append((res["s"], sum(v["retries"] for v in doc["vehicles"])))
    print(f"{MAVSDK_ROUNDS}/{MAVSDK_ROUNDS} fleet uploads of {len(vids)} vehicles to MAVSDK autopilots through "
          f"10 % loss verified; wall s and client retries per round: {rows}")


@pytest.mark.parametrize("status", [True, False])
def test_booting_vehicle_is_waited_for(small_dir, capsys, status):
    """For 1.5 s the vehicle refuses uploads with NO_SPACE / "Only 0 items are supported" (with its heartbeat
    saying CALIBRATING, or - status False - not saying so): the upload waits and verifies."""
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 38, booting_s=1.5, booting_status=status) as v:
        assert main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--json"]) == 0
        r = json.loads(capsys.readouterr().out)["vehicles"][0]
        assert r["verified"] and r["ready_wait_s"] > 0 and v.server.counts_seen >= 1


def test_vehicle_that_never_finishes_booting_is_named(small_dir, capsys):
    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 39, booting_s=60, booting_status=False):
        rc = main(["upload", str(small_dir), f"--link=a=udpout:127.0.0.1:{port}", "--ready-timeout", "2", "--json"])
        r = json.loads(capsys.readouterr().out)["vehicles"][0]
    assert rc == 4 and not r["verified"]
    assert "MAV_MISSION_NO_SPACE" in r["error"] and "still starting" in r["error"], r["error"]
