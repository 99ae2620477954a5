#!/usr/bin/env python3
"""A flight day from one runway in real autopilots: missions/sitl4-runway.geojson.

    ARDUPILOT_SITL=/path/to/arduplane PX4_SITL=/path/to/px4 python3 bench/bench_runway_day.py [--write]

ArduPlane SITL at speed-up 1: four aircraft on one home (the runway threshold), stock parameters but the
SITL file, SIM_WIND 2 m/s from 200 deg (the plan knows no wind): `plan` -> `upload` -> `start --arm` on the
take-off schedule -> `fly`, until all have landed (sitl_tests/runway_day.py). PX4 SITL (SIH airplane) at
speed-up 5: three of its aircraft at the SIH airplane's trim speed, every parameter as shipped
(MIS_TKO_LAND_REQ too), open loop (sitl_tests/px4_runway_day.py). Prints per vehicle the take-off against
the schedule, the arrival error, the touchdown against the plan's and where it stopped, and the fleet's least
3D distance while airborne; ``--write`` puts the tables into docs/results.md (section "runway-day").
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _fmt(v, spec: str) -> str:
    return "" if v is None else format(v, spec)


def main() -> int:
    from sections import replace_section

    from sitl_tests.ardupilot import sitl_binary
    from sitl_tests.px4 import px4_binary
    from sitl_tests.px4_runway_day import fly_px4_day
    from sitl_tests.runway_day import fly_day

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--skip-px4", action="store_true")
    ap.add_argument("--from-json", nargs=2, type=Path, metavar=("RUNWAY_DAY_JSON", "PX4_RUNWAY_DAY_JSON"),
                    help="format the figures of days already flown (sitl_tests/runway_day.py's and "
                         "sitl_tests/px4_runway_day.py's output, e.g. from a test run) instead of flying them")
    ap.add_argument("--source", default="days flown before", help="with --from-json: where those days were flown "
                                                                   "(written beside the figures)")
    a = ap.parse_args()
    if a.from_json is None and sitl_binary() is None:
        print("set ARDUPILOT_SITL to the arduplane SITL binary", file=sys.stderr)
        return 2
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        if a.from_json is not None:
            import json

            res = json.loads(a.from_json[0].read_text())
        else:
            res = fly_day(ROOT / "missions" / "sitl4-runway.geojson", Path(tmp) / "ardu", speedup=1.0, first=24,
                          wind=(200.0, 2.0), log=lambda *x: None)
        rows = []
        for vid, v in res["vehicles"].items():
            rows.append(f"| {vid} | {v['planned_takeoff_s']:.1f} | {_fmt(v['takeoff_s'], '.1f')} | "
                        f"{v['required_arrival_s']:.2f} | {_fmt(v['arrival_error_s'], '+.3f')} | "
                        f"{v['planned_touchdown_s']:.0f} | {_fmt(v['touchdown_s'], '.0f')} | "
                        f"{_fmt(v['landed_from_land_point_m'], '.1f')} | {v['max_altitude_m']:.0f} |")
            ok = ok and v["arrival_error_s"] is not None and abs(v["arrival_error_s"]) <= 0.5 and v["disarmed"]
        fly = res["fly"] or {}
        fly_errs = ", ".join(f"{k} {r['arrival_error_s']:+.3f}" for k, r in (fly.get("vehicles") or {}).items()
                             if r.get("arrival_error_s") is not None)
        ardu = "\n".join([
            "| vehicle | take-off planned s | off the ground (2 m) s | required arrival s | arrival error s "
            "(own telemetry) | touchdown planned s | touchdown s | stopped from the land point m | top m |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |", *rows])
        ardu += (f"\n\nLeast 3D distance between two airborne aircraft, first take-off to last landing: "
                 f"**{res['min_distance_3d_m']} m** ({' and '.join(res['min_distance_pair'])}, at "
                 f"{res['min_distance_at_s']:.0f} s; safety distance {res['safety_distance_m']:g} m). `fly` exit "
                 f"{res['fly_exit']}, its own arrival errors: {fly_errs}. Wall time {res['wall_s']:.0f} s.")
        ok = ok and res["min_distance_3d_m"] >= res["safety_distance_m"]
        print(ardu, flush=True)
        px4 = ""
        pres = None
        if a.from_json is not None:
            pres = json.loads(a.from_json[1].read_text())
        elif not a.skip_px4 and px4_binary() is not None:
            pres = fly_px4_day(Path(tmp) / "px4", speedup=5.0, first=8, log=lambda *x: None)
        if pres is not None:
            prow = []
            for vid, v in pres["vehicles"].items():
                prow.append(f"| {vid} | {v.get('planned_takeoff_s', 0):.1f} | {_fmt(v.get('takeoff_s'), '.1f')} | "
                            f"{_fmt(v.get('arrival_error_s'), '+.2f')} | {_fmt(v.get('touchdown_s'), '.0f')} | "
                            f"{v.get('landed')} | {_fmt(v.get('stopped_from_threshold_m'), '.0f')} |")
                ok = ok and bool(v.get("landed"))
            px4 = "\n".join(["| vehicle | take-off planned s | off the ground s | arrival error s (open loop) | "
                             "touchdown s | landed | stopped from the threshold m |",
                             "| --- | --- | --- | --- | --- | --- | --- |", *prow])
            print(px4, flush=True)
    lates = [v["touchdown_s"] - v["planned_touchdown_s"] for v in res["vehicles"].values() if v["touchdown_s"]]
    late = f"{min(lates):.0f}–{max(lates):.0f} s" if lates else "(no touchdown measured)"
    source = "" if a.from_json is None else f"\nThese figures: {a.source}, formatted with `--from-json`.\n"
    if a.write:
        text = f"""## From runway to runway in SITL (`bench/bench_runway_day.py`)

`missions/sitl4-runway.geojson`: four 25 m/s aircraft on one runway (one home), the take-off schedule 30 s
apart, the four targets at one instant, landing slots 45 s apart. ArduPlane SITL at speed-up 1 with stock
parameters but the SITL file, in 2 m/s from 200° the plan does not know: `plan` → `upload` → `start --arm`
(each aircraft started at its take-off time) → `fly` (the mission clock from `start`'s DIR/start.json), until
all have landed and disarmed. Times are the mission clock's; arrivals and distances from the test's own
telemetry (GLOBAL_POSITION_INT at 10 Hz on each SERIAL0), each arrival on its vehicle's clock as it ran in
the two minutes around it (a simulator short of processor time falls behind the wall clock). The touchdowns
come {late} after the plan's: the
plan flies the final approach at the cruise speed, ArduPlane slows to its landing speed.

{ardu}
{source}
PX4 SITL (SIH airplane, speed-up 5), every parameter as shipped — `MIS_TKO_LAND_REQ` at its default, which
refuses a mission without a landing: three of the aircraft at the SIH airplane's trim speed (15 m/s), the
layout drawn in towards the runway (0.6 scale), open loop (no `fly`: the arrival errors are what PX4 flies of
the plan's speeds by itself). The missions are accepted and started on the schedule; each takes off, crosses
its target and lands.

{px4 or "(not run)"}
"""
        replace_section(ROOT / "docs" / "results.md", "runway-day", text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
