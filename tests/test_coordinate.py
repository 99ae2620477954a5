"""Trees, bottleneck assignment, prolongation, safety check, sequences and `gcs-planner plan`."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_planner import coordinate
from gcs_planner.assign import bottleneck_assignment, cut_off, usable_pairs
from gcs_planner.cli import main
from gcs_planner.coordinate import (
    NO_PATH_PENALTY_S,
    Conflict,
    _closest_row,
    _fit_vehicle,
    _Fixed,
    candidate_order,
    closest_through_length,
    plan_mission,
    prolongation_matrix,
    sequential_times,
)
from gcs_planner.network import build_network, path_points
from gcs_planner.scenario import load_scenario, parse_scenario
from gcs_planner.search import shortest_path_trees
from gcs_planner.separation import closest_approach, shared_target_exemption

from .conftest import MISSIONS, ROOT, small_doc


def brute_bottleneck(c):
    n, m = c.shape
    best = np.inf
    for cols in itertools.permutations(range(m), n):
        best = min(best, max(c[i, cols[i]] for i in range(n)))
    return best


@pytest.mark.parametrize("seed", range(200))
def test_lbap_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 8))
    c = rng.integers(1, 30, (n, n)).astype(float)
    c[rng.random((n, n)) < 0.25] = np.inf
    best = brute_bottleneck(c)
    a = bottleneck_assignment(c)
    if np.isinf(best):
        assert a is None
        return
    assert a.bottleneck == best
    assert len(set(a.cols)) == n
    assert max(c[i, a.cols[i]] for i in range(n)) == best
    # tie rule: among bottleneck-optimal assignments the one with the largest total (least prolongation)
    best_total = max(sum(c[i, p[i]] for i in range(n)) for p in itertools.permutations(range(n))
                     if max(c[i, p[i]] for i in range(n)) <= best)
    assert a.total == pytest.approx(best_total)


@pytest.mark.parametrize("seed", range(40))
def test_lbap_k_vehicles_per_target(seed):
    rng = np.random.default_rng(1000 + seed)
    n_t = int(rng.integers(1, 4))
    need = rng.integers(1, 3, n_t)
    n = int(need.sum())
    base = rng.integers(1, 50, (n, n_t)).astype(float)
    c = np.repeat(base, need, axis=1)  # one column per replica
    a = bottleneck_assignment(c)
    assert a.bottleneck == brute_bottleneck(c)
    owner = np.repeat(np.arange(n_t), need)
    counts = np.bincount(owner[list(a.cols)], minlength=n_t)
    assert np.array_equal(counts, need)


@pytest.mark.parametrize("seed", range(60))
def test_lbap_tie_rule_with_real_prolongations(seed):
    """A given prolongation matrix decides among the bottleneck-optimal assignments only."""
    rng = np.random.default_rng(5000 + seed)
    n = int(rng.integers(2, 7))
    c = rng.integers(1, 12, (n, n)).astype(float)
    extra = rng.random((n, n)) * 5
    seen = {}

    def prolong(tau, ok):
        seen["tau"], seen["ok"] = tau, ok.copy()
        return tau - c + extra

    a = bottleneck_assignment(c, prolongation=prolong)
    best = brute_bottleneck(c)
    assert a.bottleneck == best and seen["tau"] == best
    used = np.zeros((n, n), bool)  # the pairs some bottleneck-optimal assignment uses: all it is asked about
    for p in itertools.permutations(range(n)):
        if max(c[i, p[i]] for i in range(n)) <= best:
            used[np.arange(n), list(p)] = True
    assert np.array_equal(seen["ok"], used)
    want = min(sum(best - c[i, p[i]] + extra[i, p[i]] for i in range(n))
               for p in itertools.permutations(range(n)) if max(c[i, p[i]] for i in range(n)) <= best)
    assert sum(best - c[i, a.cols[i]] + extra[i, a.cols[i]] for i in range(n)) == pytest.approx(want)


def test_closest_through_length_respects_window():
    lp = np.array([np.inf, 90.0, 101.0, 99.5, 130.0])
    assert closest_through_length(lp, 95.0, 105.0, 100.0) == 99.5
    assert closest_through_length(lp, 95.0, 105.0, 100.8) == 101.0
    assert np.isnan(closest_through_length(lp, 102.0, 105.0, 103.0))


def test_closest_row_matches_masked_search(monkeypatch):
    rng = np.random.default_rng(7)
    fwd = rng.random(500) * 100
    fwd[::9] = np.inf
    revs = [rng.random(500) * 100 for _ in range(6)]
    revs.append(np.full(500, np.inf))  # a target nothing reaches
    rev = np.array(revs)
    for lo, hi, goal in ((90.0, 110.0, 100.0), (100.0, 101.0, 95.0), (150.0, 160.0, 155.0), (199.0, 210.0, 150.0)):
        for chunk in (7, 64, 16384):  # blocks smaller than, around and larger than the arrays
            monkeypatch.setattr(coordinate, "CLOSEST_CHUNK", chunk)
            got = _closest_row(fwd, rev, range(len(revs)), lo, hi, goal)
            want = [closest_through_length(fwd + r, lo, hi, goal) for r in revs]
            assert np.allclose(got, want, equal_nan=True)
            got_odd = _closest_row(fwd, rev, [5, 0, 3], lo, hi, goal)  # some rows, in any order
            assert np.allclose(got_odd, [want[5], want[0], want[3]], equal_nan=True)
    assert np.isnan(got[-1])
    # equal best lengths in different blocks: that length
    f = np.full(300, 50.0)
    r = np.full((1, 300), 100.0)
    r[0, [20, 150, 299]] = 49.0  # three equal best lengths, in different blocks
    monkeypatch.setattr(coordinate, "CLOSEST_CHUNK", 64)
    assert _closest_row(f, r, [0], 0.0, 1000.0, 99.0) == [99.0]


def test_prolongation_matrix_uses_closest_network_path():
    sc = load_scenario(ROOT / "missions" / "fig7.geojson")
    vt = sc.vehicle_types()[0]
    net = build_network(sc, vt, np.random.default_rng(sc.mission.seed), n_lines=120)
    cols = [(t.id, 0, f"{t.id}#0") for t in sc.targets]
    trees = shortest_path_trees(net, [v.id for v in sc.vehicles], [c[2] for c in cols])
    trees_of = {v.id: trees for v in sc.vehicles}
    v0 = vt.speed_mps
    cost = np.array([[trees.length(v.id, c[2]) / v0 for c in cols] for v in sc.vehicles])
    tau = float(np.sort(cost[np.isfinite(cost)])[-3])
    ok = cost <= tau
    P = prolongation_matrix(sc, trees_of, cols, cost, tau, ok)
    for i in range(len(sc.vehicles)):
        for j in np.nonzero(ok[i])[0]:
            lp = trees.fwd_dist[i] + trees.rev_dist[trees.sink_index(cols[j][2])]
            order = candidate_order(lp, tau * v0, tau * vt.min_speed_mps * 1.002, tau * vt.max_speed_mps * 0.998)
            if len(order) == 0:
                assert P[i, j] == NO_PATH_PENALTY_S
                continue
            assert P[i, j] == pytest.approx(lp[order[0]] / v0 - cost[i, j])
            assert abs(P[i, j] - (tau - cost[i, j])) <= abs(lp[order[0]] - tau * v0) / v0 + 1e-9


def test_cut_off_names_rows_and_columns():
    c = np.array([[1.0, np.inf], [np.inf, np.inf]])
    assert bottleneck_assignment(c) is None
    assert cut_off(c) == ([1], [1])


def test_candidate_order_closest_first_and_in_window():
    lp = np.array([100.0, 97.0, 103.0, 100.5, 120.0, 99.8, 99.8, 80.0])
    order = candidate_order(lp, 100.0, 95.0, 105.0)
    assert list(lp[order]) == [100.0, 99.8, 100.5, 97.0, 103.0]  # one vertex per distinct length


@pytest.fixture(scope="module")
def small_trees():
    sc = parse_scenario(small_doc())
    net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(3))
    keys = ["t1#0", "t2#0"]
    return sc, net, shortest_path_trees(net, ["a", "b"], keys)


def test_trees_distances_and_paths(small_trees):
    sc, net, tr = small_trees
    for vid in ("a", "b"):
        for key in ("t1#0", "t2#0"):
            L = tr.length(vid, key)
            assert np.isfinite(L)
            verts = tr.path_via(vid, key, net.target_vertex[key])
            pts = path_points(net, verts)
            assert pts["s"][-1] == pytest.approx(L, rel=1e-9)
            assert verts[0] == net.release_vertex[vid] and verts[-1] == net.target_vertex[key]
    # reversed tree distance at the release vertex equals the forward distance to the target
    j = tr.sink_index("t1#0")
    assert tr.rev_dist[j, net.release_vertex["a"]] == pytest.approx(tr.length("a", "t1#0"))


def test_parallel_trees_equal_serial(small_trees):
    sc, net, tr = small_trees
    par = shortest_path_trees(net, ["a", "b"], ["t1#0", "t2#0"], workers=2)
    for name in ("fwd_dist", "fwd_pred", "rev_dist", "rev_pred", "fwd_run", "rev_run"):
        assert np.array_equal(getattr(par, name), getattr(tr, name)), name


def test_a_failed_tree_child_leaves_its_rows_to_the_parent(small_trees, monkeypatch):
    """Two-process trees (search._split_with_child): a child that fails is noticed and its rows are
    computed in the parent, so the trees are still complete and equal to the serial ones."""
    import os

    from gcs_planner import search

    sc, net, tr = small_trees
    parent, rows = os.getpid(), search._tree_rows

    def failing_in_the_child(*a):
        if os.getpid() != parent:
            raise RuntimeError("child crash")
        return rows(*a)

    monkeypatch.setattr(search, "_tree_rows", failing_in_the_child)
    par = shortest_path_trees(net, ["a", "b"], ["t1#0", "t2#0"], workers=2)
    for name in ("fwd_dist", "fwd_pred", "rev_dist", "rev_pred", "fwd_run", "rev_run"):
        assert np.array_equal(getattr(par, name), getattr(tr, name)), name


@pytest.mark.parametrize("seed", [3, 8, 21])
def test_plans_with_trees_on_two_cores_equal_serial_plans(seed, monkeypatch):
    """Speed must not change answers: a small mission planned with its trees split over two processes
    (PARALLEL_MIN_WORK forced down) gives the plan of the serial trees, path for path."""
    from gcs_planner import forked, search

    if not forked.usable():
        pytest.skip("no fork here (not Linux, one core, or other threads running)")
    d = small_doc()
    d["mission"]["network"] = {"lines": 120, "seed": seed}
    sc = parse_scenario(d)
    plans = {}
    for name, limit in (("serial", 10**15), ("split", 0)):
        monkeypatch.setattr(search, "PARALLEL_MIN_WORK", limit)
        plans[name] = plan_mission(sc)
    a, b = plans["serial"], plans["split"]
    assert a.mission_time_s == b.mission_time_s
    for va, vb in zip(a.vehicles, b.vehicles, strict=True):
        assert (va.vehicle_id, va.target_id, va.via_vertex) == (vb.vehicle_id, vb.target_id, vb.via_vertex)
        assert np.array_equal(va.vertices, vb.vertices)
        assert np.array_equal(va.trajectory.x, vb.trajectory.x) and va.speed_mps == vb.speed_mps


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 21])
def test_plans_with_the_network_built_in_a_child_equal_plans_built_here(seed, monkeypatch):
    """Large networks are built in a forked child while this process warms the compiled search up
    (search.warm_beside_build) and come back by shared memory: the plan is the same, path for path."""
    import gcs_planner.coordinate as coordinate
    from gcs_planner import forked, search

    if not forked.usable():
        pytest.skip("no fork here (not Linux, one core, or other threads running)")
    d = small_doc()
    d["mission"]["network"] = {"lines": 120, "seed": seed}
    sc = parse_scenario(d)
    received, reserved, handed = [], [], []
    receive, reserve, shared = forked._receive_result, forked.reserve, forked.shared_array

    def reserving(n):
        reserve(n)
        reserved.append((n, forked._reserved[0]))

    monkeypatch.setattr(forked, "_receive_result", lambda *a: received.append(1) or receive(*a))
    monkeypatch.setattr(forked, "reserve", reserving)
    monkeypatch.setattr(forked, "shared_array", lambda *a: handed.append(shared(*a)) or handed[-1])
    monkeypatch.setattr(search, "PARALLEL_MIN_WORK", 0)  # trees in two processes, into shared memory
    plans = {}
    for name, beside in (("here", False), ("child", True)):
        monkeypatch.setattr(coordinate, "warm_beside_build", lambda *a, b=beside: b)
        plans[name] = plan_mission(sc)
        assert forked._reserved == []  # released once the trees are made
    assert received == [1]  # the child's network was used, not a rebuild here
    n_trees = len(sc.vehicles) + len({c[2] for c in coordinate.replica_columns(sc)})
    assert [n for n, _ in reserved] == [int(search.RESERVED_VERTICES_PER_LINE2 * 120 ** 2) * n_trees * 8]
    memory = np.frombuffer(reserved[0][1], np.uint8)
    # and the trees' distances were taken from the memory reserved during the build
    assert any(np.shares_memory(a, memory) for a in handed)
    a, b = plans["here"], plans["child"]
    assert a.mission_time_s == b.mission_time_s and a.timings_s.keys() == b.timings_s.keys()
    assert a.networks[0].stats["vertices"] == b.networks[0].stats["vertices"]
    for va, vb in zip(a.vehicles, b.vehicles, strict=True):
        assert (va.vehicle_id, va.target_id, va.via_vertex) == (vb.vehicle_id, vb.target_id, vb.via_vertex)
        assert np.array_equal(va.vertices, vb.vertices)
        assert np.array_equal(va.trajectory.x, vb.trajectory.x) and va.speed_mps == vb.speed_mps


def test_warm_beside_build_predicts_from_lines_and_trees(monkeypatch):
    from gcs_planner import search, sssp

    monkeypatch.setattr(sssp, "enabled", lambda: True)
    monkeypatch.setattr(search, "COMPILED_MIN_WORK", 10_000_000)
    import gcs_planner.forked as forked

    monkeypatch.setattr(forked, "usable", lambda: True)
    assert search.warm_beside_build(1000, 24) and search.warm_beside_build(1000, 8)  # fleet12: 1.4 M x 24
    assert not search.warm_beside_build(300, 8)  # fig6: 137 k vertices x 8 trees, scipy's search
    monkeypatch.setattr(sssp, "enabled", lambda: False)
    assert not search.warm_beside_build(1000, 24)


def test_no_reserve_beside_a_build_above_its_cap(monkeypatch):
    """The trees' memory is reserved beside the build up to RESERVE_BESIDE_BUILD_MAX_BYTES, not beyond (a
    reserve that large would add its pages to the build's own peak)."""
    from gcs_planner import forked, search, sssp

    monkeypatch.setattr(sssp, "warm", lambda: True)
    asked = []
    monkeypatch.setattr(forked, "reserve", lambda n: asked.append(n) or True)
    monkeypatch.setattr(sssp, "kernels", lambda *names: None)  # no compiled readers: full rows whatever the size
    per_tree = int(search.RESERVED_VERTICES_PER_LINE2 * 1000 ** 2) * 8
    search.while_the_network_is_built(1000, 48)  # fleet24: 48 trees over 1000 lines, 0.58 GB
    assert asked == [per_tree * 48] and per_tree * 48 <= search.RESERVE_BESIDE_BUILD_MAX_BYTES
    asked.clear()
    search.while_the_network_is_built(2000, 48)  # its 2000-line fallback: 2.3 GB
    assert asked == []
    monkeypatch.setattr(search, "RESERVE_BESIDE_BUILD_MAX_BYTES", 4 * per_tree * 48)
    search.while_the_network_is_built(2000, 48)
    assert asked == [4 * per_tree * 48]
    # with every compiled loop there, trees whose full rows take KEPT_MIN_BYTES keep their kept vertices' rows
    # (and block bounds) only: that is what is reserved
    monkeypatch.setattr(sssp, "kernels", lambda *names: object())
    asked.clear()
    search.while_the_network_is_built(1000, 48)
    assert asked == [per_tree * 48]  # below KEPT_MIN_BYTES: full rows still
    search.while_the_network_is_built(2000, 48)
    kept_bytes = 4 * per_tree // 8 * 48 * (search.KEPT_SHARE * 8 + 8 / search.KEPT_BLOCK)
    assert 4 * per_tree * 48 >= search.KEPT_MIN_BYTES and asked[1:] == [int(kept_bytes)]


