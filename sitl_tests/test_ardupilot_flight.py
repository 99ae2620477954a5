"""Flight fidelity in ArduPlane SITL: the plan of missions/sitl4.geojson (four 25 m/s aircraft, 250 m turns)
made from the parameters `gcs-planner params` reads from the four real ArduPlane instances, then flown by
them open loop (10x speed-up; times on the vehicles' own clocks), against the plan and against the project's
calibrated fixed-wing model flying the same items; `upload` refuses a vehicle whose WP_RADIUS was changed
after the planning.
"""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from gcs_planner.cli import main
from gcs_planner.mavlink.link import Link, set_param
from gcs_planner.sim import simulate_dir
from gcs_planner.sim.timing import arduplane_params

from .ardupilot import requires_sitl
from .conftest import ROOT
from .sitl_flight import fly_dir

pytestmark = requires_sitl


def _set_on(plane, name: str, value: float) -> None:
    """PARAM_SET on one SITL vehicle, its echo checked."""
    link = Link(plane.url(1))
    try:
        hb = link.heartbeat(10)
        assert set_param(link, hb.get_srcSystem(), hb.get_srcComponent(), name, value) == value
    finally:
        link.close()


def _plan_from_the_vehicles(d, extra: tuple = (), refusal: dict | None = None):
    """A ``prepare(fleet)`` for fly_dir: `gcs-planner params` reads every SITL vehicle's parameters and `plan`
    plans sitl4 from them (the timing model, L1 period and damping, WP_RADIUS, roll and airspeed limits). With
    ``refusal``: then WP_RADIUS is changed on p1 and `upload` must refuse it (put back before the flight)."""
    def prepare(fleet):
        links = [f"--link=p{k + 1}={p.url(1)}" for k, p in enumerate(fleet.planes)]
        pdir = d.parent / f"{d.name}-params"
        assert main(["params", *links, "--out", str(pdir), "-q"]) == 0
        assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(d), "--no-plots", "-q",
                     *[f"--params=p{k + 1}={pdir}/p{k + 1}.parm" for k in range(len(fleet.planes))], *extra]) == 0
        if refusal is None:
            return
        _set_on(fleet.planes[0], "WP_RADIUS", 80.0)
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            refusal["rc"] = main(["upload", str(d), *links])
        refusal["stderr"] = err.getvalue()
        _set_on(fleet.planes[0], "WP_RADIUS", 50.0)

    return prepare


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    d = tmp_path_factory.mktemp("fly") / "sitl4"
    refusal: dict = {}
    res = fly_dir(d, speedup=10.0, first_instance=6, log=lambda *a: None, scenario=ROOT / "missions" / "sitl4.geojson",
                  prepare=_plan_from_the_vehicles(d, refusal=refusal))
    return d, res, refusal


def test_planned_from_the_vehicles_parameters(flown):
    d, _, _ = flown
    ap = json.loads((d / "summary.json").read_text())["autopilot_parameters"]
    assert ap["firmware"] == "ardupilot" and ap["timing_model"] == "arduplane" and ap["defaults_used"] == []
    got = ap["vehicles"]["p3"]["parameters"]
    assert got == {"NAVL1_PERIOD": 15.0, "NAVL1_DAMPING": 0.75, "WP_RADIUS": 50.0, "ROLL_LIMIT_DEG": 65.0,
                   "AIRSPEED_MIN": 10.0, "AIRSPEED_MAX": 30.0}, got
    assert ap["vehicles"]["p3"]["taken"]["wp_radius_m"]["parameter"] == "WP_RADIUS"


def test_upload_refuses_a_vehicle_whose_wp_radius_changed_after_planning(flown):
    _, _, refusal = flown
    assert refusal["rc"] == 4, refusal
    assert "WP_RADIUS" in refusal["stderr"] and "p1" in refusal["stderr"], refusal["stderr"]


def test_sitl_arrivals_within_half_a_second_of_plan_and_apart(flown):
    """Open loop (no `fly`): each arrival within 0.5 s of the plan, the fleet within 0.5 s of each other."""
    d, res, _ = flown
    summary = json.loads((d / "summary.json").read_text())
    for vid, v in res["vehicles"].items():
        assert v["error_s"] is not None, f"{vid} never crossed its release or target line"
        assert abs(v["error_s"]) <= 0.5, (vid, v)
    errors = [v["error_s"] for v in res["vehicles"].values()]
    assert max(errors) - min(errors) <= 0.5, errors
    for vid, v in res["vehicles"].items():
        assert v["max_cross_track_m"] <= summary["tracking_margin_m"], (vid, v)
    assert res["fleet"]["min_separation_m"] >= summary["safety_distance_m"]
    print("SITL flight:", {k: (v["error_s"], v["max_cross_track_m"]) for k, v in res["vehicles"].items()})


def test_model_and_sitl_agree(flown):
    """The model the planner compensates with flies the same items within 0.5 s and 10 m of ArduPlane."""
    d, res, _ = flown
    model, _ = simulate_dir(d, None, arduplane_params(15.0, 0.75, 50.0))
    for vid, v in res["vehicles"].items():
        m = model.doc["vehicles"][vid]
        assert abs(v["flown_s"] - m["flown_arrival_s"]) <= 0.5, (vid, v["flown_s"], m["flown_arrival_s"])
        assert abs(v["max_cross_track_m"] - m["max_cross_track_m"]) <= 10.0, (vid, v, m)


WIND = (250.0, 5.0)  # SIM_WIND_DIR (from), SIM_WIND_SPD


@pytest.fixture(scope="module")
def flown_in_wind(tmp_path_factory):
    d = tmp_path_factory.mktemp("fly-wind") / "sitl4"
    return d, fly_dir(d, speedup=10.0, first_instance=6, params={"SIM_WIND_DIR": WIND[0], "SIM_WIND_SPD": WIND[1]},
                      log=lambda *a: None, scenario=ROOT / "missions" / "sitl4.geojson",
                      prepare=_plan_from_the_vehicles(d, ("--wind", str(WIND[0]), str(WIND[1]))))


def test_sitl_in_wind_arrives_within_0_75_s_of_the_wind_plan_and_apart(flown_in_wind):
    """Planned with the wind ArduPlane SITL flies (5 m/s from 250 deg) and flown in it: on time, apart."""
    d, res = flown_in_wind
    summary = json.loads((d / "summary.json").read_text())
    assert summary["wind"] == {"from_deg": WIND[0], "speed_mps": WIND[1]}
    for vid, v in res["vehicles"].items():
        assert v["error_s"] is not None, f"{vid} never crossed its release or target line"
        assert abs(v["error_s"]) <= 0.75, (vid, v)
        # the wind is real: ground speed and airspeed differ by metres per second on average
        assert abs(v["mean_groundspeed"] - summary["vehicles"][vid]["airspeed_mps"]) > 1.0, (vid, v)
    assert res["fleet"]["min_separation_m"] >= summary["safety_distance_m"]
    print("SITL flight in wind:", {k: (v["error_s"], v["max_cross_track_m"]) for k, v in res["vehicles"].items()})
