#!/usr/bin/env python3
"""How planning cost grows with the fleet and the network: bench/scenarios.fleet_doc layouts with 4, 8,
12 and 24 aircraft at 300, 600 and 1000 lines, and 48 and 96 at 1000 lines (three per target, over 80 x 32
and 80 x 64 km), each planned once (no export) in a fresh process, with the bare cost of its 2n Dijkstra
trees measured on the same network in the same process.

    python3 bench/bench_scale.py [--write]   (--write: docs/benchmarks.md section "scale" and
                                              docs/scale.png)

Last, the 24-aircraft layout made infeasible (safety distance 4000 m) is planned with the whole
fallback schedule (1000, 1500, 2000 lines): time, peak RSS of the planning process and of its
largest child, and the memory all its processes held together (each shared page once: the machine's
anonymous and shared memory and page tables, sampled; run it on an otherwise quiet machine).

Columns: vertices, edges, attempts (fallbacks), network / trees / rest seconds, plan total, the bare
Dijkstra time of the final network's 2n trees, compute / bare-Dijkstra ratio (search + assign +
coordinate over bare trees), peak RSS.

    python3 bench/bench_scale.py --goals [--repeat 3] [--write]

The large-fleet goals only: 12 and 24 aircraft x 1000 lines over 80 x 16 km, 12 over 80 x 24 km
(1.73 M vertices) and 48 over 80 x 32 km (three per target), ``--repeat`` fresh processes each,
interleaved with the same plans made without the compiled search (GCS_PLANNER_SSSP=scipy, the
baseline in the same run) and, for 12 x 1000, with an empty compile cache (a fresh machine's first
plan); median / min / max plan seconds, peak RSS and the memory all processes held together (docs
section "goals").
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


# each fleet size's layout: (area height km, aircraft per target); up to 24 aircraft two per target over 80 x
# 16 km, 48 and 96 three per target (headings 120 deg apart) over 80 x 32 and 80 x 64 km
LAYOUT = {4: (16, 2), 8: (16, 2), 12: (16, 2), 24: (16, 2), 48: (32, 3), 96: (64, 3)}


def child(n: int, lines: int, height_km: int | None = None, per_target: int | None = None,
          baseline: bool = True) -> None:
    """One plan in this process; with ``baseline`` then the bare Dijkstra trees on its network (the goals
    leave them out: their memory would count as the plan's)."""
    from scenarios import fleet_doc
    from scipy.sparse.csgraph import dijkstra

    from gcs_planner.coordinate import plan_mission
    from gcs_planner.scenario import parse_scenario

    h, per = LAYOUT.get(n, (16, 2))
    sc = parse_scenario(fleet_doc(n, lines, height_km=height_km or h, per_target=per_target or per))
    t0 = time.perf_counter()
    try:
        plan = plan_mission(sc)
        ok = True
    except Exception as e:  # noqa: BLE001 - an infeasible layout is a row too
        print(json.dumps({"n": n, "lines": lines, "ok": False, "error": str(e)[:200],
                          "s": time.perf_counter() - t0}))
        return
    total = time.perf_counter() - t0
    print(PLANNED, flush=True)
    rss_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # the plan's, before the baseline's
              + resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)
    net = plan.networks[0]
    src = list(net.release_vertex.values()) + [net.target_vertex[f"{v.target_id}#{v.approach_index}"]
                                              for v in plan.vehicles]
    bare = float("nan")
    if baseline:
        t1 = time.perf_counter()
        dijkstra(net.graph, directed=True, indices=src[: len(sc.vehicles)])
        dijkstra(net.reversed_graph(), directed=True, indices=src[len(sc.vehicles):])
        bare = time.perf_counter() - t1
    ts = plan.timings_s
    print(json.dumps({"n": n, "lines": lines, "ok": ok, "vertices": net.n_vertices, "edges": net.n_edges,
                      "attempts": len(plan.attempts), "network_s": ts["network"], "search_s": ts["search"],
                      "rest_s": ts["assign"] + ts["coordinate"], "total_s": total, "bare_dijkstra_s": bare,
                      "ratio": (ts["search"] + ts["assign"] + ts["coordinate"]) / bare,
                      "rss_mb": rss_mb}))