@pytest.mark.parametrize("one_contraction", [False, True])
def test_compiled_trees_in_a_pool_equal_serial(small_trees, monkeypatch, one_contraction):
    """The compiled search's two-worker pool (with the parent warming numba meanwhile) gives the serial
    trees, with a contraction per worker and with one made here for both workers, direction by
    direction (search._one_contraction_at_a_time, for very large trees)."""
    from gcs_planner import search, sssp

    sc, net, _ = small_trees
    if not sssp.warm_all():
        pytest.skip("no compiled search here (numba missing or switched off)")
    monkeypatch.setattr(search, "COMPILED_MIN_WORK", 0)
    one = shortest_path_trees(net, ["a", "b"], ["t1#0", "t2#0"], workers=1, contract=True)
    made_here = []
    contract_here = search._contract_here
    monkeypatch.setattr(search, "_contract_here",
                        lambda job, which: made_here.append(which) or contract_here(job, which))
    monkeypatch.setattr(search, "ONE_CONTRACTION_MIN_BYTES", 0 if one_contraction else 1 << 62)
    two = shortest_path_trees(net, ["a", "b"], ["t1#0", "t2#0"], workers=2, contract=True)
    assert made_here == (["fwd", "rev"] if one_contraction else [])  # else each worker made its own
    assert one.derived is not None and two.derived is not None  # the compiled search's walked trees
    for name in ("fwd_dist", "rev_dist"):
        assert np.array_equal(getattr(one, name), getattr(two, name)), name


