#!/usr/bin/env python3
"""What each of the console entry point's start-up deferrals (gcs_planner/cli/startup.py) is worth.

    python3 bench/bench_startup.py [--mission fig6] [--repeat 9]

``gcs-planner plan MISSION`` (with pictures) in fresh processes, the configurations interleaved run by
run: every deferral on (what ``gcs-planner`` does), all off, and each one alone on. Prints the median
wall time of each and its saving against "all off" as a share of that time. A deferral is kept only
where it saves at least 10 % of ``plan``'s wall time on fig6.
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
CONFIGS = {
    "all on": "defer_unused_imports()",
    "all off": "",
    "numpy subpackages only": "defer_numpy_subpackages()",
    "csgraph._laplacian only": "defer_csgraph_laplacian()",
    "scipy.special only": "defer_scipy_special()",
    "pyproj extras only": "defer_pyproj_extras()",
}


def script(call: str, mission: str, out: str) -> str:
    return ("import sys\nfrom gcs_planner.cli import startup\n"
            + (f"startup.{call}\n" if call else "")
            + "from gcs_planner.cli import main\n"
            + f"sys.exit(main(['plan', {mission!r}, '--out', {out!r}, '-q'], _fast_exit=True))\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default="fig6")
    ap.add_argument("--repeat", type=int, default=9)
    args = ap.parse_args()
    mission = args.mission if args.mission.endswith(".geojson") else f"missions/{args.mission}.geojson"
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "gcs_planner")], check=True)
    times: dict[str, list[float]] = {k: [] for k in CONFIGS}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat + 1):  # the first round warms the file cache and is dropped
            for name, call in CONFIGS.items():
                out = str(Path(tmp) / f"{r}-{len(times[name])}-{name.replace(' ', '_')}")
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-c", script(call, mission, out)], check=True, cwd=ROOT)
                if r:
                    times[name].append(time.perf_counter() - t0)
    off = statistics.median(times["all off"])
    print(f"plan {mission}, {args.repeat} runs each, interleaved; saving against all deferrals off")
    print(f"{'configuration':<26} {'median s':>9} {'min':>7} {'max':>7} {'saving':>8}")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:<26} {med:9.3f} {min(ts):7.3f} {max(ts):7.3f} {100 * (off - med) / off:7.1f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
