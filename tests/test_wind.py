"""Planning in the wind: ground speed, time-weighted network, airspeed solve, everything downstream."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from gcs_planner.cli import main
from gcs_planner.coordinate import plan_mission
from gcs_planner.errors import ScenarioError
from gcs_planner.network import build_network, path_points
from gcs_planner.network.build import design_speed
from gcs_planner.scenario import load_scenario, parse_scenario, with_overrides
from gcs_planner.wind import CALM, PathTiming, Wind, ground_speed, ground_speed_true, local_wind_vector

from .conftest import ROOT

PINS = json.loads((ROOT / "tests" / "data" / "still_air_figures.json").read_text())


def _plan_figures(d) -> dict:
    s = json.loads((d / "summary.json").read_text())
    return {"mission_time_s": s["mission_time_s"], "critical_vehicle": s["critical_vehicle"],
            "min_separation_m": s["min_separation_m"],
            "vehicles": {k: [v["target"], v["length_m"], v["speed_mps"], v["commanded_speed_mps"],
                             v["arrival_time_s"], v["mission_items"]] for k, v in s["vehicles"].items()}}


@pytest.mark.parametrize("name", sorted(PINS))
def test_still_air_plans_are_what_they_were_before_wind(name, tmp_path):
    """Figures recorded with the planner before it knew about wind (same assignment, lengths, speeds,
    commanded EAS, arrival times, item counts): a still-air plan must not move. Only aircraft that converge
    on a shared target at one time differ (fig8, fig10): they fly altitude layers, two more waypoints (the
    climb) and the lower equivalent airspeed of the same true airspeed higher up."""
    d = tmp_path / name
    assert main(["plan", str(ROOT / "missions" / f"{name}.geojson"), "--out", str(d), "--no-plots", "-q"]) == 0
    assert _plan_figures(d) == PINS[name]
    assert json.loads((d / "summary.json").read_text())["wind"] == {"from_deg": 0.0, "speed_mps": 0.0}


# ---------------------------------------------------------------- the wind triangle
def test_ground_speed_head_tail_and_cross_wind():
    w = np.array([0.0, -10.0])  # from the north: the air moves south (-y)
    north, south, east = math.pi / 2, -math.pi / 2, 0.0
    assert ground_speed(100.0, north, w) == pytest.approx(90.0)
    assert ground_speed(100.0, south, w) == pytest.approx(110.0)
    assert ground_speed(100.0, east, w) == pytest.approx(math.sqrt(100.0**2 - 10.0**2))
    # the true-course form agrees (course 0 = north, 90 = east)
    wind = Wind(0.0, 10.0)
    assert ground_speed_true(100.0, [0.0, 180.0, 90.0], wind) == pytest.approx(
        [90.0, 110.0, math.sqrt(100.0**2 - 10.0**2)])
    assert wind.true_vector() == pytest.approx((0.0, -10.0), abs=1e-12)
    assert Wind(270.0, 5.0).true_vector() == pytest.approx((5.0, 0.0), abs=1e-12)  # a west wind blows east


def test_local_wind_vector_follows_the_meteorological_convention():
    sc = load_scenario(ROOT / "missions" / "fig6.geojson")
    for frm, want in ((0, (0, -1)), (90, (-1, 0)), (180, (0, 1)), (270, (1, 0))):
        assert local_wind_vector(Wind(frm, 7.0), sc.frame) / 7.0 == pytest.approx(want, abs=1e-6)
    assert not local_wind_vector(CALM, sc.frame).any()


def test_airspeed_solve_is_exact_and_honours_the_window():
    rng = np.random.default_rng(4)
    ds = rng.uniform(10, 500, 40)
    course = rng.uniform(-math.pi, math.pi, 40)
    pt = PathTiming(ds, course, w=np.array([6.0, -3.0]))
    t_nom = pt.time(25.0)
    assert pt.time(24.0) > t_nom > pt.time(26.0)  # monotone in the airspeed
    va = pt.airspeed_for(t_nom * 1.03, 22.5, 27.5)
    assert pt.time(va) == pytest.approx(t_nom * 1.03, rel=1e-10) and va < 25.0
    assert math.isnan(pt.airspeed_for(t_nom * 1.5, 22.5, 27.5))  # would need to fly slower than 22.5
    assert pt.airspeed_for(t_nom * 1.5, 6.71, 250.0) < 22.5


# ---------------------------------------------------------------- the network in wind
@pytest.fixture(scope="module")
def windy_fig6():
    sc = with_overrides(load_scenario(ROOT / "missions" / "fig6.geojson"), wind=Wind(200.0, 10.0))
    return sc, build_network(sc, sc.vehicles[0].type, np.random.default_rng(sc.mission.seed))


def test_edge_weights_are_flight_times_of_the_curves(windy_fig6):
    """Graph weight = v0 x time at v0, integrated over the transition's heading: compare with the dense
    path geometry of each edge integrated piece by piece."""
    sc, net = windy_fig6
    v0 = net.vtype.speed_mps
    w = net.wind_xy
    tr = np.nonzero(net.e_dpsi != 0)[0]
    rng = np.random.default_rng(1)
    checked = 0
    for e in rng.choice(tr, 40, replace=False):
        pts = path_points(net, np.array([net.e_src[e], net.e_dst[e]]), step_m=0.5)
        h = 0.5 * (pts["heading"][1:] + pts["heading"][:-1])
        t_dense = float(np.sum(np.diff(pts["s"]) / ground_speed(v0, h, w)))
        assert net.graph[net.e_src[e], net.e_dst[e]] == pytest.approx(v0 * t_dense, rel=2e-6)
        checked += 1
    st = np.nonzero(net.e_dpsi == 0)[0][:50]
    want = v0 * net.e_len[st] / ground_speed(v0, net.vangle[net.e_src[st]], w)
    got = np.array([net.graph[net.e_src[e], net.e_dst[e]] for e in st])
    assert got == pytest.approx(want, rel=1e-12) and checked == 40


def test_curves_are_built_for_the_highest_ground_speed(windy_fig6):
    """Turn rule: every transition keeps Vg^2 * kappa within the limit at Va_max + S."""
    sc, net = windy_fig6
    vt = net.vtype
    assert design_speed(vt, sc.mission.wind) == pytest.approx(vt.max_speed_mps + 10.0)
    assert design_speed(vt, CALM) == vt.speed_mps
    kap = net.e_kappa[net.e_dpsi != 0]
    assert (vt.max_speed_mps + 10.0) ** 2 * kap.max() <= vt.max_lateral_accel_mps2 * (1 + 1e-9)


def test_trees_run_on_time(windy_fig6):
    """Mission time T = the longest of the assigned vehicles' shortest *times* in the wind; the critical
    vehicle flies its shortest-time path at the nominal airspeed, every other one the airspeed that
    makes its prolonged path arrive at T."""
    sc, _ = windy_fig6
    plan = plan_mission(sc)
    crit = plan.critical
    v0 = sc.vehicles[0].type.speed_mps
    assert crit.speed_mps == pytest.approx(v0, rel=2e-4)
    assert plan.mission_time_s == pytest.approx(max(vp.shortest_length_m for vp in plan.vehicles) / v0)
    assert crit.shortest_length_m / v0 == pytest.approx(plan.mission_time_s)
    for vp in plan.vehicles:
        assert vp.arrival_time_s == pytest.approx(plan.mission_time_s, abs=1e-6)
        gmin, gmax = vp.trajectory.ground_speed_range()
        assert gmax - gmin > 5.0  # the wind shows in the ground speed ...
        assert vp.speed_mps - 10.0 - 1e-6 <= gmin and gmax <= vp.speed_mps + 10.0 + 1e-6  # ... within Va -/+ S
        assert 95.0 < vp.speed_mps < 105.0


# ---------------------------------------------------------------- scenario and command line
def _doc_with_wind(w):
    doc = json.loads((ROOT / "missions" / "sitl4.geojson").read_text())
    doc["mission"]["wind"] = w
    return doc


@pytest.mark.parametrize("w, msg", [
    ({"from_deg": 360, "speed_mps": 3}, "mission.wind.from_deg' = 360 is out of range [0, 360)"),
    ({"from_deg": 10, "speed_mps": -1}, "mission.wind.speed_mps' = -1 is out of range"),
    ({"from_deg": 10}, "field 'mission.wind' needs 'speed_mps'"),
    ({"from": 10, "speed_mps": 2}, "unknown key 'from' (did you mean 'from_deg'?)"),
    ([270, 5], "field 'mission.wind' must be an object"),
    ({"from_deg": 10, "speed_mps": 22.5}, "id 'p1'): field 'mission.wind.speed_mps' = 22.5 m/s is not below"),
])
def test_bad_wind_names_the_field(w, msg):
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(_doc_with_wind(w))
    assert msg in str(ei.value), str(ei.value)


def test_wind_from_the_file_is_planned_and_recorded(tmp_path):
    src = tmp_path / "w.geojson"
    src.write_text(json.dumps(_doc_with_wind({"from_deg": 250, "speed_mps": 5})))
    d = tmp_path / "out"
    assert main(["plan", str(src), "--out", str(d), "--no-plots", "-q"]) == 0
    s = json.loads((d / "summary.json").read_text())
    assert s["wind"] == {"from_deg": 250, "speed_mps": 5}
    for v in s["vehicles"].values():
        lo, hi = v["ground_speed_mps"]
        assert v["airspeed_mps"] - 5 - 1e-3 <= lo <= hi <= v["airspeed_mps"] + 5 + 1e-3
        assert 22.5 <= v["airspeed_mps"] <= 27.5
        assert v["arrival_time_s"] == pytest.approx(s["mission_time_s"], abs=1e-3)
    assert max(v["ground_speed_mps"][1] - v["ground_speed_mps"][0] for v in s["vehicles"].values()) > 5.0
    assert main(["verify", str(d), "-q"]) == 0
    # the same files timed in still air do not arrive together
    assert main(["verify", str(d), "-q", "--wind", "0", "0"]) == 3


def test_cli_wind_overrides_the_file_and_is_written_into_the_copy(tmp_path):
    d = tmp_path / "out"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(d), "--no-plots", "-q",
                 "--wind", "315", "10"]) == 0
    copy = json.loads((d / "scenario.geojson").read_text())
    assert copy["mission"]["wind"] == {"from_deg": 315.0, "speed_mps": 10.0}
    assert json.loads((d / "paths.geojson").read_text())["features"][0]["properties"]["times_s"][0] == 0.0


@pytest.mark.parametrize("args, msg", [
    (["--wind", "360", "5"], "FROM_DEG"),
    (["--wind", "90", "-2"], "SPEED must be in [0, 100]"),
    (["--wind", "90", "96"], "is not below this vehicle's minimum airspeed 95.00"),
])
def test_cli_wind_out_of_range_is_exit_2(args, msg, tmp_path, capsys):
    d = tmp_path / "out"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(d), "--no-plots", *args]) == 2
    assert msg in capsys.readouterr().err
    assert not d.exists()


def test_unreachable_in_the_wind_is_exit_3_naming_vehicle_wind_and_tolerance(tmp_path, capsys):
    """Speed tolerance 0.25 %: in a 5 m/s wind one vehicle finds no path that arrives with the critical one.
    The message names it, the wind and the tolerance that would do; planning with that tolerance works."""
    doc = _doc_with_wind({"from_deg": 270, "speed_mps": 5})
    doc["mission"]["vehicle"]["speed_tolerance"] = 0.0025
    src = tmp_path / "tight.geojson"
    src.write_text(json.dumps(doc))
    d = tmp_path / "out"
    rc = main(["plan", str(src), "--out", str(d), "--no-plots", "--no-fallback", "--json"])
    assert rc == 3 and not d.exists()
    err = json.loads(capsys.readouterr().out)["error"]["message"]
    m = re.search(r"(p\d): no network path to t\d arrives at [\d.]+ s with a true airspeed in 24.98\d..25.01\d m/s "
                  r"in the wind from 270 deg at 5 m/s: the closest path needs [\d.]+ m/s "
                  r"\(mission.vehicle.speed_tolerance >= ([\d.]+) would allow it", err)
    assert m, err
    doc["mission"]["vehicle"]["speed_tolerance"] = float(m.group(2))
    src.write_text(json.dumps(doc))
    assert main(["plan", str(src), "--out", str(d), "--no-plots", "--no-fallback", "-q"]) == 0


# ---------------------------------------------------------------- flying it
@pytest.mark.parametrize("name, frm, speed", [("fig6", 200, 10), ("fig11", 315, 10), ("uav25", 90, 5),
                                              ("sitl3seq", 0, 5)])
def test_plan_then_simulate_in_the_same_wind(name, frm, speed, tmp_path):
    """Flown in the model in the wind the plan was made for: every arrival within 1 s (simulate's own
    check), gaps within 1 s, separation kept; the still-air plan of the same layout misses."""
    d = tmp_path / name
    src = ROOT / "missions" / f"{name}.geojson"
    assert main(["plan", str(src), "--out", str(d), "--no-plots", "-q", "--wind", str(frm), str(speed)]) == 0
    assert main(["simulate", str(d), "--no-plots", "-q"]) == 0
    doc = json.loads((d / "flight.json").read_text())
    assert doc["settings"]["wind"] == pytest.approx({"from_deg": frm, "speed_mps": speed})
    assert max(abs(v["error_s"]) for v in doc["vehicles"].values()) < 0.5
    assert doc["fleet"]["min_separation_m"] >= doc["fleet"]["safety_distance_m"]
    still = tmp_path / f"{name}-still"
    assert main(["plan", str(src), "--out", str(still), "--no-plots", "-q"]) == 0
    assert main(["simulate", str(still), "--no-plots", "-q", "--wind", str(frm), str(speed)]) == 3