def _fit_tuple(*args, **kw):
    fit = _fit_vehicle(*args, **kw)
    assert not isinstance(fit, Conflict), fit
    return fit.via, fit.vertices, fit.points, fit.airspeed, fit.tried


def test_threads_planning_different_networks_get_their_own_trees(small_trees):
    """The trees once went through a module dict, and two threads got each other's trees."""
    import threading

    sc, net_a, tr_a = small_trees
    net_b = build_network(sc, sc.vehicles[0].type, np.random.default_rng(11))
    tr_b = shortest_path_trees(net_b, ["a", "b"], ["t1#0", "t2#0"])
    assert net_a.n_vertices != net_b.n_vertices
    wrong, errors = [], []

    def run(net, ref):
        for _ in range(20):
            try:
                got = shortest_path_trees(net, ["a", "b"], ["t1#0", "t2#0"])
                if not (np.array_equal(got.fwd_dist, ref.fwd_dist) and np.array_equal(got.rev_pred, ref.rev_pred)):
                    wrong.append(1)
            except Exception as e:  # noqa: BLE001 - an exception is a failure too
                errors.append(e)

    ths = [threading.Thread(target=run, args=a) for a in ((net_a, tr_a), (net_b, tr_b)) * 2]
    for t in ths:
        t.start()
    for t in ths:
        t.join()
    assert not errors and not wrong, (len(wrong), errors[:1])


