"""Extra obstacles and threats from a QGroundControl plan's geofence (``--fence FILE.plan``)."""

from __future__ import annotations

import json
from pathlib import Path

from .errors import MissionFormatError, ScenarioError


def fence_features(fence_path: Path) -> list[dict]:
    """GeoJSON obstacle/threat features for the exclusion polygons and circles of a .plan geofence."""
    try:
        doc = json.loads(Path(fence_path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise MissionFormatError(f"{fence_path}: cannot read geofence: {e}") from None
    gf = doc.get("geoFence") if isinstance(doc, dict) else None
    if not isinstance(gf, dict):
        raise MissionFormatError(f"{fence_path}: no 'geoFence' object")
    feats = []
    for k, p in enumerate(gf.get("polygons", [])):
        if not isinstance(p, dict) or p.get("inclusion", False):
            continue
        pts = p.get("polygon")
        if not isinstance(pts, list) or len(pts) < 3:
            raise MissionFormatError(f"{fence_path}: geoFence.polygons[{k}] needs at least 3 [lat, lon] points")
        try:
            ring = [[float(b), float(a)] for a, b in pts]
        except (TypeError, ValueError):
            raise MissionFormatError(f"{fence_path}: geoFence.polygons[{k}] must be [lat, lon] pairs") from None
        ring.append(ring[0])
        feats.append({"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]},
                      "properties": {"kind": "obstacle", "name": f"fence polygon {k}"}})
    for k, c in enumerate(gf.get("circles", [])):
        if not isinstance(c, dict) or c.get("inclusion", False):
            continue
        try:
            lat, lon = (float(v) for v in c["circle"]["center"])
            r = float(c["circle"]["radius"])
        except (KeyError, TypeError, ValueError):
            raise MissionFormatError(f"{fence_path}: geoFence.circles[{k}] must have circle.center and radius") \
                from None
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [lon, lat]},
                      "properties": {"kind": "threat", "radius_m": r, "name": f"fence circle {k}"}})
    return feats


def scenario_with_fence(scenario_path: Path, fence_path: Path) -> dict:
    try:
        doc = json.loads(Path(scenario_path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"file not found: {scenario_path}") from None
    except (OSError, ValueError) as e:
        raise ScenarioError(f"not valid JSON: {e}", str(scenario_path)) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("features"), list):
        raise ScenarioError("top level must be a GeoJSON FeatureCollection", str(scenario_path))
    doc["features"] = doc["features"] + fence_features(fence_path)
    return doc
