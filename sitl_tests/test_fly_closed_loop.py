"""`gcs-planner fly` in the project's closed loop: simulated aircraft behind MAVLink endpoints fly in a
wind the plan does not know, released seconds early or late; the controller commands their airspeeds.

The aircraft are the project's fixed-wing model (nothing real can be told to fly 20x faster than real
time); the controller talks to them over real MAVLink bytes on UDP, with the vehicles' telemetry
timestamps on the simulated clock (--time-factor 20).
"""

from __future__ import annotations

import json
import shutil
import threading
import time

import pytest

from gcs_planner.cli import main
from gcs_planner.geodesy import GEOD
from gcs_planner.items import MissionItem
from gcs_planner.manifest import write_manifest
from gcs_planner.mavlink.files import read_plan, write_plan, write_waypoints
from gcs_planner.scenario import load_scenario
from gcs_planner.sim import AutopilotParams
from gcs_planner.sim.live import LiveFleet
from gcs_planner.wind import Wind, local_wind_vector

from .conftest import ROOT, free_udp_port
from .fleet_process import FleetProcess

FACTOR = 20.0
LEAD_S = 30.0  # nominal flight time from the start of the lead-in to the release point


def _with_lead_in(plan_dir, out_dir, stagger_s: dict[str, float]):
    """A copy of the plan directory whose missions start on a lead-in LEAD_S + stagger before the release point."""
    shutil.copytree(plan_dir, out_dir)
    sc = load_scenario(out_dir / "scenario.geojson")
    for v in sc.vehicles:
        home, items, _ = read_plan(out_dir / f"{v.id}.plan")
        dist = (LEAD_S + stagger_s[v.id]) * v.type.speed_mps
        lon, lat, _ = GEOD.fwd(v.lon_deg, v.lat_deg, v.heading_deg + 180.0, dist)
        lead = MissionItem(command=16, frame=3, param2=50.0, x=float(lat), y=float(lon), z=v.altitude_m)
        items = [lead] + list(items)
        write_plan(out_dir / f"{v.id}.plan", items, home, cruise_speed=v.type.speed_mps)
        write_waypoints(out_dir / f"{v.id}.waypoints", items, home)
    write_manifest(out_dir, [v.id for v in sc.vehicles])  # a new set of files: the plan plus lead-ins
    return sc


GO_S = 5.0  # host seconds from launching `fly` to the fleet's first move: fly's start-up (1-3 s) and its clocks


