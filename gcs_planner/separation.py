"""Separation of time-synchronous sample tracks: closest approach, chunk bounding boxes for pruning,
the rule of when two aircraft count as separated (horizontally, or vertically), and the steps that rule
leaves out of the horizontal check.

Pure numpy, below both the planner (coordinate.py, checks.py) and live control (fly.py, mavlink/follow.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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


def vertical_exemption(za: np.ndarray, zb: np.ndarray, spacing_m: float) -> np.ndarray:
    """Steps (as closest_approach numbers them) over which two altitude tracks stay at least ``spacing_m``
    apart, one above the other all the way: at both ends of the step, on the same side."""
    k = min(len(za), len(zb))
    dz = np.asarray(za[:k], float) - np.asarray(zb[:k], float)
    apart = np.abs(dz) >= spacing_m
    out = apart.copy()
    if k > 1:
        out[:-1] = apart[:-1] & apart[1:] & (np.sign(dz[:-1]) == np.sign(dz[1:]))
    return out


@dataclass(frozen=True, slots=True)
class SeparationRule:
    """Two aircraft are separated when they are ``horizontal_m`` apart horizontally or ``vertical_m`` apart
    vertically. ``shared_target_exempt``: aircraft converging on one target point are not checked while both
    are inside its ``horizontal_m`` radius (a scenario's explicit shared_target_separation "none")."""

    horizontal_m: float
    vertical_m: float = math.inf
    shared_target_exempt: bool = False

    def exemption(self, a: np.ndarray, b: np.ndarray, ta, tb, za: np.ndarray | None = None,
                  zb: np.ndarray | None = None) -> np.ndarray | None:
        """The steps of two horizontal tracks ``a``, ``b`` (targets ``ta``, ``tb``; altitudes ``za``, ``zb``
        when known) the horizontal check leaves out; None: none."""
        ex = shared_target_exemption(a, b, ta, tb, self.horizontal_m) if self.shared_target_exempt else None
        if za is not None and zb is not None and math.isfinite(self.vertical_m):
            v = vertical_exemption(za, zb, self.vertical_m)
            if ex is None:
                ex = v
            else:
                k = min(len(ex), len(v))
                ex = ex[:k] | v[:k]
        return ex
