"""A fleet behind one link (a router's port): every command on one connection, each vehicle known by its
system id; and the check that each vehicle holds the plan's mission before `start` and `fly` act.

The vehicles are the project's endpoints (mavlink/vehicle.py) behind the project's loopback router
(mavlink/router.py, what `practice --shared-port` runs): real MAVLink bytes over UDP both ways.
ArduPlane SITL behind one port: sitl_tests/test_ardupilot.py."""

from __future__ import annotations

import json

import pytest

from gcs_planner.cli import main
from gcs_planner.mavlink.encode import compare_missions
from gcs_planner.mavlink.files import read_plan

from .conftest import small_doc

SYSIDS = {"a": 21, "b": 22}


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    """Two plans of the same two vehicles (different networks, so different missions)."""
    d = tmp_path_factory.mktemp("shared")
    out = {}
    for name, seed in (("A", 3), ("B", 11)):
        doc = small_doc()
        doc["mission"]["network"]["seed"] = seed
        (d / f"{name}.geojson").write_text(json.dumps(doc))
        assert main(["plan", str(d / f"{name}.geojson"), "--out", str(d / name), "--no-plots", "-q"]) == 0
        out[name] = d / name
    a, b = (read_plan(out[n] / "a.plan")[1] for n in "AB")
    assert compare_missions(a, b)  # the two plans really differ
    return out


