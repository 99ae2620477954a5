"""Coordinated planning: the seed paper's Algorithm I (simultaneous) and II (sequential arrival).

Pipeline per attempt: build one flight network per vehicle type, 2n shortest-path trees,
bottleneck assignment, then fix vehicles one by one, prolonging each path through a network
vertex p so that it arrives at its required time, and rejecting candidates that come closer than
the safety distance to vehicles already fixed. Attempts fall back automatically (see
``attempt_schedule``); every attempt is reported.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from enum import StrEnum
from functools import partial

import numpy as np

from . import runway
from .arrays import on_small_pages
from .assign import Assignment, bottleneck_assignment, cut_off
from .checks import min_separation
from .errors import InfeasibleError
from .layers import AltitudeProfile, altitude_samples, assign_layers
from .network import Network, build_network, path_points, prefetch_curves
from .scenario import Scenario, VehicleType
from .search import (
    KEPT_BLOCK,
    Trees,
    predicted_network_bytes,
    shortest_path_trees,
    warm_beside_build,
    while_the_network_is_built,
)
from .separation import approach_lower_bounds, chunk_boxes, closest_approach, shared_target_exemption, stack_boxes
from .trajectory import SAFETY_DT_S as SAFETY_DT
from .trajectory import Trajectory, make_trajectory
from .wind import PathTiming, segment_headings

# speed window kept slightly inside [vmin, vmax] so that the exported polyline (whose speed is
# re-derived from its own length) stays inside the tolerance too
SPEED_MARGIN = 0.002
# a candidate whose chunk-box bound (separation.approach_lower_bounds) keeps it this much beyond the required
# separation from a fixed vehicle is not measured against it exactly: far above the bound's rounding error
BOUND_MARGIN_M = 1e-3
MAX_CANDIDATES = 500
POLYLINE_XTRACK_M = 2.0  # the exported waypoints' default cross-track tolerance (mission.DEFAULT_XTRACK_TOL_M)
NO_PATH_PENALTY_S = 1e7  # tie-rule cost of a pair with no prolonged path in its speed window
ASSIGNMENTS_PER_NETWORK = 3
ORDERS_PER_ASSIGNMENT = 4
CANDIDATES_BEFORE_REORDER = 150
WIND_ADVICE = "the speed_tolerance named above, a weaker wind or more network lines"


@dataclass(frozen=True, slots=True, kw_only=True)
class VehiclePlan:
    vehicle_id: str
    target_id: str
    approach_index: int
    approach_heading_deg: float
    trajectory: Trajectory
    shortest_length_m: float
    goal_length_m: float  # length flown at the nominal speed in the required time
    via_vertex: int
    vertices: np.ndarray
    critical: bool
    equivalent_length_m: float | None = None  # in wind: nominal airspeed x flight time at it (None: still air)
    altitude: AltitudeProfile | None = None  # a layer over a shared target (None: the vehicle's altitude throughout)
    # from a runway (runway.py): take-off to release, and target to touchdown; None: airborne over the release
    # point at t = 0, the mission ending past the target
    departure: object | None = None  # runway.Departure
    recovery: object | None = None  # runway.Recovery

    @property
    def release_time_s(self) -> float:
        """Mission clock of the release (0 without a departure)."""
        return 0.0 if self.departure is None else float(self.departure.release_time_s)

    @property
    def arrival_clock_s(self) -> float:
        """Mission clock of the arrival over the target: the release time plus the timed flight."""
        return self.release_time_s + self.arrival_time_s

    @property
    def length_m(self) -> float:
        return self.trajectory.length_m

    @property
    def speed_mps(self) -> float:
        return self.trajectory.speed_mps

    @property
    def arrival_time_s(self) -> float:
        """Flight time of the timed path (release to target)."""
        return self.trajectory.arrival_time_s

    @property
    def deviation_m(self) -> float:
        """Length deviation from the goal before speed adaptation (in wind: of the still-air-equivalent length,
        the nominal airspeed times the flight time at it)."""
        eq = self.length_m if self.equivalent_length_m is None else self.equivalent_length_m
        return eq - self.goal_length_m


@dataclass(frozen=True, slots=True, kw_only=True)
class FleetPlan:
    scenario: Scenario
    arrival: str
    mission_time_s: float
    vehicles: tuple[VehiclePlan, ...]
    min_separation_m: float
    min_separation_pair: tuple[str, str] | None
    networks: tuple[Network, ...]
    attempts: tuple[dict, ...]
    timings_s: dict = field(default_factory=dict)
    lines: int = 0
    seed: int = 0

    def vehicle(self, vid: str) -> VehiclePlan:
        for v in self.vehicles:
            if v.vehicle_id == vid:
                return v
        raise KeyError(vid)

    @property
    def critical(self) -> VehiclePlan:
        return next(v for v in self.vehicles if v.critical)


@dataclass
class _Fixed:
    vid: str
    samples: np.ndarray
    target_xy: np.ndarray
    boxes: np.ndarray = field(default=None)  # separation.chunk_boxes of the samples
    via: int | None = None  # the network vertex its path was prolonged through (None: not from the network)
    ground: int = 0  # the first samples, on the runway before its take-off (not counted for separation)

    def __post_init__(self) -> None:
        if self.boxes is None:
            self.boxes = chunk_boxes(self.samples)


class ConflictKind(StrEnum):
    """Why a vehicle found no path: no path's time fits its speed window, or none keeps the separation."""

    WINDOW = "window"
    SEPARATION = "separation"


class AttemptStatus(StrEnum):
    """How one network x assignment ended."""

    OK = "ok"
    CONFLICT = "conflict"
    NO_ASSIGNMENT = "no assignment"


@dataclass(frozen=True, slots=True)
class Conflict:
    """Why one vehicle found no path: ``kind`` (ConflictKind) and the advice that would help;
    ``vehicle_index``/``pair`` (vehicle, column) once known, for reordering and forbidding the pair."""

    vid: str
    reason: str
    kind: ConflictKind = ConflictKind.WINDOW
    advice: str = ""
    vehicle_index: int | None = None
    pair: tuple[int, int] | None = None

    def as_cause(self) -> dict:
        return {"kind": self.kind, "vehicle": self.vid, "reason": self.reason, "advice": self.advice}


@dataclass(frozen=True, slots=True)
class Fit:
    """The closest safe prolongation of one vehicle: through vertex ``via``, flown at ``airspeed``."""

    via: int
    vertices: np.ndarray
    points: dict
    airspeed: float
    tried: int  # candidates looked at
    trajectory: Trajectory  # flown at ``airspeed`` (in the scenario's wind)
    samples: np.ndarray  # trajectory.sample()
    boxes: np.ndarray  # separation.chunk_boxes of the samples


