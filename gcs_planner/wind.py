"""A constant wind and what it does to a fixed-wing aircraft's ground speed and flight time.

Convention (meteorological, as in METAR and ArduPilot's SIM_WIND_DIR): ``from_deg`` is the true
direction the wind blows *from*; the air moves towards ``from_deg + 180``. An aircraft flying true
airspeed Va along a ground course with unit vector t and left normal n has the ground speed

    Vg = w.t + sqrt(Va^2 - (w.n)^2)

(it crabs into the wind to hold the course). Flight time along a path is the integral of ds / Vg;
it falls monotonically with Va, which makes "the airspeed that arrives at T" a one-dimensional root.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Wind:
    from_deg: float
    speed_mps: float

    @property
    def calm(self) -> bool:
        return self.speed_mps == 0.0

    def true_vector(self) -> tuple[float, float]:
        """(east, north) m/s the air moves towards."""
        d = math.radians(self.from_deg)
        return (-self.speed_mps * math.sin(d), -self.speed_mps * math.cos(d))

    def as_dict(self) -> dict:
        return {"from_deg": self.from_deg, "speed_mps": self.speed_mps}

    def describe(self) -> str:
        return "still air" if self.calm else f"wind from {self.from_deg:g} deg at {self.speed_mps:g} m/s"


CALM = Wind(0.0, 0.0)


def local_wind_vector(wind: Wind, frame) -> np.ndarray:
    """The wind as a vector of the local planning frame (x, y), taken at the frame's centre."""
    if wind.calm:
        return np.zeros(2)
    to_deg = (wind.from_deg + 180.0) % 360.0
    ang = float(frame.heading_to_angle(frame.lon0_deg, frame.lat0_deg, to_deg))
    return wind.speed_mps * np.array([math.cos(ang), math.sin(ang)])


def wind_from_local(w_xy, frame) -> Wind:
    """The meteorological wind (from, speed) of a local-frame wind vector (inverse of local_wind_vector)."""
    sp = float(math.hypot(float(w_xy[0]), float(w_xy[1])))
    if sp == 0.0:
        return CALM
    to = float(frame.angle_to_heading(0.0, 0.0, math.atan2(float(w_xy[1]), float(w_xy[0]))))
    return Wind(round((to + 180.0) % 360.0, 6), round(sp, 6))


def ground_speed(va, course_rad, w: np.ndarray) -> np.ndarray:
    """Ground speed along local-frame course angles (rad, CCW from +x) at true airspeed ``va``."""
    c = np.asarray(course_rad, float)
    cx, cy = np.cos(c), np.sin(c)
    along = w[0] * cx + w[1] * cy
    cross = -w[0] * cy + w[1] * cx
    return along + np.sqrt(np.maximum(np.asarray(va, float) ** 2 - cross**2, 0.0))


def ground_speed_true(va, course_deg, wind: Wind) -> np.ndarray:
    """Ground speed along true courses (deg from north), e.g. geodesic azimuths of exported legs: the same
    triangle in an east/north frame (course angle 90 deg - true course)."""
    return ground_speed(va, np.pi / 2 - np.radians(np.asarray(course_deg, float)), np.asarray(wind.true_vector()))


def segment_headings(heading: np.ndarray) -> np.ndarray:
    """Course of each piece between consecutive dense samples (mean of its end headings)."""
    h = np.asarray(heading, float)
    return 0.5 * (h[:-1] + h[1:])


class PathTiming:
    """Flight time along one path (pieces of length ``ds`` on courses ``course``) as a function of Va."""

    def __init__(self, ds: np.ndarray, course: np.ndarray, w: np.ndarray | None = None,
                 wind: Wind | None = None) -> None:
        self.ds = np.asarray(ds, float)
        self.course = np.asarray(course, float)
        self.w = w
        self.wind = wind  # true courses (deg) when given, else local angles with vector w

    def ground_speeds(self, va: float) -> np.ndarray:
        if self.wind is not None:
            return ground_speed_true(va, self.course, self.wind)
        return ground_speed(va, self.course, self.w)

    def time(self, va: float) -> float:
        return float(np.sum(self.ds / self.ground_speeds(va)))

    def airspeed_for(self, t_req: float, lo: float, hi: float) -> float:
        """The true airspeed in [lo, hi] that flies the path in ``t_req``; nan when none does (a wide
        [lo, hi] asks what the path needs whatever the speed window)."""
        t_lo, t_hi = self.time(lo), self.time(hi)  # slowest airspeed -> longest time
        if not t_hi <= t_req <= t_lo:
            return float("nan")
        if t_lo == t_hi:
            return float(lo)
        from scipy.optimize import brentq  # only in the wind: importing scipy.optimize costs 0.15-0.3 s

        return float(brentq(lambda v: self.time(v) - t_req, lo, hi, xtol=1e-9, rtol=1e-12))


def cumulative_times(s: np.ndarray, heading: np.ndarray, va: float, w: np.ndarray) -> np.ndarray:
    """Time at every dense sample of a path flown at true airspeed ``va`` (0 at the first)."""
    ds = np.diff(np.asarray(s, float))
    vg = ground_speed(va, segment_headings(heading), w)
    return np.concatenate([[0.0], np.cumsum(ds / vg)])
