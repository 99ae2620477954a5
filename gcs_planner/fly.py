"""Live time-on-target control: follow a fleet flying its missions and command airspeeds so that each
aircraft arrives when the plan says (``gcs-planner fly``).

The pieces, each testable on recorded telemetry:

- :class:`PlannedTrack`: one vehicle's planned path (from DIR/paths.geojson) in the planning frame, its
  release line, target line, required arrival offset and speed window.
- :class:`Progress`: where along the planned path the vehicle is, by projecting its position onto the
  path inside a window around the last projection (monotone; a path passing near itself or a vehicle
  off track cannot make it jump).
- the decision itself (the rest of the flight's time as a function of the true airspeed, the arrival and
  schedule airspeeds, the command rule's arithmetic) is :mod:`gcs_planner.control`'s, in array form, the
  same for `fly`'s one vehicle and for `assess`'s runs.
- :class:`WindEstimate`: ArduPilot's WIND message when present, else ground velocity minus air
  velocity (true airspeed along the heading), smoothed; the plan's wind until either exists.
- :class:`SpeedCommander`: the command rule: inside the window, at most one command every
  ``min_interval_s``, only when it changes by ``deadband_mps`` or more.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .scenario import Scenario
from .separation import SeparationRule
from .wind import Wind, local_wind_vector, wind_from_local

COMMAND_INTERVAL_S = 2.0
DEADBAND_MPS = 0.2
WIND_TIME_CONSTANT_S = 8.0
ARRIVAL_LATERAL_M = 300.0  # a target-line crossing counts only this close to the target ...
ARRIVAL_PROGRESS_M = 150.0  # ... and within this much of the end of the planned path
# how long an autopilot's airspeed takes to follow a DO_CHANGE_SPEED (first-order lag the controller
# allows for), by MAV_AUTOPILOT: PX4 (12) slowed by 0.3-0.7 m/s over 5-10 s in SIH (measured); ArduPlane
# SITL arrived within 0.13 s without any allowance, and the project's simulated aircraft follow in 2 s
AIRSPEED_RESPONSE_S = {12: 5.0}


@dataclass(frozen=True, slots=True, kw_only=True)
class PlannedTrack:
    vid: str
    xy: np.ndarray  # (N, 2) planned path, release point to target, planning frame
    s: np.ndarray  # (N,) arc length
    course: np.ndarray  # (N-1,) local course angle of every segment
    release_angle: float
    target_angle: float  # approach course at the target (local)
    required_s: float  # planned arrival, seconds after the fleet clock starts
    planned_eas: float  # the plan's DO_CHANGE_SPEED
    vmin_tas: float
    vmax_tas: float
    alt_amsl_m: float
    target_id: str
    times: np.ndarray | None = None  # (N,) planned time over every point, from the release (paths.geojson)
    z: np.ndarray | None = None  # (N,) planned altitude above home over every point (None: alt_amsl_m throughout)
    base_alt_m: float = 0.0  # the vehicle's altitude above home where ``z`` is not given
    # from a runway: the planned departure (threshold to release point; paths.geojson's "departure" leg)
    lead_xy: np.ndarray | None = None
    lead_s: np.ndarray | None = None

    @property
    def from_runway(self) -> bool:
        return self.lead_xy is not None

    def altitude_at(self, s) -> np.ndarray | float:
        """Planned altitude above home at arc length(s) ``s``."""
        if self.z is None:
            return np.full(np.shape(s), self.base_alt_m) if np.ndim(s) else self.base_alt_m
        return np.interp(s, self.s, self.z)

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    @property
    def release_xy(self) -> np.ndarray:
        return self.xy[0]

    @property
    def target_xy(self) -> np.ndarray:
        return self.xy[-1]


def load_tracks(d: Path, sc: Scenario, summary: dict) -> dict[str, PlannedTrack]:
    """Every vehicle's planned track from a plan directory (paths.geojson + summary.json)."""
    doc = json.loads((Path(d) / "paths.geojson").read_text())
    out = {}
    leads = {}
    for f in doc["features"]:
        if f["properties"].get("leg") == "departure":
            c = np.asarray(f["geometry"]["coordinates"], float)
            x, y = sc.frame.to_xy(c[:, 0], c[:, 1])
            xy = np.column_stack([x, y])
            keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-6])
            xy = xy[keep]
            leads[f["properties"]["vehicle"]] = (xy, np.concatenate([[0.0], np.cumsum(np.hypot(
                *np.diff(xy, axis=0).T))]))
    for f in doc["features"]:
        if f["properties"].get("leg") is not None:  # a runway's departure or recovery
            continue
        vid = f["properties"]["vehicle"]
        c = np.asarray(f["geometry"]["coordinates"], float)
        x, y = sc.frame.to_xy(c[:, 0], c[:, 1])
        xy = np.column_stack([x, y])
        keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-6])
        xy = xy[keep]
        times = f["properties"].get("times_s")
        times = np.asarray(times, float)[keep] if times is not None and len(times) == len(keep) else None
        alts = f["properties"].get("altitudes_m")
        alts = np.asarray(alts, float)[keep] if alts is not None and len(alts) == len(keep) else None
        seg = np.diff(xy, axis=0)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
        course = np.arctan2(seg[:, 1], seg[:, 0])
        info = summary["vehicles"][vid]
        veh = sc.vehicle(vid)
        tgt = sc.target(info["target"])
        out[vid] = PlannedTrack(
            vid=vid, xy=xy, s=s, course=course, release_angle=veh.angle_rad,
            target_angle=float(sc.frame.heading_to_angle(tgt.lon_deg, tgt.lat_deg, info["approach_heading_deg"])),
            required_s=float(info["arrival_time_s"]), planned_eas=float(info["commanded_speed_mps"]),
            vmin_tas=veh.type.min_speed_mps, vmax_tas=veh.type.max_speed_mps,
            alt_amsl_m=sc.mission.home_alt_amsl_m + veh.altitude_m, target_id=tgt.id,
            times=times if times is not None else s / s[-1] * float(info["arrival_time_s"]), z=alts,
            base_alt_m=veh.altitude_m)
    for vid, (xy, s) in leads.items():
        if vid in out:
            out[vid] = dataclasses.replace(out[vid], lead_xy=xy, lead_s=s)
    return out


