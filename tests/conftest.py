"""Tiny canonical fixtures shared by the tests."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = sorted((ROOT / "missions").glob("*.geojson"))


def small_doc() -> dict:
    """A small valid simultaneous scenario: 2 vehicles, 2 targets, 1 obstacle, 1 threat (~15 x 11 km)."""
    return {
        "type": "FeatureCollection",
        "mission": {"name": "small", "arrival": "simultaneous", "safety_distance_m": 300, "altitude_m": 200,
                    "vehicle": {"speed_mps": 50, "speed_tolerance": 0.1, "max_lateral_accel_mps2": 5,
                                "maneuver_lateral_accels_mps2": [5, 2.5]},
                    "network": {"lines": 120, "seed": 3}},
        "features": [
            {"type": "Feature", "properties": {"kind": "area"},
             "geometry": {"type": "Polygon", "coordinates": [[[8.30, 47.35], [8.50, 47.35], [8.50, 47.45],
                                                              [8.30, 47.45], [8.30, 47.35]]]}},
            {"type": "Feature", "properties": {"kind": "vehicle", "id": "a", "heading_deg": 90},
             "geometry": {"type": "Point", "coordinates": [8.32, 47.42]}},
            {"type": "Feature", "properties": {"kind": "vehicle", "id": "b", "heading_deg": 90},
             "geometry": {"type": "Point", "coordinates": [8.32, 47.38]}},
            {"type": "Feature", "properties": {"kind": "target", "id": "t1", "approach_heading_deg": 0},
             "geometry": {"type": "Point", "coordinates": [8.47, 47.42]}},
            {"type": "Feature", "properties": {"kind": "target", "id": "t2", "approach_heading_deg": 90},
             "geometry": {"type": "Point", "coordinates": [8.47, 47.37]}},
            {"type": "Feature", "properties": {"kind": "obstacle", "id": "hill"},
             "geometry": {"type": "Polygon", "coordinates": [[[8.39, 47.39], [8.41, 47.39], [8.41, 47.41],
                                                              [8.39, 47.41], [8.39, 47.39]]]}},
            {"type": "Feature", "properties": {"kind": "threat", "id": "sam", "radius_m": 800},
             "geometry": {"type": "Point", "coordinates": [8.44, 47.43]}},
        ],
    }


def sequential_doc() -> dict:
    d = small_doc()
    d["mission"].update(arrival="sequential", delays_s=[30], delay_mode="tight")
    d["features"] = [f for f in d["features"] if f["properties"].get("id") != "t2"]
    d["features"][3]["properties"]["vehicles"] = 2
    return d


@pytest.fixture
def small():
    return copy.deepcopy(small_doc())


@pytest.fixture
def small_path(tmp_path):
    p = tmp_path / "small.geojson"
    p.write_text(json.dumps(small_doc()))
    return p
