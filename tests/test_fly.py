"""The pieces of the time-on-target controller on synthetic and recorded telemetry (no links)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs_planner import control
from gcs_planner.fly import (
    PlannedTrack,
    Progress,
    SpeedCommander,
    WindEstimate,
    measured_distance_3d,
    measured_separation,
    wind_from_ned,
)
from gcs_planner.geodesy import LocalFrame
from gcs_planner.separation import SeparationRule
from gcs_planner.wind import Wind, ground_speed, local_wind_vector

from .conftest import ROOT


def _track(xy, required_s=100.0) -> PlannedTrack:
    xy = np.asarray(xy, float)
    seg = np.diff(xy, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*seg.T))])
    return PlannedTrack(vid="a", xy=xy, s=s, course=np.arctan2(seg[:, 1], seg[:, 0]), release_angle=0.0,
                        target_angle=float(np.arctan2(*seg[-1][::-1])), required_s=required_s, planned_eas=25.0,
                        vmin_tas=22.5, vmax_tas=27.5, alt_amsl_m=0.0, target_id="t")


def _hairpin() -> PlannedTrack:
    """Out 2 km east, a 60 m-wide turn, back west 60 m north of the outbound leg."""
    out = np.column_stack([np.linspace(0, 2000, 201), np.zeros(201)])
    ang = np.linspace(-math.pi / 2, math.pi / 2, 31)
    turn = np.column_stack([2000 + 30 * np.cos(ang), 30 + 30 * np.sin(ang)])
    back = np.column_stack([np.linspace(2000, 0, 201), np.full(201, 60.0)])
    return _track(np.vstack([out, turn[1:], back[1:]]))


def test_progress_is_monotone_and_does_not_jump_to_a_nearby_leg():
    tr = _hairpin()
    p = Progress(tr)
    rng = np.random.default_rng(3)
    s_seen = []
    t = 0.0
    # fly the outbound leg 25 m off track (north: closer to the return leg than ... almost) with GPS noise
    for x in np.arange(0.0, 1900.0, 25.0):
        t += 1.0
        q = np.array([x, 28.0]) + rng.normal(0, 3.0, 2)
        s_seen.append(p.update(q, t, 30.0))
    assert np.all(np.diff(s_seen) >= 0)
    assert s_seen[-1] == pytest.approx(1875.0, abs=10.0)  # still on the outbound leg, not on the way back
    # a position that goes backwards (noise) does not move progress back
    assert p.update(np.array([1700.0, 0.0]), t + 1.0, 30.0) == s_seen[-1]
    # after the turn, on the return leg
    for x in np.arange(1990.0, 1000.0, -25.0):
        t += 1.0
        s = p.update(np.array([x, 60.0]), t, 30.0)
    assert s == pytest.approx(tr.length_m - 1025.0, abs=10.0)


class _Rest:
    """The rest of one vehicle's flight as fly's decision sees it (control.py, one row)."""

    def __init__(self, tr, s, xy, released, w):
        self.tab = control.TrackTables([tr])
        self.rem = self.tab.remaining(np.zeros(1, int), np.array([s]), np.asarray(xy, float)[None],
                                      np.array([released]))
        self.air = control.Air(self.tab, self.rem, np.asarray(w, float)[None])

    def time(self, va):
        return float(self.air.time(self.rem, np.array([va]))[0])

    def needed(self, t_left, lo, hi):
        va, side = control.needed_airspeed(self.air, self.rem, np.array([t_left]), np.array([lo]), np.array([hi]))
        names = {control.INSIDE: None, control.SLOWEST: "slowest", control.FASTEST: "fastest"}
        return float(va[0]), names[int(side[0])]


def test_remaining_time_in_wind_and_before_release():
    tr = _track([[0, 0], [10_000, 0]])
    w = np.array([-5.0, 0.0])  # headwind on an eastbound path
    rest = _Rest(tr, 4000.0, np.array([4000.0, 5.0]), True, w)
    assert rest.time(25.0) == pytest.approx(6000.0 / 20.0)
    va, side = rest.needed(6000.0 / 21.0, 22.5, 27.5)
    assert side is None and va == pytest.approx(26.0)
    # not released yet: the straight leg to the release point (1 km behind it) first
    assert _Rest(tr, 0.0, np.array([-1000.0, 0.0]), False, w).time(25.0) == pytest.approx(11_000.0 / 20.0)


def test_needed_airspeed_names_the_side_when_the_window_is_not_enough():
    tr = _track([[0, 0], [10_000, 0]])
    rest = _Rest(tr, 0.0, np.zeros(2), True, np.zeros(2))
    assert rest.needed(1000.0, 22.5, 27.5) == (22.5, "slowest")  # would need 10 m/s
    assert rest.needed(300.0, 22.5, 27.5) == (27.5, "fastest")
    assert rest.needed(-1.0, 22.5, 27.5) == (27.5, "fastest")


def test_speed_commander_interval_deadband_window_and_force():
    c = SpeedCommander(lo_eas=22.0, hi_eas=28.0)
    assert c.decide(0.0, 25.0) == 25.0
    assert c.decide(1.0, 26.0) is None  # too soon
    assert c.decide(2.5, 25.1) is None  # too small a change
    assert c.decide(2.5, 25.1, force=True) == 25.1  # forced (after the mission's own speed item ran)
    assert c.decide(5.0, 40.0) == 28.0  # never outside the window
    assert c.decide(7.5, 1.0) == 22.0
    assert c.decide(10.0, 1.0) is None  # at the window's end already
    c2 = SpeedCommander(lo_eas=22.0, hi_eas=28.0)
    assert c2.decide(0.0, 27.9) == 27.9
    assert c2.decide(2.5, 27.95) is None  # inside the window: the deadband holds
    assert c2.decide(5.0, 29.0) == 28.0  # beyond it: the window's end, however close the last command was
    assert c2.decide(7.5, 29.0) is None
    c3 = SpeedCommander(lo_eas=22.0, hi_eas=28.0)
    assert c3.decide(0.0, 22.1) == 22.1
    assert c3.decide(2.5, 22.0 + 1e-12) == 22.0  # the end itself (as it comes back from TAS): sent, as the end
    c.narrow(23.0, 30.0)  # the autopilot's AIRSPEED_MIN/MAX narrow it; a wider max does not widen it
    assert (c.lo_eas, c.hi_eas) == (23.0, 28.0)
    with pytest.raises(ValueError, match="do not overlap"):
        c.narrow(29.0, None)


def test_wind_estimate_from_velocities_and_the_autopilot_message():
    true_w = np.array([3.0, -4.0])
    est = WindEstimate(np.zeros(2))
    rng = np.random.default_rng(1)
    for k in range(200):
        hdg = 0.3 * k
        tas = 25.0
        vg = tas * np.array([math.cos(hdg), math.sin(hdg)]) + true_w + rng.normal(0, 0.3, 2)
        est.from_velocity(vg, tas, hdg, 0.5 * k)
    assert est.source == "estimate" and est.w == pytest.approx(true_w, abs=0.3)
    est.from_wind_message(np.array([1.0, 1.0]))
    est.from_velocity(np.array([25.0, 0.0]), 25.0, 0.0, 200.0)  # ignored once the autopilot reports its wind
    assert est.source == "autopilot" and list(est.w) == [1.0, 1.0]


def test_ground_speed_used_by_the_predictor_matches_the_wind_triangle():
    # a recorded crosswind leg: 25 m/s true airspeed, 6 m/s from the side -> sqrt(25^2 - 6^2) over the ground
    assert ground_speed(25.0, 0.0, np.array([0.0, 6.0])) == pytest.approx(math.sqrt(25.0**2 - 36.0))


def test_measured_separation_exempts_a_shared_target_only_near_it():
    t = np.arange(0.0, 60.0, 0.5)
    a = np.column_stack([t, 1000.0 - 20.0 * t, np.zeros_like(t)])  # towards the target at (0, 0) from the east
    b = np.column_stack([t, np.zeros_like(t), 1000.0 - 20.0 * t])  # from the north
    tgt = {"a": np.zeros(2), "b": np.zeros(2)}
    rule = SeparationRule(200.0, shared_target_exempt=True)
    d, pair, when = measured_separation({"a": a, "b": b}, {"a": 50.0, "b": 50.0}, tgt, rule)
    # closest outside the shared target's 200 m circle: both 200 m out
    assert pair == ("a", "b") and d == pytest.approx(200.0 * math.sqrt(2), rel=1e-3) and when == pytest.approx(40.0)
    tgt2 = {"a": np.zeros(2), "b": np.array([5.0, 0.0])}  # different target points: no exemption
    d2, _, _ = measured_separation({"a": a, "b": b}, {"a": 50.0, "b": 50.0}, tgt2, rule)
    assert d2 < 5.0


def test_measured_separation_counts_a_shared_target_at_one_altitude_unless_exempt():
    """Without the scenario's explicit exemption two aircraft meeting over one target at one altitude are a
    separation failure; 40 m apart vertically (30 m spacing) they are separated; the 3D distance is measured."""
    t = np.arange(0.0, 60.0, 0.5)
    a = np.column_stack([t, 1000.0 - 20.0 * t, np.zeros_like(t), np.full_like(t, 120.0)])
    b = np.column_stack([t, np.zeros_like(t), 1000.0 - 20.0 * t, np.full_like(t, 120.0)])
    tgt = {"a": np.zeros(2), "b": np.zeros(2)}
    rule = SeparationRule(200.0, vertical_m=30.0)
    d, pair, when = measured_separation({"a": a, "b": b}, {"a": 50.0, "b": 50.0}, tgt, rule)
    assert pair == ("a", "b") and d < 1.0 and when == pytest.approx(50.0)
    b_up = b.copy()
    b_up[:, 3] = 160.0
    d_up, pair_up, _ = measured_separation({"a": a, "b": b_up}, {"a": 50.0, "b": 50.0}, tgt, rule)
    assert pair_up is None  # vertically separated at every instant: no pair left to measure
    d3, pair3 = measured_distance_3d({"a": a, "b": b_up}, {"a": 50.0, "b": 50.0})
    assert pair3 == ("a", "b") and d3 == pytest.approx(40.0, abs=1e-6)


# ---------------------------------------------------------------- on recorded ArduPlane SITL telemetry
def _recorded():
    rec = json.loads((ROOT / "tests" / "data" / "sitl4_p2_wind_track.json").read_text())
    c = np.asarray(rec["path"]["geometry"]["coordinates"], float)
    frame = LocalFrame.around(c)
    x, y = frame.to_xy(c[:, 0], c[:, 1])
    tr = _track(np.column_stack([x, y]), rec["summary_vehicle"]["arrival_time_s"])
    smp = np.asarray(rec["samples"], float)
    sx, sy = frame.to_xy(smp[:, 2], smp[:, 1])
    return rec, tr, smp[:, 0], np.column_stack([sx, sy])


def test_progress_and_arrival_prediction_on_a_recorded_sitl_flight():
    """p2 of sitl4 flown by ArduPlane SITL in a 5 m/s wind (10 Hz GLOBAL_POSITION_INT): progress follows the
    track without a jump, stays within the autopilot's tracking error of the path, and the remaining-time
    prediction at the planned airspeed in the true wind, made half way, is within 1 s of what was flown."""
    rec, tr, t, xy = _recorded()
    t_rel, t_arr = rec["measured"]["release_t"], rec["measured"]["arrival_t"]
    p = Progress(tr)
    s_hist = []
    for ti, q in zip(t, xy):
        if t_rel <= ti <= t_arr:
            s_hist.append(p.update(q, ti, 35.0))
            assert p.offset_m < 15.0, (ti, p.offset_m)
    s_hist = np.array(s_hist)
    assert np.all(np.diff(s_hist) >= 0) and np.max(np.diff(s_hist)) < 10.0  # 10 Hz at < 35 m/s: no jump
    assert s_hist[-1] == pytest.approx(tr.length_m, abs=30.0)
    k = int(np.searchsorted(t, t_rel + 0.5 * (t_arr - t_rel)))
    p2 = Progress(tr)
    for ti, q in zip(t[: k + 1], xy[: k + 1]):
        if ti >= t_rel:
            p2.update(q, ti, 35.0)
    # the true wind in this frame (250 deg / 5 m/s, SITL's) and the plan's true airspeed
    frame = LocalFrame.around(np.asarray(rec["path"]["geometry"]["coordinates"], float))
    w = local_wind_vector(Wind(250.0, 5.0), frame)
    left = _Rest(tr, p2.s, xy[k], True, w).time(rec["summary_vehicle"]["airspeed_mps"])
    print(f"predicted at half way {t[k] + left:.2f} s, flown {t_arr:.2f} s")
    assert t[k] + left == pytest.approx(t_arr, abs=1.0), (t[k] + left, t_arr)


def test_live_table_rows_for_every_state():
    """The live table (terminal or -v) renders waiting, released, arrived and lost vehicles."""
    from gcs_planner.cli.fly import _fly_row
    from gcs_planner.mavlink.follow import VehicleFollow

    rec, tr, t, xy = _recorded()
    frame = LocalFrame.around(np.asarray(rec["path"]["geometry"]["coordinates"], float))
    st = VehicleFollow(vid="p2", url="udpout:127.0.0.1:1", track=tr, wind=WindEstimate(np.array([4.7, 1.7])))
    assert "connecting" in _fly_row(st, None, frame)
    st.status, st.xy = "waiting", xy[0]
    row = _fly_row(st, None, frame)
    assert "waiting" in row and "plan" in row and "(plan)" in row
    st.status, st.release_t, st.s = "released", 10.0, 500.0
    st.predicted_error_s, st.cmd_eas, st.authority = 1.234, 24.5, "fastest"
    row = _fly_row(st, 0.0, frame)
    assert "+1.23" in row and "24.50" in row and "at max" in row
    st.status, st.arrival_t = "arrived", 10.0 + tr.required_s + 0.07
    assert "+0.07*" in _fly_row(st, 10.0, frame)
    st.status, st.error = "lost", "no message for 8 s"
    assert "no message for 8 s" in _fly_row(st, 10.0, frame)


@pytest.mark.parametrize("north,east,from_deg,speed", [(-5.0, 0.0, 0.0, 5.0), (0.0, -4.0, 90.0, 4.0),
                                                        (3.0, 0.0, 180.0, 3.0), (2.0, 2.0, 225.0, 2.0 ** 1.5)])
def test_px4_wind_cov_is_read_as_where_the_wind_comes_from(north, east, from_deg, speed):
    """PX4 reports its wind estimate as the air's velocity (WIND_COV wind_x north, wind_y east)."""
    got = wind_from_ned(north, east)
    assert got[0] == pytest.approx(from_deg) and got[1] == pytest.approx(speed)
    assert wind_from_ned(float("nan"), 1.0) is None


