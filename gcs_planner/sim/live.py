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


class LiveFleet:
    def __init__(self, sc: Scenario, ports: dict[str, int], sysids: dict[str, int], time_factor: float = 40.0,
                 params: AutopilotParams | None = None, telemetry_hz: float = 50.0, duration_s: float = 600.0) -> None:
        self.sc = sc
        self.factor = time_factor
        self.params = params or AutopilotParams()
        self.duration = duration_s
        self.sim = None
        self.vids: list[str] = []
        self.sim_t = 0.0
        self.lock = threading.Lock()
        self.endpoints = {
            vid: VehicleEndpoint(f"udpin:127.0.0.1:{ports[vid]}", sysids[vid], position=self._pos_fn(vid),
                                 telemetry_hz=telemetry_hz, time_fn=lambda: self.sim_t, armed=True)
            for vid in ports}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _pos_fn(self, vid: str):
        def pos():
            with self.lock:
                if self.sim is None:
                    v = self.sc.vehicle(vid)
                    return v.lat_deg, v.lon_deg, v.altitude_m, v.heading_deg
                i = self.vids.index(vid)
                x, y = self.sim.pos[i]
                psi = self.sim.psi[i]
            lon, lat = self.sc.frame.to_lonlat(x, y)
            hdg = float(self.sc.frame.angle_to_heading(x, y, psi))
            return float(lat), float(lon), self.sc.vehicle(vid).altitude_m, hdg
        return pos

    def start(self) -> LiveFleet:
        for ep in self.endpoints.values():
            ep.start()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for ep in self.endpoints.values():
            ep.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            if all(ep.server.started for ep in self.endpoints.values()):
                break
            time.sleep(0.01)
        else:
            return
        missions = {vid: ep.server.mission for vid, ep in self.endpoints.items()}
        with self.lock:
            self.sim, self.vids, _, _ = fleet_sim_for(self.sc, missions, self.params)
        t0 = time.monotonic()
        dt = self.params.dt_s
        while not self._stop.is_set() and self.sim_t < self.duration:
            target = (time.monotonic() - t0) * self.factor
            with self.lock:
                while self.sim_t < target:
                    self.sim.step()
                    self.sim_t += dt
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
