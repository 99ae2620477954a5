"""Simulated aircraft behind MAVLink vehicle endpoints (closed loop, faster than real time).

Each vehicle is a :class:`~gcs_planner.mavlink.vehicle.VehicleEndpoint` on its own UDP port: it
receives its mission over the mission protocol and acknowledges MAV_CMD_MISSION_START. Once every
vehicle has been started, one FleetSim flies the missions the endpoints *received* (not the
files) at ``time_factor`` x real time, and each endpoint streams GLOBAL_POSITION_INT with
time_boot_ms in simulated milliseconds since the start.
"""

from __future__ import annotations

import math
import threading
import time

from ..geodesy import GEOD
from ..mavlink.vehicle import VehicleEndpoint
from ..scenario import Scenario
from .flight import fleet_sim_for
from .model import AutopilotParams

REBOOT_SILENT_S = 1.0  # host seconds a rebooting simulated vehicle sends nothing


class LiveFleet:
    def __init__(self, sc: Scenario, ports: dict[str, int], sysids: dict[str, int], time_factor: float = 40.0,
                 params: AutopilotParams | None = None, telemetry_hz: float = 50.0, duration_s: float = 600.0,
                 airspeed_limits: tuple[float, float] | None = None, faults: dict[str, set] | None = None,
                 hold: bool = False, late_s: dict[str, float] | None = None,
                 reboot_s: dict[str, float] | None = None) -> None:
        """``params.wind_mps`` is the wind the aircraft really fly in (local frame); ``airspeed_limits``
        (EAS) are the vehicles' AIRSPEED_MIN/MAX, answered to parameter reads and enforced on
        DO_CHANGE_SPEED commands, which set the airspeed of the rest of the mission.

        ``hold``: once every vehicle has been started, wait at the missions' first position until
        ``go(unix_s)`` says when to fly; the vehicles' clocks run from ``start()`` on, as an autopilot's
        does from its boot (without it they read 0 until the flight begins, then the flight's time).

        From runways (every vehicle of the scenario has a launch): the aircraft sit disarmed on their runway
        thresholds and stream their position from the start; each takes off when it is started
        (MAV_CMD_MISSION_START; ``late_s``: that many simulated seconds later), flies the mission it received
        and stops on its touchdown point, where it disarms. Their clocks run from ``start()`` on.

        ``reboot_s``: at that simulated time the vehicle reboots as far as its ground station can tell: silent
        for REBOOT_SILENT_S, then its clock (time_boot_ms) counts again from 0; the simulated aircraft flies
        on (a real autopilot rebooting in flight would not; this rehearses the ground station's side).
        ``reboot(vid)`` does the same at once. MAV_CMD_NAV_RETURN_TO_LAUNCH switches a vehicle's reported mode to
        RTL; the simulated aircraft flies on along its mission (the mode change is what is rehearsed)."""
        self.sc = sc
        self.ground = bool(sc.vehicles) and all(v.launch is not None for v in sc.vehicles)
        self.late = dict(late_s or {})
        self.factor = time_factor
        self.params = params or AutopilotParams()
        self.duration = duration_s
        self.sim = None
        self.vids: list[str] = []
        self.sim_t = 0.0
        self.t0_unix: float | None = None
        self.hold = hold
        self._go_unix: float | None = None
        self._go = threading.Event()
        self._boot: float | None = None  # host monotonic s at start() (hold: the vehicle clocks' zero)
        self._pre_s: float | None = None  # hold: simulated seconds from start() to the flight's begin
        self.lock = threading.Lock()
        self.reboot_s = dict(reboot_s or {})
        self._reboot_at: dict[str, float] = {}  # vehicle -> simulated time its clock restarted
        self.endpoints = {
            vid: VehicleEndpoint(f"udpin:127.0.0.1:{ports[vid]}", sysids[vid], position=self._pos_fn(vid),
                                 telemetry_hz=telemetry_hz, time_fn=self._clock_of(vid), armed=not self.ground,
                                 faults=(faults or {}).get(vid), stream_before_start=self.ground)
            for vid in ports}
        for vid, ep in self.endpoints.items():
            ep.server.on_speed = self._speed_fn(vid)
            if airspeed_limits is not None:
                ep.server.params.update(AIRSPEED_MIN=float(airspeed_limits[0]), AIRSPEED_MAX=float(airspeed_limits[1]))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _pos_fn(self, vid: str):
        def pos():
            with self.lock:
                if self.sim is None:
                    v = self.sc.vehicle(vid)
                    if self.ground:
                        la = v.launch
                        return la.lat_deg, la.lon_deg, 0.0, la.heading_deg, 0.0, 0.0, 0.0
                    return v.lat_deg, v.lon_deg, v.altitude_m, v.heading_deg
                i = self.vids.index(vid)
                if self.ground and not bool(self.sim.airborne[i]):  # on its runway, or landed
                    x, y = self.sim.pos[i]
                    lon, lat = self.sc.frame.to_lonlat(x, y)
                    hdg = float(self.sc.frame.angle_to_heading(x, y, self.sim.psi[i]))
                    return float(lat), float(lon), 0.0, hdg, 0.0, 0.0, 0.0
                x, y = self.sim.pos[i]
                psi = self.sim.psi[i]
                tas = float(self.sim.v[i])
                leg = min(int(self.sim.leg[i]), int(self.sim.count[i]) - 1)
                eas = tas / float(self.sim.leg_tas[i, leg])
                z = float(self.sim.z[i])
                vh = tas * float(self.sim.cos_slope[i, leg])
            w = self.params.wind_mps
            ve, vn = vh * math.cos(psi) + w[0], vh * math.sin(psi) + w[1]
            lon, lat = self.sc.frame.to_lonlat(x, y)
            hdg = float(self.sc.frame.angle_to_heading(x, y, psi))
            return float(lat), float(lon), z, hdg, vn, ve, eas
        return pos

    def _speed_fn(self, vid: str):
        def on_speed(eas: float) -> None:
            with self.lock:
                if self.sim is None:
                    return
                i = self.vids.index(vid)
                leg = int(self.sim.leg[i])
                self.sim.spd[i, max(leg - 1, 0):] = eas  # the rest of the mission flies the commanded airspeed
        return on_speed

    def _clock(self) -> float:
        """The vehicles' clock (simulated seconds)."""
        if self.ground:
            return (time.monotonic() - self._boot) * self.factor if self._boot is not None else 0.0
        if not self.hold:
            return self.sim_t
        if self._pre_s is None:
            return (time.monotonic() - self._boot) * self.factor if self._boot is not None else 0.0
        return self._pre_s + self.sim_t

    def _clock_of(self, vid: str):
        def clock() -> float:
            return self._clock() - self._reboot_at.get(vid, 0.0)
        return clock

    def reboot(self, vid: str) -> None:
        """The vehicle reboots: silent for REBOOT_SILENT_S host seconds, its clock from 0 again."""
        ep = self.endpoints[vid]
        ep.silent_until = time.monotonic() + REBOOT_SILENT_S
        self._reboot_at[vid] = self._clock() + REBOOT_SILENT_S * self.factor

    def _reboots(self) -> None:
        todo = dict(self.reboot_s)
        while todo and not self._stop.wait(0.005):
            for vid, at in list(todo.items()):
                if self.t0_unix is not None and self.sim_t >= at:
                    self.reboot(vid)
                    del todo[vid]

    def go(self, unix_s: float) -> None:
        """hold: begin the flight at host time ``unix_s`` (at once if that has passed)."""
        self._go_unix = unix_s
        self._go.set()

    def start(self) -> LiveFleet:
        self._boot = time.monotonic()
        for ep in self.endpoints.values():
            ep.start()
        self._thread.start()
        if self.reboot_s:
            threading.Thread(target=self._reboots, daemon=True).start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for ep in self.endpoints.values():
            ep.stop()

    def _run(self) -> None:
        if self.ground:
            self._run_from_runways()
            return
        while not self._stop.is_set():
            if all(ep.server.started for ep in self.endpoints.values()):
                break
            time.sleep(0.01)
        else:
            return
        missions = {vid: ep.server.mission for vid, ep in self.endpoints.items()}
        with self.lock:
            self.sim, self.vids, _, _ = fleet_sim_for(self.sc, missions, self.params)
        if self.hold:
            while not self._go.wait(0.05):
                if self._stop.is_set():
                    return
            time.sleep(max(self._go_unix - time.time(), 0.0))
        t0 = time.monotonic()
        self.t0_unix = time.time()  # host clock at simulated time 0
        if self.hold:
            self._pre_s = (t0 - self._boot) * self.factor
        dt = self.params.dt_s
        while not self._stop.is_set() and self.sim_t < self.duration:
            target = (time.monotonic() - t0) * self.factor
            with self.lock:
                while self.sim_t < target:
                    self.sim.step()
                    self.sim_t += dt
            time.sleep(0.002)


    def _run_from_runways(self) -> None:
        """The fleet's simulation from the first start on, on the vehicles' clock (simulated seconds since
        start()); each vehicle held on its runway until it is started (plus its ``late_s``)."""
        while not self._stop.is_set() and not any(ep.server.started for ep in self.endpoints.values()):
            time.sleep(0.01)
        if self._stop.is_set():
            return
        missions = {vid: ep.server.mission for vid, ep in self.endpoints.items()}
        with self.lock:
            sim, vids, _, _ = fleet_sim_for(self.sc, missions, self.params)
            sim.start_s[:] = math.inf
            sim.t = self._clock()
            self.sim, self.vids = sim, vids
        self.t0_unix = time.time() - self._clock() / self.factor  # host clock at the vehicles' clock 0
        while not self._stop.is_set() and self.sim.t < self.duration:
            target = self._clock()
            with self.lock:
                for i, vid in enumerate(self.vids):
                    ep = self.endpoints[vid]
                    if ep.server.started and math.isinf(self.sim.start_s[i]):
                        self.sim.start_s[i] = self.sim.t + self.late.get(vid, 0.0)
                    if self.sim.done[i] and self.sim.lands[i]:
                        ep.server.armed = False  # touched down: disarmed, as an autopilot does after a landing
                while self.sim.t < target:
                    self.sim.step()
                self.sim_t = self.sim.t
            time.sleep(0.002)


def crossing_time(samples: list[tuple[float, float, float]], target_lonlat: tuple[float, float],
                  heading_deg: float, max_lateral_m: float = 1000.0) -> float | None:
    """Time (s) the telemetry track (t, lat, lon) crosses the line through the target perpendicular to
    ``heading_deg``, interpolated between samples; None if it never does within ``max_lateral_m`` of the
    target."""
    prev = None
    for t, lat, lon in samples:
        az, _, d = GEOD.inv(target_lonlat[0], target_lonlat[1], lon, lat)
        along = d * math.cos(math.radians(az - heading_deg))
        lateral = abs(d * math.sin(math.radians(az - heading_deg)))
        if prev is not None and prev[1] < 0 <= along and lateral < max_lateral_m:
            f = -prev[1] / (along - prev[1])
            return prev[0] + f * (t - prev[0])
        prev = (t, along)
    return None
