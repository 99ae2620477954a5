"""Flight fidelity in ArduPlane SITL: the plan of missions/sitl4.geojson (four 25 m/s aircraft, 250 m turns)
flown by four real ArduPlane instances (10x speed-up; times on the vehicles' own clocks), against the plan
and against the project's calibrated fixed-wing model flying the same items.
"""

from __future__ import annotations

import json

import pytest

from gcs_planner.cli import main
from gcs_planner.sim import simulate_dir
from gcs_planner.sim.timing import arduplane_params

from .ardupilot import requires_sitl
from .conftest import ROOT
from .sitl_flight import fly_dir

pytestmark = requires_sitl


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    d = tmp_path_factory.mktemp("fly") / "sitl4"
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(d), "--no-plots", "-q",
                 "--l1-period", "15", "--wp-radius", "50", "--timing-model", "arduplane"]) == 0
    return d, fly_dir(d, speedup=10.0, first_instance=6, log=lambda *a: None)


def test_sitl_arrivals_within_a_second_of_plan_and_apart(flown):
    d, res = flown
    summary = json.loads((d / "summary.json").read_text())
    for vid, v in res["vehicles"].items():
        assert v["error_s"] is not None, f"{vid} never crossed its release or target line"
        assert abs(v["error_s"]) <= 1.0, (vid, v)
        assert v["max_cross_track_m"] <= summary["tracking_margin_m"], (vid, v)
    assert res["fleet"]["min_separation_m"] >= summary["safety_distance_m"]
    print("SITL flight:", {k: (v["error_s"], v["max_cross_track_m"]) for k, v in res["vehicles"].items()})


def test_model_and_sitl_agree(flown):
    """The model the planner compensates with flies the same items within 0.5 s and 10 m of ArduPlane."""
    d, res = flown
    model, _ = simulate_dir(d, None, arduplane_params(15.0, 0.75, 50.0))
    for vid, v in res["vehicles"].items():
        m = model.doc["vehicles"][vid]
        assert abs(v["flown_s"] - m["flown_arrival_s"]) <= 0.5, (vid, v["flown_s"], m["flown_arrival_s"])
        assert abs(v["max_cross_track_m"] - m["max_cross_track_m"]) <= 10.0, (vid, v, m)


WIND = (250.0, 5.0)  # SIM_WIND_DIR (from), SIM_WIND_SPD


@pytest.fixture(scope="module")
def flown_in_wind(tmp_path_factory):
    d = tmp_path_factory.mktemp("fly-wind") / "sitl4"
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(d), "--no-plots", "-q",
                 "--l1-period", "15", "--wp-radius", "50", "--timing-model", "arduplane",
                 "--wind", str(WIND[0]), str(WIND[1])]) == 0
    return d, fly_dir(d, speedup=10.0, first_instance=6, params={"SIM_WIND_DIR": WIND[0], "SIM_WIND_SPD": WIND[1]},
                      log=lambda *a: None)


def test_sitl_in_wind_arrives_within_1_5_s_of_the_wind_plan_and_apart(flown_in_wind):
    """Planned with the wind ArduPlane SITL flies (5 m/s from 250 deg) and flown in it: on time, apart."""
    d, res = flown_in_wind
    summary = json.loads((d / "summary.json").read_text())
    assert summary["wind"] == {"from_deg": WIND[0], "speed_mps": WIND[1]}
    for vid, v in res["vehicles"].items():
        assert v["error_s"] is not None, f"{vid} never crossed its release or target line"
        assert abs(v["error_s"]) <= 1.5, (vid, v)
        # the wind is real: ground speed and airspeed differ by metres per second on average
        assert abs(v["mean_groundspeed"] - summary["vehicles"][vid]["airspeed_mps"]) > 1.0, (vid, v)
    assert res["fleet"]["min_separation_m"] >= summary["safety_distance_m"]
    print("SITL flight in wind:", {k: (v["error_s"], v["max_cross_track_m"]) for k, v in res["vehicles"].items()})