LEAD_WINDOW_M = (30.0, 600.0)  # progress along a departure: projected this far behind / ahead of the last


def lead_progress(tr: PlannedTrack, xy, prev_s: float) -> float:
    """Progress (arc length) along the planned departure: the nearest point of the part from
    LEAD_WINDOW_M[0] behind to LEAD_WINDOW_M[1] ahead of ``prev_s``, never backwards."""
    pts, s = tr.lead_xy, tr.lead_s
    lo, hi = prev_s - LEAD_WINDOW_M[0], prev_s + LEAD_WINDOW_M[1]
    k0 = max(int(np.searchsorted(s, lo, "right")) - 1, 0)
    k1 = min(int(np.searchsorted(s, hi, "left")) + 1, len(s) - 1)
    a, b = pts[k0:k1], pts[k0 + 1:k1 + 1]
    if len(a) == 0:
        return prev_s
    ab = b - a
    L2 = np.maximum((ab * ab).sum(1), 1e-12)
    u = np.clip(((np.asarray(xy, float) - a) * ab).sum(1) / L2, 0.0, 1.0)
    q = a + ab * u[:, None]
    d = np.hypot(*(q - np.asarray(xy, float)).T)
    i = int(np.argmin(d))
    return max(prev_s, float(s[k0 + i] + u[i] * np.sqrt(L2[i])))


def line_coords(p: np.ndarray, origin: np.ndarray, angle: float) -> tuple[float, float]:
    """(along, lateral) of point p relative to a line through ``origin`` with course ``angle``."""
    d = np.asarray(p, float) - origin
    c, s = math.cos(angle), math.sin(angle)
    return float(d[0] * c + d[1] * s), float(-d[0] * s + d[1] * c)