def test_prolongation_picks_the_closest_viable_candidate(small_trees):
    sc, net, tr = small_trees
    vt = sc.vehicles[0].type
    L0 = tr.length("a", "t1#0")
    t_req = L0 * 1.03 / vt.speed_mps  # ask for 3 % more time than the shortest path needs
    p, verts, pts, v, tried = _fit_tuple(sc, tr, "a", "t1#0", t_req, vt, [], np.array(sc.target("t1").xy))
    lp = tr.fwd_dist[0] + tr.rev_dist[tr.sink_index("t1#0")]
    goal = t_req * vt.speed_mps
    lo, hi = t_req * vt.min_speed_mps * 1.002, t_req * vt.max_speed_mps * 0.998
    ok = (lp >= lo) & (lp <= hi)
    assert tried == 1
    assert abs(lp[p] - goal) == pytest.approx(np.abs(lp[ok] - goal).min())
    assert pts["s"][-1] == pytest.approx(lp[p], rel=1e-9)
    assert v == pytest.approx(pts["s"][-1] / t_req)


def test_safety_check_catches_conflict_and_passes_near_miss():
    t = np.arange(0, 60, 0.5)
    a = np.column_stack([100.0 * t, np.zeros_like(t)])
    crossing = np.column_stack([3000.0 + np.zeros_like(t), -3000.0 + 100.0 * t])  # meets a at t = 30 s
    d, k = closest_approach(a, crossing)
    assert d < 1.0 and k in (59, 60)
    parallel = a + np.array([0.0, 351.0])
    d, _ = closest_approach(a, parallel)
    assert d == pytest.approx(351.0)
    assert d >= 350.0
    # between samples: two vehicles passing head-on at 200 m/s closing speed, closest mid-step
    b = np.column_stack([6025.0 - 100.0 * t, np.full_like(t, 10.0)])
    d, _ = closest_approach(a, b)
    assert d == pytest.approx(10.0, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 150), st.lists(st.integers(1, 150), min_size=1, max_size=5),
       st.floats(0.0, 3000.0))
