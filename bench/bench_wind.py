#!/usr/bin/env python3
"""Wind-aware planning: its cost against still air (same run) and its timing in the model and the verifier.

    python3 bench/bench_wind.py [--repeat 7] [--verifier PATH] [--write]

cost:   fig6 planned (load -> plan, no files) in still air and with 10 m/s of wind from 200 deg,
        alternating, ``--repeat`` times each; medians and their ratio (the target is <= 1.2).
matrix: fig6, fig10, fig11 with 10 m/s from 0, 90, 200 and 315 deg, uav25 (25 m/s, R 250 m) with
        5 m/s from the same directions: ``plan --wind``, then ``simulate`` in the same wind, and the
        independent checker (``--verifier``, e.g. ../shared/tools/verify_plan.py) on the same files.
``--write`` puts both tables into docs/results.md (section "wind").
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

DIRECTIONS = (0, 90, 200, 315)
MATRIX = [("fig6", 10.0), ("fig10", 10.0), ("fig11", 10.0), ("uav25", 5.0)]


def cost(repeat: int) -> tuple[list[str], float]:
    from gcs_planner.coordinate import plan_mission
    from gcs_planner.scenario import load_scenario, with_overrides
    from gcs_planner.wind import Wind

    src = ROOT / "missions" / "fig6.geojson"
    still, windy, phases = [], [], {}
    for k in range(repeat + 1):
        for label, wind in (("still", None), ("wind", Wind(200.0, 10.0))):
            t0 = time.perf_counter()
            sc = load_scenario(src)
            if wind is not None:
                sc = with_overrides(sc, wind=wind)
            plan = plan_mission(sc)
            t = time.perf_counter() - t0
            if k == 0:
                continue  # warm-up
            (still if wind is None else windy).append(t)
            phases.setdefault(label, []).append(plan.timings_s)
    ms, mw = statistics.median(still), statistics.median(windy)

    def ph(label, key):
        return statistics.median(p[key] for p in phases[label])

    rows = ["| fig6, 300 lines | still air | 10 m/s from 200° | ratio |", "| --- | --- | --- | --- |",
            f"| load + plan (median of {repeat}) | {ms:.3f} s | {mw:.3f} s | {mw / ms:.2f} |"]
    for key in ("network", "search", "assign", "coordinate"):
        rows.append(f"| {key} | {ph('still', key):.3f} s | {ph('wind', key):.3f} s | "
                    f"{ph('wind', key) / max(ph('still', key), 1e-9):.2f} |")
    return rows, mw / ms


def matrix(verifier: str | None) -> list[str]:
    from gcs_planner.cli import main as cli

    rows = ["| scenario | wind from | speed m/s | planned T s | sim worst |flown − planned| s | sim spread / gaps s | "
            "sim min separation m (safety) | verifier |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    with tempfile.TemporaryDirectory() as tmp:
        for name, speed in MATRIX:
            for frm in DIRECTIONS:
                d = Path(tmp) / f"{name}-{frm}"
                assert cli(["plan", str(ROOT / "missions" / f"{name}.geojson"), "--out", str(d), "--no-plots", "-q",
                            "--wind", str(frm), str(speed)]) == 0
                rc = cli(["simulate", str(d), "--no-plots", "-q"])
                doc = json.loads((d / "flight.json").read_text())
                s = json.loads((d / "summary.json").read_text())
                worst = max(abs(v["error_s"]) for v in doc["vehicles"].values())
                fl = doc["fleet"]
                shape = f"{fl['arrival_spread_s']:.2f}" if "arrival_spread_s" in fl else \
                    ", ".join(f"{g:.2f}" for g in fl["gaps_s"]) + f" (asked {fl['delays_s']})"
                ver = "not run"
                if verifier:
                    r = subprocess.run([sys.executable, verifier, str(d / "scenario.geojson"), str(d)],
                                       capture_output=True, text=True)
                    ver = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else f"exit {r.returncode}"
                rows.append(f"| {name} | {frm}° | {speed:g} | {s['mission_time_s']:.1f} | {worst:.2f}"
                            f"{'' if rc == 0 else ' (FAIL)'} | {shape} | {fl['min_separation_m']:.0f} "
                            f"({fl['safety_distance_m']:g}) | {ver} |")
                print(rows[-1], flush=True)
    return rows


def main() -> int:
    from sections import replace_section

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--verifier", help="path of an independent verify_plan.py to run on every plan")
    ap.add_argument("--write", action="store_true", help="write the tables into docs/results.md")
    a = ap.parse_args()
    crow, ratio = cost(a.repeat)
    print("\n".join(crow), flush=True)
    mrows = matrix(a.verifier)
    print("\n".join(mrows))
    if a.write:
        text = f"""## Planning in the wind (`bench/bench_wind.py`)

Cost of wind-aware planning, both in this run on this machine (time-weighted network, airspeed
solve per candidate; the target is ≤ 1.2× still air):

{chr(10).join(crow)}

Every plan flown in the project's fixed-wing model in the wind it was planned for (`simulate`, its
default) and checked by the independent verifier in the same wind (`mission.wind` of the plan's
`scenario.geojson`):

{chr(10).join(mrows)}
"""
        replace_section(ROOT / "docs" / "results.md", "wind", text)
        print("wrote docs/results.md (section wind)")
    return 0 if ratio <= 1.2 else 1


if __name__ == "__main__":
    sys.exit(main())
