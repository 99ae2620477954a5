"""From runway to runway: the take-off and climb-out, the departure to the release point, the take-off
schedule of a shared runway, and the recovery (exit leg, return on an altitude of its own, a landing slot
on the runway's final approach).

Geometry in the scenario's local frame (x east, y north, angles CCW from +x). The departure and the return
are shortest paths of bounded curvature (Dubins: arc, straight, arc) at the radius the vehicle type turns
with at its top speed plus the wind; they are checked against the area, obstacles and threats like the
network's paths. Everything before the release and after the target is flown at the nominal airspeed;
the plan's timing (release time + timed path) is what the mission clock is built on.

A vehicle on the ground (before its take-off, after its touchdown) is not counted in the separation
checks: aircraft queued on one runway threshold, or rolling out after landing, are the airfield's business.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .errors import InfeasibleError
from .trajectory import SAFETY_DT_S
from .wind import ground_speed, local_wind_vector

ARC_STEP_RAD = math.radians(2.0)  # dense sampling of the arcs
GLIDE_DEG = 4.0  # the final approach's glide from the highest return altitude when approach_m is not given
# the steepest it may be in any case: PX4's mission check refuses a landing steeper than FW_LND_ANG (5 deg as
# shipped; measured in PX4 SITL: "the landing glide slope is steeper than the vehicle setting of 5.0 degrees")
MAX_GLIDE_DEG = 5.0
TOUCHDOWN_M = 150.0  # touchdown point beyond the threshold, along the runway heading
LEAD_IN_S = 15.0  # straight run-in onto the release heading before the release point (at the nominal speed)
MIN_LEAD_IN_M = 300.0
ALTITUDE_STEP_EXTRA_M = 10.0  # return altitudes: the vertical spacing plus 5 m of height keeping per aircraft


@dataclass(frozen=True, slots=True, kw_only=True)
class Leg:
    """A dense flown path: positions, course angle, signed curvature, arc length, altitude above home, and the
    time over each point from the path's start (nominal airspeed, in the plan's wind)."""

    x: np.ndarray
    y: np.ndarray
    angle: np.ndarray
    curvature: np.ndarray
    s: np.ndarray
    z: np.ndarray
    t: np.ndarray

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def xy(self) -> np.ndarray:
        return np.column_stack([self.x, self.y])

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(positions (K, 2), altitudes (K,)) at times ``t`` from the leg's start (clipped to it)."""
        s = np.interp(np.asarray(t, float), self.t, self.s)
        return np.column_stack([np.interp(s, self.s, self.x), np.interp(s, self.s, self.y)]), np.interp(s, self.s,
                                                                                                         self.z)


@dataclass(frozen=True, slots=True, kw_only=True)
class Departure:
    """Take-off to release: the straight climb-out along the runway, then the turn onto the release heading."""

    takeoff_time_s: float  # mission clock
    release_time_s: float  # mission clock: take-off + the leg's duration
    leg: Leg  # from the threshold (t = 0: the take-off) to the release point
    climb_end_index: int  # the dense point where the climb-out ends


@dataclass(frozen=True, slots=True, kw_only=True)
class Recovery:
    """Target to touchdown: the exit leg, the return on the vehicle's own altitude, the final approach."""

    start_time_s: float  # mission clock: the arrival over the target
    landing_time_s: float  # mission clock: the touchdown
    leg: Leg  # from the target (t = 0) to the touchdown point
    exit_index: int  # the dense point where the exit leg ends
    gate_index: int  # the dense point where the final approach begins (DO_LAND_START's waypoint)
    return_alt_m: float
    landing_slot: int  # 0: first to land on its runway
    exit_m: float  # the exit leg's length
    speed_mps: float  # the true airspeed it is flown at (the nominal speed, or a little off it to keep apart)


