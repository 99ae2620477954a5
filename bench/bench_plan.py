#!/usr/bin/env python3
"""Planning benchmark: end-to-end speed, planning compute vs its own Dijkstra trees, success rates.

    python3 bench/bench_plan.py speed      # fig6 / fig10 medians, compute vs 2n Dijkstra, 1000 lines x 12 UAVs
    python3 bench/bench_plan.py success    # 20 seeds per mission, without and with fallback

"End-to-end" is load scenario -> plan -> write all mission files (summary, paths, .plan,
.waypoints; plots off, they are timed separately) inside one process; the CLI's interpreter
start-up and imports are printed beside it. Dijkstra baseline: the same 2n trees on the same
graph, timed in the same run.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def twelve_uav_doc() -> dict:
    """Synthetic 12 vehicles vs 6 targets (two approach headings each) on fig10's area and obstacles."""
    doc = json.loads((ROOT / "missions" / "fig10.geojson").read_text())
    feats = [f for f in doc["features"] if f["properties"]["kind"] in ("area", "obstacle", "threat")]
    for k in range(12):
        lat = 47.345 + k * 0.0105
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [8.212, lat]},
                      "properties": {"kind": "vehicle", "id": f"u{k + 1}", "heading_deg": 90}})
    spots = [(8.42, 47.41), (8.45, 47.36), (8.48, 47.385), (8.54, 47.435), (8.57, 47.36), (8.57, 47.41)]
    for k, (lon, lat) in enumerate(spots):
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [lon, lat]},
                      "properties": {"kind": "target", "id": f"t{k + 1}", "approach_heading_deg": [90, 0]}})
    doc["features"] = feats
    doc["mission"]["name"] = "bench-12-vs-6"
    doc["mission"]["safety_distance_m"] = 250
    return doc


def end_to_end(path: Path, repeat: int) -> dict:
    from gcs_planner.coordinate import plan_mission
    from gcs_planner.export import ExportOptions, export_plan
    from gcs_planner.scenario import load_scenario
    from gcs_planner.search import shortest_path_trees

    times, comp, dij, plots = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeat + 1):
            t0 = time.perf_counter()
            sc = load_scenario(path)
            plan = plan_mission(sc)
            export_plan(plan, Path(tmp) / f"r{k}", ExportOptions(plots=False))
            t = time.perf_counter() - t0
            net = plan.networks[0]
            keys = sorted({f"{v.target_id}#{v.approach_index}" for v in plan.vehicles})
            t1 = time.perf_counter()
            shortest_path_trees(net, [v.id for v in sc.vehicles], keys)
            d = time.perf_counter() - t1
            ts = plan.timings_s
            if k == 0:
                t2 = time.perf_counter()
                from gcs_planner.plot import plot_map, plot_timeline

                plot_map(plan, Path(tmp) / "map.png")
                plot_timeline(plan, Path(tmp) / "timeline.png")
                plots.append(time.perf_counter() - t2)
                continue  # warm-up
            times.append(t)
            comp.append(ts["search"] + ts["assign"] + ts["coordinate"])
            dij.append(d)
    return {"median_s": statistics.median(times), "min_s": min(times), "compute_s": statistics.median(comp),
            "dijkstra_s": statistics.median(dij), "ratio": statistics.median(c / d for c, d in zip(comp, dij)),
            "plots_s": plots[0], "attempts": len(plan.attempts), "vertices": plan.networks[0].n_vertices}


def cli_wall(path: Path, plots: bool) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "gcs_planner", "plan", str(path), "--out", f"{tmp}/o", "-q"]
        if not plots:
            cmd.append("--no-plots")
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=ROOT)
        return time.perf_counter() - t0


def big_child() -> None:
    from gcs_planner.coordinate import plan_mission
    from gcs_planner.scenario import parse_scenario, with_overrides

    sc = with_overrides(parse_scenario(twelve_uav_doc()), lines=1000)
    t0 = time.perf_counter()
    plan = plan_mission(sc)
    t = time.perf_counter() - t0
    print(json.dumps({"s": t, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "child_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
                      "vertices": plan.networks[0].n_vertices, "edges": plan.networks[0].n_edges,
                      "attempts": len(plan.attempts), "timings": plan.timings_s,
                      "min_sep": plan.min_separation_m}))


def speed(repeat: int) -> None:
    print(f"{'mission':<8} {'e2e median s':>12} {'min s':>7} {'compute s':>9} {'2n dijkstra s':>13} {'ratio':>6} "
          f"{'plots s':>8} {'CLI wall s (no plots / plots)':>30}")
    for name in ("fig6", "fig10"):
        p = ROOT / "missions" / f"{name}.geojson"
        r = end_to_end(p, repeat)
        w0, w1 = cli_wall(p, False), cli_wall(p, True)
        print(f"{name:<8} {r['median_s']:>12.3f} {r['min_s']:>7.3f} {r['compute_s']:>9.3f} {r['dijkstra_s']:>13.3f} "
              f"{r['ratio']:>6.2f} {r['plots_s']:>8.2f} {w0:>18.2f} / {w1:.2f}")
    out = subprocess.run([sys.executable, __file__, "big-child"], check=True, capture_output=True, text=True).stdout
    b = json.loads(out)
    print(f"1000 lines x 12 UAVs: {b['s']:.2f} s, peak RSS {b['rss_mb']:.0f} MB (Dijkstra workers "
          f"{b['child_rss_mb']:.0f} MB, sharing the parent's pages), {b['vertices']} vertices, "
          f"{b['edges']} edges, {b['attempts']} attempt(s), min separation {b['min_sep']:.0f} m, "
          f"stages {b['timings']}")


def success(seeds: int) -> None:
    from gcs_planner.coordinate import plan_mission
    from gcs_planner.errors import InfeasibleError
    from gcs_planner.scenario import load_scenario

    print(f"{'mission':<8} {'no fallback':>12} {'with fallback':>14} {'mean attempts':>14} {'max dev %':>10} "
          f"{'max dev m':>10}")
    for p in sorted((ROOT / "missions").glob("*.geojson")):
        sc = load_scenario(p)
        ok0 = ok1 = 0
        att, devp, devm = [], [], []
        for s in range(1, seeds + 1):
            try:
                plan_mission(sc, seed=s, fallback=False)
                ok0 += 1
            except InfeasibleError:
                pass
            try:
                plan = plan_mission(sc, seed=s)
                ok1 += 1
                att.append(len(plan.attempts))
                devp.append(max(abs(v.deviation_m) / v.goal_length_m for v in plan.vehicles) * 100)
                devm.append(max(abs(v.deviation_m) for v in plan.vehicles))
            except InfeasibleError:
                pass
        print(f"{p.stem:<8} {ok0:>5}/{seeds:<6} {ok1:>7}/{seeds:<6} {statistics.mean(att) if att else 0:>14.2f} "
              f"{max(devp) if devp else 0:>10.4f} {max(devm) if devm else 0:>10.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["speed", "success", "big-child"])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=20)
    a = ap.parse_args()
    if a.what == "speed":
        speed(a.repeat)
    elif a.what == "success":
        success(a.seeds)
    else:
        big_child()


if __name__ == "__main__":
    main()
