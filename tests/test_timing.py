"""Timing models, air temperature and the tracking margin."""

from __future__ import annotations

import dataclasses
import json

import pytest

from gcs_planner.cli import main
from gcs_planner.coordinate import plan_mission
from gcs_planner.geodesy import Atmosphere, density_ratio
from gcs_planner.mission import fleet_missions
from gcs_planner.scenario import load_scenario, parse_scenario, with_overrides
from gcs_planner.sim import simulate_dir
from gcs_planner.sim.timing import arduplane_params

from .conftest import ROOT, small_doc

SITL4 = ROOT / "missions" / "sitl4.geojson"


def test_isa_atmosphere_is_the_default_and_temperature_changes_density():
    assert Atmosphere().density_ratio(600.0) == pytest.approx(density_ratio(600.0))
    # the ISA temperature given explicitly is the same air
    isa = Atmosphere(home_alt_amsl_m=500.0, home_temp_c=15.0 - 6.5 * 0.5)
    assert isa.density_ratio(600.0) == pytest.approx(density_ratio(600.0), rel=1e-4)
    warm = Atmosphere(home_alt_amsl_m=500.0, home_temp_c=29.0)
    # warmer air is thinner: a given true airspeed needs less equivalent airspeed
    assert warm.tas_to_eas(25.0, 600.0) < isa.tas_to_eas(25.0, 600.0)
    assert warm.eas_to_tas(warm.tas_to_eas(25.0, 600.0), 600.0) == pytest.approx(25.0)
    # the ratio measured in ArduPlane SITL at 600 m AMSL (track speed / EAS)
    assert warm.eas_to_tas(1.0, 600.0) == pytest.approx(1.060, abs=0.001)


def test_air_temperature_is_validated():
    doc = small_doc()
    doc["mission"]["air_temperature_c"] = 80
    from gcs_planner.errors import ScenarioError

    with pytest.raises(ScenarioError, match="mission.air_temperature_c"):
        parse_scenario(doc)


@pytest.fixture(scope="module")
def sitl4_plan():
    return plan_mission(load_scenario(SITL4))


def test_geometric_is_the_default_and_unchanged(tmp_path, sitl4_plan):
    d = tmp_path / "g"
    assert main(["plan", str(SITL4), "--out", str(d), "--no-plots", "-q"]) == 0
    s = json.loads((d / "summary.json").read_text())
    assert s["timing_model"] == {"model": "geometric"} and s["tracking_margin_m"] == 0
    for vm in fleet_missions(sitl4_plan):
        assert s["vehicles"][vm.vehicle_id]["commanded_speed_mps"] == pytest.approx(vm.commanded_speed_mps, abs=1e-5)


def test_arduplane_timing_model_makes_the_model_arrive_on_time(tmp_path):
    g, a = tmp_path / "g", tmp_path / "a"
    common = ["--no-plots", "-q", "--l1-period", "15", "--wp-radius", "50"]
    assert main(["plan", str(SITL4), "--out", str(g), *common]) == 0
    assert main(["plan", str(SITL4), "--out", str(a), *common, "--timing-model", "arduplane"]) == 0
    params = arduplane_params(15.0, 0.75, 50.0)
    before, _ = simulate_dir(g, None, params)
    after, _ = simulate_dir(a, None, params)
    errs_before = [v["error_s"] for v in before.doc["vehicles"].values()]
    errs_after = [v["error_s"] for v in after.doc["vehicles"].values()]
    assert max(errs_before) > 0.8  # the turns cost time in the model...
    assert max(abs(e) for e in errs_after) <= 0.05  # ...and the compensated speeds win it back
    s = json.loads((a / "summary.json").read_text())
    tm = s["timing_model"]
    assert tm["model"] == "arduplane" and s["tracking_margin_m"] == 10.0 and s["required_separation_m"] == 110.0
    # more turning, more compensation
    turn_rank = sorted(tm["vehicles"], key=lambda v: tm["vehicles"][v]["speed_change_pct"])
    assert turn_rank[0] == "p1" and turn_rank[-1] == "p4"
    for v, r in tm["vehicles"].items():
        assert r["commanded_speed_mps"] == pytest.approx(s["vehicles"][v]["commanded_speed_mps"], abs=1e-4)
        assert abs(r["model_arrival_s"] - s["vehicles"][v]["arrival_time_s"]) <= 0.05


def test_tracking_margin_widens_the_planned_separation():
    sc = parse_scenario(small_doc())
    base = plan_mission(sc)
    margin = (base.min_separation_m - sc.mission.safety_distance_m) / 2 + 20.0
    wide = with_overrides(sc, tracking_margin_m=margin)
    assert wide.mission.required_separation_m == pytest.approx(base.min_separation_m + 40.0)
    try:
        plan = plan_mission(wide)
    except Exception as e:  # noqa: BLE001 - infeasible is an acceptable answer, a too-close plan is not
        from gcs_planner.errors import InfeasibleError

        assert isinstance(e, InfeasibleError)
        return
    assert plan.min_separation_m >= wide.mission.required_separation_m


def test_tracking_margin_option_is_validated(tmp_path, capsys):
    assert main(["plan", str(SITL4), "--out", str(tmp_path / "x"), "--tracking-margin", "-1"]) == 2
    assert "--tracking-margin" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_scenario_tracking_margin_field(tmp_path):
    doc = small_doc()
    doc["mission"]["tracking_margin_m"] = 5
    sc = parse_scenario(doc)
    assert sc.mission.required_separation_m == sc.mission.safety_distance_m + 10
    assert dataclasses.replace(sc.mission, tracking_margin_m=0).required_separation_m == sc.mission.safety_distance_m