# --------------------------------------------------------------------------- geometry
def _unit(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def dubins(p0, a0: float, p1, a1: float, rho: float) -> tuple[float, list[tuple[str, float]]]:
    """The shortest arc-straight-arc path from (p0, angle a0) to (p1, a1) with turn radius ``rho``:
    (length, [("L"|"R", turn rad), ("S", length), ("L"|"R", turn rad)])."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    two_pi = 2.0 * math.pi

    def centre(p, a, side):  # left circle: to the left of the heading
        n = np.array([-math.sin(a), math.cos(a)]) if side == "L" else np.array([math.sin(a), -math.cos(a)])
        return p + rho * n

    best = (math.inf, [])
    for w in ("LSL", "RSR", "LSR", "RSL"):
        c0, c1 = centre(p0, a0, w[0]), centre(p1, a1, w[2])
        d = c1 - c0
        dist = float(np.hypot(*d))
        ang = math.atan2(d[1], d[0])
        if w[0] == w[2]:
            ls, phi = dist, ang
        else:
            if dist < 2.0 * rho:
                continue
            ls = math.sqrt(dist * dist - 4.0 * rho * rho)
            phi = ang + math.atan2(2.0 * rho, ls) if w == "LSR" else ang - math.atan2(2.0 * rho, ls)
        t0 = (phi - a0) % two_pi if w[0] == "L" else (a0 - phi) % two_pi
        t1 = (a1 - phi) % two_pi if w[2] == "L" else (phi - a1) % two_pi
        total = rho * (t0 + t1) + ls
        if total < best[0]:
            best = (total, [(w[0], t0), ("S", ls), (w[2], t1)])
    return best


def _dense(p0, a0: float, pieces: list[tuple[str, float]], rho: float) -> tuple[np.ndarray, ...]:
    """(x, y, angle, curvature, s) of a path of pieces ("L"/"R": turn rad at radius rho, "S": length)."""
    xs, ys, angs, ks, ss = [float(p0[0])], [float(p0[1])], [a0], [0.0], [0.0]
    p, a, s = np.asarray(p0, float), float(a0), 0.0
    for kind, v in pieces:
        if kind == "S":
            if v <= 1e-9:
                continue
            p = p + v * _unit(a)
            s += v
            xs.append(float(p[0]))
            ys.append(float(p[1]))
            angs.append(a)
            ks.append(0.0)
            ss.append(s)
            continue
        if v <= 1e-9:
            continue
        sgn = 1.0 if kind == "L" else -1.0
        c = p + rho * np.array([-math.sin(a), math.cos(a)]) * sgn
        n = max(1, math.ceil(v / ARC_STEP_RAD))
        for k in range(1, n + 1):
            ak = a + sgn * v * k / n
            q = c + rho * np.array([math.sin(ak), -math.cos(ak)]) * sgn
            xs.append(float(q[0]))
            ys.append(float(q[1]))
            angs.append(ak)
            ks.append(sgn / rho)
            ss.append(s + rho * v * k / n)
        ks[-1] = 0.0  # arc ends are junctions: the pieces on both sides of an arc's inner points are curved
        a = a + sgn * v
        p = np.array([xs[-1], ys[-1]])
        s = ss[-1]
    return np.array(xs), np.array(ys), np.array(angs), np.array(ks), np.array(ss)


def _timed(x, y, ang, k, s, z, v_true: float, w_xy: np.ndarray) -> Leg:
    """A Leg flown at true airspeed ``v_true`` in the local wind ``w_xy``."""
    seg = np.diff(s)
    course = 0.5 * (ang[:-1] + ang[1:])
    gs = ground_speed(v_true, course, w_xy)
    t = np.concatenate([[0.0], np.cumsum(seg / np.maximum(gs, 1e-6))])
    return Leg(x=x, y=y, angle=ang, curvature=k, s=s, z=z, t=t)


def turn_radius(vtype, wind_mps: float) -> float:
    """The radius the departure and the return turn with: the type's strongest manoeuvre (its lateral
    acceleration limit) at its top speed plus the wind."""
    a = max(vtype.maneuver_lateral_accels_mps2)
    return (vtype.max_speed_mps + wind_mps) ** 2 / a


def climb_out_m(sc, veh) -> float:
    """Length of the straight climb-out from the threshold: given, or the altitude at the climb rate flown
    at the nominal speed."""
    la = veh.launch
    if la.climb_out_m is not None:
        return float(la.climb_out_m)
    return veh.altitude_m / sc.mission.climb_rate_mps * veh.type.speed_mps


def _via_points(sc, rho: float) -> list[np.ndarray]:
    """Where a route may turn around what is in its way: the corners of every obstacle and points around every
    threat, grown by the clearance and the turn radius."""
    from shapely.geometry import Point

    grow = sc.mission.clearance_m + rho
    pts = []
    for o in sc.obstacles:
        g = o.polygon.buffer(grow, join_style="mitre").simplify(1.0)
        pts += [np.asarray(c, float) for c in list(g.exterior.coords)[:-1]]
    for t in sc.threats:
        g = Point(t.xy).buffer(t.radius_m + grow, quad_segs=2)
        pts += [np.asarray(c, float) for c in list(g.exterior.coords)[:-1]]
    return [q for q in pts if sc.area.contains(Point(q))]


def route(sc, p0, a0: float, p1, a1: float, rho: float) -> list[tuple[np.ndarray, float, list]]:
    """A clear turn-limited route from (p0, a0) to (p1, a1): the Dubins path itself when it is clear (area,
    obstacles, threats), else the shortest clear one through one or two turning points around what is in the
    way. Returns its parts [(start, angle, pieces)]; the direct path (even if not clear) when none is."""
    def parts_of(points):
        out, total = [], 0.0
        for (q0, b0), (q1, b1) in zip(points[:-1], points[1:]):
            length, pieces = dubins(q0, b0, q1, b1, rho)
            out.append((np.asarray(q0, float), b0, pieces))
            total += length
        return total, out

    def clear(parts) -> bool:
        for q0, b0, pieces in parts:
            x, y, *_ = _dense(q0, b0, pieces, rho)
            if _conflict(sc, np.column_stack([x, y])) is not None:
                return False
        return True

    direct = parts_of([(p0, a0), (p1, a1)])
    if clear(direct[1]):
        return direct[1]
    vias = _via_points(sc, rho)
    best = None
    for v in vias:
        b = math.atan2(p1[1] - v[1], p1[0] - v[0])
        b_in = math.atan2(v[1] - p0[1], v[0] - p0[0])
        for ang in (b, b_in, math.atan2(math.sin(b) + math.sin(b_in), math.cos(b) + math.cos(b_in))):
            cand = parts_of([(p0, a0), (v, ang), (p1, a1)])
            if (best is None or cand[0] < best[0]) and clear(cand[1]):
                best = cand
    if best is None:
        for v in vias:
            for w in vias:
                if v is w:
                    continue
                b = math.atan2(w[1] - v[1], w[0] - v[0])
                c = math.atan2(p1[1] - w[1], p1[0] - w[0])
                cand = parts_of([(p0, a0), (v, b), (w, c), (p1, a1)])
                if (best is None or cand[0] < best[0]) and clear(cand[1]):
                    best = cand
    return direct[1] if best is None else best[1]


def _dense_route(p_start, a_start: float, first: list, parts: list, last: list, rho: float):
    """The dense points of: pieces ``first`` from the start, the route's parts, then pieces ``last``."""
    x, y, ang, k, s = _dense(p_start, a_start, first, rho)
    for q0, b0, pieces in parts:
        xs = _dense(q0, b0, pieces, rho)
        x, y, ang, k = (np.concatenate([u, w[1:]]) for u, w in zip((x, y, ang, k), xs[:4]))
        s = np.concatenate([s, s[-1] + xs[4][1:]])
    a_end = float(ang[-1])
    xs = _dense((x[-1], y[-1]), a_end, last, rho)
    x, y, ang, k = (np.concatenate([u, w[1:]]) for u, w in zip((x, y, ang, k), xs[:4]))
    s = np.concatenate([s, s[-1] + xs[4][1:]])
    return x, y, np.unwrap(ang), k, s