def test_clock_line_is_not_tilted_by_late_messages():
    """A vehicle clock measured from timestamps that arrive late by a varying delay (a stall while the
    host reads, a backlog at the start): the upper-hull line recovers rate and reading where a
    least-squares fit does not."""
    from gcs_planner.mavlink.follow import clock_line

    rng = np.random.default_rng(3)
    h = np.sort(rng.uniform(0.0, 3.0, 120))
    delay = rng.exponential(0.004, 120)
    delay[40:70] += np.linspace(0.37, 0.02, 30)  # a 0.37 s stall, then the backlog is read
    delay[:8] += np.linspace(0.2, 0.0, 8)  # late first messages
    v = 20.0 * (h - delay) + 7.0  # rate 20 (vehicle s per host s), reading 7 at host 0
    rate, reading = clock_line(h, v)
    assert rate == pytest.approx(20.0, rel=0.01) and reading == pytest.approx(7.0, abs=0.1)
    ls = np.polyfit(h, v, 1)
    assert abs(ls[1] - 7.0) > 0.5  # what the least-squares fit gets wrong


def test_a_clock_that_lagged_through_half_the_window_is_not_steady():
    """A simulated clock (rate 20, reading 7) 0.3 host seconds behind through the first half of a 3 s
    window, caught up in the second (the closed-loop test's model aircraft while `fly` starts up): the
    window's line is tilted and its reading 12 s off, so steady_line says it was not steady; a window on
    the caught-up clock, and steady clocks at other rates with delays and a stall, are steady and exact."""
    from gcs_planner.mavlink.follow import clock_line, steady_line

    rng = np.random.default_rng(1)
    h = np.sort(1.5 + rng.uniform(0.0, 3.0, 300))
    lag = np.where(h < 3.0, 0.3, 0.0)
    v = 20.0 * (h - lag - rng.exponential(0.003, 300)) + 7.0
    rate, reading = clock_line(h, v, nominal=20.0)
    assert abs(reading - 7.0) > 5.0 and abs(rate - 20.0) > 2.0  # what one window's line gets wrong
    assert steady_line(h, v, nominal=20.0)[2] is False
    later = h + 3.0
    ok = steady_line(later, 20.0 * (later - rng.exponential(0.003, 300)) + 7.0, nominal=20.0)
    assert ok[2] and ok[0] == pytest.approx(20.0, rel=0.002) and ok[1] == pytest.approx(7.0, abs=0.1)
    for true_rate, nominal in ((4.3, 5.0), (1.0, 1.0), (21.0, 20.0)):
        delay = rng.exponential(0.004, 300)
        delay[100:130] += np.linspace(0.3, 0.01, 30)  # a stall while the host reads, then the backlog
        v = true_rate * (h - delay) + 3.0
        rate, reading, steady = steady_line(h, v, nominal=nominal)
        assert steady, true_rate
        assert rate == pytest.approx(true_rate, rel=0.01) and reading == pytest.approx(3.0, abs=0.05 * true_rate)