def _env(mode: str, numba_cache: str) -> dict:
    """A child's environment: the compiled search with the given numba cache (an empty one: "cold", a fresh
    machine's first plan), or scipy's (the baseline)."""
    env = dict(os.environ)
    env.pop("GCS_PLANNER_SSSP", None)
    env["NUMBA_CACHE_DIR"] = numba_cache
    if mode == "scipy":
        env["GCS_PLANNER_SSSP"] = "scipy"
    return env


def goals(repeat: int, write: bool) -> int:
    import statistics

    got: dict[tuple[int, int, str], list[dict]] = {}
    # the 12-aircraft goal is for a network of about 1.7 M vertices: 80 x 24 km gives 1.73 M
    layouts = ((12, 16), (12, 24), (24, 16), (48, 32))
    warm_cache = tempfile.mkdtemp(prefix="gcs-bench-numba-")  # the compiled loops' cache of the warm rows
    subprocess.run([sys.executable, __file__, "--child", "4", "1000"], env=_env("compiled", warm_cache),
                   check=True, capture_output=True)  # fills it: what every later plan on this machine finds
    for k in range(repeat):  # interleaved, so that load changes touch both alike
        for n, height in layouts:
            modes = ("compiled", "cold", "scipy") if (n, height) == (12, 16) else ("compiled", "scipy")
            for mode in modes:
                cache = tempfile.mkdtemp(prefix="gcs-bench-numba-") if mode == "cold" else warm_cache
                out, mb = run_sampled([sys.executable, __file__, "--child", str(n), "1000", str(height),
                                       "--no-baseline"], _env(mode, cache))
                if mode == "cold":
                    shutil.rmtree(cache, ignore_errors=True)
                r = json.loads(out.strip().splitlines()[-1])
                r["all_processes_mb"] = mb
                got.setdefault((n, height, mode), []).append(r)
                print(n, height, mode, k, r["total_s"], file=sys.stderr, flush=True)
    shutil.rmtree(warm_cache, ignore_errors=True)
    limit = {12: (2.5, 2048), 24: (3.0, 3072), 48: (6.0, 2048)}
    lines_out = ["## Large-fleet goals (`python3 bench/bench_scale.py --goals`)", "",
                 f"{repeat} fresh processes per row, interleaved, on this machine (2 cores); planning only. "
                 "*scipy* is the same planner with `GCS_PLANNER_SSSP=scipy` (scipy's Dijkstra and numpy passes, "
                 "as before sssp.py), in the same run; *cold* the compiled search with an empty compile cache "
                 "(`NUMBA_CACHE_DIR` a fresh directory: a fresh machine's first plan), the others with one filled "
                 "before the run. The 48-aircraft layout takes three aircraft per target (16 targets, approach "
                 "headings 120 deg apart); its trees keep only their kept vertices' rows (full rows would take "
                 "1.75 GB: search.KEPT_MIN_BYTES). *peak RSS*: the planning process's peak plus its "
                 "children's largest (pages they share counted twice); *all processes*: what they held "
                 "together at most, each page once (the machine's anonymous and shared memory and page "
                 f"tables, sampled every {MEMORY_EVERY_S:g} s, above what they were before).", "",
                 "| aircraft x lines (area) | vertices | search | median plan s | min | max | network s (median) "
                 "| trees s (median) | rest s (median) | peak RSS MB (max) | all processes MB (max) | goal |",
                 "|" + " --- |" * 12]
    for (n, height, mode), rs in got.items():
        t = [r["total_s"] for r in rs]
        med = statistics.median
        warm = statistics.median(r["total_s"] for r in got[(n, height, "compiled")])
        goal = {"compiled": f"≤ {limit[n][0]:g} s, ≤ {limit[n][1]} MB", "scipy": "baseline",
                "cold": f"≤ 1.5 x warm: {med(t) / warm:.2f} x"}[mode]
        lines_out.append(f"| {n} x 1000 (80 x {height} km) | {rs[0]['vertices']:,} | {mode} | {med(t):.2f} | "
                         f"{min(t):.2f} | {max(t):.2f} | "
                         f"{med(r['network_s'] for r in rs):.2f} | {med(r['search_s'] for r in rs):.2f} | "
                         f"{med(r['rest_s'] for r in rs):.2f} | {max(r['rss_mb'] for r in rs):.0f} | "
                         f"{max(r['all_processes_mb'] for r in rs):.0f} | {goal} |")
    text = "\n".join(lines_out)
    print(text)
    if write:
        from sections import replace_section

        replace_section(ROOT / "docs" / "benchmarks.md", "goals", text)
    return 0


