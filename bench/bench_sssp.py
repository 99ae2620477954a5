#!/usr/bin/env python3
"""Shortest-path trees on one large flight network, candidates side by side in the same run.

    python3 bench/bench_sssp.py [--aircraft 12] [--lines 1000] [--trees 4] [--write]

Builds the bench/scenarios.fleet_doc network and times, per forward tree from a release vertex:
scipy's Dijkstra on the full network (with predecessors, as the planner needs them); the contracted
network (gcs_planner.contraction: a search on the kept vertices, then the contracted vertices'
distances and every predecessor recovered) with scipy's Dijkstra and numpy passes
(GCS_PLANNER_SSSP=scipy) and with the planner's default, sssp.py's bucketed search and the compiled
passes (numba); that search alone on the full network; and, when installed, python-igraph,
networkit and rustworkx (distances only, graph build not counted; they are not dependencies).
Distances are checked against scipy's (the compiled search must match bit for bit).
--write: docs/benchmarks.md section "sssp".
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


def _best(fn, repeat: int = 2) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _candidates(n: int, coo, sources: list[int]) -> dict:
    """Optional libraries: name -> (build function, distance function(graph, source))."""
    out = {}
    try:
        import igraph as ig

        def ig_build():
            g = ig.Graph(n=n, edges=np.column_stack([coo.row, coo.col]).tolist(), directed=True)
            g.es["weight"] = coo.data.tolist()
            return g

        out["python-igraph " + ig.__version__] = (ig_build, lambda g, s: np.array(g.distances(source=[s],
                                                                                           weights="weight")[0]))
    except ImportError:
        pass
    try:
        import networkit as nk

        def nk_build():
            g = nk.Graph(n, weighted=True, directed=True)
            g.addEdges((coo.data, (coo.row.astype(np.uint64), coo.col.astype(np.uint64))))
            return g

        def nk_run(g, s):
            d = nk.distance.Dijkstra(g, s, storePaths=False)
            d.run()
            x = np.array(d.getDistances())
            return np.where(x > 1e300, np.inf, x)

        out["networkit " + nk.__version__] = (nk_build, nk_run)
    except ImportError:
        pass
    try:
        import rustworkx as rx

        def rx_build():
            g = rx.PyDiGraph()
            g.add_nodes_from(range(n))
            g.add_edges_from(list(zip(coo.row.tolist(), coo.col.tolist(), coo.data.tolist())))
            return g

        def rx_run(g, s):
            d = rx.digraph_dijkstra_shortest_path_lengths(g, s, edge_cost_fn=float)
            x = np.full(n, np.inf)
            x[np.fromiter(d.keys(), np.int64)] = np.fromiter(d.values(), float)
            x[s] = 0.0
            return x

        out["rustworkx " + rx.__version__] = (rx_build, rx_run)
    except ImportError:
        pass
    return out


def _diff(d: np.ndarray, ref: np.ndarray) -> float:
    if not np.array_equal(np.isfinite(d), np.isfinite(ref)):
        return np.inf
    fin = np.isfinite(ref)
    return float(np.max(np.abs(d[fin] - ref[fin])))


def _check(err: float) -> str:
    return "identical distances" if err == 0 else f"max abs diff {err:.1e} m"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--aircraft", type=int, default=12)
    ap.add_argument("--lines", type=int, default=1000)
    ap.add_argument("--trees", type=int, default=4, help="trees timed per candidate (different sources)")
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args()

    from scenarios import fleet_doc
    from scipy.sparse.csgraph import dijkstra

    from gcs_planner import contraction, sssp
    from gcs_planner.network import build_network
    from gcs_planner.scenario import parse_scenario

    sc = parse_scenario(fleet_doc(a.aircraft, a.lines))
    net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(sc.mission.seed), n_lines=a.lines)
    sources = sorted(net.release_vertex.values())[: a.trees]
    rg = net.reversed_graph()
    print(f"network: {net.n_vertices:,} vertices, {net.n_edges:,} edges; {len(sources)} forward trees",
          file=sys.stderr)
    rows = []
    ref = {}
    times = []
    for s in sources:
        t, (d, _p) = _best(lambda s=s: dijkstra(net.graph, directed=True, indices=s, return_predecessors=True))
        ref[s] = d
        times.append(t)
    base = float(np.mean(times))
    rows.append(("scipy Dijkstra, full network, with predecessors", 0.0, base, "reference"))
    sssp.warm()

    def contracted():
        made = contraction.contract(net.graph, rg, net.vline, 1, sources)
        made.search_layout()  # the compiled search's reading of it, made once per contraction
        return made

    t_build, c = _best(contracted, repeat=1)
    sssp.distances(net.graph, sources[:1])  # numba's start-up in this process, not timed
    contraction.trees(c, sources[:1])
    for label, switch in ((f"scipy Dijkstra, contracted ({len(c.kept):,} kept vertices), numpy passes, with "
                           "predecessors (`GCS_PLANNER_SSSP=scipy`)", "scipy"),
                          ("bucketed search (sssp.py, numba), contracted, compiled passes, with predecessors: "
                           "the planner's default", "")):
        os.environ[sssp.ENV_SWITCH] = switch
        times, err = [], 0.0
        for s in sources:
            t, (d, _p) = _best(lambda s=s: contraction.trees(c, [s]))
            times.append(t)
            err = max(err, _diff(d[0], ref[s]))
        rows.append((label, t_build, float(np.mean(times)), _check(err)))
    times, err = [], 0.0
    t_lay, lay = _best(lambda: sssp.layout(net.graph), repeat=1)
    for s in sources:
        t, d = _best(lambda s=s: sssp.distances(net.graph, [s], fast=lay))
        times.append(t)
        err = max(err, _diff(d[0], ref[s]))
    rows.append(("bucketed search (sssp.py), full network (distances only)", t_lay, float(np.mean(times)),
                 _check(err)))
    for name, (build, run) in _candidates(net.n_vertices, net.graph.tocoo(), sources).items():
        t_build, g = _best(build, repeat=1)
        times, err = [], 0.0
        for s in sources:
            t, d = _best(lambda run=run, g=g, s=s: run(g, s))
            times.append(t)
            err = max(err, _diff(d, ref[s]))
        rows.append((f"{name} (distances only)", t_build, float(np.mean(times)), _check(err)))
    out = ["## Shortest-path trees: candidates on one network", "",
           f"`python3 bench/bench_sssp.py --aircraft {a.aircraft} --lines {a.lines}` on this machine: the "
           f"bench/scenarios.py network with {a.aircraft} aircraft and {a.lines} lines ({net.n_vertices:,} "
           f"vertices, {net.n_edges:,} edges), mean of {len(sources)} forward trees (best of 2 each), one process. "
           "*build* is done once per network and direction (for the planner: once for all trees of one direction).",
           "", "| implementation | build s | s per tree | vs scipy full | check |", "| --- | --- | --- | --- | --- |"]
    for name, tb, tt, check in rows:
        out.append(f"| {name} | {tb:.2f} | {tt:.3f} | {tt / base:.2f} | {check} |")
    text = "\n".join(out)
    print(text)
    if a.write:
        from sections import replace_section

        replace_section(ROOT / "docs" / "benchmarks.md", "sssp", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
