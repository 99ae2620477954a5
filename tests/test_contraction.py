"""Trees over the contracted network equal scipy's Dijkstra on the full one, and so do plans."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from gcs_planner import contraction, search
from gcs_planner.coordinate import plan_mission
from gcs_planner.network import build_network
from gcs_planner.scenario import parse_scenario
from gcs_planner.search import shortest_path_trees

from .conftest import sequential_doc, small_doc


def _doc(seed: int, lines: int, wind: bool = False) -> dict:
    d = small_doc()
    d["mission"]["network"] = {"lines": lines, "seed": seed}
    if wind:
        d["mission"]["wind"] = {"from_deg": 250, "speed_mps": 6}
    return d


def _check_against_scipy(graph, graph_t, vline, step, roots):
    c = contraction.contract(graph, graph_t, vline, step, roots)
    assert len(c.kept) < 0.7 * graph.shape[0]  # a Mikado network really has runs to contract
    dist, pred = contraction.trees(c, roots)
    ref_d, ref_p = dijkstra(graph, directed=True, indices=roots, return_predecessors=True)
    assert np.array_equal(np.isfinite(dist), np.isfinite(ref_d))
    fin = np.isfinite(ref_d)
    np.testing.assert_allclose(dist[fin], ref_d[fin], rtol=1e-12, atol=1e-9)
    coo = graph.tocoo()
    w = {(int(u), int(v)): float(x) for u, v, x in zip(coo.row, coo.col, coo.data)}
    for k, root in enumerate(roots):
        assert pred[k, root] == contraction.NO_PRED
        differ = np.nonzero(pred[k] != ref_p[k])[0]
        assert len(differ) <= max(3, fin[k].sum() // 1000), "trees differ beyond rounding ties"
        for v in differ:  # only where two in-edges give the same distance to rounding
            mine, theirs = int(pred[k, v]), int(ref_p[k, v])
            assert ref_d[k, mine] + w[mine, v] == pytest.approx(ref_d[k, theirs] + w[theirs, v], abs=1e-6)
        # every predecessor is a shortest-path edge
        reached = np.nonzero(fin[k])[0]
        reached = reached[reached != root]
        u = pred[k, reached]
        lens = np.array([w[int(a), int(b)] for a, b in zip(u, reached)])
        np.testing.assert_allclose(dist[k, u] + lens, dist[k, reached], rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("seed,lines,wind", [(1, 60, False), (2, 120, False), (3, 200, False), (4, 120, True),
                                             (5, 300, False), (6, 90, True)])
def test_contracted_trees_equal_dijkstra(seed, lines, wind):
    sc = parse_scenario(_doc(seed, lines, wind))
    net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(seed), n_lines=lines)
    rg = net.reversed_graph()
    _check_against_scipy(net.graph, rg, net.vline, 1, sorted(net.release_vertex.values()))
    _check_against_scipy(rg, net.graph, net.vline, -1, sorted(net.target_vertex.values()))


def test_contraction_by_hand():
    """Line 0: 0 -> 1 -> 2 -> 3 (1 is a pass-through); line 1: 4 -> 5 -> 6; transitions 0 -> 5 and 5 -> 2.
    The straight 2 -> 3 is missing (as where an obstacle cuts a line)."""
    edges = {(0, 1): 1.0, (1, 2): 1.0, (4, 5): 2.0, (5, 6): 2.0, (0, 5): 1.5, (5, 2): 0.25}
    n = 7
    g = sp.csr_array((list(edges.values()), ([e[0] for e in edges], [e[1] for e in edges])), shape=(n, n))
    vline = np.array([0, 0, 0, 0, 1, 1, 1])
    c = contraction.contract(g, g.T.tocsr(), vline, 1, [0])
    assert list(c.kept_id[[1, 4]]) == [-1, -1] and c.kept_id[5] >= 0 and c.kept_id[0] >= 0
    d, p = contraction.trees(c, [0])
    assert list(d[0]) == [0.0, 1.0, 1.75, np.inf, np.inf, 1.5, 3.5]
    assert list(p[0]) == [contraction.NO_PRED, 0, 5, contraction.NO_PRED, contraction.NO_PRED, 0, 5]


@pytest.mark.parametrize("doc", [lambda: _doc(11, 150), lambda: _doc(12, 250), lambda: _doc(13, 150, wind=True),
                                 sequential_doc], ids=["small150", "small250", "wind", "sequential"])
def test_plans_are_the_same_with_and_without_contraction(doc, monkeypatch):
    sc = parse_scenario(doc())
    plain = plan_mission(sc)
    monkeypatch.setattr(search, "CONTRACT_MIN_TREES", 1)
    monkeypatch.setattr(search, "CONTRACT_MIN_VERTICES", 0)
    fast = plan_mission(sc)
    assert fast.mission_time_s == pytest.approx(plain.mission_time_s, rel=1e-12)
    assert [v.target_id for v in fast.vehicles] == [v.target_id for v in plain.vehicles]
    for a, b in zip(plain.vehicles, fast.vehicles):
        assert a.via_vertex == b.via_vertex
        assert list(a.vertices) == list(b.vertices)
        pa, pb = a.trajectory.sample(), b.trajectory.sample()
        assert pa.shape == pb.shape
        np.testing.assert_allclose(pa, pb, atol=1e-6)


def test_trees_in_two_processes_equal_one(monkeypatch):
    sc = parse_scenario(_doc(7, 150))
    net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(7), n_lines=150)
    one = shortest_path_trees(net, ["a", "b"], ["t1#0", "t2#0"], workers=1, contract=True)
    two = shortest_path_trees(net, ["a", "b"], ["t1#0", "t2#0"], workers=2, contract=True)
    plain = shortest_path_trees(net, ["a", "b"], ["t1#0", "t2#0"], workers=1, contract=False)
    for name in ("fwd_dist", "fwd_pred", "rev_dist", "rev_pred", "fwd_run", "rev_run"):
        assert np.array_equal(getattr(one, name), getattr(two, name)), name
    np.testing.assert_allclose(one.fwd_dist, plain.fwd_dist, rtol=1e-12)


def test_predecessors_derived_on_demand_give_the_same_paths():
    """Memory: on very large networks the trees keep only distances; the paths read from them
    are those of stored predecessors."""
    sc = parse_scenario(_doc(8, 150))
    net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(8), n_lines=150)
    keys = ["t1#0", "t2#0"]
    stored = shortest_path_trees(net, ["a", "b"], keys, derive_pred=False)
    derived = shortest_path_trees(net, ["a", "b"], keys, derive_pred=True)
    assert derived.fwd_pred is None and derived.rev_run is None
    assert np.array_equal(stored.fwd_dist, derived.fwd_dist) and np.array_equal(stored.rev_dist, derived.rev_dist)
    rng = np.random.default_rng(0)
    reach = np.nonzero(np.isfinite(stored.fwd_dist[0] + stored.rev_dist[0]))[0]
    for p in rng.choice(reach, 40, replace=False):
        assert list(derived.path_via("a", "t1#0", int(p))) == list(stored.path_via("a", "t1#0", int(p)))
    for which, rows in (("fwd", 2), ("rev", 2)):
        for r in range(rows):
            pa, ra = stored.tree(which, r)
            pb, rb = derived.tree(which, r)
            assert np.mean(pa == pb) > 0.999 and np.mean(ra == rb) > 0.999


def test_plans_the_same_with_derived_predecessors(monkeypatch):
    sc = parse_scenario(_doc(9, 150))
    plain = plan_mission(sc)
    monkeypatch.setattr(search, "PRED_MEMORY_BYTES", 0)
    lean = plan_mission(sc)
    assert [v.target_id for v in lean.vehicles] == [v.target_id for v in plain.vehicles]
    for a, b in zip(plain.vehicles, lean.vehicles):
        assert a.via_vertex == b.via_vertex and list(a.vertices) == list(b.vertices)
