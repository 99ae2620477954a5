#!/usr/bin/env python3
"""Fly 25 m/s plans in PX4 SITL (SIH airplane) and compare with the plan and with the project's model.

    PX4_SITL=/path/to/px4/bin/px4 python3 bench/bench_px4_flight.py [--speedup 5] [--write]

For missions/uav25.geojson (simultaneous, three aircraft) and missions/sitl3seq.geojson (sequential,
three aircraft, 20 s apart), each moved next to the SIH start point (sitl_tests/px4_flight.near_px4_home;
home altitude 489 m, the standard atmosphere SIH flies in): plan with ``--firmware px4`` (geometric
timing), fly with one PX4 instance per aircraft (sitl_tests/px4_flight.py: SIH_T_MAX 20, FW_AIRSPD_MAX
32, FW_AIRSPD_TRIM 25; take-off at the common start point, a 2.5 km lead-in, then the plan's items;
times on the vehicles' own clocks), and fly the same files in the project's model, once with its
defaults (ArduPlane's L1 17 s, WP_RADIUS 90 m) and once with ``simulate --autopilot px4``'s settings
(sim/timing.px4_params: fitted to these flights). Prints per vehicle flown - planned (SITL and
model), cross-track and the aligned separation; ``--write`` puts the table into docs/results.md
(section "px4-flight").
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

SCENARIOS = ["uav25", "sitl3seq"]


def main() -> int:
    from sections import replace_section

    from gcs_planner.sim import simulate_dir
    from gcs_planner.sim.timing import px4_params
    from sitl_tests.px4 import px4_binary
    from sitl_tests.px4_flight import fly_dir_px4, plan_near_px4_home

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--write", action="store_true", help="write the table into docs/results.md")
    a = ap.parse_args()
    if px4_binary() is None:
        print("set PX4_SITL to the PX4 SITL binary (bin/px4)", file=sys.stderr)
        return 2
    px4_like = px4_params()
    rows, worst, wall, path_params = [], {}, [], None
    with tempfile.TemporaryDirectory() as tmp:
        for name in SCENARIOS:
            d = Path(tmp) / name
            d.mkdir()
            plan_near_px4_home(ROOT / "missions" / f"{name}.geojson", d)
            res = fly_dir_px4(d / "plan", speedup=a.speedup, log=lambda m: print(m, file=sys.stderr))
            path_params = res["path_params"]
            wall.append(res["wall_s"])
            sim_default = simulate_dir(d / "plan")[0].doc["vehicles"]
            sim_px4 = simulate_dir(d / "plan", params=px4_like)[0].doc["vehicles"]
            errs = []
            for vid, r in res["vehicles"].items():
                e = r["error_s"]
                errs.append(abs(e) if e is not None else float("inf"))
                rows.append((name, vid, r["planned_s"], r["flown_s"], e, sim_default[vid]["error_s"],
                             sim_px4[vid]["error_s"], r["max_cross_track_m"], r["mean_cross_track_m"]))
            worst[name] = (max(errs), res["fleet"]["min_separation_m"], res["fleet"]["safety_distance_m"])
            print(json.dumps({k: v for k, v in res.items() if k != "tracks"}), file=sys.stderr)
    shipped = ", ".join(f"{k} {v:g}" for k, v in (path_params or {}).items() if v is not None)
    out = ["## Flown in PX4 SITL (`bench/bench_px4_flight.py`)", "",
           f"PX4 SITL (main of 2025-02), SIH airplane with SIH_T_MAX 20 N (6 as shipped tops out near 14 m/s), "
           f"FW_AIRSPD_MIN/TRIM/MAX 12/25/32; path following as shipped ({shipped}). "
           f"One instance per aircraft at {a.speedup:g}× speed-up, times on the vehicles' own clocks. The scenarios "
           "are moved next to SIH's start point (489 m AMSL, standard atmosphere) and planned with `--firmware px4` "
           "(geometric timing, no autopilot model). Every aircraft takes off there, runs in 2.5 km along its release "
           "heading, then flies the plan's items. *Flown* is the time from crossing the release line to crossing the "
           "target line; *model* is the project's fixed-wing model flying the same files with its defaults "
           "(ArduPlane's L1 period 17 s, WP_RADIUS 90 m), *model (PX4)* with `simulate --autopilot px4` (period 12 s, "
           "damping 0.7, acceptance radius 10 m, roll time constant 0.25 s: fitted to these six flights, so this "
           "column shows the fit, not a prediction).", "",
           "| scenario | vehicle | planned s | flown s | flown − planned s | model − planned s | "
           "model (PX4) − planned s | max / mean cross-track m |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, vid, planned, flown, e, m1, m2, xmax, xmean in rows:
        f = "—" if flown is None else f"{flown:.2f}"
        ee = "—" if e is None else f"{e:+.2f}"
        out.append(f"| {name} | {vid} | {planned:.2f} | {f} | {ee} | {m1:+.2f} | {m2:+.2f} | {xmax} / {xmean} |")
    out.append("")
    for name, (w, sep, dsafe) in worst.items():
        out.append(f"- {name}: worst |flown − planned| {w:.2f} s; closest approach of the aligned tracks "
                   f"{sep} m (safety distance {dsafe:g} m).")
    out.append(f"- Wall time per flight: {', '.join(f'{w:.0f} s' for w in wall)}.")
    text = "\n".join(out)
    print(text)
    if a.write:
        replace_section(ROOT / "docs" / "results.md", "px4-flight", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
