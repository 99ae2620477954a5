"""Flight network: clothoid geometry, flyability and feasibility of every path, graph structure."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import shapely
from scipy.integrate import solve_ivp
from scipy.sparse.csgraph import dijkstra

from gcs_planner.cli import main
from gcs_planner.network import build_network, edge_points, path_points
from gcs_planner.network import clothoid as cl
from gcs_planner.network.lines import APPROACH, RELEASE, TANGENT
from gcs_planner.scenario import load_scenario, parse_scenario
from gcs_planner.search import walk

from .conftest import ROOT, small_doc

SIGMA = cl.sharpness_from_roll_rate(100.0, 10.0)


@pytest.fixture(scope="module")
def small_net():
    sc = parse_scenario(small_doc())
    return sc, build_network(sc, sc.vehicles[0].type, np.random.default_rng(5))


@pytest.fixture(scope="module")
def fig6_net():
    sc = load_scenario(ROOT / "missions" / "fig6.geojson")
    return sc, build_network(sc, sc.vehicles[0].type, np.random.default_rng(1))


def test_sharpness_from_roll_rate():
    assert SIGMA == pytest.approx(1.71e-6, rel=0.01)


@pytest.mark.parametrize("dpsi", [0.05, 0.3, 0.6, 1.2, 2.0, 2.6])
@pytest.mark.parametrize("kappa", [1e-3, 5e-4])
def test_clothoid_against_independent_integration(dpsi, kappa):
    lc, la, kp, L = (float(v[0]) for v in cl.transition_params(np.array([dpsi]), kappa, SIGMA))

    def curvature(s):
        if s <= lc:
            return SIGMA * s
        if s <= lc + la:
            return kp
        return SIGMA * max(L - s, 0.0)

    def rhs(s, z):
        return [np.cos(z[2]), np.sin(z[2]), curvature(s)]

    s_eval = np.linspace(0, L, 301)
    sol = solve_ivp(rhs, (0, L), [0.0, 0.0, 0.0], t_eval=s_eval, rtol=1e-11, atol=1e-9, max_step=5.0)
    x, y, th, k = cl.canonical_points(s_eval, np.full(301, dpsi), np.full(301, kappa), SIGMA)
    assert np.hypot(x - sol.y[0], y - sol.y[1]).max() < 0.01
    assert np.abs(th - sol.y[2]).max() < 1e-6
    assert th[-1] == pytest.approx(dpsi, abs=1e-12)
    assert abs(k[-1]) < 1e-9 and abs(k[0]) < 1e-12
    assert np.abs(k).max() <= kappa * (1 + 1e-9)
    # exact length: arc length of the dense polyline converges to L
    assert np.hypot(np.diff(x), np.diff(y)).sum() == pytest.approx(L, rel=1e-5)
    # end point on the second line at distance D from the crossing, as is the start on the first
    D = float(cl.tangent_distance(np.array([dpsi]), kappa, SIGMA)[0])
    assert x[-1] == pytest.approx(D + D * np.cos(dpsi), abs=1e-6)
    assert y[-1] == pytest.approx(D * np.sin(dpsi), abs=1e-6)


def test_small_turns_use_two_clothoids():
    lc, la, kp, L = cl.transition_params(np.array([0.1]), 1e-3, SIGMA)
    assert la[0] == 0 and kp[0] < 1e-3 and L[0] == pytest.approx(2 * np.sqrt(0.1 / SIGMA))
    lc, la, kp, L = cl.transition_params(np.array([1.0]), 1e-3, SIGMA)
    assert kp[0] == 1e-3 and L[0] == pytest.approx(1.0 / 1e-3 + 1e-3 / SIGMA)


def test_transition_ends_land_on_their_lines(fig6_net):
    _, net = fig6_net
    tr = np.nonzero(net.e_kappa != 0)[0][::37]
    u, v = net.e_src[tr], net.e_dst[tr]
    wx, wy, wh, wk = cl.world_points(np.column_stack([net.vx[u], net.vy[u]]), net.vangle[u], net.e_dpsi[tr],
                                     net.e_kappa[tr], net.sigma, net.e_len[tr])
    assert np.hypot(wx - net.vx[v], wy - net.vy[v]).max() < 1e-6
    dh = np.abs((wh - net.vangle[v] + np.pi) % (2 * np.pi) - np.pi)
    assert np.degrees(dh).max() < 1e-6
    assert np.abs(wk).max() < 1e-9
    # vertices lie on their lines
    L = net.lines
    px = L.p0[net.vline, 0] + net.vs * np.cos(L.angle[net.vline])
    assert np.abs(px - net.vx).max() < 1e-6


def _random_paths(net, rng, n_paths=40):
    """Random paths: shortest paths from release vertices to random reachable vertices."""
    srcs = list(net.release_vertex.values())
    dist, pred = dijkstra(net.graph, indices=srcs, return_predecessors=True)
    paths = []
    for _ in range(n_paths):
        i = int(rng.integers(len(srcs)))
        reach = np.nonzero(np.isfinite(dist[i]) & (dist[i] > 5000))[0]
        p = int(rng.choice(reach))
        paths.append(walk(pred[i], p)[::-1])
    return paths


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_paths_are_flyable(seed):
    sc = parse_scenario(small_doc())
    net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(seed))
    kmax = sc.vehicles[0].type.max_curvature
    rng = np.random.default_rng(seed)
    for verts in _random_paths(net, rng, 25):
        edges = net.edge_ids(verts[:-1], verts[1:])
        starts, ends = [], []
        for e in edges:
            g = edge_points(net, [e], step_m=5.0)
            starts.append((g["heading"][0], g["curvature"][0], g["x"][0], g["y"][0]))
            ends.append((g["heading"][-1], g["curvature"][-1], g["x"][-1], g["y"][-1]))
            assert np.abs(g["curvature"]).max() <= kmax * (1 + 1e-9)
            # heading changes smoothly inside the edge too (no jumps beyond curvature * step)
            assert np.abs(np.diff(g["heading"])).max() <= kmax * 5.0 * 1.01 + 1e-12
        for (h1, k1, x1, y1), (h0, k0, x0, y0) in zip(ends[:-1], starts[1:]):
            assert np.degrees(abs((h1 - h0 + np.pi) % (2 * np.pi) - np.pi)) <= 0.01
            assert abs(k1 - k0) <= 1e-6
            assert np.hypot(x1 - x0, y1 - y0) < 1e-6


@pytest.mark.slow
def test_no_surviving_edge_comes_closer_than_the_clearance(small_net):
    sc, net = small_net
    clr = sc.mission.clearance_m
    assert clr >= 20  # the fixture asks for a clearance this test can see
    # every edge's dense geometry, checked against the original obstacles and exact threat circles: at least
    # network.clearance_m away (less 0.5 m: the inflated polygons' rounded corners are 16-gons, the curves
    # are sampled every 10 m)
    closest = np.inf
    for e0 in range(0, net.n_edges, 4000):
        ids = np.arange(e0, min(e0 + 4000, net.n_edges))
        lines = [shapely.LineString(np.column_stack([g["x"], g["y"]]))
                 for g in (edge_points(net, [e], step_m=10.0) for e in ids)]
        arr = np.array(lines, dtype=object)
        for o in sc.obstacles:
            d = shapely.distance(arr, o.polygon)
            closest = min(closest, float(d.min()))
            assert (d >= clr - 0.5).all(), f"an edge passes {d.min():.1f} m from an obstacle (clearance {clr:g} m)"
        for t in sc.threats:
            d = shapely.distance(arr, shapely.Point(t.xy)) - t.radius_m
            assert (d >= clr - 0.5).all(), f"an edge passes {d.min():.1f} m from a threat (clearance {clr:g} m)"
        assert shapely.covered_by(arr, sc.area.buffer(1e-6)).all()
    assert closest < clr + 50  # edges do run along the obstacles, so the clearance is what keeps them off


def test_release_and_approach_lines_present_and_connected(fig6_net):
    sc, net = fig6_net
    kinds = net.lines.counts()
    assert kinds["release"] == 4 and kinds["approach"] == 4 and kinds["random"] == 300 and kinds["tangent"] > 0
    assert set(net.release_vertex) == {v.id for v in sc.vehicles}
    assert set(net.target_vertex) == {f"{t.id}#0" for t in sc.targets}
    dist = dijkstra(net.graph, indices=list(net.release_vertex.values()))
    for key, tv in net.target_vertex.items():
        assert np.isfinite(dist[:, tv]).all(), key
    # release vertex on the release point, target vertex on the target
    for v in sc.vehicles:
        r = net.release_vertex[v.id]
        assert np.hypot(net.vx[r] - v.xy[0], net.vy[r] - v.xy[1]) < 1e-6
        assert net.lines.kind[net.vline[r]] == RELEASE
    for t in sc.targets:
        tv = net.target_vertex[f"{t.id}#0"]
        assert np.hypot(net.vx[tv] - t.xy[0], net.vy[tv] - t.xy[1]) < 1e-6
        assert net.lines.kind[net.vline[tv]] == APPROACH
        assert abs((net.vangle[tv] - t.approach_angles_rad[0] + np.pi) % (2 * np.pi) - np.pi) < 1e-9
    assert (net.lines.kind == TANGENT).sum() <= max(8, 300 // 10)


def test_counts_of_the_papers_order(fig6_net):
    _, net = fig6_net
    assert 90_000 <= net.n_vertices <= 200_000
    assert 130_000 <= net.n_edges <= 300_000
    # vertices numbered along lines
    assert np.all(np.diff(net.vline) >= 0)


def test_csr_has_no_duplicates_and_matches_edges(fig6_net):
    _, net = fig6_net
    g = net.graph
    assert g.nnz == net.n_edges
    assert np.array_equal(g.indices, net.e_dst)
    key = net.e_src.astype(np.int64) * net.n_vertices + net.e_dst
    assert np.all(np.diff(key) > 0)
    assert np.allclose(g.data, np.maximum(net.e_len, 1e-9))


def test_path_points_lengths_are_exact(fig6_net):
    _, net = fig6_net
    verts = _random_paths(net, np.random.default_rng(0), 3)[0]
    pts = path_points(net, verts, step_m=2.0)
    edges = net.edge_ids(verts[:-1], verts[1:])
    assert pts["s"][-1] == pytest.approx(net.e_len[edges].sum(), rel=1e-12)
    poly = np.hypot(np.diff(pts["x"]), np.diff(pts["y"])).sum()
    assert poly == pytest.approx(pts["s"][-1], rel=1e-5)


def test_path_points_do_not_depend_on_the_curves_kept_before(fig6_net):
    """path_points keeps every transition's samples (Network.curve_points): a path's points are the same
    bit for bit whether its curves were sampled for it, for other paths before, or at another step."""
    import dataclasses

    _, net = fig6_net
    paths = _random_paths(net, np.random.default_rng(4), 6)
    warm = [path_points(net, v) for v in paths[::-1]] + [path_points(net, v, step_m=3.0) for v in paths]
    assert net.curve_points
    for k, verts in enumerate(paths):
        fresh = dataclasses.replace(net, curve_points={})
        a, b = path_points(fresh, verts), warm[len(paths) - 1 - k]
        assert len(fresh.curve_points) <= len(net.curve_points)
        for name in ("x", "y", "heading", "curvature", "s"):
            assert np.array_equal(a[name], b[name]), name
        c = path_points(dataclasses.replace(net, curve_points={}), verts, step_m=3.0)
        assert np.array_equal(c["s"][[0, -1]], a["s"][[0, -1]]) and len(c["s"]) > len(a["s"])


def test_heterogeneous_fleet_gets_its_own_network():
    d = small_doc()
    d["features"][2]["properties"]["speed_mps"] = 40
    sc = parse_scenario(d)
    types = sc.vehicle_types()
    assert len(types) == 2
    na = build_network(sc, types[0], np.random.default_rng(1))
    nb = build_network(sc, types[1], np.random.default_rng(1))
    assert set(na.release_vertex) == {"a"} and set(nb.release_vertex) == {"b"}
    # slower vehicle: tighter turns, shorter transitions for the same geometry
    assert nb.e_kappa.max() > na.e_kappa.max()


def test_network_cli_prints_stats(capsys):
    assert main(["network", str(ROOT / "missions" / "fig8.geojson"), "--lines", "100"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["line_kinds"]["random"] == 100
    assert stats["vertices"] > 1000 and stats["edges"] > stats["vertices"]
    assert set(stats["timings_s"]) >= {"lines", "obstacle_filter", "graph", "total"}


def test_seed_determinism():
    sc = parse_scenario(small_doc())
    a = build_network(sc, sc.vehicles[0].type, np.random.default_rng(9))
    b = build_network(sc, sc.vehicles[0].type, np.random.default_rng(9))
    assert np.array_equal(a.vx, b.vx) and np.array_equal(a.e_len, b.e_len)


def test_curve_bulging_between_its_test_chords_into_a_polygon_is_caught():
    """The obstacle filter tests 80 m chords of each curve; the curve bulges up to ~0.8 m beyond them.
    A polygon the true curve enters by 0.3 m while the chords pass 0.5 m clear must reject the curve
    (circles always had the chord margin, polygons did not)."""
    from types import SimpleNamespace

    from gcs_planner.network.build import CURVE_TEST_STEP_M, _curves_hit, _Transitions

    kappa, turn = 1.0 / 1000.0, np.pi / 2
    lines = SimpleNamespace(p0=np.zeros((1, 2)), direction=np.array([[1.0, 0.0]]), angle=np.zeros(1))
    tr = _Transitions(*(np.array([v]) for v in (0, 0, 0.0, 0.0, turn, kappa, 0.0, 0, 0)))
    ltot = cl.transition_params(np.array([turn]), kappa, SIGMA)[3][0]
    nseg = max(2, int(np.ceil(ltot / CURVE_TEST_STEP_M)))

    def pts(s):
        x, y, _, _ = cl.world_points_grouped(np.zeros((1, 2)), np.zeros(1), np.array([turn]), np.array([kappa]),
                                             SIGMA, s, np.zeros(len(s), np.int64))
        return np.column_stack([x, y])

    chords = shapely.LineString(pts(np.linspace(0.0, ltot, nseg + 1)))
    dense = pts(np.linspace(0.0, ltot, 20001))
    gap = shapely.distance(shapely.points(dense), chords)
    k = int(np.argmax(gap))
    bulge = gap[k]
    assert bulge > 0.6  # the case exists: the curve leaves its chords by more than the 0.3 + 0.5 m used below
    p = dense[k]
    q = np.array(shapely.get_coordinates(shapely.shortest_line(shapely.Point(p), chords)))[1]
    n = (p - q) / np.linalg.norm(p - q)  # outward, from the chords to the curve
    t = np.array([-n[1], n[0]])
    inner = p - 0.3 * n  # the square's inner edge: 0.3 m inside the curve, bulge - 0.3 m from the chords
    sq = shapely.Polygon([inner - 5 * t, inner + 5 * t, inner + 5 * t + 5 * n, inner - 5 * t + 5 * n])
    assert shapely.intersects(sq, shapely.LineString(dense)) and not shapely.intersects(sq, chords)
    bad, tested = _curves_hit(lines, tr, SIGMA, [], shapely.STRtree([sq]))
    assert tested == 1 and bad[0]


@pytest.mark.parametrize("seed,lines,wind", [(1, 120, False), (8, 200, True)])
def test_vertex_pieces_carried_from_the_transitions_are_the_looked_up_ones(seed, lines, wind, monkeypatch):
    """network/build.py keeps the free piece of each transition end found while the candidates are made
    and gives it to the vertices instead of looking every vertex up again (_Intervals.which): the same
    piece for every vertex, special points included."""
    from gcs_planner.network import build as nb

    d = small_doc()
    d["mission"]["network"] = {"lines": lines, "seed": seed}
    if wind:
        d["mission"]["wind"] = {"from_deg": 200, "speed_mps": 5}
    sc = parse_scenario(d)
    seen = []
    real = nb._vertices

    def check(lines_, tr, sp_lines, scale, iv):
        vtx = real(lines_, tr, sp_lines, scale, iv)
        seen.append((np.array_equal(vtx.piece, iv.which(vtx.line, vtx.s)), len(vtx.piece), int((vtx.piece < 0).sum())))
        return vtx

    monkeypatch.setattr(nb, "_vertices", check)
    net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(seed), n_lines=lines)
    assert seen == [(True, net.n_vertices, 0)]  # every vertex lies in a free piece


NETWORK_FIELDS = ("vx", "vy", "vangle", "vline", "vs", "e_src", "e_dst", "e_len", "e_dpsi", "e_kappa", "e_key")


@pytest.mark.parametrize("seed,lines,wind", [(3, 150, False), (11, 220, True), (27, 260, False)])
def test_transitions_made_on_two_cores_build_the_same_network(seed, lines, wind, monkeypatch):
    """network/build.py makes the candidate transitions and their obstacle filter of a large network in two
    halves, the second in a forked helper, and of a mid-sized one in two threads: either way the network is
    the one a single pass builds, array by array (vertex order, edges, weights, CSR), with the same
    counts."""
    from gcs_planner import forked
    from gcs_planner.network import build as nb

    if not forked.usable():
        pytest.skip("forking a helper is not possible here (forked.usable: Linux, two cores, one thread)")
    d = small_doc()
    d["mission"]["network"] = {"lines": lines, "seed": seed}
    if wind:
        d["mission"]["wind"] = {"from_deg": 200, "speed_mps": 5}
    sc = parse_scenario(d)
    nets = {}
    for name, split, thread in (("one", 10**12, 10**12), ("threads", 10**12, 0), ("forked", 0, 10**12)):
        monkeypatch.setattr(nb, "SPLIT_MIN_CROSSINGS", split)
        monkeypatch.setattr(nb, "THREAD_MIN_CROSSINGS", thread)
        nets[name] = build_network(sc, sc.vehicles[0].type, np.random.default_rng(seed), n_lines=lines)
    one = nets["one"]
    assert [(n.stats["timings_s"]["transition_processes"], n.stats["timings_s"]["transition_threads"])
            for n in nets.values()] == [(1, 1), (1, 2), (2, 1)]
    assert one.stats["curves_sampled"] > 0 and one.stats["transitions"] < one.stats["transition_candidates"]
    for two in (nets["threads"], nets["forked"]):
        _same_network(one, two)


def _same_network(one, two) -> None:
    for f in NETWORK_FIELDS:
        a, b = getattr(one, f), getattr(two, f)
        assert a.dtype == b.dtype and np.array_equal(a, b), f
    for f in ("data", "indices", "indptr"):
        assert np.array_equal(getattr(one.graph, f), getattr(two.graph, f)), f
    assert {k: v for k, v in one.stats.items() if k != "timings_s"} == \
        {k: v for k, v in two.stats.items() if k != "timings_s"}
    assert (one.release_vertex, one.target_vertex) == (two.release_vertex, two.target_vertex)


def test_a_failed_transition_helper_leaves_the_network_whole(monkeypatch):
    """Should the forked helper die, its half of the transitions is made in the building process (forked.beside):
    the same network."""
    from gcs_planner import forked
    from gcs_planner.network import build as nb

    if not forked.usable():
        pytest.skip("forking a helper is not possible here (forked.usable: Linux, two cores, one thread)")
    d = small_doc()
    d["mission"]["network"] = {"lines": 150, "seed": 3}
    sc = parse_scenario(d)
    monkeypatch.setattr(nb, "SPLIT_MIN_CROSSINGS", 10**12)
    ref = build_network(sc, sc.vehicles[0].type, np.random.default_rng(3), n_lines=150)
    real, parent = nb._kept_part, os.getpid()

    def dies_in_the_helper(*a, **k):
        if os.getpid() != parent:
            os._exit(9)
        return real(*a, **k)

    monkeypatch.setattr(nb, "SPLIT_MIN_CROSSINGS", 0)
    monkeypatch.setattr(nb, "_kept_part", dies_in_the_helper)
    net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(3), n_lines=150)
    for f in NETWORK_FIELDS:
        assert np.array_equal(getattr(ref, f), getattr(net, f)), f
