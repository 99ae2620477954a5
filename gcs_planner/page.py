"""The mission page: one self-contained HTML file (no network, no CDN) showing the fleet on a map in
geographic coordinates and in time, built from a plan directory's files.

`plan` writes ``DIR/mission.html``; `simulate` writes ``DIR/flight.html`` and `fly` ``DIR/fly.html``
(the same page with what was flown beside the plan). The page's data is one JSON object embedded in
the file; the drawing code is ``page_template.html`` next to this module.

Map projection (documented so that a test can check marker positions independently): SVG user
coordinates ``x = (lon - lon0) * cos(lat0)``, ``y = -(lat - lat0)`` in degrees, ``(lon0, lat0)`` the
centre of the area's bounds; the page exposes ``gcsPage.view`` with ``lon0``, ``lat0``, ``coslat``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .arrays import unique
from .checks import min_separation_at
from .colors import vehicle_color
from .rounding import rounded
from .scenario import Scenario, load_scenario

TEMPLATE = Path(__file__).with_name("page_template.html")
MAX_CHART_POINTS = 300
SEPARATION_DT_S = 0.5


def _r(v: float, n: int = 6) -> float:
    return round(float(v), n)


def _ring(coords) -> list[list[float]]:
    return rounded(np.asarray(coords)[:, :2], 6)


def _circle_lonlat(sc: Scenario, xy, radius: float, n: int = 72) -> list[list[float]]:
    a = np.linspace(0.0, 2 * math.pi, n + 1)
    lon, lat = sc.frame.to_lonlat(xy[0] + radius * np.cos(a), xy[1] + radius * np.sin(a))
    return rounded(np.column_stack([lon, lat]), 6)


def _geometry(sc: Scenario) -> dict:
    """Area, obstacles (every polygon with its holes), threat circles, targets, release points."""
    return {
        "area": _ring(sc.area_lonlat),
        "obstacles": [{"name": o.id or o.name or f"obstacle {o.feature_index}",
                       "polygons": [[_ring(r) for r in poly] for poly in o.rings_lonlat]} for o in sc.obstacles],
        "threats": [{"name": t.id or t.name or f"threat {t.feature_index}", "radius_m": t.radius_m,
                     "centre": [_r(t.lon_deg), _r(t.lat_deg)], "ring": _circle_lonlat(sc, t.xy, t.radius_m)}
                    for t in sc.threats],
        "targets": [{"id": t.id, "lonlat": [_r(t.lon_deg), _r(t.lat_deg)],
                     "approach_deg": list(t.approach_headings_deg)} for t in sc.targets],
    }


def _separation_low(sc: Scenario, paths: dict, targets: dict, T: float) -> dict | None:
    """The fleet's closest pair over the planned paths (vehicle -> (t, x, y, z), local metres) and when it
    happens, by the scenario's separation rule as in `verify` (each until it arrives; pairs held a layer
    apart do not count)."""
    if len(paths) < 2:
        return None
    grid = np.arange(0.0, T + 1e-9, SEPARATION_DT_S)
    tracks = {}
    for vid, (t, x, y, z) in paths.items():
        g = grid[grid <= t[-1] + 1e-9]
        tracks[vid] = (np.column_stack([np.interp(g, t, x), np.interp(g, t, y)]), targets[vid], np.interp(g, t, z))
    d, pair, k = min_separation_at(tracks, sc.mission.separation_rule)
    if pair is None or not math.isfinite(d):
        return None
    return {"m": round(d, 1), "pair": list(pair), "t_s": round(float(grid[max(k, 0)]), 2)}


def page_data(d: Path, flown: dict | None = None, flown_label: str = "", sc: Scenario | None = None) -> dict:
    """Everything the page shows, from DIR's scenario.geojson (or ``sc``, already loaded), summary.json
    and paths.geojson.

    ``flown``: vehicle -> {"t": [...], "lon": [...], "lat": [...], "arrival_error_s": x or None}."""
    d = Path(d)
    sc = sc if sc is not None else load_scenario(d / "scenario.geojson")
    summary = json.loads((d / "summary.json").read_text())
    all_feats = json.loads((d / "paths.geojson").read_text())["features"]
    feats = {f["properties"]["vehicle"]: f for f in all_feats
             if f["properties"].get("leg") is None}  # the timed paths (a runway's legs: below)
    legs: dict[str, list] = {}
    for f in all_feats:  # from a runway: the departure and the recovery, drawn beside the timed path
        if f["properties"].get("leg") is not None:
            c = np.asarray(f["geometry"]["coordinates"], float)
            keep = unique(np.r_[np.arange(0, len(c), max(1, len(c) // MAX_CHART_POINTS)), len(c) - 1])
            legs.setdefault(f["properties"]["vehicle"], []).append(
                {"leg": f["properties"]["leg"], "lon": rounded(c[keep, 0], 6), "lat": rounded(c[keep, 1], 6)})
    seq = summary.get("sequence") or {}
    order = seq.get("order") or []
    vehicles, paths, targets_xy = [], {}, {}
    T = float(summary["mission_time_s"])
    for v in sc.vehicles:
        f = feats.get(v.id)
        info = summary["vehicles"].get(v.id)
        if f is None or info is None:
            continue
        c = np.asarray(f["geometry"]["coordinates"], float)
        t = np.asarray(f["properties"]["times_s"], float)
        tgt = sc.target(info["target"])
        targets_xy[v.id] = np.asarray(tgt.xy)
        x, y = sc.frame.to_xy(c[:, 0], c[:, 1])
        z = np.asarray(f["properties"].get("altitudes_m") or np.full(len(t), v.altitude_m), float)
        paths[v.id] = (t, x, y, z)  # local metres, for the fleet's separation
        # distance to the target over time, for the small chart
        dist = np.hypot(x - tgt.xy[0], y - tgt.xy[1])
        step = max(1, len(t) // MAX_CHART_POINTS)
        keep = unique(np.r_[np.arange(0, len(t), step), len(t) - 1])
        vehicles.append({
            "id": v.id, "color": vehicle_color(sc, v.id), "target": info["target"],
            "release": [_r(v.lon_deg), _r(v.lat_deg)], "heading_deg": v.heading_deg,
            "airspeed_true_mps": info.get("airspeed_mps", info["speed_mps"]),
            "commanded_eas_mps": info.get("commanded_speed_mps"), "length_m": info["length_m"],
            "arrival_s": info["arrival_time_s"], "critical": bool(info.get("critical")),
            "slot": (order.index(v.id) + 1) if v.id in order else None,
            "t": rounded(t, 3), "lon": rounded(c[:, 0], 6), "lat": rounded(c[:, 1], 6),
            "chart": {"t": rounded(t[keep], 2), "km": rounded(dist[keep] / 1000, 3)},
            "alt_chart": {"t": rounded(t[keep], 2), "m": rounded(z[keep], 1)},
            **({"legs": legs[v.id]} if v.id in legs else {}),
        })
    if all(np.all(p[3] == vehicles[0]["alt_chart"]["m"][0]) for p in paths.values()):
        for rec in vehicles:  # one altitude for the whole fleet: no altitude strip
            del rec["alt_chart"]
    lons, lats = np.asarray(sc.area_lonlat)[:, 0], np.asarray(sc.area_lonlat)[:, 1]
    lon0, lat0 = (float(lons.min()) + float(lons.max())) / 2, (float(lats.min()) + float(lats.max())) / 2
    wind = sc.mission.wind
    return {
        "name": sc.mission.name, "arrival": sc.mission.arrival, "mission_time_s": T,
        "safety_distance_m": sc.mission.safety_distance_m,
        "delays_s": list(sc.mission.delays_s), "delay_mode": sc.mission.delay_mode,
        "wind": None if wind.calm else wind.as_dict(),
        "view": {"lon0": _r(lon0, 7), "lat0": _r(lat0, 7), "coslat": _r(math.cos(math.radians(lat0)), 9)},
        **_geometry(sc), "vehicles": vehicles,
        "fleet_min_separation": _separation_low(sc, paths, targets_xy, T),
        **({"shared_targets": summary["shared_targets"]} if summary.get("shared_targets") else {}),
        **({"schedule": summary["schedule"]} if summary.get("schedule") else {}),
        "flown": flown or {}, "flown_label": flown_label,
    }


def render(data: dict) -> str:
    """The HTML page with ``data`` embedded (``</`` escaped so that no string can close the script)."""
    blob = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    title = (data.get("name") or "mission").replace("&", "&amp;").replace("<", "&lt;")
    return TEMPLATE.read_text().replace("__TITLE__", title).replace("__DATA__", blob)


def write_page(d: Path, name: str = "mission.html", flown: dict | None = None, flown_label: str = "",
               sc: Scenario | None = None) -> Path:
    out = Path(d) / name
    out.write_text(render(page_data(d, flown, flown_label, sc)))
    return out


def flown_tracks(sc: Scenario, tracks: dict, errors: dict, dt_s: float = 1.0) -> dict:
    """Flown tracks for the page: vehicle -> (t, x, y) local, sampled every ``dt_s``; ``errors``: vehicle
    -> arrival error in s (or None)."""
    out = {}
    for vid, (t, x, y) in tracks.items():
        t, x, y = np.asarray(t, float), np.asarray(x, float), np.asarray(y, float)
        if len(t) < 2:
            continue
        g = np.arange(float(t[0]), float(t[-1]) + 1e-9, dt_s)
        lon, lat = sc.frame.to_lonlat(np.interp(g, t, x), np.interp(g, t, y))
        out[vid] = {"t": rounded(g, 2), "lon": rounded(lon, 6), "lat": rounded(lat, 6),
                    "arrival_error_s": errors.get(vid)}
    return out
