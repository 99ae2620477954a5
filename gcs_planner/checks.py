"""The checks a flight is judged by, as pure functions: `verify` applies them to the exported files,
`simulate` to the flown tracks, `plan` (through verify, before it writes) and the planner's own
separation figure to the planned trajectories. One definition each, so the verdicts cannot drift.
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import LineString, Point

from .scenario import Scenario, Target
from .separation import SeparationRule, approach_lower_bounds, chunk_boxes, closest_approach, stack_boxes


def clearance_m(sc: Scenario, line: LineString) -> float | None:
    """Distance of a path from the nearest obstacle or threat circle (≤ 0: it touches or enters one);
    None when the scenario has neither."""
    clear = [float(line.distance(o.polygon)) for o in sc.obstacles]
    clear += [float(line.distance(Point(t.xy)) - t.radius_m) for t in sc.threats]
    return min(clear) if clear else None


def nearest_target(sc: Scenario, xy: np.ndarray) -> tuple[int, Target]:
    """The point of ``xy`` (N, 2, local frame) closest to any scenario target, and that target: how a
    mission file without a summary tells which target it flies to."""
    txy = np.array([t.xy for t in sc.targets])
    d = np.hypot(xy[:, None, 0] - txy[None, :, 0], xy[:, None, 1] - txy[None, :, 1])
    k, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return int(k), sc.targets[int(j)]


def min_separation(tracks: dict[str, tuple], rule: SeparationRule) -> tuple[float, tuple[str, str] | None]:
    """Closest horizontal approach over every pair of time-synchronous tracks that ``rule`` does not call
    separated otherwise: vehicle -> ((K, 2) positions sampled on one clock from t = 0 at one step, each
    until it arrives; its target point[; its (K,) altitudes]). Where both altitudes are known, steps over
    which the pair stays the rule's vertical spacing apart do not count; vehicles converging on one target
    are left out near it only when the rule says so. (inf, None) for < 2 tracks."""
    best, pair, _ = min_separation_at(tracks, rule)
    return best, pair


def _exemption(rule: SeparationRule, ta: tuple, tb: tuple):
    za = ta[2] if len(ta) > 2 else None
    zb = tb[2] if len(tb) > 2 else None
    ex = rule.exemption(ta[0], tb[0], ta[1], tb[1], za, zb)
    if len(ta) > 3 or len(tb) > 3:  # airborne masks (a runway's flights): a step with either on the ground is left out
        k = min(len(ta[0]), len(tb[0]))
        air = np.ones(k, bool)
        for tr in (ta, tb):
            if len(tr) > 3:
                air &= np.asarray(tr[3][:k], bool)
        steps = air & np.concatenate([air[1:], air[-1:]])
        ex = ~steps if ex is None else (np.asarray(ex[:k], bool) | ~steps)
    return ex


def min_separation_at(tracks: dict[str, tuple], rule: SeparationRule) -> tuple[float, tuple[str, str] | None, int]:
    """``min_separation`` and the sample step at which it happens (-1 for < 2 tracks).

    A pair whose time-aligned chunk boxes (separation.approach_lower_bounds) keep it further apart than
    the closest pair so far cannot be the closest, and is not measured: the same result, pair by pair
    in the same order, at a fraction of the cost for a large fleet."""
    ids = list(tracks)
    best, pair, when = float("inf"), None, -1
    boxes = [chunk_boxes(np.asarray(tracks[v][0], float)) for v in ids]
    for a in range(len(ids) - 1):
        bounds = approach_lower_bounds(boxes[a], stack_boxes(boxes[a + 1:]))
        for b in range(a + 1, len(ids)):
            if bounds[b - a - 1] > best:
                continue
            d, k = closest_approach(tracks[ids[a]][0], tracks[ids[b]][0],
                                    _exemption(rule, tracks[ids[a]], tracks[ids[b]]))
            if d < best:
                best, pair, when = d, (ids[a], ids[b]), k
    return best, pair, when


def separation_failure(dmin: float, pair: tuple[str, str] | None, dsafe: float,
                       rule: SeparationRule | None = None) -> str | None:
    """The failure of a closest pair (min_separation) against the safety distance, in words; None when it holds."""
    if pair is None or not np.isfinite(dmin) or dmin >= dsafe:
        return None
    vert = "" if rule is None or not np.isfinite(rule.vertical_m) else \
        f" with less than the {rule.vertical_m:g} m vertical spacing between them"
    return f"{pair[0]} and {pair[1]} come {dmin:.0f} m apart horizontally (safety {dsafe:g} m){vert}"


def arrival_checks(sc: Scenario, arrivals: dict[str, float], tol_s: float, *, spread_tol_s: float | None = None,
                   decimals: int = 3) -> tuple[dict, list[str]]:
    """The fleet's arrival figures and failures: the spread of a simultaneous mission (a failure above
    ``spread_tol_s`` when given), the gaps of a sequential one against its delays (tight: within
    ``tol_s`` of the delay; loose: at least the delay less ``tol_s``)."""
    if not arrivals:
        return {}, []
    if sc.mission.arrival == "simultaneous":
        spread = max(arrivals.values()) - min(arrivals.values())
        fails = [f"arrivals spread over {spread:.{decimals}f} s"] if spread_tol_s is not None and \
            spread > spread_tol_s else []
        return {"arrival_spread_s": round(spread, decimals + 1)}, fails
    order = sorted(arrivals, key=arrivals.get)
    gaps = [arrivals[b] - arrivals[a] for a, b in zip(order[:-1], order[1:])]
    fails = []
    for k, (g, want) in enumerate(zip(gaps, sc.mission.delays_s)):
        if sc.mission.delay_mode == "tight" and abs(g - want) > tol_s:
            fails.append(f"gap {k + 1} is {g:.{decimals}f} s, tight delay {want:g} s asked")
        if sc.mission.delay_mode == "loose" and g < want - tol_s:
            fails.append(f"gap {k + 1} is {g:.{decimals}f} s, at least {want:g} s asked")
    return {"order": order, "gaps_s": [round(g, decimals + 1) for g in gaps], "delays_s": list(sc.mission.delays_s),
            "delay_mode": sc.mission.delay_mode}, fails


def leg_conflict(sc, leg) -> str | None:
    """What a flown line (local frame) runs into: None when it stays inside the area, clear of obstacles
    and threats; else "leaves the operating area", "crosses obstacle ...", "enters threat ..."."""
    if not sc.area.buffer(1.0).contains(leg):
        return "leaves the operating area"
    for o in sc.obstacles:
        if leg.intersects(o.polygon):
            return f"crosses {o.label}"
    for t in sc.threats:
        if leg.distance(Point(t.xy)) < t.radius_m:
            return f"enters {t.label}"
    return None
