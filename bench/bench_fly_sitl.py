#!/usr/bin/env python3
"""`gcs-planner fly` against ArduPlane SITL: four 25 m/s aircraft whose plan's wind forecast is wrong.

    ARDUPILOT_SITL=/path/to/arduplane python3 bench/bench_fly_sitl.py [--write]

missions/sitl4.geojson planned with ``--timing-model arduplane --wind 220 3.5`` (the forecast), flown by
four ArduPlane SITL instances at speed-up 1 (so the host clock is the vehicles' clock) in SIM_WIND_DIR 250,
SIM_WIND_SPD 5 (the vector difference is 2.6 m/s): once without `fly` and once with
`gcs-planner fly DIR --link ...` on every vehicle's SERIAL1 (the mission clock starts at the first release
crossing). Each aircraft takes off 2.5 km behind its release point (sitl_tests/sitl_flight.py), so the
releases are a few seconds apart as well. Prints flown - required per vehicle, fly.json's figures, and
the aligned separation; ``--write`` puts the table into docs/results.md (section "fly-sitl").
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

FORECAST = ("220", "3.5")
TRUE_WIND = {"SIM_WIND_DIR": 250.0, "SIM_WIND_SPD": 5.0}


def main() -> int:
    from sections import replace_section

    from gcs_planner.cli import main as cli
    from sitl_tests.ardupilot import sitl_binary
    from sitl_tests.sitl_flight import fly_dir

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--skip-without", action="store_true", help="only the run with fly")
    a = ap.parse_args()
    if sitl_binary() is None:
        print("set ARDUPILOT_SITL to the arduplane SITL binary", file=sys.stderr)
        return 2
    rows = []
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        for use_fly in ([True] if a.skip_without else [False, True]):
            d = Path(tmp) / ("with-fly" if use_fly else "without")
            assert cli(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(d), "--no-plots", "-q",
                        "--l1-period", "15", "--wp-radius", "50", "--timing-model", "arduplane",
                        "--wind", *FORECAST]) == 0
            result = {}

            def during(fleet, d=d, result=result):
                vids = [v["properties"]["vehicle"] for v in json.loads((d / "paths.geojson").read_text())["features"]]
                links = [f"--link={v}={p.url(1)}" for v, p in zip(vids, fleet.planes)]
                result["rc"] = cli(["fly", str(d), *links, "-q", "--heartbeat-timeout", "10", "--timeout", "600"])

            res = fly_dir(d, speedup=1.0, params=TRUE_WIND, timeout_s=700.0, log=lambda *x: None,
                          during=during if use_fly else None)
            fly = json.loads((d / "fly.json").read_text()) if use_fly else None
            label = "with `fly`" if use_fly else "without `fly`"
            for vid, v in res["vehicles"].items():
                fv = fly["vehicles"][vid] if fly else {}
                rows.append(f"| {label} | {vid} | {v['planned_s']:.2f} | {v['error_s']:+.2f} | "
                            f"{fv.get('arrival_error_s', '') if fly else ''} | "
                            f"{len(fv.get('commands', [])) if fly else ''} | "
                            f"{fv.get('wind_estimate', '') if fly else ''} |")
            fl = res["fleet"]
            extra = ""
            if fly:
                extra = (f"; fly exit {result.get('rc')}, measured separation {fly['measured_min_separation_m']} m, "
                         f"clock started by {fly['clock']['started_by']}")
                errs = [r["arrival_error_s"] for r in fly["vehicles"].values()]
                ok = ok and result.get("rc") == 0 and all(e is not None and abs(e) <= 0.5 for e in errs)
            rows.append(f"| {label} | fleet | | worst {fl['worst_abs_error_s']} | | | aligned separation "
                        f"{fl['min_separation_m']} m (safety {fl['safety_distance_m']:g}){extra} |")
            print("\n".join(rows[-5:]), flush=True)
    table = "\n".join(["| run | vehicle | planned s | release→target flown − planned s (tracks) | fly.json arrival "
                       "error s (mission clock) | commands | wind estimate (from/speed) |",
                       "| --- | --- | --- | --- | --- | --- | --- |", *rows])
    print(table)
    if a.write:
        text = f"""## `gcs-planner fly` in ArduPlane SITL (`bench/bench_fly_sitl.py`)

Four 25 m/s aircraft (`missions/sitl4.geojson`, `--timing-model arduplane`) planned for a forecast of
{FORECAST[1]} m/s from {FORECAST[0]}° and flown by ArduPlane SITL at speed-up 1 in 5 m/s from 250° (2.6 m/s
off as a vector). The second column of errors is `fly`'s own: the target-line crossing against the mission
clock (started at the first release crossing) plus the planned arrival; the first is release→target of
each track against the plan (what the aircraft would show without a common clock). Each aircraft takes
off 2.5 km behind its release point, so the releases are seconds apart too.

{table}
"""
        replace_section(ROOT / "docs" / "results.md", "fly-sitl", text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
