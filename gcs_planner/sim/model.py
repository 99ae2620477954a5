"""Point-mass fixed-wing model flying mission items the way ArduPlane does, vectorised over a fleet.

State per aircraft: position (local metres), course, bank angle, true airspeed. Commanded
DO_CHANGE_SPEED airspeeds are equivalent airspeeds, flown as true airspeed at the altitude
(standard atmosphere); the speed follows a first-order lag. Turns are coordinated
(course rate = g tan(bank) / V) with the bank limited by the lateral-acceleration limit and the
bank rate by the roll-rate limit. Lateral guidance is L1 path following on the current leg
(ArduPlane's AP_L1_Control: L1 = damping * period * V / pi, a = 4 damping^2 V^2 sin(eta) / L1);
a waypoint is reached inside min(WP_RADIUS, L1) scaled by the turn angle / 90 deg, or on crossing
the line through it perpendicular to the leg. Altitude is held. Optional constant wind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geodesy import Atmosphere

G = 9.80665


@dataclass(frozen=True, slots=True, kw_only=True)
class AutopilotParams:
    l1_period_s: float = 17.0  # NAVL1_PERIOD (ArduPlane default)
    l1_damping: float = 0.75  # NAVL1_DAMPING
    wp_radius_m: float = 90.0  # WP_RADIUS
    speed_time_constant_s: float = 2.0  # first-order airspeed response to DO_CHANGE_SPEED
    roll_time_constant_s: float = 0.5  # bank follows the demand with this lag (RLL2SRV_TCONST) ...
    max_roll_rate_dps: float = 45.0  # ... within this roll-rate limit (the planner's roll_rate_dps, the
    # comfort value its clothoids are built for, is far below what an autopilot uses to track a line)
    turn_speed_loss: float = 0.0  # airspeed lost in a turn: fraction per unit of (load factor - 1) (TECS/drag)
    roll_limit_deg: float | None = None  # ROLL_LIMIT_DEG; None: the vehicle type's lateral-acceleration limit
    dt_s: float = 0.05
    wind_mps: tuple[float, float] = (0.0, 0.0)  # constant wind (east, north)


class FleetSim:
    """All aircraft of a fleet integrated together with one time step."""

    def __init__(self, waypoints: list[np.ndarray], speeds_eas: list[np.ndarray], alt_amsl: np.ndarray,
                 start_heading: np.ndarray, max_lat_accel: np.ndarray, params: AutopilotParams,
                 accept_radius: list[np.ndarray] | None = None, atmosphere: Atmosphere | None = None,
                 wp_alt: list[np.ndarray] | None = None) -> None:
        """``waypoints[i]``: (K_i, 2) local positions of vehicle i's NAV waypoints (the first is the start);
        ``speeds_eas[i][k]``: commanded equivalent airspeed in force on leg k (from waypoint k to k+1);
        ``accept_radius[i][k]``: NAV_WAYPOINT param2 (> 0 replaces the turn-scaled radius, as in ArduPlane)."""
        self.p = params
        n = len(waypoints)
        self.n = n
        kmax = max(len(w) for w in waypoints)
        self.wp = np.full((n, kmax, 2), np.nan)
        self.spd = np.full((n, kmax), np.nan)
        self.count = np.array([len(w) for w in waypoints])
        for i, (w, s) in enumerate(zip(waypoints, speeds_eas)):
            self.wp[i, : len(w)] = w
            self.spd[i, : len(s)] = s
        self.tas_factor = 1.0 / np.sqrt((atmosphere or Atmosphere()).density_ratio(alt_amsl))
        # altitudes (relative to home) of the waypoints, flown as a straight slope along each leg (ArduPlane's
        # glide slope between waypoints); a leg's true airspeed is that of its end altitude
        self.alt = np.zeros((n, kmax))
        self.leg_tas = np.repeat(self.tas_factor[:, None], kmax, axis=1)
        if wp_alt is not None:
            air = atmosphere or Atmosphere()
            rel0 = np.array([float(z[0]) for z in wp_alt])
            for i, z in enumerate(wp_alt):
                self.alt[i, : len(z)] = z
                self.alt[i, len(z):] = z[-1]
                if np.any(z != z[0]):
                    amsl = alt_amsl[i] - rel0[i] + np.asarray(z, float)
                    self.leg_tas[i, : len(z)] = 1.0 / np.sqrt(air.density_ratio(amsl))
        self.z = self.alt[:, 0].copy()
        # on a climbing or descending leg the airspeed is along the slope: the horizontal speed is v cos(gamma)
        with np.errstate(invalid="ignore", divide="ignore"):
            run = np.hypot(*np.moveaxis(np.diff(self.wp, axis=1), -1, 0))
            self.cos_slope = np.ones((n, kmax))
            self.cos_slope[:, 1:] = np.nan_to_num(np.cos(np.arctan2(np.diff(self.alt, axis=1), run)), nan=1.0)
        self.pos = self.wp[:, 0].copy()
        self.psi = np.asarray(start_heading, float).copy()
        self.bank = np.zeros(n)
        self.leg = np.ones(n, dtype=np.int64)  # flying towards waypoint `leg`
        self.v = self.spd[:, 0] * self.tas_factor  # released at the commanded speed
        self.max_bank = np.arctan(np.asarray(max_lat_accel, float) / G)
        if params.roll_limit_deg is not None:
            self.max_bank = np.full(n, math.radians(params.roll_limit_deg))
        self.roll_rate = np.radians(params.max_roll_rate_dps)
        self.t = 0.0
        self.done = self.leg >= self.count
        self.turn_scale = self._turn_scale()
        self.p2 = np.zeros((n, kmax))
        for i, r in enumerate(accept_radius or []):
            self.p2[i, : len(r)] = r
        # when each aircraft starts (a take-off time; 0: at once): until then it waits on its first waypoint
        self.start_s = np.zeros(n)
        self.done_at = np.full(n, np.nan)  # when each reached its last waypoint (a landing's touchdown)
        self.lands = np.zeros(n, bool)  # its last waypoint is a landing: it stops there, on the ground
        # per aircraft: the wind it flies in (params.wind_mps unless changed), and its true airspeed against the
        # command: tas = command x speed_factor + speed_offset (an airspeed sensor's bias, TECS's tracking error)
        self.wind = np.tile(np.asarray(params.wind_mps, float), (n, 1))
        self.speed_factor = np.ones(n)
        self.speed_offset = np.zeros(n)

    def tiled(self, copies: int) -> FleetSim:
        """This fleet ``copies`` times over in one simulation (aircraft ``r * n + i`` is copy r of aircraft i),
        each copy then free to fly its own wind and airspeed errors (``assess``'s runs side by side)."""
        out = object.__new__(FleetSim)
        for k, v in vars(self).items():
            if isinstance(v, np.ndarray) and v.ndim and v.shape[0] == self.n:
                v = np.tile(v, (copies,) + (1,) * (v.ndim - 1))
            elif isinstance(v, np.ndarray):
                v = v.copy()
            setattr(out, k, v)
        out.n = self.n * copies
        return out

    @property
    def airborne(self) -> np.ndarray:
        """Started and not yet at its last waypoint."""
        return (self.t >= self.start_s) & ~self.done

    def _turn_scale(self) -> np.ndarray:
        """Turn angle at every waypoint / 90 deg (the last waypoint counts as 90 deg), clipped to 1."""
        n, kmax, _ = self.wp.shape
        out = np.ones((n, kmax))
        d = np.diff(self.wp, axis=1)
        hd = np.arctan2(d[..., 1], d[..., 0])
        turn = np.abs((np.diff(hd, axis=1) + np.pi) % (2 * np.pi) - np.pi)
        out[:, 1:-1] = np.nan_to_num(np.minimum(turn / (np.pi / 2), 1.0), nan=1.0)
        for i in range(n):
            out[i, self.count[i] - 1] = 1.0
        return out

    def step(self) -> None:
        waiting = (self.t < self.start_s - 1e-9) | (self.done & self.lands)
        if waiting.any():
            keep = (self.pos[waiting].copy(), self.psi[waiting].copy(), self.v[waiting].copy(),
                    self.bank[waiting].copy(), self.leg[waiting].copy())
        self._step()
        if waiting.any():
            self.pos[waiting], self.psi[waiting], self.v[waiting], self.bank[waiting], self.leg[waiting] = keep
            self.z[waiting] = np.where(self.done[waiting], 0.0, self.alt[waiting, 0])
            self.done = self.leg >= self.count
        self.done_at = np.where(self.done & np.isnan(self.done_at), self.t, self.done_at)

    def _step(self) -> None:
        p = self.p
        dt = p.dt_s
        ar = np.arange(self.n)
        leg = np.minimum(self.leg, self.count - 1)
        a = self.wp[ar, leg - 1]
        b = self.wp[ar, leg]
        v_cmd = self.spd[ar, leg - 1] * self.leg_tas[ar, leg] * self.speed_factor + self.speed_offset
        if p.turn_speed_loss:
            v_cmd = v_cmd * (1.0 - p.turn_speed_loss * (1.0 / np.cos(self.bank) - 1.0))
        # airspeed: first-order lag
        self.v += (v_cmd - self.v) * (1.0 - math.exp(-dt / p.speed_time_constant_s))
        wind = self.wind
        vel = self.v[:, None] * np.column_stack([np.cos(self.psi), np.sin(self.psi)]) + wind
        gs = np.hypot(vel[:, 0], vel[:, 1])
        # L1 guidance on the leg a -> b
        ab = b - a
        lab = np.maximum(np.hypot(ab[:, 0], ab[:, 1]), 1e-9)
        u = ab / lab[:, None]
        rel = self.pos - a
        along = (rel * u).sum(1)
        frac = np.clip(along / lab, 0.0, 1.0)
        self.z = self.alt[ar, leg - 1] + (self.alt[ar, leg] - self.alt[ar, leg - 1]) * frac
        xtrack = rel[:, 0] * u[:, 1] - rel[:, 1] * u[:, 0]  # > 0: right of the leg
        l1 = p.l1_damping * p.l1_period_s * gs / math.pi
        ahead = np.sqrt(np.maximum(l1**2 - xtrack**2, 0.0))
        target = a + u * (along + ahead)[:, None]
        # far off the leg: head for the closest point of it
        far = np.abs(xtrack) >= l1
        target[far] = (a + u * along[:, None])[far]
        los = target - self.pos
        eta = np.arctan2(los[:, 1], los[:, 0]) - np.arctan2(vel[:, 1], vel[:, 0])
        eta = (eta + np.pi) % (2 * np.pi) - np.pi
        eta = np.clip(eta, -np.pi / 2, np.pi / 2)
        k_l1 = 4.0 * p.l1_damping**2
        a_lat = k_l1 * gs**2 * np.sin(eta) / np.maximum(l1, 1e-6)
        bank_d = np.clip(np.arctan(a_lat / G), -self.max_bank, self.max_bank)
        rate = np.clip((bank_d - self.bank) / p.roll_time_constant_s, -self.roll_rate, self.roll_rate)
        self.bank = np.clip(self.bank + rate * dt, -self.max_bank, self.max_bank)
        # coordinated turn, then move
        self.psi = self.psi + G * np.tan(self.bank) / np.maximum(self.v, 1.0) * dt
        vh = self.v * self.cos_slope[ar, leg]
        vel = vh[:, None] * np.column_stack([np.cos(self.psi), np.sin(self.psi)]) + wind
        self.pos = self.pos + vel * dt
        self.t += dt
        # waypoint acceptance: radius scaled with the turn angle, or past the line through the waypoint
        rel_b = self.pos - b
        dist_b = np.hypot(rel_b[:, 0], rel_b[:, 1])
        p2 = self.p2[ar, leg]
        radius = np.where(p2 > 0, p2, np.minimum(p.wp_radius_m, l1) * self.turn_scale[ar, leg])
        passed = (rel_b * u).sum(1) >= 0.0
        reached = ((dist_b <= radius) | passed) & ~self.done
        self.leg = np.where(reached, self.leg + 1, self.leg)
        self.done = self.leg >= self.count
