"""Altitude layers over shared targets: aircraft that converge on one target point at one time each get
their own altitude over it.

The planner fits the paths in the horizontal plane, leaving out (only there) the steps where two aircraft
bound for one target point are both inside its safety radius. Here every such pair that comes closer than
the planned separation is given different layers: layer k flies ``k x layer step`` above the mission
altitude, the step being the scenario's vertical spacing plus both aircraft's altitude-holding margins.
Each aircraft climbs to its layer at the scenario's climb rate, on its own path, so that it holds the layer
from the moment it first comes within the planned separation of the target and keeps it to the end of
its mission (the exit leg). Aircraft without such a conflict stay on the mission altitude: their plans and
files do not change.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .errors import InfeasibleError
from .separation import closest_approach

ALTITUDE_MARGIN_M = 5.0  # how far an aircraft may hold off its planned altitude: layers are 2 x this further apart
POLYLINE_XTRACK_M = 2.0  # as coordinate.POLYLINE_XTRACK_M: the files fly chords


@dataclass(frozen=True, slots=True, kw_only=True)
class AltitudeProfile:
    """A path's altitude (relative to home) by arc length: ``base_m`` until ``climb_from_s``, then a
    straight climb to ``top_m`` at ``climb_to_s``, held to the end."""

    base_m: float
    top_m: float
    climb_from_s: float
    climb_to_s: float
    layer: int

    def at(self, s) -> np.ndarray:
        return np.interp(np.asarray(s, float), [self.climb_from_s, self.climb_to_s], [self.base_m, self.top_m])


def layer_step_m(mission) -> float:
    return mission.vertical_spacing_m + 2.0 * ALTITUDE_MARGIN_M


def altitude_samples(vp, base_m: float, dt: float) -> np.ndarray:
    """Altitudes of a planned vehicle at its trajectory's time samples (``Trajectory.sample(dt)``)."""
    tr = vp.trajectory
    k = int(np.floor(tr.arrival_time_s / dt + 1e-9)) + 1
    if vp.altitude is None:
        return np.full(k, float(base_m))
    return vp.altitude.at(tr._s_at(np.arange(k) * dt))


def _conflicts(sc, plans: list, dreq: float) -> dict[int, set[int]]:
    """Pairs bound for one target point whose horizontal tracks come closer than ``dreq``."""
    out: dict[int, set[int]] = {i: set() for i in range(len(plans))}
    if plans and plans[0].departure is not None:  # from runways: on the mission clock, airborne only
        from .runway import clock_track

        tracks = [clock_track(p, sc) for p in plans]
        smp = [t[0] for t in tracks]
        air = [t[2] for t in tracks]
    else:
        smp = [p.trajectory.sample() for p in plans]
        air = None
    txy = [np.asarray(sc.target(p.target_id).xy) for p in plans]
    for a in range(len(plans)):
        for b in range(a + 1, len(plans)):
            if np.hypot(*(txy[a] - txy[b])) >= 1.0:
                continue
            ex = None
            if air is not None:
                k = min(len(smp[a]), len(smp[b]))
                ex = ~(air[a][:k] & air[b][:k])
            d, _ = closest_approach(smp[a], smp[b], ex)
            if d < dreq:
                out[a].add(b)
                out[b].add(a)
    return out


def _entry_s(vp, txy: np.ndarray, radius: float) -> float:
    """Arc length where the path first comes within ``radius`` of the target (its length if never)."""
    tr = vp.trajectory
    d = np.hypot(tr.x - txy[0], tr.y - txy[1])
    inside = np.nonzero(d < radius)[0]
    if len(inside) == 0:
        return float(tr.s[-1])
    k = int(inside[0])
    if k == 0:
        return 0.0
    # between the dense points k-1 (outside) and k (inside)
    f = (d[k - 1] - radius) / max(d[k - 1] - d[k], 1e-12)
    return float(tr.s[k - 1] + f * (tr.s[k] - tr.s[k - 1]))