def _conflict(sc, xy: np.ndarray) -> str | None:
    from shapely.geometry import LineString

    from .checks import leg_conflict

    return leg_conflict(sc, LineString(xy))


def departure_leg(sc, veh) -> tuple[Leg, int]:
    """The departure of ``veh`` (with a launch): (Leg from the threshold to the release point, index of the
    climb-out's end). Raises InfeasibleError when it leaves the area or crosses an obstacle or threat."""
    la = veh.launch
    w_xy = local_wind_vector(sc.mission.wind, sc.frame)
    rho = turn_radius(veh.type, sc.mission.wind.speed_mps)
    p0 = np.asarray(la.xy, float)
    lc = climb_out_m(sc, veh)
    c = p0 + lc * _unit(la.angle_rad)
    lead = max(MIN_LEAD_IN_M, LEAD_IN_S * veh.type.speed_mps)
    r = np.asarray(veh.xy, float)
    g = r - lead * _unit(veh.angle_rad)
    parts = route(sc, c, la.angle_rad, g, veh.angle_rad, rho)
    x, y, ang, k, s = _dense_route(p0, la.angle_rad, [("S", lc)], parts, [("S", lead)], rho)
    z = np.minimum(s / max(lc, 1e-9), 1.0) * veh.altitude_m
    leg = _timed(x, y, ang, k, s, z, veh.type.speed_mps, w_xy)
    ci = int(np.argmin(np.abs(s - lc)))
    problem = _conflict(sc, leg.xy())
    if problem:
        raise InfeasibleError(f"{veh.id}: the departure from its runway ({la.runway}) to its release point "
                              f"{problem}: move the runway threshold, its heading or the release point "
                              f"(the departure turns at a {rho:.0f} m radius)")
    return leg, ci