@pytest.fixture
def one_port(plans):
    """`gcs-planner practice A --shared-port P` in a process of its own: vehicles a and b (system ids 21, 22)
    behind the one UDP port P; yields P."""
    import random
    import subprocess
    import sys
    import time

    base = random.Random().randrange(30000, 50000, 10)
    port = base + 9
    p = subprocess.Popen([sys.executable, "-m", "gcs_planner", "practice", str(plans["A"]), "--port", str(base),
                          "--sysid", "21", "--shared-port", str(port), "--duration", "120"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()  # "2 simulated aircraft listening (..., all behind UDP port P); ..."
        assert f"all behind UDP port {port}" in line, (line, p.stderr.read() if p.poll() is not None else "")
        time.sleep(0.2)
        yield port
    finally:
        p.terminate()
        p.wait(timeout=10)


def _links(port: int) -> list[str]:
    return [f"--link={v}=udpout:127.0.0.1:{port}" for v in SYSIDS] + [f"--sysid={v}={s}" for v, s in SYSIDS.items()]


def test_a_shared_link_needs_every_vehicles_system_id(plans, capsys):
    rc = main(["upload", str(plans["A"]), "--link=a=udpout:127.0.0.1:9", "--link=b=udpout:127.0.0.1:9",
               "--sysid=a=21", "--json"])
    err = json.loads(capsys.readouterr().out)["error"]
    assert rc == 2 and err["kind"] == "UsageError"
    assert "share udpout:127.0.0.1:9" in err["message"] and "--sysid VEHICLE=N for b" in err["message"]
    rc = main(["upload", str(plans["A"]), "--link=a=udpout:127.0.0.1:9", "--link=b=udpout:127.0.0.1:9",
               "--sysid=a=21", "--sysid=b=21", "--json"])
    assert rc == 2 and "share system id 21" in json.loads(capsys.readouterr().out)["error"]["message"]


def test_upload_download_and_start_over_one_port(plans, one_port, tmp_path, capsys):
    port = one_port
    assert main(["upload", str(plans["A"]), *_links(port), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [(v["vehicle"], v["sysid"], v["verified"]) for v in doc["vehicles"]] == [("a", 21, True), ("b", 22, True)]
    for vid, sysid in SYSIDS.items():  # each vehicle holds its own mission, not the other's
        f = tmp_path / f"{vid}.plan"
        assert main(["download", "--link", f"udpout:127.0.0.1:{port}", "--sysid", str(sysid), "--out", str(f),
                     "-q"]) == 0
        assert compare_missions(read_plan(plans["A"] / f"{vid}.plan")[1], read_plan(f)[1]) == []
    assert main(["start", str(plans["A"]), *_links(port), "--json"]) == 0
    started = json.loads(capsys.readouterr().out)
    assert {v: r["sysid"] for v, r in started.items()} == SYSIDS
    assert all(r["acks"]["MISSION_START"] == "MAV_RESULT_ACCEPTED" for r in started.values())


class Sniffer:
    """One more client of the router's port (as a second ground station would be): every COMMAND_ACK the
    vehicles send, by command."""

    def __init__(self, port: int) -> None:
        import threading

        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=200, dialect="common")
        self.acks: list[tuple[int, int]] = []  # (vehicle system id, command)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        import time

        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() > next_hb:  # the router serves clients it has heard from
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                next_hb = time.monotonic() + 0.5
            m = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if m is not None:
                self.acks.append((m.get_srcSystem(), int(m.command)))

    def close(self) -> None:
        self._stop.set()
        self._t.join(timeout=2)
        self.conn.close()


START_COMMANDS = {300, 176, 400}  # MAV_CMD_MISSION_START, DO_SET_MODE, COMPONENT_ARM_DISARM


def test_start_with_another_plans_directory_starts_nothing(plans, one_port, capsys):
    """Plan A on board, `start B`: refused before anything is started (no start, mode or arm command reaches
    a vehicle, seen by a second client of the same port); `start A` then starts both."""
    import time

    port = one_port
    assert main(["upload", str(plans["A"]), *_links(port), "-q"]) == 0
    sniffer = Sniffer(port)
    try:
        time.sleep(1.0)
        rc = main(["start", str(plans["B"]), *_links(port), "--arm", "--json"])
        captured = capsys.readouterr()
        time.sleep(0.5)
        refused_acks = list(sniffer.acks)
        rc_a = main(["start", str(plans["A"]), *_links(port), "--json"])
        captured_a = capsys.readouterr()
        assert rc_a == 0, captured_a
        time.sleep(0.5)
        started_acks = sniffer.acks[len(refused_acks):]
    finally:
        sniffer.close()
    results = json.loads(captured.out)
    assert rc == 4
    for vid, sysid in SYSIDS.items():
        assert f"vehicle {sysid} does not hold the plan's mission: it holds another mission" in results[vid]["error"]
        assert f"FAIL {vid}" in captured.err
    assert not START_COMMANDS & {c for _, c in refused_acks}, refused_acks
    assert {s for s, c in started_acks if c == 300} == set(SYSIDS.values()), started_acks  # the sniffer sees them


def test_fly_does_not_command_a_vehicle_holding_another_mission(plans, one_port, capsys):
    """b holds plan B's mission while `fly` follows plan A: b is reported and never commanded, a is followed."""
    port = one_port
    assert main(["upload", str(plans["A"]), *_links(port), "-q"]) == 0
    links_b = [f"--link=b=udpout:127.0.0.1:{port}", "--sysid=b=22"]
    assert main(["upload", str(plans["B"]), *links_b, "-q"]) == 0
    (plans["A"] / "fly.html").write_text("the page of an earlier run")
    rc = main(["fly", str(plans["A"]), *_links(port), "--timeout", "3", "--heartbeat-timeout", "3", "-q"])
    assert not (plans["A"] / "fly.html").exists()  # no release, no flown page: the earlier run's is gone
    doc = json.loads((plans["A"] / "fly.json").read_text())
    assert rc == 4, doc  # b failed (a link-side failure), a did not arrive within the timeout
    b, a = doc["vehicles"]["b"], doc["vehicles"]["a"]
    assert b["status"] == "failed" and b["error"].startswith("not commanded: it holds another mission")
    assert b["commands"] == [] and b["mission_check"].startswith("it holds another mission")
    assert a["mission_check"] == "holds the plan's mission" and a["status"] == "waiting"


@pytest.mark.parametrize("autopilot,counts", [(3, True), (0, False)])
def test_a_start_whose_answer_is_lost_counts_when_the_heartbeat_shows_the_mission(autopilot, counts):
    """MISSION_START's COMMAND_ACK lost (as PX4 SITL's under load): ArduPilot's heartbeat then reports AUTO and
    armed, and the start counts, said so; a vehicle whose heartbeat does not show it stays a failed start."""
    from gcs_planner.mavlink.link import MISSION_RUNNING, Link, start_mission
    from gcs_planner.mavlink.vehicle import VehicleEndpoint
    from sitl_tests.conftest import free_udp_port

    port = free_udp_port()
    with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 7, faults={"lose_start_ack"}, autopilot=autopilot,
                         armed=True):
        link = Link(f"udpout:127.0.0.1:{port}")
        try:
            res = start_mission(link, 7, 5.0, None)
        finally:
            link.close()
    assert res["ok"] is counts, res
    assert res["acks"]["MISSION_START"] == (MISSION_RUNNING if counts else "no ACK"), res
