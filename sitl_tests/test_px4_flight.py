"""A 25 m/s plan made from the PX4 SITL vehicles' own parameters (`params`, then `plan --params`) flown in PX4
SITL (SIH airplane) open loop arrives within a second of the plan, apart and on track, and the project's
fixed-wing model predicts the same flight."""

from __future__ import annotations

import json

import pytest

from gcs_planner.cli import main
from gcs_planner.sim import simulate_dir
from gcs_planner.sim.timing import px4_params

from .conftest import ROOT
from .px4 import requires_px4
from .px4_flight import PX4_PARAMS, fly_dir_px4, near_px4_home

pytestmark = requires_px4
LEAD_M = 1500.0  # run-ins 1.5 km, the climb ending amid them: the shortest flight (bench/ flies 2.5 km)
# each instance starts near its own run-in (px4_flight.own_start): 4.6 km to the release instead of 8.9 km
# from SIH's one start point, which took 40-50 s more per test (the benches keep the common start)


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """uav25 moved next to SIH's start, planned from the parameters `gcs-planner params` reads from the three PX4
    instances (PX4's timing model, its NPFG period and damping, NAV_ACC_RAD, roll and airspeed limits)."""
    work = tmp_path_factory.mktemp("px4flight")
    src = work / "uav25-px4.geojson"
    src.write_text(json.dumps(near_px4_home(json.loads((ROOT / "missions" / "uav25.geojson").read_text()), LEAD_M,
                                            center=True)))
    d = work / "plan"

    def prepare(fleet, gcs):
        links = [f"--link={v}={u}" for v, u in gcs.items()]
        sysids = [f"--sysid={v}={veh.sysid}" for v, veh in zip(gcs, fleet.vehicles)]
        assert main(["params", *links, *sysids, "--out", str(work / "params"), "-q"]) == 0
        assert main(["plan", str(src), "--out", str(d), "--no-plots", "-q",
                     *[f"--params={v}={work / 'params' / v}.parm" for v in gcs]]) == 0

    return d, fly_dir_px4(d, speedup=5.0, lead_m=LEAD_M, own_starts=True, prepare=prepare, scenario=src)


def test_planned_from_the_px4_vehicles_parameters(flown):
    d, _ = flown
    ap = json.loads((d / "summary.json").read_text())["autopilot_parameters"]
    assert ap["firmware"] == "px4" and ap["timing_model"] == "px4" and ap["defaults_used"] == []
    taken = ap["vehicles"]["a1"]["taken"]
    assert taken["wp_radius_m"]["parameter"] == "NAV_ACC_RAD" and taken["nav_period_s"]["parameter"] == "NPFG_PERIOD"


def test_px4_flies_the_plan_on_time_and_apart(flown):
    d, res = flown
    summary = json.loads((d / "summary.json").read_text())
    print(json.dumps({k: v for k, v in res.items() if k != "tracks"}, indent=1))
    assert set(res["vehicles"]) == {"a1", "a2", "a3"}
    for vid, r in res["vehicles"].items():
        assert r["flown_s"] is not None, f"{vid} never crossed its release and target lines"
        assert abs(r["error_s"]) <= 1.0, (vid, r)
        assert r["max_cross_track_m"] < 15.0, (vid, r)
        assert r["planned_s"] == pytest.approx(summary["mission_time_s"], abs=0.01)
    assert res["fleet"]["min_separation_m"] >= summary["safety_distance_m"]
    # the parameters the flight depends on were really set
    for got in res["params"].values():
        assert got["SIH_T_MAX"] == PX4_PARAMS["SIH_T_MAX"] and got["MIS_TKO_LAND_REQ"] == 0
    assert res["path_params"]["NAV_ACC_RAD"] is not None


def test_the_model_predicts_the_px4_flight(flown):
    """The project's fixed-wing model with its PX4 settings (simulate --autopilot px4) flies the same files to
    within 1 s of PX4 per vehicle (measured: 0.6 s at worst over two bench runs, 0.75 s with a runway day
    flying beside it; PX4 varied by up to 0.5 s between two such runs of the same plan)."""
    d, res = flown
    sim, _ = simulate_dir(d, params=px4_params())
    for vid, r in res["vehicles"].items():
        got = sim.doc["vehicles"][vid]
        assert abs(got["error_s"] - r["error_s"]) <= 1.0, (vid, got, r)