def _fly(d, sc, wind: Wind, faults=None, extra=(), drop=None, shared: bool = False, airspeed_limits=(60.0, 140.0)):
    """Upload and start the simulated fleet (its own process), launch `fly` (its own process, as an operator
    runs it), and let the fleet fly GO_S later, so that fly is connected and has measured the clocks before
    the lead-in begins. Returns (fly's exit code, fly.json). ``drop`` = (vehicle, host seconds after the
    fleet's first move): that vehicle's link goes silent then. ``shared``: every command talks to the fleet
    through one UDP port (a router in the fleet's process), each vehicle known by its --sysid."""
    import subprocess
    import sys

    vids = [v.id for v in sc.vehicles]
    ports = {v: free_udp_port() for v in vids}
    sysids = {v: 70 + k for k, v in enumerate(vids)}
    shared_port = free_udp_port() if shared else None
    links = ([f"--link={v}=udpout:127.0.0.1:{shared_port}" for v in vids] + [f"--sysid={v}={sysids[v]}" for v in vids]
             if shared else [f"--link={v}=udpout:127.0.0.1:{ports[v]}" for v in vids])
    with FleetProcess(d / "scenario.geojson", ports, sysids, FACTOR,
                      wind=(wind.from_deg, wind.speed_mps), telemetry_hz=100.0, duration_s=900.0,
                      airspeed_limits=airspeed_limits, faults=faults, hold=True, shared_port=shared_port) as fleet:
        assert main(["upload", str(d), *links, "-q"]) == 0
        assert main(["start", str(d), *links, "-q"]) == 0  # every vehicle started: they hold until "go"
        go = time.time() + GO_S
        start_unix = go + LEAD_S / FACTOR
        p = subprocess.Popen([sys.executable, "-m", "gcs_planner", "fly", str(d), *links, "--time-factor", str(FACTOR),
                              "--start-time", f"{start_unix:.6f}", "--heartbeat-timeout", "2", "-q", *extra],
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        fleet.go(go)
        if drop:
            threading.Timer(go - time.time() + drop[1], fleet.drop, args=(drop[0],)).start()
        out, err = p.communicate(timeout=300)
        print(err, file=sys.stderr)
        assert fleet.wait_t0() == pytest.approx(go, abs=0.05)  # the fleet began when fly was told it would
    doc = json.loads((d / "fly.json").read_text())
    # the mission page with the flown tracks beside the plan, one per vehicle that flew
    page = (d / "fly.html").read_text()
    data = json.loads(page.split('<script type="application/json" id="data">', 1)[1].split("</script>")[0])
    assert set(data["flown"]) <= set(doc["vehicles"]) and data["flown"] and data["flown_label"] == "flown"
    return p.returncode, doc


def _model_arrivals(d, sc, wind, stagger):
    """Without fly: the same missions in the same wind, flown by the model, timed like fly times them."""
    from gcs_planner.mavlink.files import read_mission_file
    from gcs_planner.sim.flight import simulate_missions

    summary = json.loads((d / "summary.json").read_text())
    missions = {v.id: read_mission_file(d / f"{v.id}.plan")[1] for v in sc.vehicles}
    params = AutopilotParams(wind_mps=tuple(local_wind_vector(wind, sc.frame)))
    res = simulate_missions(sc, missions, {v: summary["vehicles"][v]["target"] for v in missions}, params)
    # flown arrival counts from the lead-in start; the mission clock starts LEAD_S after it
    return {v: res.doc["vehicles"][v]["flown_arrival_s"] - LEAD_S - summary["vehicles"][v]["arrival_time_s"]
            for v in missions}


CASES = {
    "fig6": (Wind(0.0, 8.0), {"uav1": 5.0, "uav2": -3.0, "uav3": -3.0, "uav4": 4.0}),
    "fig11": (Wind(180.0, 8.0), {"uav1": 5.0, "uav2": -4.0, "uav3": 2.0}),
    "fig6-one-port": (Wind(0.0, 8.0), {"uav1": 5.0, "uav2": -3.0, "uav3": -3.0, "uav4": 4.0}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_fly_brings_every_arrival_within_half_a_second(case, tmp_path):
    """... also with the whole fleet behind one UDP port (``-one-port``: upload, start and fly each one
    connection, the vehicles told apart by system id)."""
    wind, stagger = CASES[case]
    name, shared = case.split("-")[0], case.endswith("-one-port")
    plan = tmp_path / "plan"
    assert main(["plan", str(ROOT / "missions" / f"{name}.geojson"), "--out", str(plan), "--no-plots", "-q"]) == 0
    d = tmp_path / "flown"
    sc = _with_lead_in(plan, d, stagger)
    without = _model_arrivals(d, sc, wind, stagger)
    assert max(abs(e) for e in without.values()) > 3.0, without  # the wind and the staggered releases show
    restore = name == "fig11"
    rc, doc = _fly(d, sc, wind, extra=("--restore",) if restore else (), shared=shared)
    errs = {v: r["arrival_error_s"] for v, r in doc["vehicles"].items()}
    print(f"{name}: without fly {without}, with fly {errs}, measured separation {doc['measured_min_separation_m']}")
    assert rc == 0, doc
    assert all(e is not None and abs(e) <= 0.5 for e in errs.values()), errs
    assert doc["measured_min_separation_m"] >= doc["safety_distance_m"], doc["measured_min_separation_m"]
    summary = json.loads((d / "summary.json").read_text())
    for vid, r in doc["vehicles"].items():
        cmds = [c for c in r["commands"] if c.get("note") != "restore"]
        assert cmds and all(c["result"] == "MAV_RESULT_ACCEPTED" for c in cmds), r
        back = [c for c in r["commands"] if c.get("note") == "restore"]
        # --restore: one command of the planned airspeed after the arrival, none without it
        assert len(back) == (1 if restore else 0), r["commands"]
        if back:
            assert back[0]["eas_mps"] == pytest.approx(summary["vehicles"][vid]["commanded_speed_mps"], abs=1e-3)
            assert back[0]["t_s"] >= r["measured_arrival_s"]
        lo, hi = r["window_eas_mps"]
        assert all(lo - 1e-6 <= c["eas_mps"] <= hi + 1e-6 for c in r["commands"])
        ts = [c["t_s"] for c in r["commands"]]
        assert all(b - a >= 2.0 - 1e-6 for a, b in zip(ts[:-1], ts[1:]))  # at most one command every 2 s


@pytest.fixture(scope="module")
def fig6_flown_dir(tmp_path_factory):
    plan = tmp_path_factory.mktemp("fly6") / "plan"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(plan), "--no-plots", "-q"]) == 0
    return plan


def test_refused_commands_and_a_dropped_link_are_reported_and_the_others_go_on(fig6_flown_dir, tmp_path):
    """One flight, two faults: uav2 refuses DO_CHANGE_SPEED (MAV_RESULT_FAILED, as ArduPlane outside AUTO)
    and uav3's link drops at about 120 s of mission time. fly reports both, keeps uav1 and uav4 on time,
    and exits 4 (a link failed; uav2's miss is named too)."""
    wind, stagger = CASES["fig6"]
    d = tmp_path / "flown"
    sc = _with_lead_in(fig6_flown_dir, d, stagger)
    rc, doc = _fly(d, sc, wind, faults={"uav2": {"refuse_speed"}}, drop=("uav3", 6.0))
    r2, r3 = doc["vehicles"]["uav2"], doc["vehicles"]["uav3"]
    assert rc == 4 and not doc["ok"]
    assert r2["refusals"] >= 1 and "MAV_RESULT_FAILED (4)" in r2["error"], r2
    assert all(c["result"] == "MAV_RESULT_FAILED" for c in r2["commands"])
    assert abs(r2["arrival_error_s"]) > 1.0  # it kept the plan's airspeed in a wind the plan did not know
    assert r3["status"] == "lost" and r3["link_lost"] >= 1 and r3["measured_arrival_s"] is None, r3
    for v in ("uav1", "uav4"):
        assert abs(doc["vehicles"][v]["arrival_error_s"]) <= 0.5, doc["vehicles"][v]


def test_ctrl_c_stops_commanding_and_writes_fly_json(fig6_flown_dir, tmp_path):
    import os
    import signal
    import subprocess
    import sys

    sc = load_scenario(fig6_flown_dir / "scenario.geojson")
    vids = [v.id for v in sc.vehicles]
    ports = {v: free_udp_port() for v in vids}
    fleet = LiveFleet(sc, ports, {v: 90 + k for k, v in enumerate(vids)}, time_factor=FACTOR).start()
    try:
        links = [f"--link={v}=udpout:127.0.0.1:{ports[v]}" for v in vids]
        assert main(["upload", str(fig6_flown_dir), *links, "-q"]) == 0  # fly commands only a vehicle holding the plan
        (fig6_flown_dir / "fly.html").write_text("the page of an earlier run")
        p = subprocess.Popen([sys.executable, "-m", "gcs_planner", "fly", str(fig6_flown_dir), *links, "-q"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(3.0)  # connected, waiting for a release that never comes (nothing was started)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20)
    finally:
        fleet.stop()
    assert p.returncode == 130, (out, err)
    doc = json.loads((fig6_flown_dir / "fly.json").read_text())
    assert doc["interrupted"] and not doc["ok"]
    assert all(r["status"] == "waiting" and r["commands"] == [] and r["mission_check"] == "holds the plan's mission"
               for r in doc["vehicles"].values()), doc
    assert "stopped commanding" in err
    assert not (fig6_flown_dir / "fly.html").exists()  # nothing flown: no page, and not an earlier run's either
    assert not any(n.startswith(".fly") for n in os.listdir(fig6_flown_dir))


def test_fly_reports_aircraft_meeting_over_a_shared_target_at_one_altitude(tmp_path):
    """uav25's a1 and a3 share a target. Planned as if converging at one altitude were intended
    (shared_target_separation "none"), then flown with the scenario that does not say so (the default, the
    exemption off): fly measures them meeting over the target at one altitude and fails the flight (exit 3),
    naming the pair; the arrivals themselves are on time."""
    doc = json.loads((ROOT / "missions" / "uav25.geojson").read_text())
    doc["mission"]["shared_target_separation"] = "none"
    src = tmp_path / "uav25-none.geojson"
    src.write_text(json.dumps(doc))
    plan = tmp_path / "plan"
    assert main(["plan", str(src), "--out", str(plan), "--no-plots", "-q"]) == 0
    d = tmp_path / "flown"
    sc = _with_lead_in(plan, d, {v: 0.0 for v in ("a1", "a2", "a3")})
    del doc["mission"]["shared_target_separation"]
    (d / "scenario.geojson").write_text(json.dumps(doc))
    write_manifest(d, [v.id for v in sc.vehicles])
    rc, fly = _fly(d, sc, Wind(0.0, 0.0), airspeed_limits=(15.0, 35.0))
    print(f"one altitude over a shared target: exit {rc}, {fly['separation_failure']}, "
          f"3D {fly['measured_min_distance_3d_m']} m")
    assert rc == 3
    assert fly["separation_failure"].startswith("a1 and a3 came ") and fly["ok"] is False
    assert fly["measured_min_separation_pair"] == ["a1", "a3"]
    assert fly["measured_min_separation_m"] < sc.mission.safety_distance_m
    assert all(abs(r["arrival_error_s"]) <= 0.5 for r in fly["vehicles"].values())