@dataclass(frozen=True, slots=True)
class Coordinated:
    """Every vehicle of one assignment fixed: plans in vehicle order, mission time, statistics."""

    plans: list
    mission_time_s: float
    stats: dict


@dataclass
class Attempt:
    """One network x assignment tried; ``status`` an AttemptStatus. ``as_dict`` is
    what summary.json and the error object show."""

    attempt: int
    seed: int
    lines: int
    assignment: int
    status: AttemptStatus | None = None
    reason: str = ""
    assigned: dict | None = None
    cause: dict | None = None
    reorders: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = {"attempt": self.attempt, "seed": self.seed, "lines": self.lines, "assignment": self.assignment}
        if self.assigned is not None:
            d["assigned"] = self.assigned
        if self.cause is not None:
            d["cause"] = self.cause
        if self.reorders:
            d["reorders"] = list(self.reorders)
        d["result"] = self.status
        if self.status != AttemptStatus.OK:
            d["reason"] = self.reason
        return d | self.stats


def attempt_schedule(seed: int, lines: int) -> list[tuple[int, int]]:
    """Networks tried in order: the scenario's seed, two new seeds, then 1.5x and 2x the lines."""
    l15, l2 = int(round(lines * 1.5)), lines * 2
    return [(seed, lines), (seed + 1, lines), (seed + 2, lines), (seed, l15), (seed + 1, l15), (seed, l2)]


def replica_columns(sc: Scenario) -> list[tuple[str, int, str]]:
    """Assignment columns: (target id, approach index, replica key) — one per vehicle a target needs."""
    cols = []
    for t in sc.targets:
        if sc.mission.arrival == "sequential":
            cols += [(t.id, 0, f"{t.id}#0")] * t.vehicles
        else:
            cols += [(t.id, k, f"{t.id}#{k}") for k in range(t.vehicles)]
    return cols


def candidate_order(lp: np.ndarray, goal: float, lo: float, hi: float, limit: int | None = None) -> np.ndarray:
    """Vertices whose through-length lies in [lo, hi], one per distinct length (rounded to 1e-6 m; the
    lowest vertex of each), closest to ``goal`` first; with ``limit``, only the first ``limit`` of them.

    With a limit much smaller than the window, only the vertices within some distance D of the goal
    are ordered: every length group whose representative lies more than 2e-6 m inside D has all its
    members inside D (a group spans less than 1e-6 m), so those groups are exactly the first ones of
    the full order. D grows until there are ``limit`` of them (or the window is exhausted).
    """
    ok = np.flatnonzero((lp >= lo) & (lp <= hi))
    return order_members(ok, lp[ok], goal, limit)


def order_members(ok: np.ndarray, vals: np.ndarray, goal: float, limit: int | None = None) -> np.ndarray:
    """candidate_order of the window's members ``ok`` (ascending vertices) and their through-lengths."""
    if limit is not None and len(ok) > 16 * limit:
        d = np.abs(vals - goal)
        m = 8 * limit
        while m < len(ok):
            dd = np.partition(d, m)[m]
            near = d < dd
            inner, iv = _distinct_closest(ok[near], vals[near], goal)
            inner = inner[np.abs(iv - goal) < dd - 2e-6]
            if len(inner) >= limit:
                return inner[:limit]
            m *= 4
    out, _ = _distinct_closest(ok, vals, goal)
    return out if limit is None else out[:limit]


def _distinct_closest(ok: np.ndarray, vals: np.ndarray, goal: float) -> tuple[np.ndarray, np.ndarray]:
    """The first member of each distinct length, closest to ``goal`` first, with their lengths."""
    if len(ok) == 0:
        return ok, vals
    _, first = np.unique(np.round(vals, 6), return_index=True)
    ok, vals = ok[first], vals[first]
    o = np.argsort(np.abs(vals - goal), kind="stable")
    return ok[o], vals[o]


def _candidates(trees: Trees, i: int, j: int, goal: float, lo: float, hi: float, limit: int) -> np.ndarray:
    """candidate_order of vehicle row ``i`` and target row ``j``; with the compiled loops, the window's
    members are picked without the whole network's through-lengths."""
    from .sssp import kernels

    n = trees.net.n_vertices
    if trees.kept_only:
        return _candidates_kept(trees, i, j, goal, lo, hi, limit)
    k = kernels("window")
    if k is None:
        return candidate_order(trees.fwd_dist[i] + trees.rev_dist[j], goal, lo, hi, limit=limit)
    ok, vals = np.empty(n, np.intp), np.empty(n)
    bounds = trees.made_bounds(CLOSEST_BLOCK) if kernels("window_pruned") is not None else None
    if bounds is None:  # (sequential missions: no tie rule made them, and one window is not worth making them)
        m = k.window(trees.fwd_dist[i], trees.rev_dist[j], lo, hi, ok, vals)
    else:  # made for the tie rule: the blocks without a member are skipped
        flo, fhi, rlo, rhi = bounds
        m = k.window_pruned(trees.fwd_dist[i], trees.rev_dist[j], flo[i], fhi[i], rlo[j], rhi[j], CLOSEST_BLOCK, lo,
                            hi, ok, vals)
    return order_members(ok[:m], vals[:m], goal, limit)


KEPT_WINDOW_START_M = 16.0  # the first distance from the goal _candidates_kept reads the window within


def _candidates_kept(trees: Trees, i: int, j: int, goal: float, lo: float, hi: float, limit: int) -> np.ndarray:
    """_candidates over kept-only trees: the window's members within a distance D of the goal first (only
    the blocks whose bounds reach that part of the window are expanded), D growing 4x until the length
    groups more than 2e-6 m inside it number ``limit``; by candidate_order's argument those are the
    first ``limit`` of the whole window's order. Once D spans the whole window, that order itself."""
    from . import _kernels as k

    flo, fhi, rlo, rhi = trees.block_bounds(KEPT_BLOCK)
    n = trees.net.n_vertices
    ok, vals = np.empty(n, np.intp), np.empty(n)
    args = (trees.fwd_kept[i], trees.fwd_ex.tables, trees.rev_kept[j], trees.rev_ex.tables, flo[i], fhi[i], rlo[j],
            rhi[j], KEPT_BLOCK)
    d = KEPT_WINDOW_START_M
    while goal - d > lo or goal + d < hi:
        m = k.window_kept(*args, max(lo, goal - d), min(hi, goal + d), ok, vals)
        near = np.abs(vals[:m] - goal) < d
        inner, iv = _distinct_closest(ok[:m][near], vals[:m][near], goal)
        inner = inner[np.abs(iv - goal) < d - 2e-6]
        if len(inner) >= limit:
            return inner[:limit]
        d *= 4.0
    m = k.window_kept(*args, lo, hi, ok, vals)
    return order_members(ok[:m], vals[:m], goal, limit)