@pytest.mark.parametrize("case", ["steady", "lagged_half", "lagged_window", "own_rate"])
def test_the_follower_places_a_lagging_or_own_rate_clock(case, monkeypatch):
    """VehicleFollower._time on a simulated clock, reading 7 at fly's zero, at --time-factor 20:
    steady; 0.3 host seconds behind through the first half of its first window (that window's line was
    12 s off: the clock is measured again over a second window); 1 host second behind through the whole
    first window after on time before it (a steady line, 20 s low: the least delayed timestamp places it);
    and a clock of its own rate (4.3 vehicle seconds per host second against --time-factor 5, as PX4 SIH
    instances run), placed by its line. Every later timestamp lands where it belongs."""
    import threading

    import gcs_planner.mavlink.follow as follow
    from gcs_planner.mavlink.follow import FleetClock, VehicleFollow, VehicleFollower
    from gcs_planner.scenario import load_scenario

    from .conftest import MISSIONS

    factor, rate = (5.0, 4.3) if case == "own_rate" else (20.0, 20.0)
    now = [100.0]
    monkeypatch.setattr(follow.time, "monotonic", lambda: now[0])
    clock = FleetClock(time_factor=factor)
    _, tr, _, _ = _recorded()
    sc = load_scenario(MISSIONS[0])
    st = VehicleFollow(vid="a", url="udpout:127.0.0.1:1", track=tr)
    f = VehicleFollower(st, clock, sc, sc.mission.atmosphere, sysid=None, signing_key=None, heartbeat_s=2.0,
                        restore=False, stop=threading.Event(), planned_wind_xy=np.zeros(2))
    rng = np.random.default_rng(5)
    first_rx = 0.2
    lag_of = {"steady": lambda h: 0.0, "own_rate": lambda h: 0.0,
              "lagged_half": lambda h: 0.3 if first_rx + 1.0 < h < first_rx + 2.5 else 0.0,
              "lagged_window": lambda h: 1.0 if first_rx + 1.0 < h < first_rx + 4.2 else 0.0}[case]
    mapped = []
    for h in np.arange(first_rx, 14.0, 0.01):
        now[0] = 100.0 + h
        tv = rate * (h - lag_of(h) - rng.exponential(0.002)) + 7.0
        mapped.append((h, f._time(int(round(tv * 1000)))))
    assert f.window is None and st.clock_windows == (2 if case == "lagged_half" else 1)
    assert f.offset == pytest.approx(-7.0, abs=0.15)
    late = [t - rate * h for h, t in mapped if h > 10.0]  # the vehicle's own clock, from 0 at fly's zero
    assert max(abs(e) for e in late) < 0.3  # the message delays alone (2 ms mean, x rate)


