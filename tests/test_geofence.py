"""The geofence written into the .plan files: the area as an inclusion polygon, obstacles (hole-free) and
threats as exclusions grown by the margin, and `verify` checking the flights against it."""

from __future__ import annotations

import copy
import json

import pytest
from shapely import union_all
from shapely.geometry import Point, Polygon

from gcs_planner.cli import main
from gcs_planner.geodesy import GEOD
from gcs_planner.geofence import SIMPLIFY_M, fence_problem, grown_exclusion, hole_free, scenario_fence
from gcs_planner.mavlink.fencing import plan_fence
from gcs_planner.scenario import parse_scenario

from .conftest import small_doc


def test_a_polygon_with_holes_becomes_hole_free_pieces_covering_it_exactly():
    outer = [(0, 0), (100, 0), (100, 60), (0, 60)]
    poly = Polygon(outer, [[(20, 20), (35, 20), (35, 40), (20, 40)], [(60, 10), (80, 10), (80, 30), (60, 30)]])
    pieces = hole_free(poly)
    assert len(pieces) >= 3 and all(not p.interiors for p in pieces)
    union = union_all(pieces)
    assert union.symmetric_difference(poly).area < 1e-6
    assert not any(p.contains(Point(27, 30)) for p in pieces)  # the holes stay free


def test_a_fence_edge_along_a_parallel_is_the_parallel_as_autopilots_take_it():
    # an area 80 km wide: the local frame's chords between the corners are ~100 m off the parallels at mid-width
    doc = copy.deepcopy(small_doc())
    area = next(f for f in doc["features"] if f["properties"]["kind"] == "area")
    area["geometry"]["coordinates"] = [[[7.9, 47.35], [8.95, 47.35], [8.95, 47.45], [7.9, 47.45], [7.9, 47.35]]]
    sc = parse_scenario(doc)
    fence = scenario_fence(sc, 5.0)

    def along(edge_lat: float, south_m: float):
        lon = [8.0 + 0.05 * k for k in range(17)]
        lat = [GEOD.fwd(x, edge_lat, 180.0, south_m)[1] for x in lon]
        return sc.frame.points_xy(list(zip(lon, lat)))

    # the local chords between the corners run north of both parallels' middles: too lenient on the north edge,
    # too strict on the south one
    assert fence_problem(sc, fence, along(47.45, 100.0)) is None  # 100 m inside the north edge, all the way
    assert fence_problem(sc, fence, along(47.45, -20.0)) == "leaves inclusion fence 0"  # 20 m north of it
    assert fence_problem(sc, fence, along(47.35, -100.0)) is None  # 100 m inside the south edge
    assert fence_problem(sc, fence, along(47.35, 20.0)) == "leaves inclusion fence 0"


def test_an_obstacle_is_fenced_no_further_out_than_the_margin_even_at_its_corners():
    sq = Polygon([(0, 0), (1000, 0), (1000, 1000), (0, 1000)])
    fence = grown_exclusion(sq, 22.0)
    assert fence.contains(sq) and sq.buffer(21.0).difference(fence).area < 0.02 * sq.buffer(21.0).area
    assert max(sq.exterior.distance(Point(c)) for c in fence.exterior.coords) <= 22.0 + SIMPLIFY_M
    # a flight 29 m diagonally off a corner (a network keeping 25 m of clearance) is outside the fence;
    # a mitred corner reached out to 31 m there
    assert not fence.contains(Point(1000 + 29 / 2 ** 0.5, 1000 + 29 / 2 ** 0.5))


def _holed_doc():
    doc = copy.deepcopy(small_doc())
    hill = next(f for f in doc["features"] if f["properties"].get("id") == "hill")
    ring = hill["geometry"]["coordinates"][0]
    hill["geometry"]["coordinates"] = [ring, [[8.397, 47.397], [8.403, 47.397], [8.403, 47.403], [8.397, 47.403],
                                              [8.397, 47.397]]]
    return doc


def test_plan_writes_the_area_as_inclusion_and_obstacles_hole_free_grown_by_the_margin(tmp_path):
    src = tmp_path / "holed.geojson"
    src.write_text(json.dumps(_holed_doc()))
    d = tmp_path / "out"
    assert main(["plan", str(src), "--out", str(d), "--no-plots", "-q", "--fence-margin", "8"]) == 0
    sc = parse_scenario(_holed_doc())
    doc = json.loads((d / "a.plan").read_text())
    polys = doc["geoFence"]["polygons"]
    assert [p["inclusion"] for p in polys].count(True) == 1 and polys[0]["inclusion"]
    fence = plan_fence(doc)

    def local(ring):
        x, y = sc.frame.to_xy([p[1] for p in ring], [p[0] for p in ring])
        return Polygon(list(zip(x, y)))

    pieces = [local(r) for r in fence.exclusion]
    hill = sc.obstacles[0].polygon
    hole_centre = hill.interiors[0].centroid
    assert not any(p.contains(hole_centre) for p in pieces)  # the hole is not fenced off
    grown = hill.buffer(8.0, quad_segs=2)
    assert union_all(pieces).symmetric_difference(grown).area < 0.01 * grown.area  # the obstacle grown by 8 m
    assert all(c[2] == pytest.approx(t.radius_m + 8.0) for c, t in zip(fence.circles, sc.threats))
    assert json.loads((d / "summary.json").read_text())["export"]["fence_margin_m"] == 8.0


def test_verify_fails_a_flight_that_enters_its_plans_fence(tmp_path, capsys):
    src = tmp_path / "small.geojson"
    src.write_text(json.dumps(small_doc()))
    d = tmp_path / "out"
    assert main(["plan", str(src), "--out", str(d), "--no-plots", "-q"]) == 0
    assert main(["verify", str(d), "-q"]) == 0
    p = d / "a.plan"
    doc = json.loads(p.read_text())
    navs = [it for it in doc["mission"]["items"] if it["command"] == 16]
    lat, lon = navs[3]["params"][4], navs[3]["params"][5]
    e = 0.002  # a square across the path of a
    doc["geoFence"]["polygons"].append({"inclusion": False, "version": 1, "polygon": [
        [lat - e, lon - e], [lat - e, lon + e], [lat + e, lon + e], [lat + e, lon - e]]})
    p.write_text(json.dumps(doc, indent=4))
    from gcs_planner.manifest import write_manifest

    write_manifest(d, ["a", "b"])
    capsys.readouterr()
    assert main(["verify", str(d)]) == 3
    assert "a: the flight enters exclusion fence polygon" in capsys.readouterr().err


def test_a_fence_margin_the_paths_cannot_keep_is_refused_by_name(tmp_path, capsys):
    src = tmp_path / "small.geojson"
    src.write_text(json.dumps(small_doc()))
    assert main(["plan", str(src), "--out", str(tmp_path / "out"), "--fence-margin", "40"]) == 2
    assert "--fence-margin 40 m" in capsys.readouterr().err and not (tmp_path / "out").exists()
