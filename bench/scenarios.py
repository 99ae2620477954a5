"""Large bench layouts (not bundled missions): N fixed-wing aircraft released on the edges of an
80 km x 16 km area (or taller: ``height_km``), N/2 targets inside its eastern half with two approach
headings each from different sides, a few obstacles and threats between. ``python3 bench/scenarios.py``
writes bench/fleet12.geojson, bench/fleet24.geojson, bench/fleet12-24km.geojson (12 aircraft over
80 km x 24 km: 1.73 M vertices at 1000 lines, the network size of the 12-aircraft goal) and
bench/fleet48.geojson (48 aircraft, 16 targets taking three each from headings 120 deg apart, 80 x 32 km)."""

from __future__ import annotations

import json
from pathlib import Path

LON0, LAT0 = 8.0, 47.0
DLON, DLAT = 1.054, 0.1437  # 80 km x 16 km at 47 deg N


def _point(fx: float, fy: float, height_km: float = 16.0) -> list[float]:
    return [round(LON0 + fx * DLON, 6), round(LAT0 + fy * DLAT * (height_km / 16.0), 6)]


def _feature(kind: str, geom: dict, **props) -> dict:
    return {"type": "Feature", "geometry": geom, "properties": {"kind": kind, **props}}


def fleet_doc(n: int, lines: int = 1000, height_km: float = 16.0, per_target: int = 2) -> dict:
    """``n`` aircraft, ``n / per_target`` targets each with ``per_target`` approach headings (2 or 3)."""
    if per_target not in (2, 3) or n % per_target:
        raise ValueError(f"per_target must be 2 or 3 and divide n (n={n}, per_target={per_target})")

    def _pt(fx: float, fy: float) -> list[float]:
        return _point(fx, fy, height_km)

    feats = [_feature("area", {"type": "Polygon", "coordinates": [[_pt(0, 0), _pt(1, 0), _pt(1, 1), _pt(0, 1),
                                                                    _pt(0, 0)]]}, id="area")]
    # releases: a third on the west edge heading east, the rest on the north and south edges heading in
    west = n // 3
    for k in range(n):
        if k < west:
            fx, fy, hdg = 0.01, 0.1 + 0.8 * k / max(west - 1, 1), 90
        else:
            j = k - west
            north = j % 2 == 0
            fx = 0.05 + 0.4 * (j // 2) / max((n - west) // 2 - 1, 1)
            fy, hdg = (0.98, 150) if north else (0.02, 30)
        feats.append(_feature("vehicle", {"type": "Point", "coordinates": _pt(fx, fy)}, id=f"u{k + 1}",
                              heading_deg=hdg))
    sides = [[90, 0], [90, 180], [0, 180], [45, 135], [135, 45], [180, 90]]  # >= 90 deg apart
    if per_target == 3:  # 120 deg apart
        sides = [[0, 120, 240], [90, 210, 330], [60, 180, 300], [30, 150, 270]]
    m = n // per_target
    for k in range(m):
        fx = 0.6 + 0.35 * (k % 4) / 3
        if per_target == 3:  # rows of four, as many as it takes, spread over the height
            rows = -(-m // 4)
            fy = 0.15 + 0.7 * (k // 4) / max(rows - 1, 1)
        else:
            fy = 0.2 + 0.6 * ((k // 4) % 3) / 2 if m > 4 else 0.25 + 0.5 * (k % 2)
            fy += 0.03 * (k // 12)
        feats.append(_feature("target", {"type": "Point", "coordinates": _pt(fx, fy)},
                              id=f"t{k + 1}", approach_heading_deg=sides[k % len(sides)]))
    for k, (fx, fy) in enumerate([(0.25, 0.5), (0.42, 0.3), (0.42, 0.72)]):
        s = 0.012
        ring = [_pt(fx - s, fy - 3 * s), _pt(fx + s, fy - 3 * s), _pt(fx + s, fy + 3 * s), _pt(fx - s, fy + 3 * s),
                _pt(fx - s, fy - 3 * s)]
        feats.append(_feature("obstacle", {"type": "Polygon", "coordinates": [ring]}, id=f"block{k + 1}"))
    feats.append(_feature("threat", {"type": "Point", "coordinates": _pt(0.33, 0.62)}, id="sam1", radius_m=1200))
    feats.append(_feature("threat", {"type": "Point", "coordinates": _pt(0.52, 0.88)}, id="sam2", radius_m=1200))
    return {"type": "FeatureCollection", "features": feats,
            "mission": {"name": f"bench-fleet{n}: {n} aircraft, {m} targets, 80 x {height_km:g} km", "altitude_m": 300,
                        "safety_distance_m": 250,
                        "vehicle": {"speed_mps": 100, "speed_tolerance": 0.05, "max_lateral_accel_mps2": 10,
                                    "maneuver_lateral_accels_mps2": [10, 5]},
                        "network": {"lines": lines, "seed": 1}}}


def main() -> None:
    here = Path(__file__).resolve().parent
    for name, doc in (("fleet12", fleet_doc(12)), ("fleet24", fleet_doc(24)),
                      ("fleet12-24km", fleet_doc(12, height_km=24)),
                      ("fleet48", fleet_doc(48, height_km=32, per_target=3))):
        (here / f"{name}.geojson").write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote bench/{name}.geojson")


if __name__ == "__main__":
    main()
