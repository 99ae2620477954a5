"""The numba paths (sssp.py's bucketed search, _kernels.py's per-tree passes) give bitwise what
scipy's Dijkstra and the numpy passes give, so switching them on cannot change a plan."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from gcs_planner import contraction, search, sssp
from gcs_planner.arrays import read_only
from gcs_planner.network import build_network
from gcs_planner.scenario import parse_scenario

from .conftest import small_doc

pytestmark = pytest.mark.skipif(not sssp.enabled(), reason="numba is not installed")


def _random_graph(rng, n: int, m: int, weights: str) -> sp.csr_array:
    u, v = rng.integers(0, n, m), rng.integers(0, n, m)
    if weights == "tiny":  # the 1e-9 floor of coincident vertices, equal weights (ties), a few long edges
        w = rng.choice([1e-9, 0.5, 1.0, 1.0, 3.0, 5000.0], m)
    elif weights == "long":  # one edge far longer than the rest: the bucket slots must span it
        w = rng.random(m) + 1e-9
        w[0] = 1e6
    else:
        w = rng.random(m) * 800 + 1e-9
    g = sp.csr_array((w, (u, v)), shape=(n, n))
    g.sum_duplicates()
    g.data = np.maximum(g.data, 1e-9)
    return g


@pytest.mark.parametrize("weights", ["tiny", "long", "uniform"])
def test_bucketed_search_gives_scipys_distances_bit_for_bit(weights):
    assert sssp.warm_all() and sssp.kernels() is not None  # distances() uses the compiled search once loaded
    rng = np.random.default_rng({"tiny": 1, "long": 2, "uniform": 3}[weights])
    for _ in range(40):
        n = int(rng.integers(1, 600))
        g = _random_graph(rng, n, int(rng.integers(0, 4 * n)), weights)
        src = [int(s) for s in rng.integers(0, n, 3)]
        got = sssp.distances(g, src)
        ref = np.atleast_2d(dijkstra(g, directed=True, indices=src))
        assert np.array_equal(got, ref)  # inf where unreachable, every finite distance identical


def test_fewer_trees_are_contracted_where_the_compiled_search_runs(monkeypatch):
    """A direction is contracted from CONTRACT_MIN_TREES trees, or from CONTRACT_MIN_TREES_COMPILED where
    the compiled search will run (vertices x all trees from COMPILED_MIN_WORK, numba there)."""
    monkeypatch.setattr(sssp, "enabled", lambda: True)
    four = {"fwd": 4, "rev": 4}
    assert search._contracted(1_354_234, four, None) == {"fwd": True, "rev": True}  # 4 aircraft, 1000 lines
    assert search._contracted(137_000, four, None) == {"fwd": False, "rev": False}  # fig6: scipy's search
    assert search._contracted(1_730_282, {"fwd": 3, "rev": 4}, None) == {"fwd": False, "rev": True}
    assert search._contracted(1_354_234, {"fwd": 3, "rev": 4}, None) == {"fwd": False, "rev": False}  # 9.5 M
    assert search._contracted(60_000, {"fwd": 8, "rev": 1}, None) == {"fwd": True, "rev": False}
    assert search._contracted(1_354_234, four, False) == {"fwd": False, "rev": False}
    monkeypatch.setattr(sssp, "enabled", lambda: False)  # without numba: numpy's contraction, from 8 trees
    assert search._contracted(1_354_234, four, None) == {"fwd": False, "rev": False}
    assert search._contracted(1_354_234, {"fwd": 8, "rev": 8}, None) == {"fwd": True, "rev": True}


def test_the_switch_gives_scipy(monkeypatch):
    monkeypatch.setenv(sssp.ENV_SWITCH, "scipy")
    assert not sssp.enabled() and not sssp.warm() and sssp.kernels() is None


def test_small_searches_do_not_load_numba():
    """A bundled mission's trees are far below COMPILED_MIN_WORK: planning it in a fresh process never
    imports numba (its start-up would cost more than it saves)."""
    import subprocess
    import sys

    from .conftest import ROOT

    code = ("import sys; import numpy as np; from gcs_planner import load_scenario, plan_mission; "
            "from gcs_planner.network import build_network; from gcs_planner.search import shortest_path_trees; "
            f"sc = load_scenario({str(ROOT / 'missions' / 'fig6.geojson')!r}); plan_mission(sc); "
            "net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(1), n_lines=120); "
            "shortest_path_trees(net, sorted(net.release_vertex), sorted(net.target_vertex), contract=True); "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"  # not even for a contracted search of that size


def _net(seed: int, lines: int, wind: bool):
    d = small_doc()
    d["mission"]["network"] = {"lines": lines, "seed": seed}
    if wind:
        d["mission"]["wind"] = {"from_deg": 250, "speed_mps": 6}
    sc = parse_scenario(d)
    return build_network(sc, sc.vehicles[0].type, np.random.default_rng(seed), n_lines=lines)


@pytest.mark.parametrize("seed,lines,wind", [(1, 80, False), (2, 200, False), (3, 150, True)])
def test_compiled_tree_passes_equal_the_numpy_ones(seed, lines, wind, monkeypatch):
    """Contracted trees (distances, predecessors, straight-run tables) with the compiled loops and with
    numpy, in both directions, are identical arrays."""
    net = _net(seed, lines, wind)
    vids, keys = sorted(net.release_vertex), sorted(net.target_vertex)
    assert sssp.warm_all()
    fast = search.shortest_path_trees(net, vids, keys, workers=1, contract=True)
    assert sssp.kernels() is not None
    monkeypatch.setattr(sssp, "kernels", lambda *names: None)
    monkeypatch.setenv(sssp.ENV_SWITCH, "scipy")
    slow = search.shortest_path_trees(net, vids, keys, workers=1, contract=True)
    for name in ("fwd_dist", "rev_dist", "fwd_pred", "rev_pred", "fwd_run", "rev_run"):
        assert np.array_equal(getattr(fast, name), getattr(slow, name)), name


def _tables(c: contraction.Contraction) -> dict:
    out = {f: getattr(c, f) for f in c.__dataclass_fields__ if f not in ("graph", "graph_t", "inn")}
    out.update({f"graph.{a}": getattr(c.graph, a) for a in ("indptr", "indices", "data")})
    out["graph.shape"] = c.graph.shape
    return out


@pytest.mark.parametrize("seed,lines,wind", [(1, 80, False), (5, 200, False), (3, 150, True)])
def test_compiled_contraction_gives_the_numpy_tables(seed, lines, wind, monkeypatch):
    """_kernels.contract builds the same contracted graph and expansion tables as contraction.contract's
    numpy passes: every array equal with its dtype, in both directions, with sources kept anywhere on
    their runs (the start of a line, its middle, both ends of one straight edge)."""
    net = _net(seed, lines, wind)
    rg = net.reversed_graph()
    rng = np.random.default_rng(seed)
    for step, g, gt, roots in ((1, net.graph, rg, sorted(net.release_vertex.values())),
                               (-1, rg, net.graph, sorted(net.target_vertex.values()))):
        keep = roots + [0, net.n_vertices - 1] + [int(v) for v in rng.integers(0, net.n_vertices, 20)]
        assert sssp.warm_all()
        fast = _tables(contraction.contract(g, gt, net.vline, step, keep))
        with monkeypatch.context() as m:
            m.setattr(sssp, "kernels", lambda *names: None)
            slow = _tables(contraction.contract(g, gt, net.vline, step, keep))
        assert fast.keys() == slow.keys()
        assert len(slow["lev_bounds"]) > 3 and slow["n_groups"] > 0  # runs of several vertices, other in-edges
        for name, a in slow.items():
            b = fast[name]
            if isinstance(a, np.ndarray):
                assert a.dtype == b.dtype and np.array_equal(a, b), name
            else:
                assert a == b, name


def test_compiled_contraction_of_a_line_without_choices():
    """Edge cases of the compiled tables: a single line 0 -> 1 -> 2 -> 3 searched from 0 contracts to
    0 and 3 (the last vertex has no out-edge), with the straight lengths summed; nothing is kept but
    the source when every vertex continues the run."""
    g = sp.csr_array((np.array([1.0, 2.0, 4.0]), np.array([1, 2, 3]), np.array([0, 1, 2, 3, 3])), shape=(4, 4))
    gt = g.T.tocsr()
    assert sssp.warm_all()
    c = contraction.contract(g, gt, np.zeros(4, np.int64), 1, [0])
    assert c.kept.tolist() == [0, 3] and c.kept_id.tolist() == [0, -1, -1, 1]
    assert c.graph.toarray().tolist() == [[0.0, 7.0], [0.0, 0.0]]
    assert c.lev.tolist() == [1, 2] and c.lev_bounds.tolist() == [0, 1, 2] and c.n_groups == 0
    d = np.empty(4)
    contraction.expand_tree(c, np.array([0.0, 7.0]), 0, d, None)
    assert d.tolist() == [0.0, 1.0, 3.0, 7.0]


def test_compiled_predecessors_of_derived_trees_equal_the_numpy_ones(monkeypatch):
    net = _net(4, 120, False)
    rg = net.reversed_graph()
    roots = sorted(net.release_vertex.values())
    c = contraction.contract(net.graph, rg, net.vline, 1, roots)
    assert sssp.warm_all()
    dist, pred = contraction.trees(c, roots)
    same = search._same_line(net)["fwd"]
    runs = [search._runs(p, same, True) for p in pred]
    monkeypatch.setattr(sssp, "kernels", lambda *names: None)
    dist2, pred2 = contraction.trees(c, roots)
    assert np.array_equal(dist, dist2) and np.array_equal(pred, pred2)
    for p, r in zip(pred2, runs):
        assert np.array_equal(search._runs(p, same, True), r)


@pytest.mark.parametrize("mission,lines", [("fig7", 120), ("fig6", 200)])
def test_compiled_prolongation_matrix_equals_the_numpy_one(mission, lines, monkeypatch):
    """The assignment's tie-rule matrix from _kernels.closest (all pairs, block by block) is the numpy
    search's, entry for entry, including forbidden pairs and pairs without a path in the window."""
    from gcs_planner import coordinate
    from gcs_planner.scenario import load_scenario

    from .conftest import ROOT

    sc = load_scenario(ROOT / "missions" / f"{mission}.geojson")
    vt = sc.vehicle_types()[0]
    net = build_network(sc, vt, np.random.default_rng(sc.mission.seed), n_lines=lines)
    cols = coordinate.replica_columns(sc)
    trees = search.shortest_path_trees(net, [v.id for v in sc.vehicles], sorted({c[2] for c in cols}))
    trees_of = {v.id: trees for v in sc.vehicles}
    cost = np.array([[trees.length(v.id, c[2]) / v.type.speed_mps for c in cols] for v in sc.vehicles])
    assert sssp.warm_all()
    for q in (-1, -2, -3):
        tau = float(np.sort(cost[np.isfinite(cost)])[q])
        ok = cost <= tau
        ok[0, np.nonzero(ok[0])[0][:1]] = False  # a forbidden pair the search must leave out
        fast = coordinate.prolongation_matrix(sc, trees_of, cols, cost, tau, ok)
        with monkeypatch.context() as m:
            m.setattr(sssp, "kernels", lambda *names: None)
            slow = coordinate.prolongation_matrix(sc, trees_of, cols, cost, tau, ok)
        assert np.array_equal(fast, slow)