def departures(sc) -> dict[str, tuple[Leg, int]] | None:
    """Every launched vehicle's departure leg (None: no vehicle has a launch)."""
    if not any(v.launch is not None for v in sc.vehicles):
        return None
    if not all(v.launch is not None for v in sc.vehicles):
        raise InfeasibleError("some vehicles have a launch and others do not: give mission.airfield (all take off "
                              "from it) or a launch to every vehicle")
    return {v.id: departure_leg(sc, v) for v in sc.vehicles}


def check_intervals(sc) -> None:
    """Take-offs and landings on one runway far enough apart in time to be apart in space."""
    need = sc.mission.required_separation_m
    for v in sc.vehicles:
        la = v.launch
        for name, val in (("takeoff_interval_s", la.takeoff_interval_s), ("landing_interval_s",
                                                                           la.landing_interval_s)):
            if val * v.type.min_speed_mps < need:
                raise InfeasibleError(
                    f"{v.id}: {name} = {val:g} s at {v.type.min_speed_mps:.1f} m/s puts two aircraft of one runway "
                    f"{val * v.type.min_speed_mps:.0f} m apart, less than the {need:g} m separation: raise "
                    f"mission.airfield.{name} to at least {math.ceil(need / v.type.min_speed_mps)} s")


def takeoff_schedule(sc, deps: dict[str, tuple[Leg, int]], tails: dict[str, float]) -> dict[str, Departure]:
    """Take-off times: fixed ones as given; the others, runway by runway, in the order of their longest flight
    (departure + shortest flight to the target, ``tails``), each at the first time at least the runway's
    interval from every other take-off on it. Each release falls on the separation check's time step."""
    dt = SAFETY_DT_S
    out: dict[str, Departure] = {}
    taken: dict[str, list[float]] = {}
    order = [v for v in sc.vehicles if v.launch.takeoff_time_s is not None] + sorted(
        (v for v in sc.vehicles if v.launch.takeoff_time_s is None),
        key=lambda v: (-(deps[v.id][0].duration_s + tails[v.id]), v.id))
    for v in order:
        la = v.launch
        leg, ci = deps[v.id]
        times = taken.setdefault(la.runway, [])
        if la.takeoff_time_s is not None:
            t = float(la.takeoff_time_s)
            for u in times:
                if abs(u - t) < la.takeoff_interval_s - 1e-9:
                    raise InfeasibleError(f"{v.id}: its take-off at {t:g} s is less than the runway's "
                                          f"{la.takeoff_interval_s:g} s interval from another at {u:g} s")
        else:
            t = la.first_takeoff_s
            while any(abs(u - t) < la.takeoff_interval_s - 1e-9 for u in times):
                t = max(u for u in times if abs(u - t) < la.takeoff_interval_s - 1e-9) + la.takeoff_interval_s
        rel = math.ceil((t + leg.duration_s) / dt - 1e-9) * dt
        t = rel - leg.duration_s
        times.append(t)
        out[v.id] = Departure(takeoff_time_s=float(t), release_time_s=float(rel), leg=leg, climb_end_index=ci)
    return out