def sequential_times(shortest_times: list[float], delays: tuple[float, ...],
                     mode: str) -> tuple[list[int], list[float]]:
    """Arrival order and times (paper, Algorithm II): sort by shortest time, then tight or loose delays.

    Tight: T_k = T_1 + sum(d_1..d_{k-1}) with T_1 as small as every vehicle's shortest time allows.
    Loose: T_1 = t_1, T_k = max(t_k, T_{k-1} + d_{k-1}).
    """
    order = sorted(range(len(shortest_times)), key=lambda i: (shortest_times[i], i))
    t = [shortest_times[i] for i in order]
    offs = np.concatenate([[0.0], np.cumsum(delays[: len(t) - 1])])
    if mode == "tight":
        t1 = max(t[k] - offs[k] for k in range(len(t)))
        times = [float(t1 + offs[k]) for k in range(len(t))]
    else:
        times = [t[0]]
        for k in range(1, len(t)):
            times.append(max(t[k], times[-1] + delays[k - 1]))
    return order, times


def _window(t_req: float, vtype: VehicleType, wind_mps: float = 0.0) -> tuple[float, float, float]:
    """Admissible through-lengths (lo, hi) and the goal length for arriving at ``t_req``.

    In wind the lengths are still-air-equivalent (nominal airspeed x flight time at it) and the
    window is the widest such a length can be for an airspeed inside the speed window (a path
    flown straight into the wind stretches most): every path that can make it is inside; the
    airspeed solve of each candidate then decides.
    """
    if wind_mps == 0.0:
        lo = t_req * vtype.min_speed_mps * (1 + SPEED_MARGIN)
        hi = t_req * vtype.max_speed_mps * (1 - SPEED_MARGIN)
        return lo, hi, t_req * vtype.speed_mps
    v0, s = vtype.speed_mps, wind_mps
    lo = t_req * v0 * (vtype.min_speed_mps * (1 + SPEED_MARGIN) - s) / (v0 - s)
    hi = t_req * v0 * (vtype.max_speed_mps * (1 - SPEED_MARGIN) - s) / (v0 - s)
    return lo, hi, t_req * v0


def airspeed_window(vtype: VehicleType) -> tuple[float, float]:
    """True airspeeds a plan may use: the speed window kept SPEED_MARGIN inside."""
    return vtype.min_speed_mps * (1 + SPEED_MARGIN), vtype.max_speed_mps * (1 - SPEED_MARGIN)


def path_timing(pts: dict, wind_xy: np.ndarray) -> PathTiming:
    """Flight time of a dense path (path_points) as a function of the true airspeed, in a wind."""
    return PathTiming(np.diff(pts["s"]), segment_headings(pts["heading"]), w=wind_xy)


def closest_through_length(lp: np.ndarray, lo: float, hi: float, goal: float) -> float:
    """The through-length in [lo, hi] closest to ``goal`` (nan if there is none): the first candidate."""
    first = candidate_order(lp, goal, lo, hi, limit=1)
    return float(lp[first[0]]) if len(first) else float("nan")


# vertices per block the compiled closest-path search skips or scans (_kernels.closest): on the 48-aircraft
# bench layout it scans 4 % of the blocks of 32 (8 % of 64, 14 % of 128), 0.36 s against 1.63 s a full scan
CLOSEST_BLOCK = KEPT_BLOCK  # 32
CLOSEST_CHUNK = 16384  # vertices per block of the closest-path search (a block of every target fits in cache)


def _closest_row(fwd: np.ndarray, rev: np.ndarray, rows, lo: float, hi: float, goal: float) -> list[float]:
    """``closest_through_length`` of ``fwd + rev[r]`` for every row ``r`` in ``rows`` of the 2-D ``rev``.

    Computed block by block over the vertices for all rows at once, so each reversed tree is read once
    and nothing larger than a block is written; the first vertex of minimal |length - goal| wins, as
    in a single argmin over the whole array.
    """
    rows = np.asarray(rows, dtype=np.intp)
    m, n = len(rows), len(fwd)
    best_v = np.full(m, np.inf)
    best_k = np.zeros(m, np.intp)
    buf = np.empty((m, min(CLOSEST_CHUNK, n)))
    at = np.arange(m)
    # consecutive rows (usually all of them) are read in place, without a copy
    span = slice(rows[0], rows[-1] + 1) if m and np.array_equal(rows, np.arange(rows[0], rows[0] + m)) else None
    for c0 in range(0, n, CLOSEST_CHUNK):
        c1 = min(c0 + CLOSEST_CHUNK, n)
        blk = buf[:, :c1 - c0]
        if span is None:
            np.take(rev[:, c0:c1], rows, axis=0, out=blk)
            np.add(fwd[c0:c1], blk, out=blk)
        else:
            np.add(fwd[c0:c1], rev[span, c0:c1], out=blk)
        np.subtract(blk, goal, out=blk)
        np.abs(blk, out=blk)
        k = blk.argmin(axis=1)
        v = blk[at, k]
        better = v < best_v
        best_v[better] = v[better]
        best_k[better] = k[better] + c0
    return _closest_values(fwd, rev, rows, best_k, lo, hi, goal)


def _closest_values_of(trees: Trees, i: int, rows: np.ndarray, best_k: np.ndarray, lo: float, hi: float,
                       goal: float) -> list[float]:
    """_closest_values of forward tree ``i`` and the reversed trees ``rows`` of ``trees``, reading only the
    vertices picked (a whole through-length only where the closest falls outside the window)."""
    out = []
    for r, k in zip(rows, best_k):
        best = trees.value("fwd", i, int(k)) + trees.value("rev", int(r), int(k))
        if not np.isfinite(best):
            best = float("nan")
        elif not lo <= best <= hi:  # the closest is outside the speed window: look inside it
            best = closest_through_length(trees.through(i, int(r)), lo, hi, goal)
        out.append(best)
    return out


def _closest_values(fwd: np.ndarray, rev: np.ndarray, rows: np.ndarray, best_k: np.ndarray, lo: float, hi: float,
                    goal: float) -> list[float]:
    out = []
    for r, k in zip(rows, best_k):
        best = float(fwd[k] + rev[r, k])
        if not np.isfinite(best):
            best = float("nan")
        elif not lo <= best <= hi:  # the closest is outside the speed window: look inside it
            best = closest_through_length(fwd + rev[r], lo, hi, goal)
        out.append(best)
    return out