def test_chunk_box_bounds_never_exceed_the_closest_approach(seed, na, nbs, spread):
    """The planner skips the exact closest approach of a candidate to a fixed vehicle where the chunk boxes'
    bound (separation.approach_lower_bounds) already keeps them apart: the bound must never be above the
    exact value, for tracks of any lengths (the common prefix counts), crossing or apart, fast or slow."""
    from gcs_planner.separation import approach_lower_bounds, chunk_boxes, stack_boxes

    rng = np.random.default_rng(seed)

    def track(n):
        return np.cumsum(rng.normal(0.0, 50.0, (n, 2)), axis=0) + rng.uniform(-spread, spread, 2)

    a, bs = track(na), [track(n) for n in nbs]
    bounds = approach_lower_bounds(chunk_boxes(a), stack_boxes([chunk_boxes(b) for b in bs]))
    for b, bound in zip(bs, bounds, strict=True):
        d, _ = closest_approach(a, b)
        assert bound <= d + 1e-9, (bound, d)


def test_chunk_box_bound_holds_for_a_closest_approach_inside_the_step_between_two_chunks():
    """Head-on at 100 m per sample each, 10 m apart sideways, meeting between samples 31 and 32: the step
    that joins the first chunk to the second. Its chunk boxes must both hold it, or the bound misses it."""
    from gcs_planner.separation import BOX_SAMPLES, approach_lower_bounds, chunk_boxes, stack_boxes

    assert BOX_SAMPLES == 32
    k = np.arange(60.0)
    a = np.column_stack([100.0 * k, np.zeros_like(k)])
    b = np.column_stack([6350.0 - 100.0 * k, np.full_like(k, 10.0)])
    d, i = closest_approach(a, b)
    assert d == pytest.approx(10.0) and i == 31
    bound = approach_lower_bounds(chunk_boxes(a), stack_boxes([chunk_boxes(b)]))[0]
    assert bound <= d + 1e-9


@pytest.mark.parametrize("name", ["fig10", "sitl3seq"])
def test_plans_with_the_chunk_box_bound_equal_the_plans_measuring_every_pair(name, monkeypatch):
    """Speed must not change answers: with the bound off (every candidate measured against every fixed
    vehicle) a six-aircraft and a sequential mission give the same plans, and the bound did skip pairs."""
    from gcs_planner import load_scenario

    from .conftest import MISSIONS

    sc = load_scenario(next(p for p in MISSIONS if p.stem == name))
    plans, exact = {}, {}
    for label, margin in (("bound", coordinate.BOUND_MARGIN_M), ("every pair", float("inf"))):
        calls = []
        monkeypatch.setattr(coordinate, "BOUND_MARGIN_M", margin)
        monkeypatch.setattr(coordinate, "closest_approach", lambda *a, _c=calls: _c.append(1) or closest_approach(*a))
        plans[label], exact[label] = plan_mission(sc), len(calls)
    assert exact["bound"] < exact["every pair"], exact
    a, b = plans["bound"], plans["every pair"]
    assert a.mission_time_s == b.mission_time_s and a.min_separation_m == b.min_separation_m
    for va, vb in zip(a.vehicles, b.vehicles, strict=True):
        assert (va.vehicle_id, va.target_id, va.via_vertex) == (vb.vehicle_id, vb.target_id, vb.via_vertex)
        assert np.array_equal(va.trajectory.x, vb.trajectory.x)


def test_safety_check_in_the_planner_rejects_a_crafted_conflict(small_trees):
    sc, net, tr = small_trees
    vt = sc.vehicles[0].type
    L0 = tr.length("a", "t1#0")
    t_req = L0 / vt.speed_mps
    p, verts, pts, v, _ = _fit_tuple(sc, tr, "a", "t1#0", t_req, vt, [], np.array(sc.target("t1").xy))
    from gcs_planner.trajectory import make_trajectory

    # a fixed vehicle that sits on the chosen path exactly when our vehicle passes there, late in the flight
    ghost = make_trajectory(pts, v).sample()
    k = len(ghost)
    window = (np.arange(k) > 0.6 * k) & (np.arange(k) < 0.7 * k)
    ghost[~window] = 1e7
    p2, _, pts2, v2, tried = _fit_tuple(sc, tr, "a", "t1#0", t_req, vt,
                                          [_Fixed("ghost", ghost, np.array([1e9, 1e9]))],
                                          np.array(sc.target("t1").xy))
    assert p2 != p and tried > 1
    d, _ = closest_approach(make_trajectory(pts2, v2).sample(), ghost)
    assert d >= sc.mission.safety_distance_m