# --------------------------------------------------------------------------- the mission clock
def clock_track(vp, sc, dt: float = SAFETY_DT_S, until: float | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A planned vehicle on the mission clock from t = 0 at step ``dt``: (positions (K, 2), altitudes (K,),
    airborne (K,) bool). Without a departure: the timed path from its release at t = 0 (as before). With one:
    on the threshold until its take-off, the departure, the timed path, and (when ``until`` is past the
    arrival and the plan has a recovery) the recovery to the touchdown, on the ground after it."""
    veh = sc.vehicle(vp.vehicle_id)
    tr = vp.trajectory
    if vp.departure is None:
        smp = tr.sample(dt)
        z = np.full(len(smp), float(veh.altitude_m)) if vp.altitude is None else \
            vp.altitude.at(tr._s_at(np.arange(len(smp)) * dt))
        return smp, z, np.ones(len(smp), bool)
    dep, rec = vp.departure, vp.recovery
    arr = dep.release_time_s + tr.arrival_time_s
    end = arr if until is None or rec is None else max(arr, until)
    k = int(np.floor(end / dt + 1e-9)) + 1
    t = np.arange(k) * dt
    xy = np.empty((k, 2))
    z = np.zeros(k)
    air = np.zeros(k, bool)
    pre = t < dep.release_time_s - 1e-9
    ground = t < dep.takeoff_time_s
    xy[ground] = dep.leg.xy()[0]
    fly = pre & ~ground
    xy[fly], z[fly] = dep.leg.at(t[fly] - dep.takeoff_time_s)
    air[fly] = True
    timed = ~pre & (t <= arr + 1e-9)
    xy[timed] = tr.position_at(t[timed] - dep.release_time_s)
    s_t = tr._s_at(t[timed] - dep.release_time_s)
    z[timed] = veh.altitude_m if vp.altitude is None else vp.altitude.at(s_t)
    air[timed] = True
    if rec is not None:
        after = t > arr + 1e-9
        flying = after & (t < rec.landing_time_s)
        xy[flying], z[flying] = rec.leg.at(t[flying] - rec.start_time_s)
        air[flying] = True
        down = after & ~flying
        xy[down] = rec.leg.xy()[-1]
    return xy, z, air


# --------------------------------------------------------------------------- recovery
DEFAULT_EXIT_M = 1000.0  # the straight exit leg past the target (plan --exit-distance)
EXIT_FRACTIONS = (1.0, 0.75, 0.5, 0.35, 0.25, 0.15, 0.1)


def exit_leg_clear(sc, tgt, heading_deg: float, dist_m: float) -> str | None:
    """What the straight exit leg past the target runs into (see leg_conflict)."""
    from shapely.geometry import LineString

    from .checks import leg_conflict
    from .geodesy import GEOD

    elon, elat, _ = GEOD.fwd(tgt.lon_deg, tgt.lat_deg, heading_deg, dist_m)
    ex, ey = sc.frame.to_xy(elon, elat)
    return leg_conflict(sc, LineString([tgt.xy, (float(ex), float(ey))]))


def fit_exit_leg(sc, tgt, heading_deg: float, exit_m: float) -> tuple[float, str | None]:
    """The exit distance to use: ``exit_m``, or the longest of a few shorter ones whose leg is clear.

    Returns (distance, note for the operator or None)."""
    first = exit_leg_clear(sc, tgt, heading_deg, exit_m)
    if first is None:
        return exit_m, None
    for f in EXIT_FRACTIONS[1:]:
        if exit_leg_clear(sc, tgt, heading_deg, exit_m * f) is None:
            return exit_m * f, (f"the exit leg of {exit_m:g} m past {tgt.id} {first}: shortened to "
                                f"{exit_m * f:.0f} m")
    short = exit_m * EXIT_FRACTIONS[-1]
    return short, f"the exit leg past {tgt.id} {first} even at {short:.0f} m: fly it with care (see --exit-distance)"


def _gate(la, d: float) -> np.ndarray:
    return np.asarray(la.xy, float) - d * _unit(la.landing_angle_rad)


def _return_leg(sc, vp, exit_m: float, z0: float, ret_alt: float, gate_m: float,
                pattern: tuple[int, float] | None = None, speed: float | None = None) -> tuple[Leg, int, int]:
    """The recovery from the target: exit leg, return, final approach from the gate ``gate_m`` before the
    threshold. ``pattern`` (side, d0): instead of flying to the gate directly, join a downwind leg abeam the
    gate at ``d0`` (two turn radii to the ``side``: +1 left of the landing direction), fly it out to abeam the
    gate at ``gate_m``, and turn onto the final there: 2 m of flight for every metre ``gate_m`` exceeds ``d0``.
    ``speed``: the true airspeed it is flown at (None: the nominal speed)."""
    veh = sc.vehicle(vp.vehicle_id)
    la = veh.launch
    tgt = sc.target(vp.target_id)
    w_xy = local_wind_vector(sc.mission.wind, sc.frame)
    rho = turn_radius(veh.type, sc.mission.wind.speed_mps)
    a_in = float(sc.frame.heading_to_angle(tgt.lon_deg, tgt.lat_deg, vp.approach_heading_deg))
    t0 = np.asarray(tgt.xy, float)
    e = t0 + exit_m * _unit(a_in)
    g = _gate(la, gate_m)
    final = gate_m + TOUCHDOWN_M
    if pattern is None:
        parts = route(sc, e, a_in, g, la.landing_angle_rad, rho)
        last = [("S", final)]
    else:
        side, d0 = pattern
        u = _unit(la.landing_angle_rad)
        nl = np.array([-u[1], u[0]])
        b0 = _gate(la, d0) + 2.0 * rho * side * nl
        parts = route(sc, e, a_in, b0, la.landing_angle_rad + math.pi, rho)
        last = [("S", gate_m - d0), ("L" if side > 0 else "R", math.pi), ("S", final)]
    x, y, ang, k, s = _dense_route(t0, a_in, [("S", exit_m)], parts, last, rho)
    ei = int(np.argmin(np.abs(s - exit_m)))
    gi = len(s) - 2  # the gate: the last point but one (the final approach is one straight piece)
    s_gate = float(s[gi])
    # altitude: from the layer's over the target to the return altitude at the climb rate (along the exit leg
    # and on), held to the gate, then the glide to the touchdown
    rate = sc.mission.climb_rate_mps / veh.type.speed_mps  # metres of altitude per metre flown
    z = np.where(ret_alt >= z0, np.minimum(z0 + s * rate, ret_alt), np.maximum(z0 - s * rate, ret_alt))
    glide = s >= s_gate
    z[glide] = ret_alt * (1.0 - (s[glide] - s_gate) / final)
    z[-1] = 0.0
    leg = _timed(x, y, ang, k, s, z, veh.type.speed_mps if speed is None else speed, w_xy)
    return leg, ei, gi


MAX_ORDERS_TRIED = 24  # landing orders tried for one runway (all of them up to four aircraft)


def plan_recoveries(sc, plans: list, exit_m: dict[str, float], attempts=None) -> list:
    """``plans`` with a Recovery each (see recoveries_in_order). Landing orders are tried from the natural one
    (by the touchdown times without slots) on: the first whose returns keep every pair the required
    separation apart horizontally, not only by altitude, is used; when none does, the one that keeps the
    pairs furthest apart by the scenario's rule (altitude counted)."""
    import itertools

    from .separation import SeparationRule

    first, natural = recoveries_in_order(sc, plans, exit_m, attempts)
    runways = list(natural)
    if len(runways) != 1 or len(natural[runways[0]]) < 2:
        return first
    dreq = sc.mission.required_separation_m
    flat = SeparationRule(horizontal_m=sc.mission.safety_distance_m)
    members = natural[runways[0]]
    best, best_d, best_order = first, None, None
    for n_try, order in enumerate(itertools.permutations(members)):
        if n_try >= MAX_ORDERS_TRIED:
            break
        cand = first if n_try == 0 else recoveries_in_order(sc, plans, exit_m, attempts, list(order))[0]
        tracks = flight_tracks(sc, cand)
        d_flat, _, _ = whole_flight_separation(sc, cand, flat, tracks)
        if d_flat >= dreq:
            return cand
        d_rule, _, _ = whole_flight_separation(sc, cand, None, tracks)
        if d_rule >= dreq and (best_d is None or d_flat > best_d):
            best, best_d, best_order = cand, d_flat, list(order)
    if best_order is None:
        return best
    # still closer than that horizontally (apart only by altitude): fly the later of the closest pair's
    # returns a little slower or faster, which moves it in time along all of its return
    speeds: dict[str, float] = {}
    for _ in range(MAX_SPEED_TRIES):
        _, pair, _ = whole_flight_separation(sc, best, flat)
        if pair is None:
            break
        land = {p.vehicle_id: p.recovery.landing_time_s for p in best}
        later = max(pair, key=lambda v: land[v])
        vt = sc.vehicle(later).type
        lo, hi = vt.min_speed_mps * 1.02, vt.max_speed_mps * 0.98
        improved = None
        for f in RETURN_SPEED_FACTORS:
            trial = dict(speeds)
            trial[later] = min(max(vt.speed_mps * f, lo), hi)
            cand = recoveries_in_order(sc, plans, exit_m, attempts, best_order, trial)[0]
            tracks = flight_tracks(sc, cand)
            d_flat, _, _ = whole_flight_separation(sc, cand, flat, tracks)
            d_rule, _, _ = whole_flight_separation(sc, cand, None, tracks)
            if d_rule >= dreq and d_flat > best_d + 1.0 and (improved is None or d_flat > improved[0]):
                improved = (d_flat, cand, trial)
        if improved is None:
            break
        best_d, best, speeds = improved
        if best_d >= dreq:
            break
    return best


def recoveries_in_order(sc, plans: list, exit_m: dict[str, float], attempts=None, order: list[int] | None = None,
                        speeds: dict[str, float] | None = None) -> tuple[list, dict[str, list[int]]]:
    """``plans`` with a Recovery each, and each runway's natural landing order (by the touchdown times without
    slots). Landing order on each runway: ``order`` (plan indices; one runway) or the natural one; return
    altitude rises with the landing slot (the first to land flies lowest, so no aircraft descends through
    another's altitude on the final); a later slot whose aircraft would land too soon flies a downwind leg
    out to a farther gate so that touchdowns keep the runway's landing interval."""
    from scipy.optimize import brentq

    step = sc.mission.vertical_spacing_m + ALTITUDE_STEP_EXTRA_M  # as layers.layer_step_m
    by_runway: dict[str, list[int]] = {}
    for i, p in enumerate(plans):
        by_runway.setdefault(sc.vehicle(p.vehicle_id).launch.runway, []).append(i)
    out = list(plans)
    orders: dict[str, list[int]] = {}
    for rw, members in by_runway.items():
        n = len(members)
        veh0 = sc.vehicle(plans[members[0]].vehicle_id)
        la = veh0.launch
        top = max(sc.vehicle(plans[i].vehicle_id).altitude_m for i in members) + (n - 1) * step
        # never steeper than MAX_GLIDE_DEG from the highest return altitude to the touchdown
        steepest = top / math.tan(math.radians(MAX_GLIDE_DEG)) - TOUCHDOWN_M
        d0 = max(la.approach_m, steepest) if la.approach_m is not None else \
            top / math.tan(math.radians(GLIDE_DEG))

        def start_of(p) -> float:
            return p.departure.release_time_s + p.trajectory.arrival_time_s

        def z_end(p) -> float:
            base = sc.vehicle(p.vehicle_id).altitude_m
            return base if p.altitude is None else float(p.altitude.top_m)

        natural = {}
        for i in members:
            p = plans[i]
            leg, _, _ = _return_leg(sc, p, exit_m[p.vehicle_id], z_end(p), sc.vehicle(p.vehicle_id).altitude_m, d0,
                                  speed=(speeds or {}).get(p.vehicle_id))
            natural[i] = start_of(p) + leg.duration_s
        nat_order = sorted(members, key=lambda i: (natural[i], plans[i].vehicle_id))
        orders[rw] = nat_order
        last = -math.inf
        for slot, i in enumerate(order if order is not None else nat_order):
            p = plans[i]
            veh = sc.vehicle(p.vehicle_id)
            ret = veh.altitude_m + slot * step
            want = max(natural[i], last + la.landing_interval_s)

            def touchdown(d: float, p=p, ret=ret) -> float:
                return start_of(p) + _return_leg(sc, p, exit_m[p.vehicle_id], z_end(p), ret, d,
                                                 speed=(speeds or {}).get(p.vehicle_id))[0].duration_s

            d, pat = d0, None
            if touchdown(d0) < want - 1e-6:  # later than it would land: a downwind leg out to a farther gate
                tgt = sc.target(p.target_id)
                a_in = float(sc.frame.heading_to_angle(tgt.lon_deg, tgt.lat_deg, p.approach_heading_deg))
                e = np.asarray(tgt.xy, float) + exit_m[p.vehicle_id] * _unit(a_in) - np.asarray(la.xy, float)
                u = _unit(la.landing_angle_rad)
                pat = (1 if u[0] * e[1] - u[1] * e[0] >= 0 else -1, d0)

                def touchdown(d: float, p=p, ret=ret, pat=pat) -> float:
                    return start_of(p) + _return_leg(sc, p, exit_m[p.vehicle_id], z_end(p), ret, d,
                                                     pat, (speeds or {}).get(p.vehicle_id))[0].duration_s

                if touchdown(d0) < want:
                    hi = d0 + (want - touchdown(d0)) * veh.type.speed_mps + 1000.0
                    d = brentq(lambda x, w=want: touchdown(x) - w, d0, hi, xtol=0.01)
            leg, ei, gi = _return_leg(sc, p, exit_m[p.vehicle_id], z_end(p), ret, d, pat,
                                      (speeds or {}).get(p.vehicle_id))
            problem = _conflict(sc, leg.xy())
            if problem:
                raise InfeasibleError(f"{p.vehicle_id}: its return to the runway ({veh.launch.runway}) {problem}: "
                                      "move the runway threshold or its heading, or shorten the exit leg", attempts)
            t0 = start_of(p)
            last = t0 + leg.duration_s
            out[i] = dataclasses.replace(p, recovery=Recovery(start_time_s=t0, landing_time_s=last, leg=leg,
                                                              exit_index=ei, gate_index=gi, return_alt_m=ret,
                                                              landing_slot=slot, exit_m=exit_m[p.vehicle_id],
                                                              speed_mps=leg_speed(sc, p, speeds)))
    return out, orders


def leg_speed(sc, p, speeds: dict | None) -> float:
    return float((speeds or {}).get(p.vehicle_id, sc.vehicle(p.vehicle_id).type.speed_mps))


RETURN_SPEED_FACTORS = (0.92, 1.06, 0.96, 1.03)  # tried on the return of an aircraft coming too close
MAX_SPEED_TRIES = 6


def flight_tracks(sc, plans: list) -> dict:
    """Every vehicle's whole flight on the mission clock for checks.min_separation: vehicle -> (positions,
    target point, altitudes, airborne), first take-off to last touchdown."""
    end = max((p.recovery.landing_time_s if p.recovery else p.departure.release_time_s + p.trajectory.arrival_time_s)
              for p in plans)
    out = {}
    for p in plans:
        xy, z, air = clock_track(p, sc, SAFETY_DT_S, until=end)
        out[p.vehicle_id] = (xy, np.asarray(sc.target(p.target_id).xy), z, air)
    return out


def whole_flight_separation(sc, plans: list, rule=None, tracks: dict | None = None
                            ) -> tuple[float, tuple[str, str] | None, float]:
    """The closest pair from the first take-off to the last touchdown by the scenario's separation rule (or
    ``rule``), both airborne: (distance, pair, mission time). ``tracks``: flight_tracks(sc, plans), when made."""
    from .checks import min_separation_at

    tracks = flight_tracks(sc, plans) if tracks is None else tracks
    best, pair, k = min_separation_at(tracks, sc.mission.separation_rule if rule is None else rule)
    return best, pair, (k * SAFETY_DT_S if k >= 0 else math.nan)
