#!/usr/bin/env python3
"""Fly the 25 m/s SITL scenarios in ArduPlane SITL and compare with the plan and with the project's model.

    ARDUPILOT_SITL=/path/to/arduplane python3 bench/bench_sitl_flight.py [--speedup 10] [--write]

For missions/sitl4.geojson (simultaneous, four aircraft) and missions/sitl3seq.geojson (sequential,
three aircraft, 20 s apart): plan with ArduPlane SITL's NAVL1_PERIOD 15 and WP_RADIUS 50, once with the
geometric timing model and once with ``--timing-model arduplane``; fly each plan with one ArduPlane
instance per aircraft (sitl_tests/sitl_flight.py: take-off behind the release point, lead-in, then the
plan's items; times on the vehicles' own clocks); and fly the same items in the project's calibrated
model; then in SITL's wind (SIM_WIND_DIR 250, SIM_WIND_SPD 5): a still-air plan, and plans made with
``--wind 250 5``. Prints per vehicle flown - planned (SITL and model), cross-track, aligned separation;
``--write`` puts the table into docs/results.md (section "sitl-flight").
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# (scenario, timing model, air, wind): "isa" plans for the standard atmosphere instead of the scenario's 29 deg C;
# wind (from_deg, m/s) is what SITL flies (SIM_WIND_DIR / SIM_WIND_SPD); "planned" says whether the plan knew it
WIND = (250.0, 5.0)
RUNS = [("sitl4", "geometric", "isa", None, False), ("sitl4", "geometric", "scenario", None, False),
        ("sitl4", "arduplane", "scenario", None, False),
        ("sitl3seq", "geometric", "scenario", None, False), ("sitl3seq", "arduplane", "scenario", None, False),
        ("sitl4", "arduplane", "scenario", WIND, False), ("sitl4", "geometric", "scenario", WIND, True),
        ("sitl4", "arduplane", "scenario", WIND, True), ("sitl3seq", "arduplane", "scenario", WIND, True)]


def main() -> int:
    from sections import replace_section

    from gcs_planner.cli import main as cli
    from gcs_planner.sim import simulate_dir
    from gcs_planner.sim.timing import arduplane_params
    from gcs_planner.wind import Wind
    from sitl_tests.ardupilot import sitl_binary
    from sitl_tests.sitl_flight import fly_dir

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--write", action="store_true", help="write the table into docs/results.md")
    a = ap.parse_args()
    if sitl_binary() is None:
        print("set ARDUPILOT_SITL to the arduplane SITL binary", file=sys.stderr)
        return 2
    rows, worst = [], {}
    params = arduplane_params(15.0, 0.75, 50.0)
    with tempfile.TemporaryDirectory() as tmp:
        for name, model, air, wind, planned in RUNS:
            d = Path(tmp) / f"{name}-{model}-{air}-{wind}-{planned}"
            src = ROOT / "missions" / f"{name}.geojson"
            if air == "isa":
                doc = json.loads(src.read_text())
                doc["mission"].pop("air_temperature_c", None)
                src = Path(tmp) / f"{name}-isa.geojson"
                src.write_text(json.dumps(doc))
            wind_opt = ["--wind", str(wind[0]), str(wind[1])] if wind and planned else []
            assert cli(["plan", str(src), "--out", str(d), "--no-plots", "-q",
                        "--l1-period", "15", "--wp-radius", "50", "--timing-model", model, *wind_opt]) == 0
            summary = json.loads((d / "summary.json").read_text())
            label = ", standard atmosphere" if air == "isa" else ""
            if wind:
                label += f"; SITL wind {wind[1]:g} m/s from {wind[0]:g}°, " + \
                    ("planned for it" if planned else "**plan for still air**")
            sitl_params = {"SIM_WIND_DIR": wind[0], "SIM_WIND_SPD": wind[1]} if wind else None
            res = fly_dir(d, speedup=a.speedup, params=sitl_params, log=lambda *x: None)
            sim, _ = simulate_dir(d, None, params, wind=Wind(*wind) if wind else None)
            for vid, v in res["vehicles"].items():
                m = sim.doc["vehicles"][vid]
                rows.append(f"| {name} | {model}{label} | {vid} | {v['planned_s']:.2f} | {v['error_s']:+.2f} | "
                            f"{m['error_s']:+.2f} | {v['flown_s'] - m['flown_arrival_s']:+.2f} | "
                            f"{v['max_cross_track_m']:.1f} | {m['max_cross_track_m']:.1f} |")
                key = (name, model, air, wind, planned)
                worst[key] = max(worst.get(key, 0.0), abs(v["error_s"]))
            fl = res["fleet"]
            key = (name, model, air, wind, planned)
            rows.append(f"| {name} | {model}{label} | fleet | | worst {worst[key]:.2f} | | | "
                        f"sep {fl['min_separation_m']:.0f} m (safety {summary['safety_distance_m']:g}, "
                        f"planned {summary['min_separation_m']:.0f}) | |")
            print(rows[-1], flush=True)
    table = "\n".join(["| scenario | timing model | vehicle | planned s | SITL flown − planned s | model flown − "
                       "planned s | SITL − model s | SITL max cross-track m | model max cross-track m |",
                       "| --- | --- | --- | --- | --- | --- | --- | --- | --- |", *rows])
    print(table)
    if a.write:
        text = f"""## Flown in ArduPlane SITL (`bench/bench_sitl_flight.py`)

ArduPlane 4.7-dev SITL (`plane.parm`: NAVL1_PERIOD 15, WP_RADIUS 50, ROLL_LIMIT_DEG 65, AIRSPEED
10…30), one instance per aircraft at {a.speedup:g}× speed-up, times on the vehicles' own clocks; plans
with `--l1-period 15 --wp-radius 50`; each aircraft takes off 2.5 km behind its release point and
flies a lead-in to it. *Flown* is the time from crossing the release line to crossing the target
line; *model* is the project's calibrated fixed-wing model (`--timing-model arduplane`'s) flying the
same items; separation is measured with the tracks aligned at each release crossing. The scenarios
give `air_temperature_c` 29 (ArduPlane SITL's effective air, see [mavlink.md](mavlink.md)); the
first rows plan the same mission for the standard atmosphere instead. The last rows fly in SITL's
wind (`SIM_WIND_DIR` 250, `SIM_WIND_SPD` 5): first a plan made for still air, then plans made for
that wind (`plan --wind 250 5`); the model column flies the same wind.

{table}
"""
        replace_section(ROOT / "docs" / "results.md", "sitl-flight", text)
    ok = all(w <= 1.0 for (n, m, _, wd, _p), w in worst.items() if m == "arduplane" and wd is None) and \
        all(w <= 1.5 for (n, m, _, wd, p), w in worst.items() if wd is not None and p)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