def test_shared_target_exemption_only_near_the_point():
    t = np.arange(0, 20, 0.5)
    tgt = np.array([1000.0, 0.0])
    a = np.column_stack([100.0 * t - 1000.0 + 1000.0, np.zeros_like(t)])
    ex = shared_target_exemption(a, a, tgt, tgt, 350.0)
    near = np.hypot(a[:, 0] - 1000.0, a[:, 1]) < 350.0
    assert np.array_equal(ex, near)
    assert shared_target_exemption(a, a, tgt, tgt + 5.0, 350.0) is None


def test_fig5_style_delays_tight_and_loose():
    # shortest times 100, 104, 130 s; delays 10 s and 10 s
    order, tight = sequential_times([104.0, 130.0, 100.0], (10.0, 10.0), "tight")
    assert order == [2, 0, 1]
    assert tight == [110.0, 120.0, 130.0]
    _, loose = sequential_times([104.0, 130.0, 100.0], (10.0, 10.0), "loose")
    assert loose == [100.0, 110.0, 130.0]
    _, loose2 = sequential_times([100.0, 101.0, 102.0], (40.0, 40.0), "loose")
    assert loose2 == [100.0, 140.0, 180.0]


@pytest.fixture(scope="module")
def plans():
    return {p.stem: plan_mission(load_scenario(p)) for p in MISSIONS}


@pytest.mark.parametrize("name", [p.stem for p in MISSIONS])
def test_every_mission_plans(plans, name):
    plan = plans[name]
    sc = plan.scenario
    assert plan.min_separation_m >= sc.mission.safety_distance_m
    for vp in plan.vehicles:
        vt = sc.vehicle(vp.vehicle_id).type
        assert vt.min_speed_mps <= vp.speed_mps <= vt.max_speed_mps
        assert vp.trajectory.s[-1] == pytest.approx(vp.length_m)
        tgt = sc.target(vp.target_id)
        assert np.hypot(vp.trajectory.x[-1] - tgt.xy[0], vp.trajectory.y[-1] - tgt.xy[1]) < 1e-6
        assert np.hypot(vp.trajectory.x[0] - sc.vehicle(vp.vehicle_id).xy[0],
                        vp.trajectory.y[0] - sc.vehicle(vp.vehicle_id).xy[1]) < 1e-6
    if plan.arrival == "simultaneous":
        arr = [v.arrival_clock_s for v in plan.vehicles]
        assert max(arr) - min(arr) < 1e-6
        assert sum(v.critical for v in plan.vehicles) == 1
        # each replica (target, approach) exactly once
        assert len({(v.target_id, v.approach_index) for v in plan.vehicles}) == len(plan.vehicles)
    else:
        arr = sorted(v.arrival_clock_s for v in plan.vehicles)
        gaps = np.diff(arr)
        for g, d in zip(gaps, sc.mission.delays_s):
            if sc.mission.delay_mode == "tight":
                assert g == pytest.approx(d, abs=1e-6)
            else:
                assert g >= d - 1e-6


def test_deviation_figures(plans):
    # the paper's layouts at default settings (the sitl* missions and fig8q, fig8 at a quarter scale, are small
    # 120-line networks for SITL)
    for name, plan in ((n, p) for n, p in plans.items() if n.startswith("fig") and n[3:].isdigit()):
        dev = max(abs(v.deviation_m) / v.goal_length_m for v in plan.vehicles)
        if plan.arrival == "sequential":
            assert max(abs(v.deviation_m) for v in plan.vehicles) <= 3.0, name
        else:
            # the targets at default settings: 0.05 % with up to 4 vehicles, 0.5 % with 6
            # (the paper: 0.1 % / 1.9 %); the figures per mission are in docs/results.md
            assert dev <= (0.0005 if len(plan.vehicles) <= 4 else 0.005), name


