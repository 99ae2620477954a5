#!/usr/bin/env python3
"""Network build benchmark on fig6: per-phase time, counts and peak RSS for 300, 400, 1000 lines.

    python3 bench/bench_network.py [--repeat 5] [--scenario missions/fig6.geojson] [--lines 300 400 1000]

Each size runs in its own process (so peak RSS is that size's), one warm-up build first, then the
median of --repeat builds. Targets (2-core machine): 300 lines <= 0.4 s, 1000 lines <= 5 s and <= 1.5 GB.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def one(scenario: str, lines: int, repeat: int) -> dict:
    import numpy as np

    from gcs_planner.network import build_network
    from gcs_planner.scenario import load_scenario

    sc = load_scenario(scenario)
    vt = sc.vehicles[0].type
    t0 = time.perf_counter()
    build_network(sc, vt, np.random.default_rng(sc.mission.seed), n_lines=lines)
    cold = time.perf_counter() - t0
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        net = build_network(sc, vt, np.random.default_rng(sc.mission.seed), n_lines=lines)
        runs.append((time.perf_counter() - t0, net.stats))
    runs.sort(key=lambda r: r[0])
    med_t, stats = runs[len(runs) // 2]
    return {"lines": lines, "median_s": round(med_t, 4), "min_s": round(runs[0][0], 4), "first_build_s": round(cold, 4),
            "vertices": stats["vertices"], "edges": stats["edges"], "line_kinds": stats["line_kinds"],
            "phases_s": stats["timings_s"],
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default=str(ROOT / "missions" / "fig6.geojson"))
    ap.add_argument("--lines", type=int, nargs="+", default=[300, 400, 1000])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child is not None:
        print(json.dumps(one(a.scenario, a.child, a.repeat)))
        return
    print(f"{'lines':>6} {'median s':>9} {'first s':>8} {'vertices':>9} {'edges':>9} {'RSS MB':>7}  phases (median)")
    for n in a.lines:
        rep = a.repeat if n < 1000 else max(1, a.repeat // 2)
        r = json.loads(subprocess.run([sys.executable, __file__, "--scenario", a.scenario, "--child", str(n),
                                       "--repeat", str(rep)], check=True, capture_output=True, text=True).stdout)
        ph = " ".join(f"{k}={v:.3f}" for k, v in r["phases_s"].items() if k != "total")
        print(f"{r['lines']:>6} {r['median_s']:>9.3f} {r['first_build_s']:>8.3f} {r['vertices']:>9} {r['edges']:>9} "
              f"{r['peak_rss_mb']:>7.0f}  {ph}")


if __name__ == "__main__":
    main()