def fallback_child() -> None:
    from scenarios import fleet_doc

    from gcs_planner.coordinate import plan_mission
    from gcs_planner.errors import InfeasibleError
    from gcs_planner.scenario import parse_scenario

    doc = fleet_doc(24, 1000)
    doc["mission"]["safety_distance_m"] = 4000
    sc = parse_scenario(doc)
    t0 = time.perf_counter()
    try:
        plan_mission(sc)
        attempts, ok = None, True
    except InfeasibleError as e:
        attempts, ok = len(e.attempts), False
    print(json.dumps({"ok": ok, "attempts": attempts, "s": time.perf_counter() - t0,
                      "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "workers_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))


MEMORY_EVERY_S = 0.05


def process_memory_mb() -> float:
    """The memory all processes hold on this machine: anonymous pages, shared memory (the tree workers'
    output, the memfd a forked build returns its network through) and page tables (/proc/meminfo).
    A shared page counts once, however many processes map it; caches and files do not count."""
    got = {}
    with open("/proc/meminfo") as f:
        for line in f:
            key, value = line.split(":")
            got[key] = int(value.split()[0])
    return (got["AnonPages"] + got["Shmem"] + got["PageTables"]) / 1024


PLANNED = "# planned"  # what a child prints once its plan is made: the memory sampled up to then is the plan's


def run_sampled(cmd: list[str], env: dict | None = None) -> tuple[str, float]:
    """Run ``cmd``; its stdout, and the peak of the machine's process memory (process_memory_mb, sampled
    every MEMORY_EVERY_S) above what it was before, up to the line PLANNED if the command prints it
    (what comes after, the bare Dijkstra baseline, is not the plan's): what the command's processes hold
    together (meaningful on an otherwise quiet machine)."""
    import threading

    time.sleep(1)  # what an earlier child held is given back
    before = process_memory_mb()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    lines: list[str] = []
    planned = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith(PLANNED):
                planned.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    peak = before
    while proc.poll() is None:
        if not planned.is_set():
            peak = max(peak, process_memory_mb())
        time.sleep(MEMORY_EVERY_S)
    reader.join()
    out = "".join(lines)
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode})")
    return out, peak - before


