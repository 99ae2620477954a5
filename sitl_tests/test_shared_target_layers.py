"""Altitude layers flown by real autopilots: fig8 at a quarter scale (missions/fig8q.geojson, four 25 m/s
aircraft onto one target from four sides) in ArduPlane SITL, upload, start --arm and `fly` over one port.
Every arrival within 0.5 s of its time, and the aircraft really hold their layers: measured from the
harness's own telemetry (not fly's), each crosses the target at its layer's altitude and no two come
closer than the vertical spacing in 3D.

Skipped with a reason unless ARDUPILOT_SITL names the binary (.ci/run sets it). Instances 14-17.
"""

from __future__ import annotations

import json

import numpy as np

from gcs_planner.cli import main
from gcs_planner.scenario import load_scenario

from .ardupilot import requires_sitl
from .conftest import ROOT, free_udp_port

pytestmark = requires_sitl


def _local(sc, samples: list) -> np.ndarray:
    """(t, x, y, altitude) of the harness's GLOBAL_POSITION_INT samples (t, lat, lon, relative alt)."""
    a = np.array(samples, float)
    x, y = sc.frame.to_xy(a[:, 2], a[:, 1])
    return np.column_stack([a[:, 0], x, y, a[:, 3]])


def test_fig8_quarter_scale_four_aircraft_hold_their_layers_over_one_target(tmp_path):
    from .sitl_flight import fly_one_port

    d = tmp_path / "fig8q"
    assert main(["plan", str(ROOT / "missions" / "fig8q.geojson"), "--out", str(d), "--no-plots", "-q",
                 "--l1-period", "15", "--wp-radius", "50", "--timing-model", "arduplane"]) == 0
    summary = json.loads((d / "summary.json").read_text())
    layers = next(iter(summary["shared_targets"]["targets"].values()))
    assert sorted(r["altitude_m"] for r in layers.values()) == [100.0, 140.0, 180.0, 220.0]
    res = fly_one_port(d, tmp_path, free_udp_port(), speedup=5.0, first_instance=14, log=lambda *a: print(*a))
    fly = res["fly"]
    assert fly is not None, res["fly_stderr"]
    errs = {v: r["arrival_error_s"] for v, r in fly["vehicles"].items()}
    sc = load_scenario(d / "scenario.geojson")
    tgt = np.asarray(sc.target(summary["vehicles"]["uav1"]["target"]).xy)
    tracks = {v: _local(sc, s) for v, s in res["tracks"].items()}
    over = {}
    for v, a in tracks.items():  # the altitude where the aircraft passes closest to the target point
        k = int(np.argmin(np.hypot(a[:, 1] - tgt[0], a[:, 2] - tgt[1])))
        over[v] = round(float(a[k, 3]), 1)
    # pairwise 3D distance, each from its release to its arrival. Every SITL instance has a clock of its own:
    # each track is put on fly's mission clock by the one offset that puts its own target crossing (the
    # harness's) at the arrival fly measured
    rel, arr = {}, {}
    for v, r in res["vehicles"].items():
        off = fly["vehicles"][v]["measured_arrival_s"] - r["arrival_t"]
        tracks[v][:, 0] += off
        rel[v], arr[v] = r["release_t"] + off, r["arrival_t"] + off
    d3 = np.inf
    ids = list(tracks)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            g = np.arange(max(rel[a], rel[b]), min(arr[a], arr[b]), 0.1)
            pa = np.column_stack([np.interp(g, tracks[a][:, 0], tracks[a][:, c]) for c in (1, 2, 3)])
            pb = np.column_stack([np.interp(g, tracks[b][:, 0], tracks[b][:, c]) for c in (1, 2, 3)])
            d3 = min(d3, float(np.sqrt(((pa - pb) ** 2).sum(1)).min()))
    print(f"fig8q layers: fly exit {res['fly_rc']}, arrival errors {errs}, over the target at {over} "
          f"(planned { {v: r['altitude_m'] for v, r in layers.items()} }), min 3D distance {d3:.1f} m (harness), "
          f"{fly['measured_min_distance_3d_m']} m (fly), horizontal rule {fly['measured_min_separation_m']} m, "
          f"wall {res['wall_s']} s")
    assert res["fly_rc"] == 0, res["fly_stderr"]
    assert len(errs) == 4 and all(e is not None and abs(e) <= 0.5 for e in errs.values()), errs
    vsp = sc.mission.vertical_spacing_m
    assert d3 >= vsp and fly["measured_min_distance_3d_m"] >= vsp
    assert fly["separation_failure"] is None
    for v, r in layers.items():
        assert abs(over[v] - r["altitude_m"]) <= 5.0, (v, over[v], r["altitude_m"])  # within the layer margin