@pytest.mark.parametrize("gap", [None, (-8.0, 1.0), (-3.0, 4.0)])
def test_arrival_is_found_across_a_gap_in_the_telemetry(gap):
    """A VehicleFollower fed the recorded SITL flight fix by fix finds the release and the arrival where the
    harness measured them; also when the fixes of several seconds around the target line are missing (a
    starved ground station or a lossy link: PX4 SITL in CI once crossed all three targets unseen, and fly
    waited for them until its timeout). The crossing is then interpolated across the gap."""
    import dataclasses
    import threading
    from types import SimpleNamespace

    from gcs_planner.geodesy import Atmosphere
    from gcs_planner.mavlink.follow import FleetClock, VehicleFollow, VehicleFollower

    rec, tr, t, xy = _recorded()
    tr = dataclasses.replace(tr, release_angle=float(tr.course[0]))
    frame = LocalFrame.around(np.asarray(rec["path"]["geometry"]["coordinates"], float))
    smp = np.asarray(rec["samples"], float)
    t_rel, t_arr = rec["measured"]["release_t"], rec["measured"]["arrival_t"]
    keep = np.ones(len(t), bool) if gap is None else ~((t > t_arr + gap[0]) & (t < t_arr + gap[1]))
    st = VehicleFollow(vid="a", url="udpout:127.0.0.1:1", track=tr)
    f = VehicleFollower(st, FleetClock(), SimpleNamespace(frame=frame), Atmosphere(), sysid=None,
                        signing_key=None, heartbeat_s=2.0, restore=False, stop=threading.Event(),
                        planned_wind_xy=np.zeros(2))
    f._time = lambda boot_ms: boot_ms / 1000.0  # the recorded times are the fleet clock's
    f._control = lambda *a: None  # what it would command is not the question here
    v = np.gradient(xy, t, axis=0)
    for k in np.flatnonzero(keep):
        f._position(SimpleNamespace(time_boot_ms=int(round(t[k] * 1000)), lat=smp[k, 1] * 1e7, lon=smp[k, 2] * 1e7,
                                    vx=v[k, 1] * 100.0, vy=v[k, 0] * 100.0, hdg=65535))
    assert st.release_t == pytest.approx(t_rel, abs=0.1)
    assert st.status == "arrived" and st.arrival_t == pytest.approx(t_arr, abs=0.1 if gap is None else 0.3)


