"""`fly`'s decision summed piece by piece along the path (Brent's method for the airspeed): how `fly` decided
before gcs_planner/control.py, kept here as the definition control.py's quadrature and Newton steps are
checked against (tests/test_assess.py)."""

from __future__ import annotations

import math

import numpy as np

from gcs_planner.control import SCHEDULE_HORIZON_S
from gcs_planner.fly import PlannedTrack
from gcs_planner.wind import PathTiming


def schedule_goal(tr: PlannedTrack, t_mission: float, horizon_s: float = SCHEDULE_HORIZON_S) -> tuple[float, float]:
    """Where the plan wants the vehicle ``horizon_s`` from now (arc length) and in how many seconds: the
    controller aims at being back on the planned schedule by then, which keeps the planned separation,
    and at the target at its required time at the end."""
    tau = min(t_mission + horizon_s, tr.required_s)
    return float(np.interp(tau, tr.times, tr.s)), tau - t_mission


def remaining_timing(tr: PlannedTrack, s: float, xy, released: bool, w: np.ndarray,
                     s_end: float | None = None, lead_s: float | None = None) -> PathTiming:
    """The rest of the flight from position ``xy`` (progress ``s``) to the target (or to arc length
    ``s_end``), as a PathTiming.

    Not yet released: the straight leg to the release point, then the planned path; from a runway (progress
    ``lead_s`` along the departure) the rest of the planned departure first."""
    ds, course = [], []
    if not released and tr.from_runway and lead_s is not None:
        k = min(max(int(np.searchsorted(tr.lead_s, lead_s, "right")) - 1, 0), len(tr.lead_s) - 2)
        seg = np.diff(tr.lead_xy, axis=0)
        for j in range(k, len(seg)):
            a = max(lead_s, float(tr.lead_s[j]))
            if tr.lead_s[j + 1] > a:
                ds.append(float(tr.lead_s[j + 1]) - a)
                course.append(math.atan2(seg[j][1], seg[j][0]))
        s = 0.0
    elif not released:
        d = tr.release_xy - np.asarray(xy, float)
        dist = float(np.hypot(*d))
        if dist > 1e-6:
            ds.append(dist)
            course.append(math.atan2(d[1], d[0]))
        s = 0.0
    end = tr.length_m if s_end is None else min(max(float(s_end), s), tr.length_m)
    k = min(max(int(np.searchsorted(tr.s, s, "right")) - 1, 0), len(tr.course) - 1)
    # the path's segments from k while they start before the end, each clipped to [s, end] (one numpy pass:
    # a loop over a long path's segments took 3-4 ms a fix, the most of `fly`'s CPU with a fleet of 24)
    k_end = max(k, min(int(np.searchsorted(tr.s, end, "left")), len(tr.course)))
    ks = np.arange(k, k_end)
    a = np.maximum(s, tr.s[ks])
    b = np.minimum(end, tr.s[ks + 1])
    keep = b > a
    seg_ds, seg_course = (b - a)[keep], np.asarray(tr.course, float)[ks][keep]
    if not ds and not len(seg_ds):
        return PathTiming(np.array([0.0]), np.array([tr.target_angle]), w=np.asarray(w, float))
    return PathTiming(np.concatenate([np.asarray(ds, float), seg_ds]),
                      np.concatenate([np.asarray(course, float), seg_course]), w=np.asarray(w, float))


def needed_airspeed(timing: PathTiming, t_left: float, lo: float, hi: float) -> tuple[float, str | None]:
    """The true airspeed in [lo, hi] that flies ``timing`` in ``t_left``; clamped to the window with the
    side named ("slowest": even lo arrives early; "fastest": even hi arrives late)."""
    if t_left <= 0:
        return hi, "fastest"
    va = timing.airspeed_for(t_left, lo, hi)
    if math.isfinite(va):
        return va, None
    return (lo, "slowest") if timing.time(lo) < t_left else (hi, "fastest")


def blended_airspeed(tr: PlannedTrack, t_mission: float, s: float, xy, released: bool, w: np.ndarray,
                     timing: PathTiming, t_left: float, lo: float, hi: float) -> float:
    """The airspeed to command: arrival first, schedule second.

    ``va_arr`` flies the rest of the path in exactly the time left (one constant airspeed). ``va_sched``
    gets the vehicle back onto the planned schedule within SCHEDULE_HORIZON_S, which restores the
    planned spacing between aircraft sooner. Deviating from ``va_arr`` now costs authority later, so
    the schedule may move the command away from ``va_arr`` by at most half of the spare authority
    (the distance from ``va_arr`` to the nearer end of the window): with no spare authority the
    controller flies for the arrival alone.
    """
    va_arr, _ = needed_airspeed(timing, t_left, lo, hi)
    if tr.from_runway and not released:  # on the departure: for the arrival alone
        return float(va_arr)
    s_goal, dt_goal = schedule_goal(tr, t_mission)
    if released and s_goal <= s:
        va_sched = lo  # ahead of where the plan will be even after the horizon
    else:
        va_sched, _ = needed_airspeed(remaining_timing(tr, s, xy, released, w, s_goal), dt_goal, lo, hi)
    spare = 0.5 * min(va_arr - lo, hi - va_arr)
    return float(min(max(va_sched, va_arr - spare), va_arr + spare))


def lag_compensated(va: float, tas_now: float | None, t_left: float, lo: float, hi: float,
                    tau_s: float) -> float:
    """The command that flies as far in ``t_left`` as ``va`` held from now would, for an aircraft now at
    ``tas_now`` whose airspeed follows commands with a first-order lag ``tau_s``: it covers about
    (tas_now - command) x tau_s more on the way, so ``va + (va - tas_now) tau / (t_left - tau)``,
    inside [lo, hi]. Without it an aircraft that caught up at high speed arrives early: PX4 SIH took
    5-10 s to slow by 0.3-0.7 m/s (measured), and uav25's late aircraft came in 0.54 s early.
    Only while ``t_left`` > 3 tau (later the correction would be large and noisy); ``tau_s`` 0: none."""
    if tau_s <= 0.0 or tas_now is None or not math.isfinite(tas_now) or t_left <= 3.0 * tau_s:
        return va
    return float(min(max(va + (va - tas_now) * tau_s / (t_left - tau_s), lo), hi))