def fallback() -> dict:
    """The infeasible 24-aircraft case in a child, with the memory all its processes hold together."""
    out, mb = run_sampled([sys.executable, __file__, "--fallback-child"])
    fb = json.loads(out.strip().splitlines()[-1])
    fb["all_processes_mb"] = mb
    return fb


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--goals", action="store_true", help="only the 12- and 24-aircraft goals, with baseline")
    ap.add_argument("--repeat", type=int, default=3, help="--goals: processes per row")
    ap.add_argument("--child", nargs="+", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--fallback-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-baseline", action="store_true", help=argparse.SUPPRESS)  # --child: no bare Dijkstra
    a = ap.parse_args()
    if a.child:
        child(*a.child, baseline=not a.no_baseline)
        return 0
    if a.fallback_child:
        fallback_child()
        return 0
    if a.goals:
        return goals(a.repeat, a.write)
    rows = []
    cases = [(n, lines) for lines in (300, 600, 1000) for n in (4, 8, 12, 24)] + [(48, 1000), (96, 1000)]
    for n, lines in cases:
        out, mb = run_sampled([sys.executable, __file__, "--child", str(n), str(lines)])
        r = json.loads(out.strip().splitlines()[-1])
        r["all_processes_mb"] = mb
        rows.append(r)
        print(r, file=sys.stderr, flush=True)
    head = ("| aircraft | lines | vertices | edges | attempts | network s | trees s | rest s | plan s | "
            "bare 2n Dijkstra s | compute / Dijkstra | peak RSS MB | all processes MB |")
    lines_out = ["## Scale: cost against fleet size and network size", "",
                 "`python3 bench/bench_scale.py` on this machine (2 cores), one fresh process per row, "
                 "planning only (no export); layouts from `bench/scenarios.py` (aircraft on the edges of an "
                 "80 x 16 km area, half as many targets inside with two approach headings each; 48 and 96 "
                 "aircraft over 80 x 32 and 80 x 64 km, a third as many targets with three headings 120 deg "
                 "apart). *trees* is "
                 "the planner's search phase (2n trees per network tried), *bare* the 2n scipy Dijkstra "
                 "calls alone on the final network, one process: on large networks the planner searches the "
                 "contracted network with sssp.py's compiled search in two forked processes, hence ratios well "
                 "below 1. *peak RSS*: the planning process's peak plus its children's largest (pages they share "
                 "counted twice); *all processes*: what they held together at most, each page once (sampled); "
                 "both of the plan alone, before its bare Dijkstra run.",
                 "", head, "|" + " --- |" * 13]
    for r in rows:
        if not r["ok"]:
            lines_out.append(f"| {r['n']} | {r['lines']} | infeasible after {r['s']:.1f} s | | | | | | | | | | |")
            continue
        lines_out.append(f"| {r['n']} | {r['lines']} | {r['vertices']:,} | {r['edges']:,} | {r['attempts']} | "
                         f"{r['network_s']:.2f} | {r['search_s']:.2f} | {r['rest_s']:.2f} | {r['total_s']:.2f} | "
                         f"{r['bare_dijkstra_s']:.2f} | {r['ratio']:.2f} | {r['rss_mb']:.0f} | "
                         f"{r['all_processes_mb']:.0f} |")
    fb = fallback()
    print(fb, file=sys.stderr, flush=True)
    lines_out += ["", f"Infeasible 24-aircraft case (safety distance 4000 m) through the whole fallback schedule "
                  f"(1000, 1500 and 2000 lines): {'feasible?!' if fb['ok'] else str(fb['attempts']) + ' attempts'}, "
                  f"{fb['s']:.0f} s, peak RSS {fb['rss_mb']:.0f} MB in the planning process and "
                  f"{fb['workers_rss_mb']:.0f} MB in its largest child (pages shared with it counted in both); "
                  f"all its processes together (anonymous and shared memory and page tables, sampled every "
                  f"{MEMORY_EVERY_S:g} s, each page once): {fb['all_processes_mb']:.0f} MB at most."]
    text = "\n".join(lines_out)
    print(text)
    if a.write:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from sections import replace_section

        fig, ax = plt.subplots(1, 2, figsize=(10, 3.8), dpi=100)
        for lines in (300, 600, 1000):
            rs = [r for r in rows if r["lines"] == lines and r["ok"]]
            ax[0].plot([r["n"] for r in rs], [r["total_s"] for r in rs], "o-", label=f"{lines} lines")
        for n in (4, 8, 12, 24):
            rs = [r for r in rows if r["n"] == n and r["ok"]]
            ax[1].plot([r["lines"] for r in rs], [r["total_s"] for r in rs], "o-", label=f"{n} aircraft")
        ax[0].set(xlabel="aircraft", ylabel="plan s", title="against fleet size")
        ax[1].set(xlabel="network lines", ylabel="plan s", title="against network size")
        for x in ax:
            x.grid(alpha=0.3)
            x.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(ROOT / "docs" / "scale.png")
        replace_section(ROOT / "docs" / "benchmarks.md", "scale", text + "\n\n![planning time against fleet "
                        "and network size](scale.png)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
