"""A flight from one runway in PX4 SITL (SIH airplane) with every parameter as shipped — MIS_TKO_LAND_REQ at
its default too: `plan` -> `upload` -> `start --arm` on the take-off schedule, the aircraft flying their
missions open loop (no `fly`), recorded on PX4's onboard MAVLink link until each has landed.

The scenario is missions/sitl4-runway.geojson with three of its aircraft at the SIH airplane's own speed
(its trim airspeed, 15 m/s, inside its FW_AIRSPD_MIN..MAX as shipped), the layout drawn in towards the
runway (0.6 scale), in the standard atmosphere SIH flies in; home (SIH's start point) on the runway threshold.

Run as ``python -m sitl_tests.px4_runway_day OUT_DIR [--speedup K] [--first-instance N] [--priority P]``: writes
OUT_DIR/px4_runway_day.json.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from gcs_planner.mavlink.link import Link
from gcs_planner.scenario import load_scenario

from .conftest import ROOT, free_udp_port
from .harness import set_session_niceness
from .px4 import SITL_ONBOARD_STREAMS, PX4Fleet
from .sitl_flight import _msg_interval

GLOBAL_POSITION_INT_ID = 33
SPEED_MPS = 15.0  # the SIH airplane's FW_AIRSPD_TRIM as shipped
HOST_CAP_S = 1200.0  # the longest a day may take on the host clock
# start's check of the missions on board (a download) once timed out on a PX4 starved of CPU beside the suite
# ("no item 0 after 15 retries"), before anything was started
START_TRIES = 3


SCALE = 0.6  # the layout drawn in towards the runway: the day at 15 m/s is as long as the 25 m/s one


def _scaled(obj, origin: tuple[float, float], k: float):
    if isinstance(obj, list) and obj and isinstance(obj[0], (int, float)):
        return [round(origin[0] + (obj[0] - origin[0]) * k, 7), round(origin[1] + (obj[1] - origin[1]) * k, 7)]
    return [_scaled(o, origin, k) for o in obj]


def px4_runway_doc() -> dict:
    doc = json.loads((ROOT / "missions" / "sitl4-runway.geojson").read_text())
    doc["features"] = [f for f in doc["features"] if f["properties"].get("id") not in ("p4", "t4")]
    m = doc["mission"]
    m["name"] = "sitl4-runway, three aircraft at the PX4 SIH airplane's trim speed, the layout at 0.6 scale"
    m["vehicle"]["speed_mps"] = SPEED_MPS
    m["vehicle"]["max_lateral_accel_mps2"] = 1.2
    m["vehicle"]["maneuver_lateral_accels_mps2"] = [1.2, 0.6]
    m.pop("air_temperature_c", None)
    af = m["airfield"]
    origin = tuple(af["threshold"])
    for f in doc["features"]:
        f["geometry"]["coordinates"] = _scaled(f["geometry"]["coordinates"], origin, SCALE)
    af["climb_out_m"] = af["climb_out_m"] * SCALE
    af["approach_m"] = af["approach_m"] * SCALE
    return doc


def _record(stop: threading.Event, v, out: list) -> None:
    link = Link(v.onboard_url(free_udp_port()), source_system=254)
    try:
        link.heartbeat(10, v.sysid)
        for mid in SITL_ONBOARD_STREAMS.values():
            link.send(_msg_interval(v.sysid, mid, 0.0))
            time.sleep(0.01)
        link.send(_msg_interval(v.sysid, GLOBAL_POSITION_INT_ID, 10.0))
        while not stop.is_set():
            m = link.conn.recv_match(type=["GLOBAL_POSITION_INT"], blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == v.sysid:
                gs = math.hypot(m.vx, m.vy) / 100.0
                out.append((m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7, m.relative_alt / 1000.0, time.time(),
                            gs))
    finally:
        link.close()


def fly_px4_day(out: Path, speedup: float = 5.0, first: int = 8, log=print) -> dict:
    from .runway_day import vehicle_clock_at

    out.mkdir(parents=True, exist_ok=True)
    scen = out / "px4-runway.geojson"
    scen.write_text(json.dumps(px4_runway_doc(), indent=1))
    d = out / "plan"
    r = subprocess.run([sys.executable, "-m", "gcs_planner", "plan", str(scen), "--out", str(d), "-q", "--firmware",
                        "px4"], cwd=ROOT, capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(f"plan failed: {r.stderr[-2000:]}")
    summary = json.loads((d / "summary.json").read_text())
    rw = next(iter(summary["schedule"]["runways"].values()))
    lon, lat = rw["threshold_lon_lat_deg"]
    sc = load_scenario(d / "scenario.geojson")
    vids = sorted(summary["vehicles"])
    homes = [(lon, lat, sc.mission.home_alt_amsl_m)] * len(vids)
    stop = threading.Event()
    rec = {v: [] for v in vids}
    with PX4Fleet(len(vids), first=first, speedup=speedup, homes=homes) as fleet:
        planes = dict(zip(vids, fleet.vehicles))
        links = [a for v, p in planes.items() for a in ("--link", f"{v}={p.url(free_udp_port())}")]
        sysids = [a for v, p in planes.items() for a in ("--sysid", f"{v}={p.sysid}")]
        up = subprocess.run([sys.executable, "-m", "gcs_planner", "upload", str(d), *links, *sysids], cwd=ROOT,
                            capture_output=True, text=True, timeout=300)
        log(f"upload exited {up.returncode}: {up.stdout[-1500:]} {up.stderr[-800:]}")
        if up.returncode:
            raise RuntimeError(f"upload failed ({up.returncode}): {up.stdout[-1500:]} {up.stderr[-1500:]}")
        ths = [threading.Thread(target=_record, args=(stop, p, rec[v]), daemon=True) for v, p in planes.items()]
        for t in ths:
            t.start()
        for _ in range(START_TRIES):  # a start that failed before any take-off (nothing sent) may be tried again
            st = subprocess.run([sys.executable, "-m", "gcs_planner", "start", str(d), "--arm", "--time-factor",
                                 str(speedup), "--countdown", "3", *links, *sysids], cwd=ROOT, capture_output=True,
                                text=True, timeout=600)
            log(f"start exited {st.returncode}: {st.stdout[-1500:]} {st.stderr[-800:]}")
            if st.returncode == 0 or "started (take-off planned" in st.stdout:
                break
        # waited for on the vehicles' own clocks: a lockstep simulator starved of CPU (the rest of the suite
        # beside it) runs slower than its speed-up, and a host-time deadline once ended a day before the take-offs
        t_arr = summary["mission_time_s"]
        enough = summary["schedule"]["last_landing_s"] + 300.0  # vehicle seconds after recording began
        deadline = time.time() + HOST_CAP_S
        while time.time() < deadline and st.returncode == 0:
            time.sleep(1.0)
            done = 0
            for v in vids:
                r_ = rec[v]
                if len(r_) > 20 and (r_[-1][0] - r_[0][0] > enough or (
                        r_[-1][0] - r_[0][0] > t_arr and max(x[3] for x in r_) > 20.0
                        and all(x[3] < 1.0 and x[5] < 1.0 for x in r_[-20:]))):
                    done += 1
            if done == len(vids):
                break
        stop.set()
        for t in ths:
            t.join(timeout=5)
        said = {v: p.output()[-4000:] for v, p in planes.items()}
    zero = json.loads((d / "start.json").read_text())["mission_clock_zero_unix_s"] if (d / "start.json").exists() \
        else None
    per = {}
    for v in vids:
        a = np.array(rec[v], float)
        info = summary["vehicles"][v]
        if len(a) < 2 or zero is None:
            per[v] = {"samples": len(a)}
            continue
        tb, la, lo, alt, host, gs = a.T
        t = tb - vehicle_clock_at(tb, host, zero, speedup)
        x, y = sc.frame.to_xy(lo, la)
        tgt = sc.target(info["target"])
        ang = float(sc.frame.heading_to_angle(tgt.lon_deg, tgt.lat_deg, info["approach_heading_deg"]))
        u = np.array([math.cos(ang), math.sin(ang)])
        rel = np.column_stack([x, y]) - np.asarray(tgt.xy)
        along, lateral = rel @ u, np.abs(rel[:, 0] * u[1] - rel[:, 1] * u[0])
        k = np.nonzero((along[:-1] < 0) & (along[1:] >= 0) & (lateral[1:] < 300.0)
                       & (t[1:] > info["release_time_s"]))[0]
        arrival = None if not len(k) else float(t[k[0]] + (-along[k[0]]) / (along[k[0] + 1] - along[k[0]])
                                                  * (t[k[0] + 1] - t[k[0]]))
        up_ = np.nonzero(alt > 2.0)[0]
        land_lon, land_lat = summary["schedule"]["runways"]["airfield"]["threshold_lon_lat_deg"]
        lx, ly = sc.frame.to_xy(lo[-1], la[-1])
        per[v] = {"takeoff_s": None if not len(up_) else round(float(t[up_[0]]), 1),
                  "planned_takeoff_s": info["takeoff_time_s"],
                  "arrival_s": None if arrival is None else round(arrival, 2),
                  "required_arrival_s": info["arrival_time_s"],
                  "arrival_error_s": None if arrival is None else round(arrival - info["arrival_time_s"], 2),
                  "max_altitude_m": round(float(alt.max()), 1),
                  "landed": bool(len(up_) and alt[-1] < 1.0 and gs[-1] < 1.0 and t[-1] > info["arrival_time_s"]),
                  "touchdown_s": None if not len(up_) or up_[-1] + 1 >= len(t) else round(float(t[up_[-1] + 1]), 1),
                  "planned_touchdown_s": info["landing_time_s"],
                  "stopped_from_threshold_m": round(float(np.hypot(lx - sc.vehicle(v).launch.xy[0],
                                                                   ly - sc.vehicle(v).launch.xy[1])), 1)}
    res = {"vehicles": per, "upload_exit": up.returncode, "start_exit": st.returncode,
           "start_output": st.stdout[-3000:],
           "speedup": speedup, "px4_said": {v: s[-1500:] for v, s in said.items()}}
    (out / "px4_runway_day.json").write_text(json.dumps(res, indent=2))
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--first-instance", type=int, default=8)
    ap.add_argument("--priority", type=int, default=0,
                    help="run this session (the day, its autopilots and commands) at niceness -N: beside a busy "
                         "machine the lockstep simulators otherwise run slow and their links time out (needs root)")
    a = ap.parse_args()
    import signal

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stopped: the SITL instances are stopped too
    if a.priority:
        set_session_niceness(-a.priority)
    res = fly_px4_day(a.out, a.speedup, a.first_instance)
    print(json.dumps({k: v for k, v in res.items() if k != "px4_said"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
