"""`assess`'s closed loop against `gcs-planner fly` itself: the same dispersion flown twice, once by the
study (control.py's decision in its array form, the simulated telemetry) and once by the `fly` command
over real MAVLink bytes to practice vehicles (the project's fixed-wing model behind UDP endpoints, in a
process of its own, at PAIR_FACTOR x real time). Each pair's arrival errors agree within 0.1 s.

The practice vehicles are the project's own model (nothing real flies 20x faster than real time); what is
compared is the controller: the same decision fed telemetry through a ground station, or fed the study's
simulated fixes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from gcs_planner import assess
from gcs_planner.cli import main
from gcs_planner.geodesy import GEOD
from gcs_planner.items import MissionItem
from gcs_planner.manifest import write_manifest
from gcs_planner.mavlink.files import read_plan, write_plan, write_waypoints
from gcs_planner.mavlink.follow import OFFSET_SETTLE_S, OFFSET_WINDOW_S
from gcs_planner.scenario import load_scenario
from gcs_planner.wind import wind_from_local

from .conftest import ROOT, free_udp_port
from .fleet_process import FleetProcess

PAIR_FACTOR = 20.0
# each aircraft starts this long before its release point, so that fly sees it cross the release line; short, so
# that fly's commands before the release (the study's aircraft are released at their planned airspeed) cannot
# matter: with 3 s, an aircraft commanded to its fastest before the release arrived 0.12 s earlier than the study's
LEAD_IN_S = 0.3
# fly measures each vehicle's clock for OFFSET_SETTLE_S + OFFSET_WINDOW_S host seconds before it commands
# anything (80 simulated seconds at PAIR_FACTOR 20): the fleet goes once that is done, and fly has had its
# start-up (imports, the missions read back) before it. With 5 s, the first command came 18 s after the
# release, and a pair whose window was too short differed by 0.9 s: the study commands from its first fix.
GO_S = OFFSET_SETTLE_S + OFFSET_WINDOW_S + 8.0
PAIRS = int(os.environ.get("GCS_PLANNER_ASSESS_PAIRS", "4"))  # 20: the measurement in docs/assess.md
DISPERSION = assess.Dispersion(wind_sigma_mps=3.0)  # the wind error of the study in docs/assess.md
TELEMETRY_HZ = 5.0  # fixes per simulated second: 100 Hz of host time at PAIR_FACTOR 20


def _lead_in(plan_dir, out_dir):
    shutil.copytree(plan_dir, out_dir)
    sc = load_scenario(out_dir / "scenario.geojson")
    for v in sc.vehicles:
        home, items, _ = read_plan(out_dir / f"{v.id}.plan")
        lon, lat, _ = GEOD.fwd(v.lon_deg, v.lat_deg, v.heading_deg + 180.0, LEAD_IN_S * v.type.speed_mps)
        lead = MissionItem(command=16, frame=3, param2=50.0, x=float(lat), y=float(lon), z=v.altitude_m)
        items = [lead] + list(items)
        write_plan(out_dir / f"{v.id}.plan", items, home, cruise_speed=v.type.speed_mps)
        write_waypoints(out_dir / f"{v.id}.waypoints", items, home)
    write_manifest(out_dir, [v.id for v in sc.vehicles])
    return sc


def _fly_once(d, sc, wind):
    vids = [v.id for v in sc.vehicles]
    ports = {v: free_udp_port() for v in vids}
    links = [f"--link={v}=udpout:127.0.0.1:{ports[v]}" for v in vids]
    with FleetProcess(d / "scenario.geojson", ports, {v: 60 + k for k, v in enumerate(vids)}, PAIR_FACTOR,
                      wind=(wind.from_deg, wind.speed_mps), telemetry_hz=TELEMETRY_HZ * PAIR_FACTOR,
                      duration_s=900.0, airspeed_limits=(60.0, 140.0), hold=True) as fleet:
        assert main(["upload", str(d), *links, "-q"]) == 0
        assert main(["start", str(d), *links, "-q"]) == 0
        go = time.time() + GO_S
        p = subprocess.Popen([sys.executable, "-m", "gcs_planner", "fly", str(d), *links, "--time-factor",
                              str(PAIR_FACTOR), "--start-time", f"{go + LEAD_IN_S / PAIR_FACTOR:.6f}",
                              "--heartbeat-timeout", "2", "-q"], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        fleet.go(go)
        _, err = p.communicate(timeout=300)
    assert p.returncode in (0, 3), err  # 3: an arrival outside fly's tolerance (a window too short) is a result too
    return json.loads((d / "fly.json").read_text())


@pytest.mark.sitl
def test_the_study_s_closed_loop_is_fly_s(tmp_path):
    plan = tmp_path / "plan"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(plan), "--no-plots", "-q"]) == 0
    spec = assess.spec_from_dir(plan, DISPERSION, seed=4, telemetry_hz=TELEMETRY_HZ, latency_s=0.0)
    st = assess.study_of(spec)
    diffs, rows = [], []
    for k in range(PAIRS):
        werr = st.draws(k)["wind"]
        d = tmp_path / f"pair{k}"
        sc = _lead_in(plan, d)
        doc = _fly_once(d, sc, wind_from_local(st.w_plan + werr, sc.frame))
        flown = np.array([doc["vehicles"][v]["arrival_error_s"] for v in st.vids], float)
        release = np.array([doc["vehicles"][v]["release_crossing_s"] for v in st.vids], float)
        got = assess.run_chunk(spec, "with_fly", [k], given={k: {"wind": werr, "release": release}})["error_s"][0]
        open_loop = assess.run_chunk(spec, "open_loop", [k], given={k: {"wind": werr, "release": release}})
        rows.append((k, werr.round(2).tolist(), flown.round(3).tolist(), got.round(3).tolist(),
                     open_loop["error_s"][0].round(2).tolist()))
        print("pair", *rows[-1], flush=True)
        diffs.append(np.abs(flown - got))
    diffs = np.array(diffs)
    print(f"{PAIRS} pairs: |fly - assess| max {diffs.max():.3f} s, mean {diffs.mean():.3f} s")
    assert np.isfinite(diffs).all()
    assert diffs.max() <= 0.1, rows
    # the wind errors mattered: open loop they move arrivals by seconds
    assert max(max(abs(x) for x in r[4]) for r in rows) > 2.0