def test_a_vehicle_past_its_target_line_far_from_the_target_is_missed_not_followed_on():
    """An aircraft that leaves the track before the target and passes the target line 400 m to its side
    is reported missed once it is at the end of its path and 150 m past the line; it is not commanded
    after that (it could only be pushed on towards a time it can no longer make), and fly stops waiting."""
    import threading
    from types import SimpleNamespace

    from gcs_planner.geodesy import Atmosphere
    from gcs_planner.mavlink.follow import ARRIVAL_LATERAL_M, FleetClock, VehicleFollow, VehicleFollower

    tr = _track(np.column_stack([np.linspace(0.0, 5000.0, 51), np.zeros(51)]), required_s=200.0)
    flat = SimpleNamespace(to_xy=lambda lon, lat: (lon, lat))  # positions in metres, as lon/lat
    st = VehicleFollow(vid="a", url="udpout:127.0.0.1:1", track=tr)
    f = VehicleFollower(st, FleetClock(), SimpleNamespace(frame=flat), Atmosphere(), sysid=None, signing_key=None,
                        heartbeat_s=2.0, restore=False, stop=threading.Event(), planned_wind_xy=np.zeros(2))
    f._time = lambda boot_ms: boot_ms / 1000.0
    controlled = []
    f._control = lambda t, xy: controlled.append(t)
    for t in np.arange(0.0, 260.0, 0.1):
        x = -100.0 + 25.0 * t
        y = float(np.clip((x - 4000.0) / 600.0, 0.0, 1.0)) * 400.0  # off to the side from 4 km on
        f._position(SimpleNamespace(time_boot_ms=int(round(t * 1000)), lat=y * 1e7, lon=x * 1e7, vx=0, vy=2500,
                                    hdg=65535))
    assert st.release_t == pytest.approx(4.0, abs=0.05) and st.arrival_t is None
    assert st.status == "missed" and "crossed its target line 400 m from the target" in st.error
    assert f"within {ARRIVAL_LATERAL_M:g} m" in st.error
    # the end of the path is 5 km (t = 204 s); missed 150 m past the line, at t = 210 s, then left alone
    assert max(controlled) == pytest.approx(210.0, abs=0.15)


