#!/usr/bin/env python3
"""What each of the console entry point's start-up deferrals (gcs_planner/cli/startup.py) is worth.

    python3 bench/bench_startup.py [--mission fig6] [--repeat 9]

``gcs-planner plan MISSION`` (with pictures) in fresh processes, the configurations interleaved run by
run: both deferrals on (what ``gcs-planner`` does), both off, and each one alone. Prints the median
wall time of each and its saving against "all off" as a share of that time. A deferral is kept only
where it is worth at least 10 % of ``plan``'s wall time on fig6.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PARTS = {
    "numpy subpackages": "defer_numpy_subpackages()",
    "csgraph._laplacian": "defer_csgraph_laplacian()",
}
CONFIGS = {"both on (gcs-planner)": "defer_unused_imports()", "all off": ""}
CONFIGS |= {f"{name} only": call for name, call in PARTS.items()}


def script(call: str, mission: str, out: str) -> str:
    return ("import sys\nfrom gcs_planner.cli import startup\n"
            + (f"startup.{call}\n" if call else "")
            + "from gcs_planner.cli import main\n"
            + f"sys.exit(main(['plan', {mission!r}, '--out', {out!r}, '-q'], _fast_exit=True))\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default="fig6")
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--only", nargs="+", metavar="NAME", help="only these configurations (\"all off\" always)")
    args = ap.parse_args()
    configs = {k: v for k, v in CONFIGS.items() if not args.only or k in args.only or k == "all off"}
    mission = args.mission if args.mission.endswith(".geojson") else f"missions/{args.mission}.geojson"
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "gcs_planner")], check=True)
    times: dict[str, list[float]] = {k: [] for k in configs}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat + 1):  # the first round warms the file cache and is dropped
            for name, call in configs.items():
                out = str(Path(tmp) / f"{r}-{len(times[name])}-{name.replace(' ', '_')}")
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-c", script(call, mission, out)], check=True, cwd=ROOT)
                if r:
                    times[name].append(time.perf_counter() - t0)
    off = statistics.median(times["all off"])
    print(f"plan {mission}, {args.repeat} runs each, interleaved; saving against all deferrals off")
    print("| configuration | median s | min | max | saving |\n| --- | --- | --- | --- | --- |")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"| {name} | {med:.3f} | {min(ts):.3f} | {max(ts):.3f} | {100 * (off - med) / off:.1f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
