#!/usr/bin/env python3
"""Assurance-study speed: fig6 and fig11 (sequential) planned, then ``assess`` with 1000 runs open loop and
with fly's controller (wind error 3 m/s, release error 10 s), on this machine's cores; then the same study
of fig6 (400 runs, chunks of 50) on a Dask LocalCluster of 1 and of 2 worker processes (speed-up), in the same run.

    python3 bench/bench_assess.py [--runs 1000] [--write]   (--write: docs/benchmarks.md section "assess")
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--dask-runs", type=int, default=400)
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args()
    from gcs_planner import assess
    from gcs_planner.cli import main as cli

    disp = assess.Dispersion(wind_sigma_mps=3.0, release_sigma_s=10.0)
    cores = os.cpu_count() or 1
    rows = []
    specs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("fig6", "fig11"):
            d = Path(tmp) / name
            assert cli(["plan", str(ROOT / "missions" / f"{name}.geojson"), "--out", str(d), "--no-plots", "-q"]) == 0
            spec = specs[name] = assess.spec_from_dir(d, disp, seed=1)
            assess._CACHE.clear()
            doc = assess.study(spec, a.runs, chunk=250, workers=cores)
            s = doc["engine"]["seconds"]
            m = doc["modes"]
            rows.append(f"| {name} | {a.runs} x 2 | {s:.1f} | {2 * a.runs / s / cores:.1f} | "
                        f"{m['open_loop']['fleet']['p_all_on_time']:.3f} | "
                        f"{m['with_fly']['fleet']['p_all_on_time']:.3f} | "
                        f"{min(v['p_on_time'] for v in m['with_fly']['vehicles'].values()):.3f} |")
            print(rows[-1], flush=True)
        sweep = []
        for sigma in (0.5, 1.5, 3.0):
            sp = assess.spec_from_dir(Path(tmp) / "fig6", assess.Dispersion(wind_sigma_mps=sigma), seed=1)
            doc = assess.study(sp, a.runs, ("open_loop", "with_fly"), chunk=250, workers=cores)
            m = doc["modes"]
            sweep.append(f"| {sigma:g} | {m['open_loop']['fleet']['p_all_on_time']:.3f} | "
                         f"{min(v['p_on_time'] for v in m['open_loop']['vehicles'].values()):.3f} | "
                         f"{m['with_fly']['fleet']['p_all_on_time']:.3f} |")
            print(sweep[-1], flush=True)
        import distributed

        dask_rows = []
        base = None
        for n in (1, 2):
            with distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                          dashboard_address=None, silence_logs=40) as cl, distributed.Client(cl) as c:
                t0 = time.perf_counter()
                assess.study(specs["fig6"], a.dask_runs, chunk=50, scheduler=c)
                s = time.perf_counter() - t0
            base = base or s
            dask_rows.append(f"| {n} | {a.dask_runs} x 2 | {s:.1f} | {base / s:.2f} |")
            print(dask_rows[-1], flush=True)
    text = "\n".join([
        "## Assurance studies (`python3 bench/bench_assess.py`)", "",
        f"`assess` on this machine ({cores} cores, local processes, chunks of 250 runs): wind error 3 m/s per "
        "component, release error 10 s, open loop and with fly's controller (10 Hz telemetry, 0.1 s latency). "
        "*runs/s/core*: flights of both modes per second per core.", "",
        "| plan | runs x modes | seconds | runs/s/core | P(all on time) open loop | with fly "
        "| worst vehicle with fly |",
        "| --- | --- | --- | --- | --- | --- | --- |", *rows, "",
        f"fig6, wind error only ({a.runs} runs each, seed 1): P(on time) open loop falls with the error; with fly "
        "it holds while the speed window is enough.", "",
        "| wind error m/s | P(all on time) open loop | worst vehicle open loop | P(all on time) with fly |",
        "| --- | --- | --- | --- |", *sweep, "",
        f"The same fig6 study ({a.dask_runs} runs, chunks of 50) on a Dask LocalCluster (a real scheduler and worker "
        "processes, one thread each), in the same run:", "",
        "| workers | runs x modes | seconds | speed-up |", "| --- | --- | --- | --- |", *dask_rows])
    print(text)
    if a.write:
        from sections import replace_section

        replace_section(ROOT / "docs" / "benchmarks.md", "assess", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
