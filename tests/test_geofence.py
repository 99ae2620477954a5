"""The geofence written into the .plan files: the area as an inclusion polygon, obstacles (hole-free) and
threats as exclusions grown by the margin, and `verify` checking the flights against it."""

from __future__ import annotations

import copy
import json

import pytest
from shapely import union_all
from shapely.geometry import Point, Polygon

from gcs_planner.cli import main
from gcs_planner.geofence import hole_free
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
    grown = hill.buffer(8.0, join_style="mitre", mitre_limit=2.0)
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
