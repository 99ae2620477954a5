"""Closed loop: simulated aircraft behind MAVLink endpoints, missions uploaded with `gcs-planner upload`,
started with `gcs-planner start`, arrival measured on the ground from GLOBAL_POSITION_INT telemetry.

Time runs 40x faster than real time (a 243 s mission takes about 6 s); telemetry carries simulated
time in time_boot_ms, so timing is measured in simulated seconds.
"""

from __future__ import annotations

import json
import threading
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs_planner.cli import main
from gcs_planner.scenario import load_scenario
from gcs_planner.sim.live import LiveFleet, crossing_time

from .conftest import ROOT, free_udp_port


def test_closed_loop_fleet_arrives_on_time(tmp_path):
    d = tmp_path / "fig8"
    assert main(["plan", str(ROOT / "missions" / "fig8.geojson"), "--out", str(d), "--no-plots", "-q"]) == 0
    sc = load_scenario(d / "scenario.geojson")
    summary = json.loads((d / "summary.json").read_text())
    vids = [v.id for v in sc.vehicles]
    ports = {v: free_udp_port() for v in vids}
    fleet = LiveFleet(sc, ports, {v: 50 + k for k, v in enumerate(vids)}, time_factor=40.0).start()
    samples = {v: [] for v in vids}
    stop = threading.Event()

    def listen(vid):
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports[vid]}", source_system=254, dialect="common")
        hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, 8, 0, 0, 0, 3)
        nxt = 0.0
        while not stop.is_set():
            if time.monotonic() > nxt:
                conn.mav.send(hb)
                nxt = time.monotonic() + 0.5
            m = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.1)
            if m is not None:
                samples[vid].append((m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7))
        conn.close()

    try:
        links = [f"--link={v}=udpout:127.0.0.1:{ports[v]}" for v in vids]
        assert main(["upload", str(d), *links, "-q"]) == 0
        listeners = [threading.Thread(target=listen, args=(v,), daemon=True) for v in vids]
        assert main(["start", str(d), *links, "-q"]) == 0
        for t in listeners:
            t.start()
        mission_s = summary["mission_time_s"]
        deadline = time.monotonic() + (mission_s + 20) / 40.0 + 10
        while time.monotonic() < deadline and fleet.sim_t < mission_s + 15:
            time.sleep(0.1)
    finally:
        stop.set()
        time.sleep(0.3)
        fleet.stop()
    arrivals = {}
    for vid in vids:
        info = summary["vehicles"][vid]
        tgt = sc.target(info["target"])
        arrivals[vid] = crossing_time(samples[vid], (tgt.lon_deg, tgt.lat_deg), info["approach_heading_deg"])
        assert arrivals[vid] is not None, f"{vid}: no crossing in {len(samples[vid])} telemetry samples"
        assert abs(arrivals[vid] - info["arrival_time_s"]) <= 1.0, (vid, arrivals[vid], info["arrival_time_s"])
    spread = max(arrivals.values()) - min(arrivals.values())
    assert spread <= 1.0
    print(f"closed loop fig8: arrivals from telemetry {arrivals}, spread {spread:.2f} s")