def prolongation_matrix(sc: Scenario, trees_of: dict[str, Trees], cols: list[tuple[str, int, str]],
                        cost: np.ndarray, tau: float, ok: np.ndarray, release: np.ndarray | None = None) -> np.ndarray:
    """Prolongation time of every allowed pair when all arrive at ``tau`` (simultaneous missions).

    For pair (vehicle i, replica j) it is (L* - shortest) / v0 with L* the length of the closest
    prolonged path the network offers (the first candidate of the prolongation step, before the
    safety check). A pair with no path in its speed window gets a large penalty, so it is used only
    when nothing else is bottleneck-optimal (its vehicle then reports the missing path). ``release``: each
    vehicle's release time (from a runway): it flies for ``tau`` less it; ``cost`` stays the flight times.
    The vehicles' rows run on two threads (numpy releases the GIL on these array operations).
    """
    from .sssp import kernels

    out = np.zeros(cost.shape)
    # loaded for large networks: all pairs of a half of the fleet in one compiled pass
    fast = kernels("closest", "bounds")
    if fast is not None:
        return _prolongation_compiled(fast, sc, trees_of, cols, cost, tau, ok, out, release)

    def row(i: int) -> None:
        veh = sc.vehicles[i]
        trees = trees_of[veh.id]
        fwd = trees.row("fwd", trees.source_index(veh.id))
        js = np.nonzero(ok[i])[0]
        rows = [trees.sink_index(cols[j][2]) for j in js]
        tau_i = tau if release is None else tau - float(release[i])
        best = _closest_row(fwd, trees.rows("rev"), rows, *_window(tau_i, veh.type, sc.mission.wind.speed_mps))
        for j, b in zip(js, best):
            out[i, j] = NO_PATH_PENALTY_S if np.isnan(b) else b / veh.type.speed_mps - cost[i, j]

    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(row, range(len(sc.vehicles))))
    return out