class Progress:
    """Monotone position along a planned path from noisy, possibly off-track positions."""

    def __init__(self, track: PlannedTrack, back_m: float = 30.0, ahead_min_m: float | None = None,
                 tables=None) -> None:
        from .control import PROGRESS_AHEAD_MIN_M

        self.tr = track
        self.s = 0.0
        self.t: float | None = None
        self.back = back_m
        self.ahead_min = PROGRESS_AHEAD_MIN_M if ahead_min_m is None else ahead_min_m
        self.offset_m = 0.0  # distance of the last position from the path
        self._tab = tables  # control.TrackTables of the track alone (made at the first update when not given)

    def update(self, xy, t: float, max_speed_mps: float) -> float:
        from .control import TrackTables, progress_ahead

        if self._tab is None:
            self._tab = TrackTables([self.tr])
        ahead = progress_ahead(np.array([math.nan if self.t is None else t - self.t]), max_speed_mps, self.ahead_min)
        s, off = self._tab.progress(np.zeros(1, int), np.array([self.s]), ahead,
                                    np.asarray(xy, float)[None, :], self.back)
        if np.isfinite(off[0]):
            self.offset_m = float(off[0])
        self.s = float(s[0])
        self.t = t
        return self.s


class WindEstimate:
    """The wind as the controller believes it: WIND message > velocity estimate > the plan's wind."""

    def __init__(self, planned_xy: np.ndarray, tau_s: float = WIND_TIME_CONSTANT_S) -> None:
        self.w = np.asarray(planned_xy, float).copy()
        self.source = "plan"
        self.tau = tau_s
        self.t: float | None = None

    def from_wind_message(self, w_xy: np.ndarray) -> None:
        self.w = np.asarray(w_xy, float)
        self.source = "autopilot"

    def from_velocity(self, vg_xy: np.ndarray, tas: float, heading_angle: float, t: float) -> None:
        if self.source == "autopilot":
            return
        est = np.asarray(vg_xy, float) - tas * np.array([math.cos(heading_angle), math.sin(heading_angle)])
        if self.source != "estimate" or self.t is None:
            self.w = est
        else:
            from .control import smoothed_wind

            self.w = smoothed_wind(self.w, est, np.float64(t - self.t), self.tau)
        self.source = "estimate"
        self.t = t

    def describe(self, frame) -> str:
        w = wind_from_local(self.w, frame)
        return f"{w.from_deg:03.0f}/{w.speed_mps:.1f} ({self.source})"


@dataclass
class SpeedCommander:
    """The command rule (times are fleet-clock seconds, speeds equivalent airspeed)."""

    lo_eas: float
    hi_eas: float
    min_interval_s: float = COMMAND_INTERVAL_S
    deadband_mps: float = DEADBAND_MPS
    last_eas: float | None = None
    last_t: float = -math.inf
    sent: list = field(default_factory=list)

    def decide(self, t: float, eas: float, force: bool = False) -> float | None:
        """The EAS to command now, or None (too soon, or too small a change)."""
        from .control import command_rule

        send, eas = command_rule(np.float64(t), np.float64(eas), np.float64(self.last_t),
                                 np.float64(math.nan if self.last_eas is None else self.last_eas),
                                 self.lo_eas, self.hi_eas, bool(force), self.min_interval_s, self.deadband_mps)
        if not send:
            return None
        self.last_eas, self.last_t = float(eas), t
        return float(eas)

    def narrow(self, lo_eas: float | None, hi_eas: float | None) -> None:
        """Narrow the window to the autopilot's own limits (AIRSPEED_MIN / AIRSPEED_MAX)."""
        if lo_eas is not None and lo_eas > self.lo_eas:
            self.lo_eas = lo_eas
        if hi_eas is not None and hi_eas < self.hi_eas:
            self.hi_eas = hi_eas
        if self.lo_eas > self.hi_eas:
            raise ValueError(f"the plan's airspeed window and the autopilot's AIRSPEED_MIN/MAX do not overlap "
                             f"({self.lo_eas:.2f} > {self.hi_eas:.2f} m/s)")


def wind_from_ned(north_mps: float, east_mps: float) -> tuple[float, float] | None:
    """PX4's WIND_COV (the air's velocity toward north and east) as (direction it comes from, speed);
    None while PX4 has no estimate (NaN)."""
    if not (math.isfinite(north_mps) and math.isfinite(east_mps)):
        return None
    return (math.degrees(math.atan2(east_mps, north_mps)) + 180.0) % 360.0, math.hypot(north_mps, east_mps)


