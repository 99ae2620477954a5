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


def closest_approach(a: np.ndarray, b: np.ndarray, exempt: np.ndarray | None = None) -> tuple[float, int]:
    """Minimum distance of two time-synchronous sample tracks (same dt, common prefix).

    Motion between samples is taken as straight and uniform, so the exact closest approach inside
    each step is found. ``exempt[k]`` drops the step starting at sample k. Returns (distance, k).
    """
    k = min(len(a), len(b))
    if k == 0:
        return float("inf"), -1
    r = a[:k] - b[:k]
    if k == 1:
        d = np.hypot(r[:, 0], r[:, 1])
    else:
        r0 = r[:-1]
        dr = r[1:] - r0
        u = np.clip(-(r0 * dr).sum(1) / np.maximum((dr * dr).sum(1), 1e-12), 0.0, 1.0)
        c = r0 + dr * u[:, None]
        d = np.empty(k)
        d[:-1] = np.hypot(c[:, 0], c[:, 1])
        d[-1] = np.hypot(r[-1, 0], r[-1, 1])
    if exempt is not None:
        d = np.where(exempt[:k], np.inf, d)
    i = int(np.argmin(d))
    return float(d[i]), i


BOX_SAMPLES = 32  # samples per chunk of a track's chunk boxes (chunk_boxes)
FAR_BOX = (np.inf, np.inf, -np.inf, -np.inf)  # the box of a chunk a track does not have: infinitely far


def chunk_boxes(samples: np.ndarray) -> np.ndarray:
    """Bounding boxes (min x, min y, max x, max y) of a sample track's chunks: chunk c holds samples
    c B .. (c + 1) B, B = BOX_SAMPLES (each shares its last sample with the next), so that every step
    between two consecutive samples lies inside one chunk's box. Shape (C, 4)."""
    k = len(samples)
    if k == 0:
        return np.empty((0, 4))
    starts = np.arange(0, k, BOX_SAMPLES)
    lo = np.minimum.reduceat(samples, starts, axis=0)
    hi = np.maximum.reduceat(samples, starts, axis=0)
    nxt = samples[starts[1:]]  # the next chunk's first sample closes this chunk's last step
    np.minimum(lo[:-1], nxt, out=lo[:-1])
    np.maximum(hi[:-1], nxt, out=hi[:-1])
    return np.hstack([lo, hi])


def stack_boxes(boxes: list[np.ndarray]) -> np.ndarray:
    """Chunk boxes of several tracks as one (F, C, 4) array, shorter tracks padded with FAR_BOX."""
    c = max((len(b) for b in boxes), default=0)
    out = np.empty((len(boxes), c, 4))
    out[:] = FAR_BOX
    for f, b in enumerate(boxes):
        out[f, :len(b)] = b
    return out


def approach_lower_bounds(boxes: np.ndarray, others: np.ndarray) -> np.ndarray:
    """For a track with chunk boxes ``boxes`` (C, 4) and F others (``stack_boxes``), a lower bound of each
    closest_approach: the least distance between time-aligned chunk boxes (the two positions at any
    instant lie in the same chunk of each track). inf where no chunk is shared. Shape (F,)."""
    c = min(len(boxes), others.shape[1])
    if c == 0:
        return np.full(len(others), np.inf)
    a, b = boxes[:c], others[:, :c]
    dx = np.maximum(np.maximum(a[:, 0] - b[..., 2], b[..., 0] - a[:, 2]), 0.0)
    dy = np.maximum(np.maximum(a[:, 1] - b[..., 3], b[..., 1] - a[:, 3]), 0.0)
    return np.hypot(dx, dy).min(axis=1)


def shared_target_exemption(a: np.ndarray, b: np.ndarray, ta: np.ndarray, tb: np.ndarray,
                            dsafe: float) -> np.ndarray | None:
    """Samples where two vehicles converging on one target point are both inside its safety radius."""
    if np.hypot(*(np.asarray(ta) - np.asarray(tb))) >= 1.0:
        return None
    k = min(len(a), len(b))
    na = np.hypot(*(a[:k] - ta).T) < dsafe
    nb = np.hypot(*(b[:k] - tb).T) < dsafe
    return na & nb