def _prolongation_compiled(fast, sc: Scenario, trees_of: dict[str, Trees], cols: list[tuple[str, int, str]],
                           cost: np.ndarray, tau: float, ok: np.ndarray, out: np.ndarray,
                           release: np.ndarray | None = None) -> np.ndarray:
    """prolongation_matrix with _kernels.closest: the vehicles sharing a network in two halves, one per
    thread (over kept-only trees, _kernels.closest_kept: all of them, the vertices in two halves); the
    same closest vertex per pair as _closest_row, then the same values."""
    by_trees: dict[int, list[int]] = {}
    for i, v in enumerate(sc.vehicles):
        by_trees.setdefault(id(trees_of[v.id]), []).append(i)
    jobs = []
    for members in by_trees.values():
        half = (len(members) + 1) // 2
        jobs += [m for m in (members[:half], members[half:]) if m]

    bounds = {id(t): t.block_bounds(CLOSEST_BLOCK) for t in trees_of.values()}  # before the threads share them

    def inputs(members: list[int]):
        trees = trees_of[sc.vehicles[members[0]].id]
        windows = [_window(tau if release is None else tau - float(release[i]), sc.vehicles[i].type,
                           sc.mission.wind.speed_mps) for i in members]
        frows = np.array([trees.source_index(sc.vehicles[i].id) for i in members], np.intp)
        crows = np.array([trees.sink_index(c[2]) for c in cols], np.intp)
        return trees, windows, frows, crows, np.array([w[2] for w in windows]), np.ascontiguousarray(ok[members])

    def fill(members: list[int], trees: Trees, windows, frows, crows, best_k: np.ndarray) -> None:
        for a, i in enumerate(members):
            veh = sc.vehicles[i]
            js = np.nonzero(ok[i])[0]
            best = _closest_values_of(trees, int(frows[a]), crows[js], best_k[a, js], *windows[a])
            for j, b in zip(js, best):
                out[i, j] = NO_PATH_PENALTY_S if np.isnan(b) else b / veh.type.speed_mps - cost[i, j]

    def part(members: list[int]) -> None:
        trees, windows, frows, crows, goals, allowed = inputs(members)
        best_k = np.zeros((len(members), len(cols)), np.intp)
        fast.closest(trees.fwd_dist, frows, goals, trees.rev_dist, crows, allowed, best_k, *bounds[id(trees)],
                     CLOSEST_BLOCK)
        fill(members, trees, windows, frows, crows, best_k)

    def kept_part(members: list[int]) -> None:
        # every vehicle of the network at once, the vertices in two halves (one per thread): each tree's
        # blocks are expanded by one thread only; the halves' picks are merged (the first half's on a tie)
        trees, windows, frows, crows, goals, allowed = inputs(members)
        from . import _kernels as k

        n = trees.net.n_vertices
        cut = min(n, -(-(n // 2) // CLOSEST_BLOCK) * CLOSEST_BLOCK)
        shape = (len(members), len(cols))
        got = [(np.zeros(shape, np.intp), np.zeros(shape)) for _ in range(2)]

        def half(h: int) -> None:
            k.closest_kept(trees.fwd_kept, frows, goals, trees.rev_kept, crows, allowed, *got[h], *bounds[id(trees)],
                           CLOSEST_BLOCK, trees.fwd_ex.tables, trees.rev_ex.tables, *((0, cut), (cut, n))[h])

        with ThreadPoolExecutor(max_workers=2) as pool:
            list(pool.map(half, (0, 1)))
        (k0, v0), (k1, v1) = got
        fill(members, trees, windows, frows, crows, np.where(v1 < v0, k1, k0))

    kept = [m for m in by_trees.values() if trees_of[sc.vehicles[m[0]].id].kept_only]
    for members in kept:
        kept_part(members)
    jobs = [m for m in jobs if not trees_of[sc.vehicles[m[0]].id].kept_only]
    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(part, jobs))
    return out


def _min_separation(sc: Scenario, plans: list[VehiclePlan]) -> tuple[float, tuple[str, str] | None]:
    """The plan's closest pair by the scenario's separation rule (altitude layers counted); from runways over
    the whole flight, first take-off to last touchdown, aircraft on the ground left out."""
    if plans and plans[0].departure is not None:
        d, pair, _ = runway.whole_flight_separation(sc, plans)
        return d, pair
    return min_separation({p.vehicle_id: (p.trajectory.sample(), np.asarray(sc.target(p.target_id).xy),
                                          altitude_samples(p, sc.vehicle(p.vehicle_id).altitude_m, SAFETY_DT))
                           for p in plans}, sc.mission.separation_rule)


def _fit_key(sc: Scenario, trees: Trees, vid: str, key: str, t_req: float, vtype: VehicleType,
             budget: int) -> tuple:
    """What _fit_vehicle's candidates depend on, the key of its memo: (trees, rows, goal, window, budget)."""
    lo, hi, goal = _window(t_req, vtype, sc.mission.wind.speed_mps)
    return id(trees), trees.source_index(vid), trees.sink_index(key), goal, lo, hi, budget


def _first_candidates_beside(sc: Scenario, jobs: list[tuple], budget: int, memo: dict) -> None:
    """Every vehicle's candidate list and its first candidate's track, as _fit_vehicle makes them, into
    ``memo``: on two threads, before the vehicles are fixed one after the other (neither depends on the
    vehicles fixed; the compiled window search and most of the track's making release the GIL). Large
    networks only (the compiled loops in use). ``jobs``: (trees, vehicle id, replica key, flight time,
    type, pre-release samples) of each vehicle. A failure is left for _fit_vehicle to meet in its turn."""
    from .sssp import kernels

    todo = [j for j in jobs if _fit_key(sc, j[0], j[1], j[2], j[3], j[4], budget) not in memo]
    if len(todo) < 2 or kernels("window") is None:
        return

    def one(job: tuple) -> None:
        trees, vid, key, t_req, vtype, pre = job
        made = _fit_key(sc, trees, vid, key, t_req, vtype, budget)
        _, i, j, goal, lo, hi, _ = made
        try:
            cands = _candidates(trees, i, j, goal, lo, hi, budget)
            tracks: list = []
            if len(cands):
                next(_candidate_tracks(trees, vid, key, cands[:budget], t_req, airspeed_window(vtype), tracks,
                                       None if pre is None else pre[0]), None)
        except Exception:  # noqa: BLE001 - _fit_vehicle meets it again, in the vehicles' order
            return
        memo[made] = cands
        memo.setdefault(("tracks",) + made, tracks)

    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(one, todo))


def _fit_vehicle(sc: Scenario, trees: Trees, vid: str, key: str, t_req: float, vtype: VehicleType,
                 fixed: list[_Fixed], target_xy: np.ndarray, budget: int = MAX_CANDIDATES,
                 memo: dict | None = None, pre: tuple[np.ndarray, int] | None = None) -> Fit | Conflict:
    """The closest safe prolongation of vehicle ``vid`` arriving at ``t_req``, or why there is none.
    ``memo``: what _try_orders's earlier orders of the same assignment made for this vehicle, by its
    inputs: the candidate list (it depends on the trees and the window alone, never on the vehicles
    fixed), each candidate's track, and its closest approach to each vehicle fixed on a given path.
    ``pre``: from a runway, the samples before the release on the mission clock (on the runway, then the
    departure) and how many of them are on the ground: the tracks compared are on the mission clock."""
    wind = sc.mission.wind
    w_xy = trees.net.wind_xy
    made = _fit_key(sc, trees, vid, key, t_req, vtype, budget)
    _, i, j, goal, lo, hi, _ = made
    cands = None if memo is None else memo.get(made)
    if cands is None:
        cands = _candidates(trees, i, j, goal, lo, hi, budget)
        if memo is not None:
            memo[made] = cands
    # what an earlier order found of these candidates: their tracks, and their closest approaches to
    # vehicles fixed on the same paths (both depend on nothing else)
    tracks = [] if memo is None else memo.setdefault(("tracks",) + made, [])
    approaches = {} if memo is None else memo.setdefault(("approaches",) + made, {})
    if len(cands) == 0:  # why not: read from the through-lengths (a failure, so computing them again is cheap)
        lp = trees.through(i, j)
        if w_xy is None:
            return Conflict(vid, f"{vid}: no network path of length {lo:.0f}..{hi:.0f} m to {key.split('#')[0]}",
                            ConflictKind.WINDOW, _window_advice(lp, lo, hi, goal, vtype))
        miss = _wind_miss(vid, key, t_req, vtype, wind, trees, lp, goal)
        return Conflict(vid, miss, ConflictKind.WINDOW, WIND_ADVICE)
    dsafe = sc.mission.safety_distance_m
    # + the tracking margin of both aircraft, + the waypoint polylines' cross-track tolerance of both: the files
    # (and every verifier) fly the chords, not the curves
    dreq = sc.mission.required_separation_m + 2.0 * POLYLINE_XTRACK_M
    va_lo, va_hi = airspeed_window(vtype)
    worst = {}
    best_sep = 0.0  # the largest distance a rejected candidate kept from the vehicle it came too close to
    others = stack_boxes([f.boxes for f in fixed])
    clear = dreq + BOUND_MARGIN_M
    out_of_window = 0
    ground = 0 if pre is None else pre[1]
    for n_tried, p, verts, pts, v, traj, smp, boxes in _candidate_tracks(trees, vid, key, cands[:budget], t_req,
                                                                         (va_lo, va_hi), tracks,
                                                                         None if pre is None else pre[0]):
        if traj is None:  # in wind: its airspeed would fall outside the window
            out_of_window += 1
            continue
        ok = True
        # the exact closest approach only where the chunk boxes' bound leaves a conflict possible
        for f, bound in zip(fixed, approach_lower_bounds(boxes, others), strict=True):
            if bound > clear:
                continue
            pair = (p, f.vid, f.via)
            d = approaches.get(pair) if f.via is not None else None
            if d is None:
                ex = shared_target_exemption(smp, f.samples, target_xy, f.target_xy, dsafe)
                if ground or f.ground:
                    ex = _on_ground(ex, min(len(smp), len(f.samples)), max(ground, f.ground))
                d, _ = closest_approach(smp, f.samples, ex)
                if f.via is not None:
                    approaches[pair] = d
            if d < dreq:
                worst[f.vid] = worst.get(f.vid, 0) + 1
                best_sep = max(best_sep, d)
                ok = False
                break
        if ok:
            return Fit(int(p), verts, pts, v, n_tried + 1, traj, smp, boxes)
    if not worst:  # in wind: no candidate's airspeed fell inside the window
        lp = trees.through(i, j)
        miss = _wind_miss(vid, key, t_req, vtype, wind, trees, lp, goal)
        return Conflict(vid, miss, ConflictKind.WINDOW, WIND_ADVICE)
    who = ", ".join(f"{k} ({n}x)" for k, n in sorted(worst.items(), key=lambda kv: -kv[1]))
    extra = f" ({out_of_window} more need an airspeed outside the window in the wind)" if out_of_window else ""
    margin = dreq - dsafe
    allowed = best_sep - margin
    advice = (f"a safety_distance_m of at most {max(allowed, 0.0):.0f} m would let the best of them pass"
              + (f" (paths are planned {margin:g} m further apart: the tracking margins and the waypoints' "
                 "cross-track tolerance of both aircraft)" if margin > 0 else "")
              + "; or more network lines, or moving the release points or targets apart")
    return Conflict(vid, f"{vid}: all {min(len(cands), budget) - out_of_window} closest candidate paths come closer "
                         f"than {dreq:.0f} m to {who}, the best keeps {best_sep:.0f} m{extra}", ConflictKind.SEPARATION,
                        advice)


def _on_ground(ex: np.ndarray | None, k: int, ground: int) -> np.ndarray:
    """An exemption with the steps where one of two aircraft is still on its runway added."""
    g = np.zeros(k, bool)
    g[:ground] = True
    return g if ex is None else (ex[:k] | g)


def _candidate_tracks(trees: Trees, vid: str, key: str, cands: np.ndarray, t_req: float, airspeeds: tuple,
                      known: list, pre: np.ndarray | None = None):
    """(index, vertex, path, points, airspeed, trajectory, samples, chunk boxes) of each candidate in order;
    trajectory, samples and boxes None for a path whose airspeed in the wind falls outside ``airspeeds``.
    ``known``: the first candidates' entries, from an earlier order (extended here as more are made).
    ``pre``: samples before the release (a runway's departure), put in front of every candidate's."""
    w_xy = trees.net.wind_xy
    yield from known
    for _, p, verts in _candidate_paths(trees, vid, key, cands[len(known):]):
        pts = path_points(trees.net, verts)
        if w_xy is None:
            v = pts["s"][-1] / t_req
            traj = make_trajectory(pts, v)
        else:
            v = path_timing(pts, w_xy).airspeed_for(t_req, *airspeeds)
            traj = make_trajectory(pts, v, w_xy) if np.isfinite(v) else None
        smp = None if traj is None else traj.sample()
        if smp is not None and pre is not None:
            smp = np.vstack([pre, smp])
        entry = (len(known), p, verts, pts, v, traj, smp, None if smp is None else chunk_boxes(smp))
        known.append(entry)
        yield entry


CANDIDATE_BATCHES = (1, 3, 12)  # candidates whose curves are sampled together: the first alone (it usually
#                                 passes), then 3, then 12 at a time


def _candidate_paths(trees: Trees, vid: str, key: str, cands: np.ndarray):
    """(index, vertex, path) of each candidate in order; the curves of each batch of them (CANDIDATE_BATCHES)
    are sampled in one pass first (network.prefetch_curves), which costs less than one path at a time."""
    k = 0
    for size in itertools.chain(CANDIDATE_BATCHES, itertools.repeat(CANDIDATE_BATCHES[-1])):
        if k >= len(cands):
            return
        batch = []
        for n, p in enumerate(cands[k:k + size]):
            try:
                batch.append((k + n, int(p), trees.path_via(vid, key, int(p))))
            except Exception:  # noqa: BLE001 - raised when (and if) the loop gets to this candidate
                if not batch:
                    raise
                break
        if len(batch) > 1:
            prefetch_curves(trees.net, [b[2] for b in batch])
        yield from batch
        k += len(batch)


def _tolerance_needed(ratio: float) -> float:
    """The speed_tolerance (rounded up to 1e-4) whose window v0 (1 -/+ tol)(1 +/- SPEED_MARGIN) reaches
    ``ratio`` x nominal (an airspeed, or a still-air path length over the goal length)."""
    need = ratio / (1 - SPEED_MARGIN) - 1.0 if ratio >= 1.0 else 1.0 - ratio / (1 + SPEED_MARGIN)
    return math.ceil(need * 1e4 + 1e-9) / 1e4


def _window_advice(lp: np.ndarray, lo: float, hi: float, goal: float, vtype: VehicleType) -> str:
    """Still air: the speed tolerance the closest path length would need."""
    finite = lp[np.isfinite(lp)]
    if len(finite) == 0:
        return "the target is not reachable in this network: more lines, or moving it"
    near = float(finite[np.argmin(np.abs(finite - goal))])
    tol = _tolerance_needed(near / goal)
    return (f"the closest path ({near:.0f} m) needs mission.vehicle.speed_tolerance >= {tol:.4f} "
            f"(now {vtype.speed_tolerance:g}), or more network lines")


def _wind_miss(vid: str, key: str, t_req: float, vtype: VehicleType, wind, trees: Trees, lp: np.ndarray,
               goal: float) -> str:
    """Why no path works in the wind, and the speed tolerance that would make the closest one work."""
    va_lo, va_hi = airspeed_window(vtype)
    tname = key.split("#")[0]
    head = (f"{vid}: no network path to {tname} arrives at {t_req:.1f} s with a true airspeed in "
            f"{va_lo:.3f}..{va_hi:.3f} m/s in the {wind.describe()}")
    finite = np.nonzero(np.isfinite(lp))[0]
    if len(finite) == 0:
        return head + f" ({tname} is not reachable)"
    p = int(finite[np.argmin(np.abs(lp[finite] - goal))])
    pts = path_points(trees.net, trees.path_via(vid, key, p))
    need = path_timing(pts, trees.net.wind_xy).airspeed_for(t_req, wind.speed_mps * 1.0001 + 1e-3,
                                                                       10.0 * vtype.speed_mps)
    if not np.isfinite(need):
        return head
    tol = _tolerance_needed(need / vtype.speed_mps)
    return (head + f": the closest path needs {need:.3f} m/s (mission.vehicle.speed_tolerance >= {tol:.4f} "
            "would allow it; so would a weaker wind or more network lines)")


def _coordinate(sc: Scenario, trees_of: dict[str, Trees], cols: list[tuple[str, int, str]], asg: Assignment,
                cost: np.ndarray, promote: tuple[int, ...] = (), budget: int = MAX_CANDIDATES,
                memo: dict | None = None, launch: dict | None = None) -> Coordinated | Conflict:
    """Fix every vehicle of one assignment; ``promote`` lists vehicles to fix right after the first;
    ``memo``: see _fit_vehicle (valid while ``trees_of``'s trees live). ``launch``: from runways, each
    vehicle's runway.Departure by id; ``cost`` then holds arrival times on the mission clock (release time +
    shortest flight), and each vehicle flies its required arrival less its release time."""
    vids = [v.id for v in sc.vehicles]
    shortest_t = [float(cost[i, asg.cols[i]]) for i in range(len(vids))]
    if sc.mission.arrival == "simultaneous":
        T = max(shortest_t)
        crit = int(np.argmax(shortest_t))
        order = [crit] + sorted((i for i in range(len(vids)) if i != crit), key=lambda i: (-shortest_t[i], i))
        t_req = {i: T for i in range(len(vids))}
    else:
        order, times = sequential_times(shortest_t, sc.mission.delays_s, sc.mission.delay_mode)
        t_req = dict(zip(order, times))
        T = max(times)
        # the vehicle whose own shortest time sets the schedule flies its shortest path
        crit = min(order, key=lambda i: (t_req[i] - shortest_t[i], -t_req[i]))
        order = [crit] + [i for i in order if i != crit]
    order = [order[0]] + [i for i in promote if i != order[0]] + [i for i in order[1:] if i not in promote]
    fixed: list[_Fixed] = []
    plans: dict[int, VehiclePlan] = {}
    stats = {"candidates_tried": {}}
    rel = {i: 0.0 if launch is None else launch[vids[i]].release_time_s for i in range(len(vids))}
    pres = {i: None if launch is None else _before_release(launch[vids[i]]) for i in order}
    if memo is not None:
        _first_candidates_beside(sc, [(trees_of[vids[i]], vids[i], cols[asg.cols[i]][2], t_req[i] - rel[i],
                                       sc.vehicles[i].type, pres[i]) for i in order], budget, memo)
    for i in order:
        vid = vids[i]
        veh = sc.vehicles[i]
        tid, k, key = cols[asg.cols[i]]
        tgt = sc.target(tid)
        txy = np.asarray(tgt.xy)
        trees = trees_of[vid]
        pre = pres[i]
        fit = _fit_vehicle(sc, trees, vid, key, t_req[i] - rel[i], veh.type, fixed, txy, budget, memo, pre)
        if isinstance(fit, Conflict):
            return dataclasses.replace(fit, vehicle_index=i, pair=(i, asg.cols[i]))
        p, verts, pts, traj = fit.via, fit.vertices, fit.points, fit.trajectory
        stats["candidates_tried"][vid] = fit.tried
        stats["order"] = [vids[o] for o in order]
        w_xy = trees.net.wind_xy
        eq = None if w_xy is None else veh.type.speed_mps * path_timing(pts, w_xy).time(veh.type.speed_mps)
        fixed.append(_Fixed(vid, fit.samples, txy, fit.boxes, via=p, ground=0 if pre is None else pre[1]))
        plans[i] = VehiclePlan(vehicle_id=vid, target_id=tid, approach_index=k,
                               approach_heading_deg=tgt.approach_headings_deg[k], trajectory=traj,
                               shortest_length_m=(shortest_t[i] - rel[i]) * veh.type.speed_mps,
                               goal_length_m=(t_req[i] - rel[i]) * veh.type.speed_mps, via_vertex=p, vertices=verts,
                               critical=(i == crit), equivalent_length_m=eq,
                               departure=None if launch is None else launch[vid])
    return Coordinated([plans[i] for i in range(len(vids))], T, stats)


def _before_release(dep) -> tuple[np.ndarray, int]:
    """A departure's samples on the mission clock before its release (t = 0, dt, ... < release: on the runway
    until the take-off, then flying), and how many of them are on the ground."""
    k = int(round(dep.release_time_s / SAFETY_DT))
    t = np.arange(k) * SAFETY_DT
    xy, _ = dep.leg.at(t - dep.takeoff_time_s)
    ground = int(np.count_nonzero(t < dep.takeoff_time_s))
    xy[:ground] = dep.leg.xy()[0]
    return xy, ground


def _launch_schedule(sc: Scenario, deps: dict, cost: np.ndarray) -> dict:
    """The take-off schedule for one network's flight times: vehicles with the longest flight (departure +
    the flight to the target the bottleneck assignment of arrivals gives them, all taking off at once) first."""
    d = np.array([deps[v.id][0].duration_s for v in sc.vehicles])
    asg = bottleneck_assignment(cost + d[:, None], set(), None)
    tails = {v.id: float(cost[i, asg.cols[i]] if asg is not None else cost[i].min()) for i, v in enumerate(sc.vehicles)}
    return runway.takeoff_schedule(sc, deps, tails)


def _exit_lengths(sc: Scenario, plans: list) -> dict[str, float]:
    """Each vehicle's exit leg past its target, as the mission files will fly it."""
    return {p.vehicle_id: runway.fit_exit_leg(sc, sc.target(p.target_id), p.approach_heading_deg,
                                              runway.DEFAULT_EXIT_M)[0] for p in plans}


def _trees_for(sc: Scenario, cols: list, rng, lines: int, progress, timings: dict) -> tuple[dict, dict]:
    """One network per vehicle type and the 2n trees over it: (networks by type, trees by vehicle id)."""
    t0 = time.perf_counter()
    keys = sorted({c[2] for c in cols})

    def build() -> dict:
        return {vt: build_network(sc, vt, rng, n_lines=lines, progress=progress) for vt in sc.vehicle_types()}

    # a network large enough for the compiled search: built in a forked child while this process loads
    # and warms the compiled loops up and reserves the trees' memory (search.warm_beside_build)
    types = sc.vehicle_types()
    n_trees = {vt: sum(v.type == vt for v in sc.vehicles) + len(keys) for vt in types}
    from . import forked

    try:
        if warm_beside_build(lines, max(n_trees.values())):
            nets = forked.beside(build, partial(while_the_network_is_built, lines, sum(n_trees.values())),
                                 result_bytes=len(types) * predicted_network_bytes(lines), keep_freed=True)
        else:
            nets = build()
        timings["network"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        trees_by_type = {vt: shortest_path_trees(net, [v.id for v in sc.vehicles if v.type == vt], keys)
                         for vt, net in nets.items()}
    finally:
        forked.release_reserve()
    timings["search"] += time.perf_counter() - t0
    return nets, {v.id: trees_by_type[v.type] for v in sc.vehicles}


def _try_orders(sc: Scenario, trees_of: dict, cols: list, asg: Assignment, cost: np.ndarray, rec: Attempt,
                progress, launch: dict | None = None) -> Coordinated | Conflict:
    """Coordinate one assignment; when a vehicle finds no room, fix it earlier (before the ones it ran
    into) and try again; reordered tries look at the closest candidates only, the last gets the full budget."""
    vids = [v.id for v in sc.vehicles]
    promote: tuple[int, ...] = ()
    full = False
    memo: dict = {}  # each vehicle's candidates, made once for all the orders tried
    for o_k in range(ORDERS_PER_ASSIGNMENT):
        budget = MAX_CANDIDATES if full or o_k == ORDERS_PER_ASSIGNMENT - 1 else CANDIDATES_BEFORE_REORDER
        res = _coordinate(sc, trees_of, cols, asg, cost, promote, budget, memo, launch)
        if isinstance(res, Coordinated):
            return res
        rec.cause = res.as_cause()
        if progress:
            progress(f"attempt {rec.attempt}: {res.reason}")
        failed = res.vehicle_index
        if failed not in promote:
            promote = (failed,) + promote
            rec.reorders.append(vids[failed])
        elif budget < MAX_CANDIDATES:
            full = True  # same order again, looking further down the candidate list
        else:
            break
    return res


@on_small_pages
def plan_mission(sc: Scenario, *, lines: int | None = None, seed: int | None = None, fallback: bool = True,
                 progress: Callable[[str], None] | None = None) -> FleetPlan:
    """Plan a scenario; raises InfeasibleError (with every attempt) when nothing works."""
    t_start = time.perf_counter()
    n_lines = sc.mission.lines if lines is None else int(lines)
    seed0 = sc.mission.seed if seed is None else int(seed)
    schedule = attempt_schedule(seed0, n_lines) if fallback else [(seed0, n_lines)]
    cols = replica_columns(sc)
    vids = [v.id for v in sc.vehicles]
    attempts: list[Attempt] = []
    last_cut: tuple[list[str], list[str]] = ([], [])
    timings = {"network": 0.0, "search": 0.0, "assign": 0.0, "coordinate": 0.0}
    deps = runway.departures(sc)  # from runways: every vehicle's departure (None: airborne at its release)
    if deps is not None:
        runway.check_intervals(sc)
    for a_no, (seed_k, lines_k) in enumerate(schedule):
        if progress and a_no:
            progress(f"attempt {a_no + 1}: seed {seed_k}, {lines_k} lines")
        if a_no:  # the last network's trees go before the next one is built (peak memory)
            nets = trees_of = tie = None
            from . import forked

            forked.give_back_freed_memory()
        nets, trees_of = _trees_for(sc, cols, np.random.default_rng(seed_k), lines_k, progress, timings)
        cost = np.array([[trees_of[v.id].length(v.id, c[2]) / v.type.speed_mps for c in cols] for v in sc.vehicles])
        launch, release, flight_cost = None, None, cost
        if deps is not None:  # the assignment and the critical path compare arrivals on the mission clock
            launch = _launch_schedule(sc, deps, cost)
            release = np.array([launch[v.id].release_time_s for v in sc.vehicles])
            cost = cost + release[:, None]
        forbidden: set[tuple[int, int]] = set()
        # simultaneous: the tie rule weighs each pair by its closest prolonged path (sequential
        # missions have one target, so every assignment is the same)
        tie = partial(prolongation_matrix, sc, trees_of, cols, flight_cost, release=release) \
            if sc.mission.arrival == "simultaneous" else None
        for a_k in range(ASSIGNMENTS_PER_NETWORK if fallback else 1):
            t0 = time.perf_counter()
            asg = bottleneck_assignment(cost, forbidden, tie)
            timings["assign"] += time.perf_counter() - t0
            rec = Attempt(len(attempts) + 1, seed_k, lines_k, a_k + 1)
            attempts.append(rec)
            if asg is None:
                rows, ccols = cut_off(cost)
                last_cut = ([vids[r] for r in rows], sorted({cols[c][0] for c in ccols}))
                rec.status = AttemptStatus.NO_ASSIGNMENT
                rec.reason = _cut_reason(last_cut) if a_k == 0 else "no further assignment"
                break
            rec.assigned = {vids[i]: cols[c][2] for i, c in enumerate(asg.cols)}
            t0 = time.perf_counter()
            res = _try_orders(sc, trees_of, cols, asg, cost, rec, progress, launch)
            timings["coordinate"] += time.perf_counter() - t0
            if isinstance(res, Conflict):
                rec.status, rec.reason = AttemptStatus.CONFLICT, res.reason
                forbidden.add(res.pair)
                if sc.mission.arrival == "sequential":
                    break  # every column is the same target: a new network is needed
                continue
            rec.status, rec.stats = AttemptStatus.OK, res.stats
            plans = assign_layers(sc, res.plans, [r.as_dict() for r in attempts])
            if launch is not None:
                plans = runway.plan_recoveries(sc, plans, _exit_lengths(sc, plans), [r.as_dict() for r in attempts])
            dmin, pair = _min_separation(sc, plans)
            if launch is not None and pair is not None and dmin < sc.mission.required_separation_m:
                d_, _, when = runway.whole_flight_separation(sc, plans)
                raise InfeasibleError(
                    f"{pair[0]} and {pair[1]} come {dmin:.0f} m apart (safety {sc.mission.safety_distance_m:g} m, "
                    f"without the vertical spacing) at {when:.0f} s on the mission clock, on the way from the runway "
                    "or back to it: raise mission.airfield.takeoff_interval_s or landing_interval_s, move the runway "
                    "or the release points, or lengthen the exit legs apart", [r.as_dict() for r in attempts])
            timings["total_planning"] = time.perf_counter() - t_start
            return FleetPlan(scenario=sc, arrival=sc.mission.arrival, mission_time_s=float(res.mission_time_s),
                             vehicles=tuple(plans), min_separation_m=float(dmin), min_separation_pair=pair,
                             networks=tuple(nets.values()), attempts=tuple(r.as_dict() for r in attempts),
                             timings_s={k: round(v, 4) for k, v in timings.items()}, lines=lines_k, seed=seed_k)
    dicts = [r.as_dict() for r in attempts]
    raise InfeasibleError(infeasible_message(dicts, last_cut), dicts)


def infeasible_message(attempts: list[dict], last_cut: tuple[list[str], list[str]]) -> str:
    """The attempts grouped by cause: one line per distinct cause with its count and its advice."""
    groups: dict[tuple, dict] = {}
    for r in attempts:
        cause = r.get("cause") or {"kind": "assignment", "vehicle": "", "reason": r["reason"], "advice": ""}
        # the same vehicle failing the same way (the numbers differ between networks)
        key = (cause["kind"], cause["vehicle"], re.sub(r"[\d.]+", "#", cause["reason"]))
        g = groups.setdefault(key, {"n": 0, "cause": cause, "attempts": []})
        g["n"] += 1
        g["attempts"].append(r["attempt"])
    seeds = sorted({r["seed"] for r in attempts})
    lines = sorted({r["lines"] for r in attempts})
    n_att = f"{len(attempts)} attempt" + ("" if len(attempts) == 1 else "s")
    out = [f"no feasible coordinated plan after {n_att} (seeds {', '.join(map(str, seeds))}; "
           f"{', '.join(map(str, lines))} lines). Causes:"]
    for g in sorted(groups.values(), key=lambda g: -g["n"]):
        c = g["cause"]
        where = "attempt" + ("" if g["n"] == 1 else "s") + " " + ", ".join(map(str, g["attempts"]))
        out.append(f"  - {c['reason']} ({where})" + (f" -> {c['advice']}" if c["advice"] else ""))
    if last_cut[0] or last_cut[1]:
        out.append("  - cut off from the network: " + _cut_reason(last_cut)
                   + " -> move them away from obstacles and threats, or more network lines")
    return "\n".join(out)


def _cut_reason(cut: tuple[list[str], list[str]]) -> str:
    vs, ts = cut
    parts = []
    if vs:
        parts.append("vehicles " + ", ".join(vs) + " reach no target")
    if ts:
        parts.append("targets " + ", ".join(ts) + " are reached by no vehicle")
    return "; ".join(parts) if parts else "no assignment covers every vehicle (some targets share too few vehicles)"
