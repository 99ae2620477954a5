"""Altitude layers over shared targets and the separation rule that counts them (horizontal safety distance
or vertical spacing, no silent exemption)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs_planner.cli import main
from gcs_planner.errors import ScenarioError
from gcs_planner.geodesy import GEOD
from gcs_planner.mavlink.files import read_plan
from gcs_planner.scenario import load_scenario, parse_scenario
from gcs_planner.separation import SeparationRule, vertical_exemption

from .conftest import ROOT

DT = 0.25


def _plan(tmp_path, name: str, edit=None, page: bool = False) -> tuple:
    """Plan a bundled mission (``edit`` changes its mission object first); (exit code, dir, scenario)."""
    doc = json.loads((ROOT / "missions" / f"{name}.geojson").read_text())
    if edit:
        edit(doc["mission"])
    src = tmp_path / f"{name}.geojson"
    src.write_text(json.dumps(doc))
    d = tmp_path / f"{name}-out"
    rc = main(["plan", str(src), "--out", str(d), "-q", *(() if page else ("--no-plots",))])
    return rc, d, load_scenario(src)


def _file_tracks(d, sc) -> dict:
    """Every vehicle's flight as its files give it, sampled every DT from its release to its target:
    (x, y, altitude) and its target point. Leg times: slant length over the leg's true airspeed."""
    summary = json.loads((d / "summary.json").read_text())
    air, home = sc.mission.atmosphere, sc.mission.home_alt_amsl_m
    out = {}
    for v in sc.vehicles:
        _, items, _ = read_plan(d / f"{v.id}.plan")
        eas = next(it.param2 for it in items if it.command == 178)
        navs = [it for it in items if it.command == 16]
        info = summary["vehicles"][v.id]
        tgt = sc.target(info["target"])
        k = next(i for i, it in enumerate(navs) if abs(it.x - tgt.lat_deg) < 1e-9 and abs(it.y - tgt.lon_deg) < 1e-9)
        lat = np.array([it.x for it in navs[: k + 1]])
        lon = np.array([it.y for it in navs[: k + 1]])
        z = np.array([it.z for it in navs[: k + 1]])
        _, _, seg = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
        tas = np.array([air.eas_to_tas(eas, home + zk) for zk in z[1:]])
        t = np.concatenate([[0.0], np.cumsum(np.hypot(seg, np.diff(z)) / tas)])
        x, y = sc.frame.to_xy(lon, lat)
        g = np.arange(0.0, t[-1] + 1e-9, DT)
        # the target point (fig8's four targets are one point approached from four sides)
        out[v.id] = (np.column_stack([np.interp(g, t, x), np.interp(g, t, y), np.interp(g, t, z)]),
                     (round(tgt.lon_deg, 7), round(tgt.lat_deg, 7)))
    return out


@pytest.mark.parametrize("name", ["fig8", "fig10", "uav25"])
def test_aircraft_sharing_a_target_are_apart_horizontally_or_vertically_at_every_instant(name, tmp_path):
    """Measured here on the files themselves, without the project's separation code: at every sampled
    instant each pair bound for one target is either the safety distance apart horizontally or the vertical
    spacing apart vertically; and over the target itself they are on different altitudes."""
    rc, d, sc = _plan(tmp_path, name)
    assert rc == 0
    tracks = _file_tracks(d, sc)
    dsafe, vsp = sc.mission.safety_distance_m, sc.mission.vertical_spacing_m
    shared = 0
    ids = list(tracks)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            (pa, ta), (pb, tb) = tracks[a], tracks[b]
            if ta != tb:  # bound for different points
                continue
            shared += 1
            k = min(len(pa), len(pb))
            horiz = np.hypot(pa[:k, 0] - pb[:k, 0], pa[:k, 1] - pb[:k, 1])
            vert = np.abs(pa[:k, 2] - pb[:k, 2])
            bad = (horiz < dsafe) & (vert < vsp)
            assert not bad.any(), (a, b, float(horiz[bad].min()), float(vert[bad].max()))
            assert horiz.min() < dsafe  # they do converge: without the layers this pair would fail
            assert abs(pa[-1, 2] - pb[-1, 2]) >= vsp + 10.0 - 1e-6  # one layer step apart over the target
    assert shared > 0
    summary = json.loads((d / "summary.json").read_text())
    layers = summary["shared_targets"]
    assert layers["separation"] == "layers" and layers["vertical_spacing_m"] == vsp
    # verify (the project's own check, now counting altitudes) passes the files, and names the rule's figure
    assert main(["verify", str(d), "-q"]) == 0