def _write(tmp_path, doc, name="s.geojson"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def test_plan_cli_writes_summary_and_is_deterministic(tmp_path, capsys):
    scen = ROOT / "missions" / "fig8.geojson"
    assert main(["plan", str(scen), "--out", str(tmp_path / "a"), "--no-plots"]) == 0
    assert main(["plan", str(scen), "--out", str(tmp_path / "b"), "--no-plots", "--quiet"]) == 0
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    for k in ("mission_time_s", "arrival", "vehicles", "min_separation_m", "network", "attempts"):
        assert k in s
    assert "timings_s" not in s  # timings are kept apart, so that summary.json is byte-identical
    t = json.loads((tmp_path / "a" / "timings.json").read_text())["timings_s"]
    assert set(t) >= {"network", "search", "assign", "coordinate", "export", "verify", "total"}
    assert set(s["network"]) >= {"lines", "vertices", "edges"}
    for v in s["vehicles"].values():
        assert set(v) >= {"target", "length_m", "speed_mps", "arrival_time_s"}
    files_a = sorted(f.name for f in (tmp_path / "a").iterdir())
    assert files_a == sorted(f.name for f in (tmp_path / "b").iterdir())
    assert "manifest.json" in files_a and "timings.json" in files_a
    for f in files_a:
        if f != "timings.json":
            assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    out = capsys.readouterr().out
    assert "mission time" in out


def test_seed_and_lines_options(tmp_path):
    scen = ROOT / "missions" / "fig8.geojson"
    assert main(["plan", str(scen), "--out", str(tmp_path / "c"), "--no-plots", "--seed", "7", "--lines", "200"]) == 0
    s = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert s["seed"] == 7 and s["network"]["per_vehicle_type"][0]["line_kinds"]["random"] == 200


def test_infeasible_safety_distance_exit_3(tmp_path, capsys):
    d = small_doc()
    d["mission"]["safety_distance_m"] = 6000
    d["mission"]["network"]["lines"] = 60
    p = _write(tmp_path, d)
    assert main(["plan", str(p), "--out", str(tmp_path / "o"), "--no-plots"]) == 3
    err = capsys.readouterr().err
    assert "safety_distance_m" in err and "attempt" in err
    assert not (tmp_path / "o").exists()


def test_cut_off_target_exit_3_names_it(tmp_path, capsys):
    d = small_doc()
    # a ring-shaped obstacle whose 400 m hole holds target t2: nothing can turn into it
    lon, lat = 8.47, 47.37
    outer = [[lon - 0.02, lat - 0.013], [lon + 0.02, lat - 0.013], [lon + 0.02, lat + 0.013],
             [lon - 0.02, lat + 0.013], [lon - 0.02, lat - 0.013]]
    hole = [[lon - 0.003, lat - 0.002], [lon - 0.003, lat + 0.002], [lon + 0.003, lat + 0.002],
            [lon + 0.003, lat - 0.002], [lon - 0.003, lat - 0.002]]
    d["features"].append({"type": "Feature", "properties": {"kind": "obstacle"},
                          "geometry": {"type": "Polygon", "coordinates": [outer, hole]}})
    d["mission"]["network"]["lines"] = 40
    p = _write(tmp_path, d)
    assert main(["plan", str(p), "--out", str(tmp_path / "o"), "--no-plots"]) == 3
    err = capsys.readouterr().err
    assert "t2" in err and "reached by no vehicle" in err


def test_heterogeneous_fleet_plans(tmp_path):
    d = small_doc()
    d["features"][2]["properties"]["speed_mps"] = 45
    plan = plan_mission(parse_scenario(d))
    assert len(plan.networks) == 2
    b = plan.vehicle("b")
    assert 45 * 0.9 <= b.speed_mps <= 45 * 1.1
    assert abs(plan.vehicle("a").arrival_time_s - b.arrival_time_s) < 1e-6


@pytest.mark.parametrize("seed", range(30))
def test_candidate_order_with_a_limit_is_the_start_of_the_full_order(seed):
    """The partial ordering (only vertices near the goal sorted) gives exactly the first
    ``limit`` candidates of the full one, duplicates and lengths on the 1e-6 rounding edge included."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3000, 20000))
    base = rng.uniform(900.0, 1100.0, n // 4)
    lp = np.concatenate([base, base, base + rng.choice([0.0, 4.9e-7, 5.1e-7, -5e-7, 1e-6], len(base)),
                         rng.uniform(800.0, 1200.0, n - 3 * len(base))])
    lp[rng.random(len(lp)) < 0.05] = np.inf
    rng.shuffle(lp)
    goal, lo, hi = float(rng.uniform(950, 1050)), 930.0, 1080.0
    full = candidate_order(lp, goal, lo, hi)
    for limit in (1, 7, 50, 150):
        got = candidate_order(lp, goal, lo, hi, limit=limit)
        assert np.array_equal(got, full[:limit]), limit
    assert len(candidate_order(lp, goal, 1e5, 2e5, limit=5)) == 0


def test_assignment_uses_scipys_own_lsap_without_importing_scipy_optimize(tmp_path):
    """assign.py loads scipy's compiled linear_sum_assignment directly (scipy.optimize's import costs
    0.15-0.3 s of CLI start-up): the very answers of the public function, and a still-air plan in a
    fresh process never imports scipy.optimize."""
    import subprocess
    import sys

    from scipy.optimize import linear_sum_assignment as public

    from gcs_planner import assign

    rng = np.random.default_rng(5)
    for n, m in ((1, 1), (3, 7), (12, 30), (24, 24)):
        c = rng.random((n, m)) * 1000.0
        c[rng.random((n, m)) < 0.3] = np.inf
        c[np.arange(n), rng.permutation(m)[:n]] = 1.0  # a feasible assignment exists
        got, want = assign.linear_sum_assignment(c), public(c)
        assert all(np.array_equal(a, b) for a, b in zip(got, want))
    (tmp_path / "s.geojson").write_text(json.dumps(small_doc()))
    code = ("import sys; from gcs_planner.cli import main; "
            f"rc = main(['plan', {str(tmp_path / 's.geojson')!r}, '--out', {str(tmp_path / 'out')!r}, '--no-plots', "
            "'-q']); print(rc, 'scipy.optimize' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.stdout.split() == ["0", "False"], r.stderr


def test_candidates_checked_in_batches_give_the_plan_checked_one_by_one(monkeypatch):
    """fig6 (150 candidates of one vehicle rejected, then a reordering): sampling the candidates' curves a
    batch at a time (coordinate.CANDIDATE_BATCHES) changes nothing, record for record."""
    sc = load_scenario(ROOT / "missions" / "fig6.geojson")
    plans = {}
    for name, batches in (("one by one", (1,)), ("batched", coordinate.CANDIDATE_BATCHES)):
        monkeypatch.setattr(coordinate, "CANDIDATE_BATCHES", batches)
        plans[name] = plan_mission(sc)
    a, b = plans["one by one"], plans["batched"]
    assert a.attempts == b.attempts  # every candidate count and rejection reason
    assert sum(a.attempts[0]["candidates_tried"].values()) > 10
    for va, vb in zip(a.vehicles, b.vehicles, strict=True):
        assert va.via_vertex == vb.via_vertex and np.array_equal(va.trajectory.x, vb.trajectory.x)
        assert np.array_equal(va.trajectory.y, vb.trajectory.y) and va.speed_mps == vb.speed_mps


def test_a_candidate_path_that_fails_fails_only_when_its_turn_comes(small_trees):
    from types import SimpleNamespace

    sc, net, tr = small_trees
    path_via = tr.path_via
    j = tr.sink_index("t1#0")
    cands = np.nonzero(np.isfinite(tr.fwd_dist[0] + tr.rev_dist[j]))[0][:6]
    bad = int(cands[3])

    def failing(vid, key, p):
        if p == bad:
            raise RuntimeError("predecessor cycle")
        return path_via(vid, key, p)

    seen = []
    with pytest.raises(RuntimeError, match="cycle"):
        for n, _p, _verts in coordinate._candidate_paths(SimpleNamespace(path_via=failing, net=net), "a", "t1#0",
                                                           cands):
            seen.append(n)
    assert seen == [0, 1, 2]  # the three before it, each once, in order


def test_orders_tried_again_reuse_candidates_and_tracks_and_give_the_same_plan(monkeypatch):
    """fig6 needs a second order (uav2 promoted): _try_orders's memo hands the second order each vehicle's
    candidates, tracks and closest approaches from the first. The plan and every attempt's record are those
    made without it, and the second order builds fewer candidate paths."""
    sc = load_scenario(ROOT / "missions" / "fig6.geojson")
    real_fit, real_points = coordinate._fit_vehicle, coordinate.path_points
    built = []

    def counted(*a, **k):
        built.append(1)
        return real_points(*a, **k)

    monkeypatch.setattr(coordinate, "path_points", counted)
    with_memo = plan_mission(sc)
    n_memo = len(built)
    built.clear()
    monkeypatch.setattr(coordinate, "_fit_vehicle", lambda *a, **k: real_fit(*(a[:9] if len(a) > 9 else a),
                                                                             **{**k, "memo": None}))
    without = plan_mission(sc)
    n_plain = len(built)
    assert with_memo.attempts[0]["reorders"] == without.attempts[0]["reorders"] == ["uav2"]
    assert with_memo.attempts == without.attempts
    for va, vb in zip(with_memo.vehicles, without.vehicles, strict=True):
        assert va.via_vertex == vb.via_vertex and np.array_equal(va.trajectory.x, vb.trajectory.x)
        assert np.array_equal(va.trajectory.y, vb.trajectory.y) and va.speed_mps == vb.speed_mps
    assert n_memo < n_plain, (n_memo, n_plain)


def test_freed_memory_given_back_between_networks_only(monkeypatch):
    """Before each fallback network (never before the first) the allocator's freed memory is given back."""
    import gcs_planner.forked as forked
    from gcs_planner.errors import InfeasibleError

    calls = []
    monkeypatch.setattr(forked, "give_back_freed_memory", lambda: calls.append(1) or True)
    d = small_doc()
    d["mission"]["safety_distance_m"] = 50_000  # no two paths are ever that far apart here
    d["mission"]["network"] = {"lines": 40, "seed": 1}
    sc = parse_scenario(d)
    with pytest.raises(InfeasibleError) as e:
        plan_mission(sc)
    networks = len({(a["seed"], a["lines"]) for a in e.value.attempts})
    assert networks == len(coordinate.attempt_schedule(1, 40)) and calls == [1] * (networks - 1)
    calls.clear()
    with pytest.raises(InfeasibleError):
        plan_mission(sc, fallback=False)
    assert calls == []


