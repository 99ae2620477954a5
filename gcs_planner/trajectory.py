"""Timed trajectories: dense path geometry flown at a constant airspeed, and time sampling.

In still air the ground speed is the airspeed and time is s / v. In wind the trajectory carries
the time of every dense sample (``times``), from the ground speed on each piece's course.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .wind import cumulative_times

SAFETY_DT_S = 0.5


@dataclass(frozen=True, slots=True, kw_only=True)
class Trajectory:
    """A path flown at constant airspeed from the release point (t = 0) to the target (t = arrival)."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray  # local frame, rad, unwrapped
    curvature: np.ndarray
    s: np.ndarray
    speed_mps: float  # true airspeed (in still air also the ground speed)
    times: np.ndarray | None = None  # time at every sample in wind; None: still air, t = s / speed

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    @property
    def arrival_time_s(self) -> float:
        if self.times is not None:
            return float(self.times[-1])
        return float(self.s[-1] / self.speed_mps)

    @property
    def t(self) -> np.ndarray:
        return self.times if self.times is not None else self.s / self.speed_mps

    def ground_speed_range(self) -> tuple[float, float]:
        """Lowest and highest ground speed along the path."""
        if self.times is None:
            return self.speed_mps, self.speed_mps
        ds, dt = np.diff(self.s), np.diff(self.times)
        ok = dt > 0
        vg = ds[ok] / dt[ok]
        return (float(vg.min()), float(vg.max())) if len(vg) else (self.speed_mps, self.speed_mps)

    def xy(self) -> np.ndarray:
        return np.column_stack([self.x, self.y])

    def _s_at(self, t: np.ndarray) -> np.ndarray:
        if self.times is None:
            return np.clip(np.asarray(t, float) * self.speed_mps, 0.0, self.s[-1])
        return np.interp(np.asarray(t, float), self.times, self.s)

    def sample(self, dt: float = SAFETY_DT_S) -> np.ndarray:
        """Positions at t = 0, dt, 2 dt, ... while t <= arrival time; shape (K, 2)."""
        k = int(np.floor(self.arrival_time_s / dt + 1e-9)) + 1
        if self.times is None:
            s = np.minimum(np.arange(k) * dt * self.speed_mps, self.s[-1])
        else:
            s = self._s_at(np.arange(k) * dt)
        return np.column_stack([np.interp(s, self.s, self.x), np.interp(s, self.s, self.y)])

    def position_at(self, t: np.ndarray) -> np.ndarray:
        s = self._s_at(t)
        return np.column_stack([np.interp(s, self.s, self.x), np.interp(s, self.s, self.y)])


def make_trajectory(points: dict[str, np.ndarray], speed_mps: float, wind_xy: np.ndarray | None = None
                    ) -> Trajectory:
    """The path flown at true airspeed ``speed_mps``; in the wind ``wind_xy`` (local frame) when given."""
    arrs = {k: np.asarray(points[k], dtype=float).copy() for k in ("x", "y", "heading", "curvature", "s")}
    times = None
    if wind_xy is not None:
        times = cumulative_times(arrs["s"], arrs["heading"], float(speed_mps), wind_xy)
        arrs["times"] = times
    for a in arrs.values():
        a.setflags(write=False)
    return Trajectory(speed_mps=float(speed_mps), **arrs)