def test_the_files_climb_before_the_safety_radius_and_hold_the_layer_to_the_exit(tmp_path):
    rc, d, sc = _plan(tmp_path, "fig8")
    assert rc == 0
    summary = json.loads((d / "summary.json").read_text())
    lay = summary["shared_targets"]["targets"]["south/west/north/east"]  # four targets on one point
    assert sorted(r["layer"] for r in lay.values()) == [0, 1, 2, 3]  # four aircraft onto one point: four layers
    for vid, r in lay.items():
        _, items, _ = read_plan(d / f"{vid}.plan")
        z = [it.z for it in items if it.command == 16]
        assert z[-1] == z[-2] == r["altitude_m"] == 300.0 + 40.0 * r["layer"]  # target and exit waypoint
        if r["layer"]:
            # the climb at the planned rate: rise x v / rate metres of path, ending where the planned separation
            # of the target begins
            run = r["climb_to_m"] - r["climb_from_m"]
            assert run == pytest.approx(40.0 * r["layer"] * 100.0 / 2.5, rel=1e-3)
            assert r["climb_to_m"] < summary["vehicles"][vid]["length_m"] - sc.mission.safety_distance_m


def test_converging_at_one_altitude_when_the_scenario_says_it_is_intended(tmp_path, capsys):
    rc, d, sc = _plan(tmp_path, "fig8", lambda m: m.update(shared_target_separation="none"), page=True)
    assert rc == 0
    summary = json.loads((d / "summary.json").read_text())
    assert summary["shared_targets"]["separation"] == "none"
    assert "converging at one altitude is intended" in summary["shared_targets"]["note"]
    for v in sc.vehicles:
        _, items, _ = read_plan(d / f"{v.id}.plan")
        assert {it.z for it in items if it.command == 16} == {300.0}
    page = (d / "mission.html").read_text()
    assert "converging at one altitude is intended" in page


def test_a_layer_that_cannot_be_climbed_to_in_time_fails_and_says_what_to_change(tmp_path, capsys):
    rc, d, _ = _plan(tmp_path, "uav25", lambda m: m["vehicle"].update(climb_rate_mps=0.05))
    assert rc == 3
    err = capsys.readouterr().err
    assert "to climb 40 m to its layer over bridge" in err and "climb_rate_mps" in err
    assert not d.exists()  # nothing half-written


def test_scenario_fields_are_checked_by_name():
    doc = json.loads((ROOT / "missions" / "uav25.geojson").read_text())
    doc["mission"].update(shared_target_separation="stacked", vertical_spacing_m=-5)
    doc["mission"]["vehicle"]["climb_rate_mps"] = 0
    with pytest.raises(ScenarioError) as e:
        parse_scenario(doc)
    text = str(e.value)
    for field in ("mission.shared_target_separation", "mission.vertical_spacing_m", "mission.vehicle.climb_rate_mps"):
        assert field in text


def test_vertical_exemption_needs_the_spacing_at_both_ends_of_a_step_on_one_side():
    za = np.array([100.0, 100.0, 100.0, 100.0, 100.0])
    zb = np.array([140.0, 131.0, 129.0, 60.0, 140.0])  # above, above, too close, below, above (crossing)
    ex = vertical_exemption(za, zb, 30.0)
    assert ex.tolist() == [True, False, False, False, True]
    rule = SeparationRule(100.0, vertical_m=30.0)
    a = np.zeros((5, 2))
    assert rule.exemption(a, a, np.zeros(2), np.zeros(2), za, zb).tolist() == ex.tolist()
    assert rule.exemption(a, a, np.zeros(2), np.zeros(2)) is None  # no altitudes, no exemption at all
    near = SeparationRule(100.0, vertical_m=30.0, shared_target_exempt=True).exemption(a, a, np.zeros(2), np.zeros(2))
    assert near.all()  # the explicit exemption: both inside the shared target's radius


def test_simulate_measures_the_layers(tmp_path):
    rc, d, sc = _plan(tmp_path, "fig8")
    assert rc == 0
    assert main(["simulate", str(d), "-q"]) == 0
    flight = json.loads((d / "flight.json").read_text())
    assert flight["fleet"]["min_separation_m"] >= sc.mission.safety_distance_m
    # the four meet over the target at least one layer (40 m) apart; the model holds its altitude exactly
    assert 40.0 - 1e-6 <= flight["fleet"]["min_distance_3d_m"] < 100.0