def test_an_ack_after_the_timeout_answers_the_command_given_up_on():
    """A COMMAND_ACK that comes after ACK_TIMEOUT_S is taken for the last command if that one had been given
    up on ("no ACK") and nothing was sent since: marked late, its speed is what the vehicle flies (or a
    refusal is counted). A stray ACK with no command waiting for one changes nothing."""
    import threading
    from types import SimpleNamespace

    from gcs_planner.geodesy import Atmosphere
    from gcs_planner.mavlink.follow import FleetClock, VehicleFollow, VehicleFollower

    tr = _track(np.column_stack([np.linspace(0.0, 5000.0, 51), np.zeros(51)]))

    def follower():
        st = VehicleFollow(vid="a", url="udpout:127.0.0.1:1", track=tr)
        return st, VehicleFollower(st, FleetClock(), SimpleNamespace(frame=None), Atmosphere(), sysid=None,
                                   signing_key=None, heartbeat_s=2.0, restore=False, stop=threading.Event(),
                                   planned_wind_xy=np.zeros(2))

    def ack(result):
        return SimpleNamespace(get_type=lambda: "COMMAND_ACK", command=178, result=result)

    st, f = follower()
    st.commands.append({"t_s": 10.0, "eas_mps": 24.2, "tas_mps": 24.2, "result": "no ACK", "host_t": 0.0})
    f._handle(ack(0))
    assert st.commands[-1]["result"] == "MAV_RESULT_ACCEPTED" and st.commands[-1]["late"]
    assert st.cmd_eas == 24.2 and f.cmdr.last_eas == 24.2 and st.refusals == 0
    f._handle(ack(4))  # a second ACK: the command is answered already
    assert st.commands[-1]["result"] == "MAV_RESULT_ACCEPTED" and st.refusals == 0

    st, f = follower()
    st.commands.append({"t_s": 10.0, "eas_mps": 24.2, "tas_mps": 24.2, "result": "no ACK", "host_t": 0.0})
    f._handle(ack(4))
    assert st.commands[-1]["result"] == "MAV_RESULT_FAILED" and st.refusals == 1 and st.cmd_eas is None
    assert "refused" in st.error


