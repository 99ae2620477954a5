"""Fixed-wing model and the simulated flight of every bundled mission."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from gcs_planner.cli import main
from gcs_planner.sim import AutopilotParams, FleetSim, simulate_dir

from .conftest import MISSIONS

G = 9.80665


def _sim(wps, speeds, heading=0.0, amax=10.0, **kw):
    return FleetSim([np.asarray(wps, float)], [np.asarray(speeds, float)], np.array([0.0]), np.array([heading]),
                    np.array([amax]), AutopilotParams(**kw))


def test_commanded_90_degree_turn_has_radius_1000m():
    # fly east, next waypoint far to the north-west: the demand saturates at the bank limit
    s = _sim([[0, 0], [-4000, 20000]], [100.0])
    pts, hd = [], []
    for _ in range(int(20 / 0.05)):
        s.step()
        pts.append(s.pos[0].copy())
        hd.append(s.psi[0])
    pts, hd = np.array(pts), np.unwrap(np.array(hd))
    assert s.max_bank[0] == pytest.approx(np.arctan(10 / G))
    # course rate over the part of the turn flown at full bank: radius = V / psi_dot
    k = slice(int(3 / 0.05), int(12 / 0.05))
    rate = np.gradient(hd, 0.05)[k]
    radius = 100.0 / rate
    assert np.median(radius) == pytest.approx(1000.0, rel=0.01)
    # and geometrically: three points on that arc
    a, b, c = pts[k][0], pts[k][len(rate) // 2], pts[k][-1]
    ab, bc, ca = np.linalg.norm(a - b), np.linalg.norm(b - c), np.linalg.norm(c - a)
    u, w = b - a, c - a
    area = abs(u[0] * w[1] - u[1] * w[0]) / 2
    assert ab * bc * ca / (4 * area) == pytest.approx(1000.0, rel=0.01)


def test_lateral_acceleration_never_exceeds_the_limit():
    s = _sim([[0, 0], [3000, 0], [3000, 3000], [0, 3000]], [100.0, 100.0, 100.0], amax=5.0)
    for _ in range(2000):
        s.step()
        assert G * abs(np.tan(s.bank[0])) <= 5.0 + 1e-9


def test_speed_step_response_is_first_order():
    tau = 3.0
    s = _sim([[0, 0], [200, 0], [50000, 0]], [100.0, 80.0], speed_time_constant_s=tau)
    v, t = [], []
    while s.t < 30:
        s.step()
        v.append(s.v[0])
        t.append(s.t)
    v, t = np.array(v), np.array(t)
    t_switch = t[np.argmax(v < 100.0 - 1e-9)] - 0.05
    after = t - t_switch
    i_tau = np.argmin(np.abs(after - tau))
    assert (100.0 - v[i_tau]) / 20.0 == pytest.approx(1 - np.exp(-1), abs=0.02)
    i3 = np.argmin(np.abs(after - 3 * tau))
    assert (100.0 - v[i3]) / 20.0 == pytest.approx(1 - np.exp(-3), abs=0.02)
    assert v[-1] == pytest.approx(80.0, abs=0.1)


def test_true_airspeed_from_equivalent_at_altitude():
    s = FleetSim([np.array([[0.0, 0.0], [50000.0, 0.0]])], [np.array([100.0])], np.array([3000.0]), np.array([0.0]),
                 np.array([10.0]), AutopilotParams())
    assert s.v[0] == pytest.approx(100.0 / np.sqrt((1 - 2.25577e-5 * 3000) ** 4.25588))


def test_guidance_converges_onto_a_straight_leg_from_an_offset():
    # leg along +x at y = 0; the aircraft starts 300 m to the side, flying parallel
    s = FleetSim([np.array([[0.0, 300.0], [0.0, 0.0], [60000.0, 0.0]])], [np.array([100.0, 100.0])],
                 np.array([0.0]), np.array([0.0]), np.array([10.0]), AutopilotParams())
    s.leg[:] = 2  # already on the long leg
    ys = []
    while s.t < 120:
        s.step()
        ys.append(s.pos[0, 1])
    ys = np.array(ys)
    assert abs(ys[-1]) < 2.0
    assert np.max(-ys) < 60.0  # overshoot across the line is small
    assert np.all(np.abs(ys[int(60 / 0.05):]) < 10.0)


def test_wind_changes_the_timing(tmp_path):
    src = MISSIONS[0]
    out = tmp_path / "w"
    assert main(["plan", str(src), "--out", str(out), "--no-plots", "-q"]) == 0
    calm, _ = simulate_dir(out)
    windy, _ = simulate_dir(out, params=AutopilotParams(wind_mps=(10.0, 0.0)))
    e0 = max(abs(v["error_s"]) for v in calm.doc["vehicles"].values())
    e1 = max(abs(v["error_s"]) for v in windy.doc["vehicles"].values())
    assert e1 > e0 + 1.0


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    res = {}
    for p in MISSIONS:
        d = tmp_path_factory.mktemp(p.stem)
        assert main(["plan", str(p), "--out", str(d), "--no-plots", "-q"]) == 0
        assert main(["simulate", str(d), "--no-plots", "-q"]) == 0
        res[p.stem] = (d, json.loads((d / "flight.json").read_text()))
    return res


@pytest.mark.slow
@pytest.mark.parametrize("name", [p.stem for p in MISSIONS])
def test_every_mission_flies_on_time_and_apart(flown, name):
    d, doc = flown[name]
    assert doc["failures"] == []
    for vid, v in doc["vehicles"].items():
        assert abs(v["error_s"]) <= 1.0, vid
        assert v["min_clearance_m"] > 0.0, vid
    fl = doc["fleet"]
    assert fl["min_separation_m"] >= fl["safety_distance_m"]
    if "gaps_s" in fl:
        for g, want in zip(fl["gaps_s"], fl["delays_s"]):
            if fl["delay_mode"] == "tight":
                assert abs(g - want) <= 1.0
            else:
                assert g >= want - 1.0
    else:
        assert fl["arrival_spread_s"] <= 1.0


@pytest.mark.slow
def test_simulate_exit_3_when_timing_is_broken(flown, tmp_path, capsys):
    d, _ = flown["fig6"]
    t = tmp_path / "slow"
    shutil.copytree(d, t)
    doc = json.loads((t / "uav1.plan").read_text())
    doc["mission"]["items"][0]["params"][1] *= 0.97  # 3 % slower: ~8 s late
    (t / "uav1.plan").write_text(json.dumps(doc))
    assert main(["simulate", str(t), "--no-plots"]) == 3
    err = capsys.readouterr().err
    assert "uav1" in err and "off the plan" in err


@pytest.mark.slow
def test_simulate_writes_flight_png(flown, tmp_path):
    d, _ = flown["fig8"]
    t = tmp_path / "png"
    shutil.copytree(d, t)
    assert main(["simulate", str(t), "-q"]) == 0
    assert (t / "flight.png").stat().st_size > 20_000


@pytest.mark.slow
@pytest.mark.parametrize("extra,want", [([], (17.0, 0.75, 90.0, 0.5)),
                                        (["--autopilot", "px4"], (12.0, 0.7, 10.0, 0.25)),
                                        (["--autopilot", "px4", "--wp-radius", "30", "--l1-period", "14"],
                                         (14.0, 0.7, 30.0, 0.25))])
def test_simulate_autopilot_presets(flown, tmp_path, extra, want, monkeypatch):
    """`simulate --autopilot px4` flies with the settings fitted to PX4 SITL; explicit options win."""
    from gcs_planner.sim import flight

    seen = {}
    real = flight.simulate_missions

    def spy(sc, missions, assigned, params, *a, **kw):
        seen["p"] = params
        return real(sc, missions, assigned, params, *a, **kw)

    monkeypatch.setattr(flight, "simulate_missions", spy)
    d, _ = flown["fig8"]
    t = tmp_path / "preset"
    shutil.copytree(d, t)
    assert main(["simulate", str(t), "--no-plots", "-q", *extra]) == 0
    st = json.loads((t / "flight.json").read_text())["settings"]
    assert (st["l1_period_s"], st["l1_damping"], st["wp_radius_m"]) == want[:3]
    assert seen["p"].roll_time_constant_s == want[3]