def wind_xy_from_message(direction_deg: float, speed: float, frame) -> np.ndarray:
    """ArduPilot's WIND message (direction the wind comes from, speed) as a local vector."""
    return local_wind_vector(Wind(float(direction_deg) % 360.0, max(float(speed), 0.0)), frame)


GROUND_ALT_M = 5.0  # from a runway: an aircraft below this height above home is on the ground (not counted)


def measured_separation(tracks: dict[str, np.ndarray], arrivals: dict[str, float | None],
                        targets: dict[str, np.ndarray], rule: SeparationRule, dt: float = 0.25,
                        ground_below_m: float | None = None
                        ) -> tuple[float | None, tuple[str, str] | None, float | None]:
    """Closest horizontal approach of the flown tracks, ``(K, 4)`` arrays of (t, x, y, altitude) on one clock
    (or ``(K, 3)`` without altitudes), each vehicle until it arrives, at the instants ``rule`` does not call
    them separated otherwise (a vertical spacing held; near a shared target only when the rule exempts it).
    ``ground_below_m`` (flights from a runway): instants where either is lower than that are left out.
    Returns (distance, pair, time)."""
    ids = [v for v, a in tracks.items() if len(a) > 1]
    if len(ids) < 2:
        return None, None, None
    t0 = max(float(tracks[v][0, 0]) for v in ids)
    t1 = max(float(tracks[v][-1, 0]) for v in ids)
    grid = np.arange(t0, t1 + 1e-9, dt)
    pos, alt, alive = {}, {}, {}
    for v in ids:
        a = tracks[v]
        pos[v] = np.column_stack([np.interp(grid, a[:, 0], a[:, 1]), np.interp(grid, a[:, 0], a[:, 2])])
        alt[v] = np.interp(grid, a[:, 0], a[:, 3]) if a.shape[1] > 3 else None
        end = arrivals.get(v)
        alive[v] = (grid <= (a[-1, 0] if end is None else end)) & (grid >= a[0, 0])
        if ground_below_m is not None and alt[v] is not None:
            alive[v] &= alt[v] >= ground_below_m
    best, pair, when = math.inf, None, None
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            d = np.hypot(*(pos[a] - pos[b]).T)
            ok = alive[a] & alive[b]
            ex = rule.exemption(pos[a], pos[b], targets[a], targets[b], alt[a], alt[b])
            if ex is not None:
                ok &= ~ex
            if ok.any():
                k = int(np.argmin(np.where(ok, d, np.inf)))
                if d[k] < best:
                    best, pair, when = float(d[k]), (a, b), float(grid[k])
    return (None, None, None) if pair is None else (best, pair, when)


def measured_distance_3d(tracks: dict[str, np.ndarray], arrivals: dict[str, float | None], dt: float = 0.25,
                         ground_below_m: float | None = None) -> tuple[float | None, tuple[str, str] | None]:
    """The least straight-line distance between two flown aircraft at one instant (tracks of (t, x, y,
    altitude), each until it arrives; ``ground_below_m``: both higher than that); (None, None) without two
    tracks that have altitudes."""
    ids = [v for v, a in tracks.items() if len(a) > 1 and a.shape[1] > 3]
    best, pair = math.inf, None
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            ta, tb = tracks[a], tracks[b]
            lo = max(ta[0, 0], tb[0, 0])
            hi = min(ta[-1, 0] if arrivals.get(a) is None else arrivals[a],
                     tb[-1, 0] if arrivals.get(b) is None else arrivals[b])
            if hi <= lo:
                continue
            g = np.arange(lo, hi + 1e-9, dt)
            d = np.sqrt(sum((np.interp(g, ta[:, 0], ta[:, c]) - np.interp(g, tb[:, 0], tb[:, c])) ** 2
                            for c in (1, 2, 3)))
            if ground_below_m is not None:
                up = (np.interp(g, ta[:, 0], ta[:, 3]) >= ground_below_m) & \
                    (np.interp(g, tb[:, 0], tb[:, 3]) >= ground_below_m)
                d = np.where(up, d, np.inf)
            if np.isfinite(d).any() and float(np.nanmin(d[np.isfinite(d)])) < best:
                best, pair = float(np.nanmin(d)), (a, b)
    return (None, None) if pair is None else (best, pair)