@pytest.mark.parametrize("sb", [1, 3, 32, 5000])
def test_compiled_closest_skips_only_blocks_without_a_better_vertex(sb):
    """_kernels.closest prunes blocks of ``sb`` vertices by their bounds; whatever the block size, each
    pair's vertex is the first of least |f + q - goal| over all vertices (ties between vertices, equal
    sums reached in other blocks, unreachable vertices, forbidden pairs and rows without a finite sum
    included)."""
    assert sssp.warm_all()
    from gcs_planner import _kernels as k

    rng = np.random.default_rng(sb)
    n = 9000
    fwd = np.round(rng.random((5, n)) * 200.0)  # coarse values: many equal sums, in several blocks
    rev = np.round(rng.random((4, n)) * 200.0)
    fwd[3] += 1e5 + 1e-3 * rng.random(n)  # values no float32 holds: the bounds rounded outwards
    goals_far = 1e5 + 150.0
    fwd[:, rng.choice(n, 3000, replace=False)] = np.inf
    rev[1, :] = np.inf  # a column reached from nowhere
    rev[2, 4000:] = np.inf
    for a in (fwd, rev):
        a.setflags(write=False)
    frows, crows = np.array([4, 0, 2, 3]), np.array([3, 1, 2, 0])
    goals = np.array([150.5, 10.0, 390.0, goals_far])
    allowed = np.ones((4, 4), bool)
    allowed[1, 2] = False
    lo_f, hi_f = (np.empty((5, -(-n // sb)), np.float32) for _ in range(2))
    lo_r, hi_r = (np.empty((4, -(-n // sb)), np.float32) for _ in range(2))
    for r in range(5):
        k.bounds(fwd[r], sb, lo_f[r], hi_f[r])
    for r in range(4):
        k.bounds(rev[r], sb, lo_r[r], hi_r[r])
    for x, lo, hi in ((fwd[3], lo_f[3], hi_f[3]), (rev[0], lo_r[0], hi_r[0])):  # outwards: a true bound
        pad = (-len(x)) % sb
        blocks = np.concatenate([x, np.full(pad, np.nan)]).reshape(-1, sb)
        assert (lo.astype(float) <= np.nanmin(blocks, axis=1)).all()
        assert (hi.astype(float) >= np.nanmax(blocks, axis=1)).all()
    got = np.full((4, 4), -1, np.intp)
    k.closest(fwd, frows, goals, rev, crows, allowed, got, lo_f, hi_f, lo_r, hi_r, sb)
    for a, fr in enumerate(frows):
        for b, cr in enumerate(crows):
            if not allowed[a, b]:
                assert got[a, b] == 0
                continue
            dev = np.abs(fwd[fr] + rev[cr] - goals[a])
            want = int(np.argmin(dev)) if np.isfinite(dev).any() else 0
            assert got[a, b] == want, (a, b)
    assert got[0, 1] == 0  # the unreachable column


def test_a_compiled_search_that_cannot_load_leaves_scipy(monkeypatch):
    """numba installed but unable to load the loops here (no cache location, a broken install): a
    warning, then scipy's Dijkstra and numpy for the rest of the process, never a failed plan."""
    import sys

    monkeypatch.setattr(sssp, "_failed", None)
    monkeypatch.setitem(sys.modules, "gcs_planner._kernels", None)  # its import now fails
    with pytest.warns(RuntimeWarning, match="compiled search is off"):
        assert not sssp.warm()
    assert not sssp.enabled() and sssp.kernels() is None and not sssp.warm()
    g = _random_graph(np.random.default_rng(5), 200, 600, "uniform")
    assert np.array_equal(sssp.distances(g, [0, 7]), dijkstra(g, directed=True, indices=[0, 7]))


@pytest.mark.parametrize("seed,lines,wind", [(5, 120, False), (6, 200, True)])
def test_compiled_walk_gives_the_paths_of_stored_trees(seed, lines, wind, monkeypatch):
    """Trees without stored predecessors (the compiled search's): the compiled walk finds every path's
    predecessors as it goes; the paths are those of the stored tables, and of the tables derived whole
    without the compiled loops, in both directions."""
    net = _net(seed, lines, wind)
    vids, keys = sorted(net.release_vertex), sorted(net.target_vertex)
    assert sssp.warm_all()
    stored = search.shortest_path_trees(net, vids, keys, workers=1, contract=True, derive_pred=False)
    walked = search.shortest_path_trees(net, vids, keys, workers=1, contract=True, derive_pred=True)
    assert walked.fwd_pred is None and walked.derived is not None
    rng = np.random.default_rng(seed)
    pairs = [(vid, key) for vid in vids for key in keys]
    seen = 0
    for vid, key in pairs:
        i, j = stored.source_index(vid), stored.sink_index(key)
        reach = np.nonzero(np.isfinite(stored.fwd_dist[i] + stored.rev_dist[j]))[0]
        for p in rng.choice(reach, min(30, len(reach)), replace=False):
            ref = stored.path_via(vid, key, int(p))
            assert np.array_equal(walked.path_via(vid, key, int(p)), ref), (vid, key, p)
            seen += len(ref)
    with monkeypatch.context() as m:  # the same trees' paths with the tables derived in numpy
        m.setattr(sssp, "kernels", lambda *names: None)
        vid, key = pairs[0]
        for p in np.nonzero(np.isfinite(stored.fwd_dist[0] + stored.rev_dist[0]))[0][::97]:
            assert np.array_equal(walked.path_via(vid, key, int(p)), stored.path_via(vid, key, int(p)))
    assert seen > 1000  # paths of many junctions were compared, not only trivial ones


def test_compiled_trees_store_no_predecessors_and_plan_the_same(monkeypatch):
    """Where the compiled search is used (forced here on a small mission), the trees keep distances only,
    and the plan is the one planned with scipy and stored predecessors over the same contracted graph."""
    from gcs_planner.coordinate import plan_mission
    from gcs_planner.scenario import load_scenario

    from .conftest import ROOT

    sc = load_scenario(ROOT / "missions" / "fig7.geojson")
    monkeypatch.setattr(search, "CONTRACT_MIN_TREES", 1)  # contracted both times (its sums differ in the last bit)
    with monkeypatch.context() as m:
        m.setenv(sssp.ENV_SWITCH, "scipy")
        ref = plan_mission(sc)
    monkeypatch.setattr(search, "COMPILED_MIN_WORK", 0)
    assert sssp.warm_all()
    net = ref.networks[0]
    trees = search.shortest_path_trees(net, [v.id for v in sc.vehicles], sorted(net.target_vertex), workers=1)
    assert trees.fwd_pred is None and trees.rev_run is None and trees.derived is not None
    got = plan_mission(sc)
    for a, b in zip(ref.vehicles, got.vehicles):
        assert (a.vehicle_id, a.target_id, a.critical) == (b.vehicle_id, b.target_id, b.critical)
        assert np.array_equal(a.trajectory.x, b.trajectory.x) and np.array_equal(a.trajectory.y, b.trajectory.y)
        assert a.via_vertex == b.via_vertex and np.array_equal(a.vertices, b.vertices)
        assert a.arrival_time_s == b.arrival_time_s
    assert ref.mission_time_s == got.mission_time_s


@pytest.mark.parametrize("limit", [1, 5, 40, None])
def test_compiled_candidate_window_orders_like_numpy(limit, monkeypatch):
    """The prolongation candidates picked by _kernels.window (no whole-network sum) are candidate_order's,
    in order, for windows narrow and wide."""
    from gcs_planner import coordinate

    net = _net(10, 150, False)
    vids, keys = sorted(net.release_vertex), sorted(net.target_vertex)
    trees = search.shortest_path_trees(net, vids, keys, workers=1)
    assert sssp.warm_all()
    lp = trees.fwd_dist[0] + trees.rev_dist[1]
    short = float(np.min(lp))
    for lo, hi in ((short, short * 1.02), (short * 1.05, short * 1.3), (short * 0.5, short * 3.0)):
        goal = 0.5 * (lo + hi)
        fast = coordinate._candidates(trees, 0, 1, goal, lo, hi, limit)
        ref = coordinate.candidate_order(lp, goal, lo, hi, limit=limit)
        assert len(ref) > 0 and np.array_equal(fast, ref), (lo, hi, limit)
    with monkeypatch.context() as m:
        m.setattr(sssp, "kernels", lambda *names: None)
        slow = coordinate._candidates(trees, 0, 1, goal, lo, hi, limit)
        assert np.array_equal(slow, ref)
    # once the tie rule has made the block bounds, the window skips the blocks without a member
    assert trees.made_bounds(coordinate.CLOSEST_BLOCK) is None
    trees.block_bounds(coordinate.CLOSEST_BLOCK)
    assert trees.made_bounds(coordinate.CLOSEST_BLOCK) is not None
    for lo, hi in ((short, short * 1.02), (short * 1.05, short * 1.3), (short * 0.5, short * 3.0)):
        goal = 0.5 * (lo + hi)
        pruned = coordinate._candidates(trees, 0, 1, goal, lo, hi, limit)
        assert np.array_equal(pruned, coordinate.candidate_order(lp, goal, lo, hi, limit=limit)), (lo, hi, limit)


@pytest.mark.parametrize("sb", [1, 3, 32, 5000])
def test_pruned_window_gives_the_full_windows_members(sb):
    """_kernels.window_pruned skips only blocks without a member: the same members, in order, as window(),
    for narrow and wide windows, rows with unreachable vertices and values no float32 holds."""
    from gcs_planner import _kernels as k

    assert sssp.warm_all()
    rng = np.random.default_rng(sb)
    n = 2000
    f = np.cumsum(rng.random(n) * 3.0) + rng.random(n) * 1e-3  # a row that grows along the vertices
    q = (np.cumsum(rng.random(n) * 3.0) + 1e-7)[::-1].copy()
    f[rng.integers(0, n, 40)] = np.inf
    f, q = read_only(f, np.float64), read_only(q, np.float64)
    (flo, fhi), (rlo, rhi) = (search._block_bounds(np.atleast_2d(r), sb) for r in (f, q))
    s = f + q
    fin = s[np.isfinite(s)]
    skipped = 0
    for lo, hi in ((fin.min(), fin.min() + 1.0), (np.median(fin) - 5, np.median(fin) + 5), (0.0, np.inf),
                   (fin.max() + 1, fin.max() + 2)):
        a_idx, a_val = np.empty(n, np.intp), np.empty(n)
        b_idx, b_val = np.empty(n, np.intp), np.empty(n)
        ma = k.window(f, q, lo, hi, a_idx, a_val)
        mb = k.window_pruned(f, q, flo[0], fhi[0], rlo[0], rhi[0], sb, lo, hi, b_idx, b_val)
        assert ma == mb and np.array_equal(a_idx[:ma], b_idx[:mb]) and np.array_equal(a_val[:ma], b_val[:mb])
        skipped += sum(1 for b in range(-(-n // sb)) if flo[0][b] + np.float64(rlo[0][b]) > hi)
    assert sb == 5000 or skipped > 0  # the narrow windows do skip blocks


@pytest.mark.parametrize("seed,lines,wind", [(5, 120, False), (6, 200, True)])
def test_kept_only_trees_read_as_the_full_ones(seed, lines, wind):
    """Trees that store only their kept vertices' distances give every vertex's distance, block bounds,
    shortest lengths, paths and prolongation candidates of the full rows, bit for bit, made in this
    process or by two forked workers."""
    from gcs_planner import coordinate

    assert sssp.warm_all()
    net = _net(seed, lines, wind)
    vids, keys = sorted(net.release_vertex), sorted(net.target_vertex)
    full = search.shortest_path_trees(net, vids, keys, workers=1, contract=True, derive_pred=True, kept=False)
    rng = np.random.default_rng(seed)
    for workers in (1, 2):
        kept = search.shortest_path_trees(net, vids, keys, workers=workers, kept=True)
        assert kept.kept_only and kept.fwd_dist is None and not full.kept_only
        assert kept.fwd_kept.shape[1] < net.n_vertices  # only the kept vertices' distances are stored
        for which in ("fwd", "rev"):
            assert np.array_equal(kept.rows(which), full.rows(which))
        for a, b in zip(kept.block_bounds(search.KEPT_BLOCK), full.block_bounds(search.KEPT_BLOCK), strict=True):
            assert np.array_equal(a, b)
        for i, vid in enumerate(vids):
            for j, key in enumerate(keys):
                assert kept.length(vid, key) == full.length(vid, key)
                lp = full.through(i, j)
                reach = np.flatnonzero(np.isfinite(lp))
                for p in rng.choice(reach, min(15, len(reach)), replace=False):
                    assert np.array_equal(kept.path_via(vid, key, int(p)), full.path_via(vid, key, int(p)))
                short = float(lp[reach].min())
                for lo, hi in ((short, short * 1.02), (short * 1.05, short * 1.3), (short * 0.5, short * 3.0)):
                    goal = 0.5 * (lo + hi)
                    for limit in (1, 40, 10_000):
                        got = coordinate._candidates(kept, i, j, goal, lo, hi, limit)
                        assert np.array_equal(got, coordinate._candidates(full, i, j, goal, lo, hi, limit))


def test_kept_rows_read_vertices_with_several_other_in_edges():
    """Vertex 2 (line 0: 0 -> 1 -> 2 -> 3) is contracted and reached by two transitions besides its straight
    in-edge (5 -> 2, 8 -> 2): the expansion tables' group of several edges gives the expanded trees'
    distance of every vertex, whole or block by block, in both directions."""
    assert sssp.warm_all()
    from gcs_planner import _kernels as k

    edges = {(0, 1): 1.0, (1, 2): 1.0, (2, 3): 1.0, (4, 5): 2.0, (5, 6): 2.0, (7, 8): 1.0, (8, 9): 1.0,
             (0, 5): 0.25, (0, 8): 0.5, (5, 2): 0.75, (8, 2): 0.25, (6, 7): 3.0}
    n = 10
    g = sp.csr_array((list(edges.values()), ([e[0] for e in edges], [e[1] for e in edges])), shape=(n, n))
    vline = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, 2])
    gt = g.T.tocsr()
    for graph, graph_t, step, roots in ((g, gt, 1, [0, 4]), (gt, g, -1, [3, 9])):
        c = contraction.contract(graph, graph_t, vline, step, roots)
        ex = contraction.expansion(c)
        dist, _ = contraction.trees(c, roots)
        if step == 1:
            assert c.kept_id[2] < 0 and np.diff(ex.g_start)[ex.group[2]] == 2  # the group of two edges
        for r in range(len(roots)):
            kd = read_only(dist[r][c.kept], np.float64)
            got = np.empty(n)
            k.values(kd, ex.tables, step, np.arange(n, dtype=np.int64), got)
            assert np.array_equal(got, dist[r])
            for sb in (1, 3):
                for s0 in range(0, n, sb):
                    buf = np.empty(min(sb, n - s0))
                    k.expand_block(kd, ex.tables, step, s0, s0 + len(buf), buf)
                    assert np.array_equal(buf, dist[r][s0:s0 + len(buf)])
    # via 8 -> 2, not 5 -> 2 (1.0)
    assert contraction.trees(contraction.contract(g, gt, vline, 1, [0]), [0])[0][0][2] == 0.75


def test_kept_only_trees_give_the_same_tie_rule_and_plan(monkeypatch):
    """A fleet planned with kept-only trees (forced on a small layout) has the full rows' tie-rule matrix,
    entry for entry at several thresholds, and the same plan."""
    from gcs_planner import coordinate
    from gcs_planner.coordinate import plan_mission

    from .conftest import ROOT

    monkeypatch.syspath_prepend(str(ROOT / "bench"))
    from scenarios import fleet_doc

    assert sssp.warm_all()
    sc = parse_scenario(fleet_doc(8, 250))
    net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(1), n_lines=250)
    cols = coordinate.replica_columns(sc)
    vids, keys = [v.id for v in sc.vehicles], sorted({c[2] for c in cols})
    full = search.shortest_path_trees(net, vids, keys, contract=True, derive_pred=True, kept=False)
    kept = search.shortest_path_trees(net, vids, keys, kept=True)
    cost = np.array([[full.length(v.id, c[2]) / v.type.speed_mps for c in cols] for v in sc.vehicles])
    for q in (-1, -3, -8):
        tau = float(np.sort(cost[np.isfinite(cost)])[q])
        ok = cost <= tau
        ok[0, np.flatnonzero(ok[0])[:1]] = False  # a forbidden pair
        a = coordinate.prolongation_matrix(sc, dict.fromkeys(vids, full), cols, cost, tau, ok)
        b = coordinate.prolongation_matrix(sc, dict.fromkeys(vids, kept), cols, cost, tau, ok)
        assert np.array_equal(a, b), q
    monkeypatch.setattr(search, "COMPILED_MIN_WORK", 0)
    monkeypatch.setattr(search, "KEPT_MIN_BYTES", 1 << 62)
    ref = plan_mission(sc)
    monkeypatch.setattr(search, "KEPT_MIN_BYTES", 0)
    seen = []
    real = search.shortest_path_trees
    monkeypatch.setattr(coordinate, "shortest_path_trees", lambda *a, **k: seen.append(real(*a, **k)) or seen[-1])
    got = plan_mission(sc)
    assert seen and all(t.kept_only for t in seen)
    assert got.mission_time_s == ref.mission_time_s
    for a, b in zip(ref.vehicles, got.vehicles, strict=True):
        assert (a.vehicle_id, a.target_id, a.via_vertex, a.speed_mps) == (b.vehicle_id, b.target_id, b.via_vertex,
                                                                          b.speed_mps)
        assert np.array_equal(a.vertices, b.vertices)


def test_candidates_made_beside_give_the_plan_made_one_vehicle_at_a_time(monkeypatch):
    """The candidate lists and first tracks made on two threads before the vehicles are fixed
    (coordinate._first_candidates_beside) give the plan of the vehicles' own, one after the other."""
    from gcs_planner import coordinate
    from gcs_planner.coordinate import plan_mission

    from .conftest import ROOT

    monkeypatch.syspath_prepend(str(ROOT / "bench"))
    from scenarios import fleet_doc

    assert sssp.warm_all()
    monkeypatch.setattr(search, "COMPILED_MIN_WORK", 0)
    sc = parse_scenario(fleet_doc(8, 250))
    made = []
    real = coordinate._first_candidates_beside

    def beside(sc_, jobs, budget, memo):
        real(sc_, jobs, budget, memo)
        made.append((len(jobs), sum(isinstance(k[0], int) for k in memo)))  # (vehicles, candidate lists made)

    monkeypatch.setattr(coordinate, "_first_candidates_beside", beside)
    got = plan_mission(sc)
    assert made and made[0] == (len(sc.vehicles), len(sc.vehicles))
    monkeypatch.setattr(coordinate, "_first_candidates_beside", lambda *a: None)
    ref = plan_mission(sc)
    assert got.mission_time_s == ref.mission_time_s
    for a, b in zip(ref.vehicles, got.vehicles, strict=True):
        assert (a.vehicle_id, a.target_id, a.via_vertex, a.speed_mps) == (b.vehicle_id, b.target_id, b.via_vertex,
                                                                          b.speed_mps)
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.trajectory.x, b.trajectory.x)


_COLD_CHILD = """
import json, sys
from numba.core import event
compiled = []
class Seen(event.Listener):
    def on_start(self, e):
        pass
    def on_end(self, e):
        f = e.data["dispatcher"].py_func
        if f.__module__ == "gcs_planner._kernels":  # not numba's own overloads (np.empty's etc.)
            compiled.append(f.__name__)
event.register("numba:compile", Seen())
from gcs_planner import search
search.COMPILED_MIN_WORK = 0  # fig6 searched as a large network is: compiled, contracted
search.CONTRACT_MIN_VERTICES = 0
search.CONTRACT_MIN_TREES_COMPILED = 1
search.KEPT_MIN_BYTES = 0  # and its trees kept-only where every loop is in the cache (the warm plan)
from gcs_planner.cli import main
code = main(["plan", sys.argv[1], "--out", sys.argv[2], "--no-plots", "-q"])
print(json.dumps({"code": code, "compiled": sorted(set(compiled))}))
"""


@pytest.mark.slow
def test_an_empty_compile_cache_compiles_little_and_fills_it_in_the_background(tmp_path):
    """A fresh machine's first plan (numba's cache empty): only sssp.COLD_FIRST and COLD_BESIDE_TREES
    (with the loops they call) are compiled in it, the others' numpy forms give the same files as a
    plan with everything compiled, and the background compile it starts leaves a cache with which the
    next plan compiles nothing."""
    import json
    import os
    import subprocess
    import sys
    import time

    from .conftest import ROOT

    cache = tmp_path / "numba-cache"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    env.pop(sssp.ENV_SWITCH, None)
    env.pop(sssp.BACKGROUND_ENV, None)
    fig6 = str(ROOT / "missions" / "fig6.geojson")

    def plan(out):
        r = subprocess.run([sys.executable, "-c", _COLD_CHILD, fig6, str(tmp_path / out)], capture_output=True,
                           text=True, env=env, cwd=ROOT, timeout=300)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout.strip().splitlines()[-1])

    cold = plan("cold")
    assert cold["code"] == 0
    expected = set(sssp.COLD_FIRST) | set(sssp.COLD_BESIDE_TREES) | {"_pred_of"}  # walk's callee
    assert set(cold["compiled"]) == expected, cold["compiled"]
    check = [sys.executable, "-c", "import gcs_planner._kernels as k; print(sorted(k.uncached()))"]
    for _ in range(240):  # the background compile: some 10 s on an idle machine
        left = subprocess.run(check, capture_output=True, text=True, env=env, check=True).stdout.strip()
        if left == "[]":
            break
        time.sleep(0.5)
    assert left == "[]"
    warm = plan("warm")
    assert warm == {"code": 0, "compiled": []}
    files = sorted(p.name for p in (tmp_path / "cold").iterdir() if p.suffix in (".plan", ".waypoints"))
    assert files
    for name in files:
        assert (tmp_path / "cold" / name).read_bytes() == (tmp_path / "warm" / name).read_bytes(), name
