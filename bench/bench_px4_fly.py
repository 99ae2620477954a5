#!/usr/bin/env python3
"""`gcs-planner fly` against PX4 SITL: three SIH airplanes whose releases are staggered and one of which
is commanded 5 % too fast at its release (SIH has no wind, so these are the disturbances the plan does
not know).

    PX4_SITL=/path/to/bin/px4 python3 bench/bench_px4_fly.py [--speedup 4] [--write]

Each scenario is moved next to the SIH start point and planned with ``--firmware px4``; it is flown once
without `fly` and once with `gcs-planner fly DIR --link ...` (in its own process, on every vehicle's
ground-station link) by sitl_tests/px4_flight.fly_with_controller: the harness paces the run-ins so that
a1 is released 5 s early and a2 5 s late (RunInPacer), and a3's DO_CHANGE_SPEED at the release is 5 %
high. Arrivals are measured twice: by `fly` (fly.json, its own clock alignment) and by the harness on
each instance's onboard link, reading the vehicle clocks itself at fly's zero (``common``; runs without
`fly` at the harness's own instant). Prints the table;
``--write`` puts it into docs/results.md (section "px4-fly", or ``--section``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SCENARIOS = ["uav25", "sitl3seq"]


def _report_text(a, rows: list[str], notes: list[str]) -> str:
    """docs/results.md's section: the title, what was flown, the table and the notes."""
    from sitl_tests.px4_flight import FLY_SPEED_SCALE, FLY_STAGGER_S

    title = "## `fly` against PX4 SITL (`bench/bench_px4_fly.py`)" if a.section == "px4-fly" else \
        f"### The same at {a.speedup:g}× (`bench/bench_px4_fly.py --speedup {a.speedup:g}`)"
    out = [title, "",
           f"Three SIH airplanes (settings as in \"Flown in PX4 SITL\"), {a.speedup:g}× speed-up. Disturbances the "
           "plan does not know: releases staggered by "
           f"{', '.join(f'{x:+g}' for x in FLY_STAGGER_S)} s (vehicles in order; the harness paces each run-in, "
           "from a common waypoint 1.5 km ahead of the common take-off point, to that) and the speed commanded at the "
           f"release scaled by {', '.join(f'{x:g}' for x in FLY_SPEED_SCALE)}. *Release* is each vehicle's "
           "release crossing after the first one's (the mission "
           "clock's start), *error* its arrival against the plan on that clock: measured by the harness on each "
           "instance's onboard link, and by `fly` itself (fly.json) on the ground-station link. Each SIH instance "
           "keeps its own lockstep clock, running at the rate shown (host seconds → vehicle seconds); with `fly`, "
           "both read the vehicles' clocks at `fly`'s zero (fly.json `clock.zero_unix_s`), each on its own link, "
           "so the two columns differ by what that reading can resolve when a millisecond of host latency is "
           "several of vehicle time (without `fly`, the harness reads them at its own instant). The harness's "
           "closest approach counts from the first release; `fly`'s own counts from when it started following, "
           "so it includes the harness's shared take-off point and common first waypoint.", "",
           "| scenario | run | vehicle | release s | required s | error s (harness) | error s (fly.json) | "
           "commands | clock rate |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |", *rows, "", *notes]
    return "\n".join(out)


def main() -> int:
    from sections import replace_section

    from sitl_tests.px4 import px4_binary
    from sitl_tests.px4_flight import (
        PACED_LEAD_IN_M,
        fly_with_controller,
        plan_near_px4_home,
    )

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speedup", type=float, default=4.0)  # 5x starved the simulators on a slow day
    ap.add_argument("--scenarios", nargs="+", default=SCENARIOS)
    ap.add_argument("--skip-without", action="store_true", help="only the runs with `fly`")
    ap.add_argument("--section", default="px4-fly", help="docs/results.md section to write (default px4-fly)")
    ap.add_argument("--write", action="store_true", help="write the table into docs/results.md")
    a = ap.parse_args()
    if px4_binary() is None:
        print("set PX4_SITL to the PX4 SITL binary (bin/px4)", file=sys.stderr)
        return 2
    rows, notes, ok = [], [], True
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.scenarios:
            for use_fly in ((True,) if a.skip_without else (False, True)):
                d = Path(tmp) / f"{name}-{'fly' if use_fly else 'without'}"
                d.mkdir()
                plan = plan_near_px4_home(ROOT / "missions" / f"{name}.geojson", d)
                res, rc, fly = fly_with_controller(plan, use_fly=use_fly, speedup=a.speedup,
                                                   log=lambda m: print(m, file=sys.stderr))
                label = "with `fly`" if use_fly else "without"
                com = res["common"]
                for vid, r in com["vehicles"].items():
                    fv = fly["vehicles"][vid] if fly else {}
                    fe = fv.get("arrival_error_s")
                    he = "—" if r["error_s"] is None else f"{r['error_s']:+.2f}"
                    fs = "" if not fly else ("—" if fe is None else f"{fe:+.2f}")
                    rows.append(f"| {name} | {label} | {vid} | {r['release_s']:+.2f} | {r['required_s']:.2f} | "
                                f"{he} | {fs} | "
                                f"{len(fv.get('commands', [])) if fly else ''} | "
                                f"{com['clock_rates'][vid]:.2f} |")
                sep = com["min_separation_m"]
                extra = ""
                if fly:
                    extra = (f", `fly` exit {rc}, its own measured separation {fly['measured_min_separation_m']} m")
                    errs = [r["arrival_error_s"] for r in fly["vehicles"].values()]
                    ok = ok and rc == 0 and all(e is not None and abs(e) <= 0.5 for e in errs)
                pace = res.get("pacing", {}).get("vehicles", {})
                paced = ", ".join(f"{v} {p['near_error_s']:+.2f} s ({p['commands']} commands)" for v, p in pace.items()
                                  if p.get("near_error_s") is not None)
                notes.append(f"- {name} {label}: run-in pacing, off its time {PACED_LEAD_IN_M:g} m before the release: "
                             f"{paced}; "
                             f"worst |error| {com['worst_abs_error_s']} s (harness); closest "
                             f"approach at equal fleet times {sep} m (safety {res['fleet']['safety_distance_m']:g} m)"
                             f"{extra}; wall {res['wall_s']:.0f} s.")
                print("\n".join(rows[-3:] + notes[-1:]), flush=True)
    text = _report_text(a, rows, notes)
    print(text)
    if a.write:
        replace_section(ROOT / "docs" / "results.md", a.section, text)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