def test_give_back_freed_memory_calls_the_allocator(monkeypatch):
    """glibc's malloc_trim where there is one; False, not an error, where the C library has none."""
    import ctypes
    import platform

    import gcs_planner.forked as forked

    if platform.libc_ver()[0] == "glibc":
        held = [np.ones(100_000) for _ in range(200)]  # 0.8 MB each: from the heap, not mmap
        del held
        assert forked.give_back_freed_memory() is True  # malloc_trim: some memory was given back

    class NoTrim:
        def __init__(self, *a):
            pass

    monkeypatch.setattr(ctypes, "CDLL", NoTrim)
    assert forked.give_back_freed_memory() is False


@pytest.mark.parametrize("seed", range(60))
def test_usable_pairs_are_the_pairs_of_some_full_matching(seed):
    """usable_pairs against every injective assignment of the rows, square and with spare columns."""
    rng = np.random.default_rng(7100 + seed)
    n = int(rng.integers(1, 6))
    m = n + int(rng.integers(0, 3))
    ok = rng.random((n, m)) < rng.uniform(0.2, 0.8)
    want = np.zeros((n, m), bool)
    for p in itertools.permutations(range(m), n):
        if all(ok[i, p[i]] for i in range(n)):
            want[np.arange(n), list(p)] = True
    if not want.any():
        with pytest.raises(ValueError, match="no column"):
            usable_pairs(ok)
        return
    got = usable_pairs(ok)
    assert np.array_equal(got, want), (ok.astype(int), got.astype(int), want.astype(int))
