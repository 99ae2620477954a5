"""A flight day from one runway in ArduPlane SITL: `plan` -> `upload` -> `start --arm` (take-offs on the
schedule) -> `fly`, every aircraft on the same home (the runway threshold), in a wind the plan does not know,
until every aircraft has landed and disarmed. The commands run as a user runs them (separate processes);
the aircraft's positions are recorded independently on each instance's SERIAL0 at 10 Hz.

Measured (all on the mission clock of DIR/start.json, mapped onto each vehicle's own clock):
- take-off (first fix 2 m above home) against the schedule, arrival (the target line crossed within 300 m of
  the target) against the required time, touchdown (ArduPlane's "Auto disarmed" after the landing) and the
  distance from the landing point ArduPlane reports;
- the least 3D distance between two aircraft both airborne (more than 2 m above home), first take-off to
  last landing.

Run as ``python -m sitl_tests.runway_day SCENARIO OUT_DIR [--speedup K] [--first-instance N] [--wind FROM SPEED]``;
writes OUT_DIR/runway_day.json (the test and bench/bench_runway_day.py read it).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from gcs_planner.scenario import load_scenario

from .ardupilot import ArduPlaneFleet
from .conftest import ROOT
from .harness import set_session_niceness

AIRBORNE_M = 2.0
ARRIVAL_CLOCK_S = 60.0  # host seconds either side of the arrival the vehicle's clock is placed from


def _run(args: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs_planner", *args], cwd=ROOT, capture_output=True, text=True,
                          **kw)


def vehicle_clock_at(tb: np.ndarray, host: np.ndarray, unix: float, factor: float) -> float:
    """The vehicle's clock reading at host time ``unix``: a line through the least delayed fix of every 5 s
    of host time (a datagram is never early; a simulator's clock runs a little off its speed-up, 5.016 at
    5x measured, so its rate is fitted too)."""
    h = host - unix
    bins = np.floor(h / 5.0)
    keep = []
    for b in np.unique(bins):
        idx = np.nonzero(bins == b)[0]
        keep.append(idx[int(np.argmax(tb[idx] - factor * h[idx]))])
    keep = np.array(keep)
    if len(keep) < 3:
        return float(np.max(tb - factor * h))
    rate, c = np.polyfit(h[keep], tb[keep], 1)
    return float(c)


def measure(d: Path, positions: dict, said: dict, zero_unix: float, factor: float) -> dict:
    """The day's figures from the recorded positions and STATUSTEXTs (see the module's docstring)."""
    sc = load_scenario(d / "scenario.geojson")
    summary = json.loads((d / "summary.json").read_text())
    per, tracks = {}, {}
    for vid, rec in positions.items():
        a = np.array(rec, float)
        tb, lat, lon, alt, host = a.T
        c_day = vehicle_clock_at(tb, host, zero_unix, factor)
        t = tb - c_day
        x, y = sc.frame.to_xy(lon, lat)
        xy = np.column_stack([x, y])
        tracks[vid] = (t, xy, alt)
        info = summary["vehicles"][vid]
        tgt = sc.target(info["target"])
        ang = float(sc.frame.heading_to_angle(tgt.lon_deg, tgt.lat_deg, info["approach_heading_deg"]))
        u = np.array([math.cos(ang), math.sin(ang)])
        rel = xy - np.asarray(tgt.xy)
        along = rel @ u
        lateral = np.abs(rel[:, 0] * u[1] - rel[:, 1] * u[0])
        k = np.nonzero((along[:-1] < 0) & (along[1:] >= 0) & (lateral[1:] < 300.0)
                       & (t[1:] > info["release_time_s"]))[0]
        arrival, slip = None, None
        if len(k):
            k = int(k[0])
            # on the vehicle's clock as it ran around the arrival: a simulator starved of the processor falls
            # behind the wall clock for good (seen: 2.3 s in a minute), which a line through the whole day
            # would spread over it
            near = np.abs(host - host[k]) <= ARRIVAL_CLOCK_S
            c_here = vehicle_clock_at(tb[near], host[near], zero_unix, factor)
            slip = c_day - c_here  # how far behind the whole day's line the clock ran at the arrival
            t_here = tb - c_here
            arrival = float(t_here[k] + (-along[k]) / (along[k + 1] - along[k]) * (t_here[k + 1] - t_here[k]))
        up = np.nonzero(alt > AIRBORNE_M)[0]
        takeoff = float(t[up[0]]) if len(up) else None
        down = float(t[up[-1] + 1]) if len(up) and up[-1] + 1 < len(t) else None
        dist = [float(m.group(1)) for m in (re.search(r"Distance from LAND point=([\d.]+)m", s) for s in said[vid])
                if m]
        per[vid] = {"takeoff_s": None if takeoff is None else round(takeoff, 2),
                    "planned_takeoff_s": info["takeoff_time_s"],
                    "arrival_s": None if arrival is None else round(arrival, 3),
                    "required_arrival_s": info["arrival_time_s"],
                    "arrival_error_s": None if arrival is None else round(arrival - info["arrival_time_s"], 3),
                    "clock_behind_day_line_s": None if slip is None else round(slip, 3),
                    "touchdown_s": None if down is None else round(down, 1),
                    "planned_touchdown_s": info["landing_time_s"],
                    "disarmed": any("disarmed" in s.lower() for s in said[vid]),
                    "landed_from_land_point_m": dist[-1] if dist else None,
                    "max_altitude_m": round(float(alt.max()), 1)}
    grid = np.arange(0.0, max(tr[0][-1] for tr in tracks.values()), 0.25)
    at = {v: (np.interp(grid, tr[0], tr[1][:, 0], left=np.nan, right=np.nan),
              np.interp(grid, tr[0], tr[1][:, 1], left=np.nan, right=np.nan),
              np.interp(grid, tr[0], tr[2], left=np.nan, right=np.nan)) for v, tr in tracks.items()}
    best, pair, when = math.inf, None, None
    ids = sorted(at)
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            a, b = at[ids[i]], at[ids[j]]
            both = (a[2] > AIRBORNE_M) & (b[2] > AIRBORNE_M)
            d3 = np.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)
            d3 = np.where(both, d3, np.inf)
            k = int(np.argmin(d3))
            if d3[k] < best:
                best, pair, when = float(d3[k]), [ids[i], ids[j]], float(grid[k])
    return {"vehicles": per, "min_distance_3d_m": round(best, 1), "min_distance_pair": pair,
            "min_distance_at_s": when, "safety_distance_m": sc.mission.safety_distance_m}


def fly_day(scenario: Path, out: Path, speedup: float = 1.0, first: int = 20, wind: tuple[float, float] = (200.0, 2.0),
            log=print) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    d = out / "plan"
    r = _run(["plan", str(scenario), "--out", str(d), "-q"])
    if r.returncode:
        raise RuntimeError(f"plan failed: {r.stderr[-2000:]}")
    summary = json.loads((d / "summary.json").read_text())
    rw = next(iter(summary["schedule"]["runways"].values()))
    lon, lat = rw["threshold_lon_lat_deg"]
    vids = sorted(summary["vehicles"])
    sc = load_scenario(d / "scenario.geojson")
    homes = [(lat, lon, sc.mission.home_alt_amsl_m, rw["heading_deg"])] * len(vids)
    params = {"SIM_WIND_SPD": wind[1], "SIM_WIND_DIR": wind[0]}
    t_wall = time.time()
    with ArduPlaneFleet(homes, first=first, speedup=speedup, params=params) as fleet:
        fleet.boot(gps=True, timeout_s=120)
        planes = dict(zip(vids, fleet.planes))
        links = [a for v, p in planes.items() for a in ("--link", f"{v}={p.url(1)}")]
        fly_links = [a for v, p in planes.items() for a in ("--link", f"{v}={p.url(2)}")]
        sysids = [a for v, p in planes.items() for a in ("--sysid", f"{v}={p.sysid}")]
        r = _run(["upload", str(d), *links, *sysids, "-q"])
        if r.returncode:
            raise RuntimeError(f"upload failed ({r.returncode}): {r.stdout[-1500:]} {r.stderr[-1500:]}")
        for p in planes.values():
            p.record_positions(10.0)
        start = subprocess.Popen([sys.executable, "-m", "gcs_planner", "start", str(d), "--arm", "--time-factor",
                                  str(speedup), *links, *sysids], cwd=ROOT, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True)
        fly = subprocess.Popen([sys.executable, "-m", "gcs_planner", "fly", str(d), *fly_links, *sysids,
                                "--time-factor", str(speedup), "-q"], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
        last_landing = summary["schedule"]["last_landing_s"]
        deadline = time.time() + (last_landing + 240.0) / speedup + 90.0
        start_out = start.communicate(timeout=(max(v["takeoff_time_s"] for v in summary["vehicles"].values())
                                               + 200.0) / speedup + 120.0)[0]
        log(f"start exited {start.returncode}: {start_out[-1200:]}")
        while time.time() < deadline:
            if all(any("disarmed" in s.lower() for s in p.statustext[-40:]) and (p.positions or [(0, 0, 0, 99)])[-1][3]
                   < 1.0 for p in planes.values()) and fly.poll() is not None:
                break
            time.sleep(1.0)
        # ArduPlane says "Distance from LAND point" just after "Auto disarmed": until every one has said it (or 10 s)
        said_by = time.time() + 10.0
        while time.time() < said_by and not all(any("Distance from LAND point" in t for t in p.statustext[-20:])
                                                for p in planes.values()):
            time.sleep(0.2)
        if fly.poll() is None:
            fly.terminate()
        fly_out = fly.communicate(timeout=30)[0]
        log(f"fly exited {fly.returncode}: {fly_out[-1500:]}")
        zero = json.loads((d / "start.json").read_text())["mission_clock_zero_unix_s"]
        said = {v: list(p.statustext) for v, p in planes.items()}
        positions = {v: list(p.positions) for v, p in planes.items()}
        (out / "positions.json").write_text(json.dumps({"positions": positions, "statustext": said}))
        res = measure(d, positions, said, zero, speedup)
    res.update({"start_exit": start.returncode, "fly_exit": fly.returncode, "speedup": speedup,
                "wind_sitl": {"from_deg": wind[0], "speed_mps": wind[1]}, "wind_plan": summary["wind"],
                "wall_s": round(time.time() - t_wall, 1),
                "fly": json.loads((d / "fly.json").read_text()) if (d / "fly.json").exists() else None})
    (out / "runway_day.json").write_text(json.dumps(res, indent=2))
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--first-instance", type=int, default=20)
    ap.add_argument("--wind", type=float, nargs=2, default=(200.0, 2.0), metavar=("FROM_DEG", "SPEED"))
    ap.add_argument("--priority", type=int, default=0,
                    help="run this session (the day, its autopilots and commands) at niceness -N: beside a busy "
                         "machine the real-time simulators otherwise fall behind the wall clock (needs root)")
    a = ap.parse_args()
    import signal

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stopped: the SITL instances are stopped too
    if a.priority:
        set_session_niceness(-a.priority)
    try:
        res = fly_day(a.scenario, a.out, a.speedup, a.first_instance, tuple(a.wind))
    except Exception as e:  # noqa: BLE001 - the waiting test reads the reason
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "runway_day.json").write_text(json.dumps({"error": f"{type(e).__name__}: {e}"}))
        raise
    print(json.dumps({k: v for k, v in res.items() if k != "fly"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