def test_a_window_end_acknowledged_is_not_sent_again():
    """An aircraft that needs all of its authority is commanded the window's end once: the ACK keeps the
    exact speed sent as the one in force, not the record's rounding (compared against it, the end was sent
    again every 2 s: 15 commands a minute per aircraft, seen in bench_fly_scale). A new request goes out
    once it moves off the end by the deadband."""
    import dataclasses
    import threading
    from types import SimpleNamespace

    from gcs_planner.fly import DEADBAND_MPS
    from gcs_planner.geodesy import Atmosphere
    from gcs_planner.mavlink.follow import FleetClock, VehicleFollow, VehicleFollower

    tr = dataclasses.replace(_track(np.column_stack([np.linspace(0.0, 5000.0, 51), np.zeros(51)])),
                             alt_amsl_m=600.0)
    st = VehicleFollow(vid="a", url="udpout:127.0.0.1:1", track=tr)
    air = Atmosphere()
    f = VehicleFollower(st, FleetClock(), SimpleNamespace(frame=None), air, sysid=None, signing_key=None,
                        heartbeat_s=2.0, restore=False, stop=threading.Event(), planned_wind_xy=np.zeros(2))
    sent = []
    f._send_cmd = lambda cmd, params: sent.append(params[1])
    hi = f.cmdr.hi_eas
    assert round(hi, 3) != hi  # the case: the end's EAS is not a whole millimetre per second
    for k in range(10):  # a request beyond the fastest end at every fix for 20 s, each command acknowledged
        t = 2.0 * k
        eas = f.cmdr.decide(t, hi + 1.0)
        if eas is not None:
            f._command(t, eas)
            f._handle(SimpleNamespace(get_type=lambda: "COMMAND_ACK", command=178, result=0))
    assert sent == [hi] and st.cmd_eas == hi
    assert f.cmdr.decide(22.0, hi - DEADBAND_MPS - 0.01) == pytest.approx(hi - DEADBAND_MPS - 0.01)


