"""`fly`'s speed decision in array form: one row per (vehicle, run), the same arithmetic for `fly` (one row,
a live vehicle) and for `assess` (thousands of simulated runs at once).

A planned track's flight time at true airspeed ``va`` in a wind ``w`` is the sum over its pieces of
``ds / gs(va, course, w)``. Summed piece by piece, that is a pass over the path for every trial airspeed.
Here the path's courses are instead summarised once, by quadrature on the circle: with ``N`` (odd) nodes
``phi_n`` and the trigonometric interpolation basis ``L_n``, ``1/gs(course) ~ sum_n L_n(course) / gs(phi_n)``,
so a stretch of path is the N-vector ``Q = sum ds L_n(course)`` (prefix sums kept per track) and its time
is ``Q . (1 / gs(va, phi, w))``. ``1/gs`` is smooth in the course; its interpolation error falls like
``(|w| / va) ** (N / 2)``, and ``N`` is chosen from the largest wind-to-airspeed ratio expected (see
:func:`nodes_for`): below 1e-6 of the flight time (0.3 ms over a 5-minute path).

The airspeed for a time is found by a fixed number of Newton steps from the still-air estimate (fixed, so
that a row's result never depends on the other rows computed with it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SCHEDULE_HORIZON_S = 30.0  # get back onto the planned schedule within this long (or by the arrival)
NEWTON_STEPS = 4
END_TOLERANCE_MPS = 1e-6  # a command this close to an end of the speed window is that end
PROGRESS_AHEAD_MIN_M = 300.0  # the projection's window reaches at least this far ahead
KEY_STRIDE = 1e7  # track k's arc lengths are searched as s + k * KEY_STRIDE in one sorted array
QUADRATURE_TOLERANCE = 1e-6


def nodes_for(wind_to_airspeed: float) -> int:
    """Odd quadrature node count for wind / airspeed ratios up to ``wind_to_airspeed``."""
    r = min(max(float(wind_to_airspeed), 0.02), 0.8)
    half = math.ceil(math.log(QUADRATURE_TOLERANCE) / math.log(r))
    return 2 * max(half, 4) + 1


def _basis(theta: np.ndarray, n: int) -> np.ndarray:
    """L_k(theta) for the n (odd) nodes 2 pi k / n: (len(theta), n)."""
    x = np.asarray(theta, float)[..., None] - 2.0 * np.pi * np.arange(n) / n
    half = np.sin(0.5 * x)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.sin(0.5 * n * x) / (n * half)
    return np.where(np.abs(half) < 1e-12, 1.0, out)


@dataclass(frozen=True, slots=True)
class _Track:
    xy: np.ndarray
    s: np.ndarray
    course: np.ndarray


class TrackTables:
    """Planned tracks (fly.PlannedTrack) prepared for array decisions: their points concatenated, track
    ``k`` at ``off[k]:off[k + 1]``; from runways their departures too (track ``len(tracks) + k``)."""

    def __init__(self, tracks: list, wind_to_airspeed: float = 0.35) -> None:
        self.tracks = list(tracks)
        nv = len(self.tracks)
        parts = [_Track(t.xy, t.s, t.course) for t in self.tracks]
        self.lead_index = np.full(nv, -1)
        for k, t in enumerate(self.tracks):
            if t.from_runway:
                self.lead_index[k] = len(parts)
                seg = np.diff(t.lead_xy, axis=0)
                parts.append(_Track(t.lead_xy, t.lead_s, np.arctan2(seg[:, 1], seg[:, 0])))
        self.n = nodes_for(wind_to_airspeed)
        self.phi = 2.0 * np.pi * np.arange(self.n) / self.n
        self.cphi, self.sphi = np.cos(self.phi), np.sin(self.phi)
        sizes = np.array([len(p.s) for p in parts])
        self.off = np.concatenate([[0], np.cumsum(sizes)])
        self.xy = np.concatenate([p.xy for p in parts])
        self.s = np.concatenate([p.s for p in parts])
        self.key = np.concatenate([p.s + k * KEY_STRIDE for k, p in enumerate(parts)])
        # per point: the course of the segment starting there (a track's last point: its last segment's)
        course = np.concatenate([np.append(p.course, p.course[-1]) for p in parts])
        self.lseg = _basis(course, self.n)  # (points, n): L(course) of the segment from each point
        ds = np.concatenate([np.append(np.diff(p.s), 0.0) for p in parts])
        w = ds[:, None] * self.lseg
        self.prefix = np.zeros((len(self.s), self.n))  # Q from the track's start to each point
        for k in range(len(parts)):
            a, b = self.off[k], self.off[k + 1]
            self.prefix[a + 1:b] = np.cumsum(w[a:b - 1], axis=0)
        self.length = np.array([p.s[-1] for p in parts])
        self.total = self.weights(np.arange(len(parts)), self.length)  # Q of each whole track
        self.ab = np.zeros_like(self.xy)  # each point's segment vector (to the next point) and its squared length
        self.ab[:-1] = np.diff(self.xy, axis=0)
        self.l2 = np.maximum((self.ab * self.ab).sum(1), 1e-12)
        self.seg_len = np.sqrt(self.l2)
        # planned time over every point (a track without: flown at one speed, as fly.load_tracks assumes)
        times = [t.times if t.times is not None else t.s / max(t.s[-1], 1e-9) * t.required_s for t in self.tracks]
        self.times_key = np.concatenate([tm + k * KEY_STRIDE for k, tm in enumerate(times)])
        self.times_s = np.concatenate([t.s for t in self.tracks])
        self.required = np.array([t.required_s for t in self.tracks])
        self.vmax_tas = np.array([t.vmax_tas for t in self.tracks])
        self.release_xy = np.array([t.release_xy for t in self.tracks])
        self.from_runway = self.lead_index >= 0

    # ------------------------------------------------------------------ geometry
    def segment(self, track: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Global index of the point that starts the segment holding arc length ``s`` of ``track``."""
        g = np.searchsorted(self.key, s + track * KEY_STRIDE, "right") - 1
        return np.clip(g, self.off[track], self.off[track + 1] - 2)

    def weights(self, track: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Q from the start of ``track`` to arc length ``s`` (clipped to the track): (rows, n)."""
        s = np.clip(s, 0.0, self.length[track])
        g = self.segment(track, s)
        return self.prefix[g] + (s - self.s[g])[:, None] * self.lseg[g]

    def progress(self, track: np.ndarray, s_prev: np.ndarray, ahead: np.ndarray, xy: np.ndarray,
                 back_m: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
        """fly.Progress's projection for many rows: the nearest point of the track's segments from
        ``back_m`` behind to ``ahead`` beyond ``s_prev``, never backwards. Returns (s, distance from the
        path); a row whose window holds no segment keeps its s (distance nan)."""
        a0, a1 = self.off[track], self.off[track + 1]
        k0 = np.maximum(np.searchsorted(self.key, s_prev - back_m + track * KEY_STRIDE, "right") - 1, a0)
        k1 = np.minimum(np.searchsorted(self.key, s_prev + ahead + track * KEY_STRIDE, "left"), a1 - 1)
        count = np.maximum(k1 - k0, 0)
        m = int(count.max()) if len(count) else 0
        if m == 0:
            return np.asarray(s_prev, float).copy(), np.full(len(s_prev), np.nan)
        j = np.arange(m)
        idx = np.minimum(k0[:, None] + j, len(self.s) - 2)
        ax, ay = self.xy[idx, 0], self.xy[idx, 1]
        bx, by = self.ab[idx, 0], self.ab[idx, 1]
        l2 = self.l2[idx]
        dx, dy = xy[:, :1] - ax, xy[:, 1:] - ay
        u = np.minimum(np.maximum((dx * bx + dy * by) / l2, 0.0), 1.0)
        ex, ey = dx - bx * u, dy - by * u
        dist = np.where(j < count[:, None], np.sqrt(ex * ex + ey * ey), np.inf)
        k = np.argmin(dist, axis=1)
        r = np.arange(len(k))
        s_new = self.s[idx[r, k]] + u[r, k] * self.seg_len[idx[r, k]]
        s_out = np.minimum(np.maximum(s_prev, s_new), self.length[track])
        has = count > 0
        return np.where(has, s_out, s_prev), np.where(has, dist[r, k], np.nan)

    def schedule_goal(self, track: np.ndarray, t_mission: np.ndarray, horizon_s: float = SCHEDULE_HORIZON_S
                      ) -> tuple[np.ndarray, np.ndarray]:
        """fly.schedule_goal for many rows: (arc length the plan is at by then, seconds until then)."""
        tau = np.minimum(t_mission + horizon_s, self.required[track])
        # the planned tracks come first in the point arrays: their offsets index times_key too
        first, last = self.times_key[self.off[track]], self.times_key[self.off[track + 1] - 1]
        s = np.interp(np.clip(tau + track * KEY_STRIDE, first, last), self.times_key, self.times_s)
        return s, tau - t_mission

    # ------------------------------------------------------------------ timing
    def remaining(self, track: np.ndarray, s: np.ndarray, xy: np.ndarray, released: np.ndarray,
                  s_end: np.ndarray | None = None, lead_s: np.ndarray | None = None) -> Remaining:
        """fly.remaining_timing for many rows: the rest of the flight from ``xy`` (progress ``s``) to the
        target (or to ``s_end``); not released, the straight leg to the release point first, or from a
        runway the rest of the planned departure (progress ``lead_s``)."""
        released = np.asarray(released, bool)
        runway = ~released & self.from_runway[track] & (lead_s is not None)
        direct = ~released & ~runway
        s0 = np.where(released, s, 0.0)
        if s_end is None:  # to the target: the whole track's Q (the same sum as weights(track, length))
            q = self.total[track] - self.weights(track, s0)
        else:
            q = self.weights(track, np.minimum(np.maximum(s_end, s0), self.length[track])) - self.weights(track, s0)
        if runway.any():
            li = self.lead_index[track[runway]]
            ls = np.asarray(lead_s, float)[runway]
            q[runway] += self.total[li] - self.weights(li, ls)
        d = self.release_xy[track] - xy
        dist = np.where(direct, np.hypot(d[:, 0], d[:, 1]), 0.0)
        dist = np.where(dist > 1e-6, dist, 0.0)
        return Remaining(q, dist, np.arctan2(d[:, 1], d[:, 0]))


@dataclass(frozen=True, slots=True)
class Remaining:
    """A stretch of path per row: quadrature weights ``q`` plus a straight piece ``dist`` on ``course``."""

    q: np.ndarray
    dist: np.ndarray
    course: np.ndarray

    def take(self, rows) -> Remaining:
        return Remaining(self.q[rows], self.dist[rows], self.course[rows])


class Air:
    """The wind of each row seen by the quadrature nodes and by each row's straight piece."""

    def __init__(self, tab: TrackTables, rem: Remaining, w: np.ndarray, nodes: Air | None = None) -> None:
        """``nodes``: an Air of the same rows and wind, whose node terms are reused."""
        w = np.asarray(w, float)
        if nodes is not None:
            self.along, self.cross2 = nodes.along, nodes.cross2
        else:
            self.along = w[:, :1] * tab.cphi + w[:, 1:] * tab.sphi
            self.cross2 = (-w[:, :1] * tab.sphi + w[:, 1:] * tab.cphi) ** 2
        c, s = np.cos(rem.course), np.sin(rem.course)
        self.along1 = w[:, 0] * c + w[:, 1] * s
        self.cross1 = (-w[:, 0] * s + w[:, 1] * c) ** 2

    def time(self, rem: Remaining, va: np.ndarray) -> np.ndarray:
        root = np.sqrt(np.maximum(va[:, None] ** 2 - self.cross2, 0.0))
        t = (rem.q / (root + self.along)).sum(1)
        root1 = np.sqrt(np.maximum(va ** 2 - self.cross1, 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            return t + np.where(rem.dist > 0, rem.dist / (root1 + self.along1), 0.0)

    def time_and_slope(self, rem: Remaining, va: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        root = np.sqrt(np.maximum(va[:, None] ** 2 - self.cross2, 1e-12))
        g = root + self.along
        t = (rem.q / g).sum(1)
        dt = -(rem.q * va[:, None] / (root * g * g)).sum(1)
        root1 = np.sqrt(np.maximum(va ** 2 - self.cross1, 1e-12))
        g1 = root1 + self.along1
        straight = rem.dist > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            t = t + np.where(straight, rem.dist / g1, 0.0)
            dt = dt - np.where(straight, rem.dist * va / (root1 * g1 * g1), 0.0)
        return t, dt


FASTEST, SLOWEST, INSIDE = 1, -1, 0


def needed_airspeed(air: Air, rem: Remaining, t_left: np.ndarray, lo: np.ndarray, hi: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """fly.needed_airspeed for many rows: (airspeed in [lo, hi] flying ``rem`` in ``t_left``, side) with
    side FASTEST / SLOWEST where the window is not enough (clamped), INSIDE otherwise."""
    t_lo, t_hi = air.time(rem, lo), air.time(rem, hi)
    inside = (t_hi <= t_left) & (t_left <= t_lo) & (t_left > 0)
    side = np.where(inside, INSIDE, np.where((t_left > 0) & (t_lo < t_left), SLOWEST, FASTEST))
    va = np.where(side == SLOWEST, lo, hi).astype(float)
    if inside.all():
        i, r, sub = slice(None), rem, air
    elif inside.any():
        i = np.nonzero(inside)[0]
        r = rem.take(i)
        sub = Air.__new__(Air)
        sub.along, sub.cross2 = air.along[i], air.cross2[i]
        sub.along1, sub.cross1 = air.along1[i], air.cross1[i]
    if inside.any():
        a, b, tl, ta, tb = lo[i], hi[i], t_left[i], t_lo[i], t_hi[i]
        span = ta - tb
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(span > 0, (ta - tl) / span, 0.0)
        x = 1.0 / (1.0 / a + frac * (1.0 / b - 1.0 / a))  # exact in still air: time ~ 1 / va
        for _ in range(NEWTON_STEPS):
            t, dt = sub.time_and_slope(r, x)
            with np.errstate(invalid="ignore", divide="ignore"):
                step = np.where(dt < 0, (t - tl) / dt, 0.0)
            x = np.clip(x - step, a, b)
        va[i] = np.where(span > 0, x, a)
    return va, side


def blended_airspeed(tab: TrackTables, track: np.ndarray, t_mission: np.ndarray, s: np.ndarray,
                     xy: np.ndarray, released: np.ndarray, w: np.ndarray, rem: Remaining, t_left: np.ndarray,
                     lo: np.ndarray, hi: np.ndarray, air: Air | None = None) -> tuple[np.ndarray, np.ndarray]:
    """fly.blended_airspeed for many rows (arrival first, the planned schedule within its horizon second,
    moving the command by at most half the spare authority); returns (airspeed, the arrival's side)."""
    air = air or Air(tab, rem, w)
    va_arr, side = needed_airspeed(air, rem, t_left, lo, hi)
    s_goal, dt_goal = tab.schedule_goal(track, t_mission)
    sched = tab.remaining(track, s, xy, released, s_goal)
    va_sched, _ = needed_airspeed(Air(tab, sched, w, nodes=air), sched, dt_goal, lo, hi)
    va_sched = np.where(released & (s_goal <= s), lo, va_sched)
    spare = 0.5 * np.minimum(va_arr - lo, hi - va_arr)
    out = np.minimum(np.maximum(va_sched, va_arr - spare), va_arr + spare)
    departing = tab.from_runway[track] & ~released  # on the departure: for the arrival alone
    return np.where(departing, va_arr, out), side


def decide(tab: TrackTables, track: np.ndarray, t_mission: np.ndarray, s: np.ndarray, xy: np.ndarray,
           released: np.ndarray, w: np.ndarray, lead_s: np.ndarray | None, t_left: np.ndarray, lo: np.ndarray,
           hi: np.ndarray, tas_now: np.ndarray, lag_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, Remaining, Air]:
    """The true airspeed to command for many rows (fly's decision at a fix): the blended airspeed, allowing
    for the autopilot's airspeed lag; with the arrival's side (FASTEST / SLOWEST / INSIDE) and the rest of
    the flight (Remaining, Air) for the predicted arrival."""
    rem = tab.remaining(track, s, xy, released, lead_s=lead_s)
    air = Air(tab, rem, w)
    va, side = blended_airspeed(tab, track, t_mission, s, xy, released, w, rem, t_left, lo, hi, air)
    return lag_compensated(va, tas_now, t_left, lo, hi, lag_s), side, rem, air


def lag_compensated(va: np.ndarray, tas_now: np.ndarray, t_left: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    tau_s: np.ndarray) -> np.ndarray:
    """fly.lag_compensated for many rows (``tas_now`` nan: unknown)."""
    use = (tau_s > 0) & np.isfinite(tas_now) & (t_left > 3.0 * tau_s)
    with np.errstate(invalid="ignore", divide="ignore"):
        comp = np.minimum(np.maximum(va + (va - tas_now) * tau_s / (t_left - tau_s), lo), hi)
    return np.where(use, comp, va)


def progress_ahead(since_s, max_speed_mps, ahead_min_m: float = PROGRESS_AHEAD_MIN_M):
    """How far beyond the last progress the next projection looks: twice what the aircraft can fly since the
    last one (``since_s`` nan: no last one yet), at least ``ahead_min_m``."""
    return np.where(np.isnan(since_s), ahead_min_m,
                    np.maximum(ahead_min_m, 2.0 * max_speed_mps * np.maximum(np.nan_to_num(since_s), 0.0)))


def max_ground_speed(vmax_tas, w: np.ndarray):
    """The fastest ground speed the projection allows for: the window's fastest airspeed, the wind, 5 m/s."""
    w = np.asarray(w, float)
    return vmax_tas + np.hypot(w[..., 0], w[..., 1]) + 5.0


def smoothed_wind(w: np.ndarray, est: np.ndarray, dt: np.ndarray, tau_s: float) -> np.ndarray:
    """The wind estimate's first-order smoothing: ``w`` moved towards ``est`` over ``dt``."""
    a = 1.0 - np.exp(-np.maximum(dt, 0.0) / tau_s)
    return w + a[..., None] * (est - w)


def command_rule(t: np.ndarray, eas: np.ndarray, last_t: np.ndarray, last_eas: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray, force: np.ndarray, min_interval_s: float, deadband_mps: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """fly.SpeedCommander.decide for many rows: (send?, the clamped EAS). ``last_eas`` nan: none yet.

    A request clamped to an end of the window is sent even when it is within the deadband of the last
    command: otherwise an aircraft that needs all of its authority flies up to ``deadband_mps`` short of it
    for the rest of the flight (seen: 0.14 m/s above the slowest speed for 270 s, 0.3 s early)."""
    eas = np.minimum(np.maximum(eas, lo), hi)
    due = (t - last_t) >= min_interval_s
    # at an end (within rounding: the request is often the end's TAS turned back into EAS)
    end = np.where(eas <= lo + END_TOLERANCE_MPS, lo, np.where(eas >= hi - END_TOLERANCE_MPS, hi, np.nan))
    eas = np.where(np.isnan(end), eas, end)
    at_end = np.isfinite(end) & (eas != last_eas)
    changed = force | ~np.isfinite(last_eas) | (np.abs(eas - last_eas) >= deadband_mps) | at_end
    return due & changed, eas
