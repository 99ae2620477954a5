"""LocalFrame: round trips, distances vs WGS84 geodesics, headings, antimeridian and 70 deg N."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import Geod

from gcs_planner.geodesy import LocalFrame, densify_lonlat, eas_to_tas, tas_to_eas

GEOD = Geod(ellps="WGS84")
CENTRES = [(8.4, 47.4), (179.95, 10.0), (-179.9, -35.0), (25.0, 70.0), (-60.0, -79.5), (0.0, 0.0)]


def _ring_points(lon0, lat0, n=400, rmax=50_000.0, seed=0):
    rng = np.random.default_rng(seed)
    az = rng.uniform(0, 360, n)
    r = rmax * np.sqrt(rng.uniform(0, 1, n))
    lon, lat, _ = GEOD.fwd(np.full(n, lon0), np.full(n, lat0), az, r)
    return np.asarray(lon), np.asarray(lat)


@pytest.mark.parametrize("lon0,lat0", CENTRES)
def test_round_trip_below_1mm(lon0, lat0):
    fr = LocalFrame(lon0, lat0)
    lon, lat = _ring_points(lon0, lat0, rmax=80_000)
    x, y = fr.to_xy(lon, lat)
    lon2, lat2 = fr.to_lonlat(x, y)
    _, _, d = GEOD.inv(lon, lat, lon2, lat2)
    assert np.max(d) < 1e-3


@pytest.mark.parametrize("lon0,lat0", CENTRES)
def test_planar_distances_match_geodesics(lon0, lat0):
    fr = LocalFrame(lon0, lat0)
    lon, lat = _ring_points(lon0, lat0, n=300, rmax=50_000, seed=1)
    x, y = fr.to_xy(lon, lat)
    i, j = np.triu_indices(len(lon), k=1)
    _, _, g = GEOD.inv(lon[i], lat[i], lon[j], lat[j])
    p = np.hypot(x[i] - x[j], y[i] - y[j])
    far = g > 100.0
    rel = np.abs(p[far] - g[far]) / g[far]
    assert rel.max() < 1e-4  # 0.01 %


@pytest.mark.parametrize("lon0,lat0", CENTRES)
def test_headings_at_the_point(lon0, lat0):
    fr = LocalFrame(lon0, lat0)
    lon, lat = _ring_points(lon0, lat0, n=200, rmax=50_000, seed=2)
    hdg = np.random.default_rng(3).uniform(0, 360, len(lon))
    ang = fr.heading_to_angle(lon, lat, hdg)
    # independent reference: a 20 m geodesic step projected into the plane
    lon2, lat2, _ = GEOD.fwd(lon, lat, hdg, np.full(len(lon), 20.0))
    x1, y1 = fr.to_xy(lon, lat)
    x2, y2 = fr.to_xy(lon2, lat2)
    ref = np.arctan2(y2 - y1, x2 - x1)
    err = np.degrees(np.abs((ang - ref + np.pi) % (2 * np.pi) - np.pi))
    assert err.max() < 0.01
    back = fr.angle_to_heading(x1, y1, ang)
    err2 = np.abs((back - hdg + 180) % 360 - 180)
    assert err2.max() < 0.01


def test_meridian_convergence_is_accounted_for():
    fr = LocalFrame(8.4, 70.0)
    # 40 km east of the centre north is clearly rotated against +y
    lon, lat, _ = GEOD.fwd(8.4, 70.0, 90.0, 40_000.0)
    a = float(fr.heading_to_angle(lon, lat, 0.0))
    assert abs(np.degrees(a) - 90.0) > 0.5


def test_antimeridian_frame_and_unwrap():
    pts = np.array([[179.8, 10.0], [-179.8, 10.2], [179.9, 9.9]])
    fr = LocalFrame.around(pts)
    assert abs(abs(fr.lon0_deg) - 180.0) < 0.2
    x, y = fr.to_xy(pts[:, 0], pts[:, 1])
    assert np.ptp(x) < 50_000  # not wrapped round the globe
    lon, lat = fr.to_lonlat(x, y)
    assert np.allclose(((lon - pts[:, 0] + 180) % 360) - 180, 0, atol=1e-9)
    ring = densify_lonlat(np.array([[179.9, 10.0], [-179.9, 10.0], [-179.9, 10.1], [179.9, 10.1], [179.9, 10.0]]))
    rx, _ = fr.to_xy(ring[:, 0], ring[:, 1])
    assert np.ptp(rx) < 30_000  # the short way across the antimeridian


def test_scenario_across_antimeridian_at_70n(small):
    from gcs_planner.scenario import parse_scenario

    def shift(c):
        lon = c[0] - 8.40 + 180.0
        lon = (lon + 180) % 360 - 180
        return [lon, c[1] + 22.6]

    for f in small["features"]:
        g = f["geometry"]
        if g["type"] == "Point":
            g["coordinates"] = shift(g["coordinates"])
        else:
            g["coordinates"] = [[shift(c) for c in ring] for ring in g["coordinates"]]
    sc = parse_scenario(small)
    xs = [v.xy[0] for v in sc.vehicles] + [t.xy[0] for t in sc.targets]
    assert max(abs(x) for x in xs) < 10_000
    assert sc.area.area / 1e6 == pytest.approx(15.0 * 11.1 * np.cos(np.radians(70.0)) / np.cos(np.radians(47.4)),
                                               rel=0.05)


def test_airspeed_conversion():
    assert tas_to_eas(100.0, 0.0) == pytest.approx(100.0)
    e = tas_to_eas(100.0, 300.0)
    assert e < 100.0 and 100.0 / e == pytest.approx(1.0148, abs=0.001)  # about +1.5 % per 300 m
    assert eas_to_tas(e, 300.0) == pytest.approx(100.0)