def assign_layers(sc, plans: list, attempts: list[dict] | None = None) -> list:
    """``plans`` (VehiclePlan, in the scenario's vehicle order) with altitude profiles for the aircraft that
    need a layer of their own; unchanged when none does or the scenario says converging is intended.
    Raises InfeasibleError when an aircraft cannot climb to its layer before it needs it."""
    m = sc.mission
    if m.shared_target_separation == "none" or len(plans) < 2:
        return plans
    dreq = m.required_separation_m + 2.0 * POLYLINE_XTRACK_M
    conf = _conflicts(sc, plans, dreq)
    if not any(conf.values()):
        return plans
    step = layer_step_m(m)
    entry = {i: _entry_s(p, np.asarray(sc.target(p.target_id).xy), dreq) for i, p in enumerate(plans)}
    # the aircraft with the least room to climb keeps the mission altitude; the others climb, the one with
    # the most room the highest
    layer: dict[int, int] = {}
    for i in sorted((i for i in conf if conf[i]), key=lambda i: (entry[i], i)):
        used = {layer[j] for j in conf[i] if j in layer}
        layer[i] = next(k for k in range(len(plans)) if k not in used)
    out = list(plans)
    for i, k in layer.items():
        if k == 0:
            continue
        p = plans[i]
        base = sc.vehicle(p.vehicle_id).altitude_m
        rise = k * step
        run = rise * p.trajectory.speed_mps / m.climb_rate_mps
        start = entry[i] - run
        if start < 0.0:
            raise InfeasibleError(
                f"{p.vehicle_id} needs {run:.0f} m of path to climb {rise:.0f} m to its layer over {p.target_id} at "
                f"{m.climb_rate_mps:g} m/s, but comes within {dreq:.0f} m of {p.target_id} {entry[i]:.0f} m after "
                "its release: raise mission.vehicle.climb_rate_mps, lower mission.vertical_spacing_m, move the "
                "release point back, or set mission.shared_target_separation to \"none\" if converging at one "
                "altitude is intended", attempts)
        out[i] = dataclasses.replace(p, altitude=AltitudeProfile(base_m=base, top_m=base + rise, climb_from_s=start,
                                                                 climb_to_s=entry[i], layer=k))
    return out


def layer_summary(sc, plans: list) -> dict | None:
    """What summary.json says about shared targets: None when no aircraft shares a target point with
    another; else the rule and every layer."""
    groups: dict[tuple, list] = {}
    for p in plans:
        t = sc.target(p.target_id)
        groups.setdefault((round(t.xy[0], 0), round(t.xy[1], 0)), []).append(p)
    shared = {g: ps for g, ps in groups.items() if len(ps) > 1}
    if not shared:
        return None
    m = sc.mission
    doc: dict = {"separation": m.shared_target_separation, "vertical_spacing_m": m.vertical_spacing_m}
    if m.shared_target_separation == "none":
        doc["note"] = ("converging at one altitude is intended (mission.shared_target_separation \"none\"): "
                       "aircraft sharing a target are not separated near it")
        return doc
    doc.update(layer_step_m=layer_step_m(m), climb_rate_mps=m.climb_rate_mps, targets={})
    for ps in shared.values():
        tid = "/".join(dict.fromkeys(p.target_id for p in ps))  # fig8's four targets are one point
        doc["targets"][tid] = {
            p.vehicle_id: {"layer": 0 if p.altitude is None else p.altitude.layer,
                           "altitude_m": round(sc.vehicle(p.vehicle_id).altitude_m if p.altitude is None
                                               else p.altitude.top_m, 2),
                           **({} if p.altitude is None else
                              {"climb_from_m": round(p.altitude.climb_from_s, 1),
                               "climb_to_m": round(p.altitude.climb_to_s, 1)})}
            for p in ps}
    return doc


def describe(doc: dict | None) -> str | None:
    """One line for the operator about the shared targets (None: nothing to say)."""
    if not doc:
        return None
    if doc["separation"] == "none":
        return "shared targets: " + doc["note"]
    parts = []
    for tid, vs in doc["targets"].items():
        if all(r["layer"] == 0 for r in vs.values()):
            continue
        lay = ", ".join(f"{v} {r['altitude_m']:g} m" for v, r in sorted(vs.items(), key=lambda kv: kv[1]["layer"]))
        parts.append(f"{tid}: {lay}")
    return (f"shared targets held apart by altitude layers ({doc['vertical_spacing_m']:g} m vertical spacing): "
            + "; ".join(parts)) if parts else "shared targets: reached at different times, no altitude layers needed"