def test_a_backlog_is_read_at_once_and_the_airspeed_decided_on_its_newest_fix():
    """A link that fell behind (80 fixes and a COMMAND_ACK waiting): the follower reads all of it in one go,
    in order, decides the airspeed once, on the newest fix, and takes the ACK for the command waiting for
    it (read one message per pass, with a decision on every fix, the ACK came after its timeout)."""
    import threading
    from types import SimpleNamespace

    from gcs_planner.geodesy import Atmosphere
    from gcs_planner.mavlink.follow import FleetClock, VehicleFollow, VehicleFollower

    tr = _track(np.column_stack([np.linspace(0.0, 5000.0, 51), np.zeros(51)]))
    flat = SimpleNamespace(to_xy=lambda lon, lat: (lon, lat))
    st = VehicleFollow(vid="a", url="udpout:127.0.0.1:1", track=tr)
    stop = threading.Event()
    f = VehicleFollower(st, FleetClock(), SimpleNamespace(frame=flat), Atmosphere(), sysid=None, signing_key=None,
                        heartbeat_s=30.0, restore=False, stop=stop, planned_wind_xy=np.zeros(2))
    f.ts, f.tc = 7, 1
    f._time = lambda boot_ms: boot_ms / 1000.0

    def msg(kind, **kw):
        return SimpleNamespace(get_type=lambda: kind, get_srcSystem=lambda: 7, **kw)

    queue = [msg("GLOBAL_POSITION_INT", time_boot_ms=int(t * 1000), lat=0, lon=int((-100 + 25 * t) * 1e7), vx=0,
                 vy=2500, hdg=65535) for t in np.arange(0.0, 8.0, 0.1)]
    queue.insert(40, msg("COMMAND_ACK", command=178, result=0))
    reads = []

    class Backlog:
        def send(self, m):
            pass

        def recv(self, timeout):
            reads.append("recv")
            if not queue:
                stop.set()
                return None
            return queue.pop(0)

        def poll(self):
            reads.append("poll")
            return queue.pop(0) if queue else None

    f.link = Backlog()
    decided = []
    f._control = lambda t, xy: decided.append(t)
    f.pending = {"t_s": 0.0, "eas_mps": 24.0, "tas_mps": 24.0, "result": "sent", "host_t": 0.0}
    st.commands.append(f.pending)
    f._loop()
    assert reads.count("recv") == 2  # the backlog in one batch, then the empty link
    assert decided == [pytest.approx(7.9)] and st.release_t == pytest.approx(4.0, abs=0.05)
    assert st.commands[0]["result"] == "MAV_RESULT_ACCEPTED" and "late" not in st.commands[0]
    assert f.pending is None and st.cmd_eas == 24.0
