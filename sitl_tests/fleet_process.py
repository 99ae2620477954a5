"""A simulated fleet (:class:`gcs_planner.sim.live.LiveFleet`) in a process of its own.

In the test process the fleet shared one interpreter lock with `fly`, pytest and whatever earlier
tests had left running there: its simulated clock stalled (seconds of flight at 20x) and its COMMAND_ACKs
came past fly's timeout (CI, 2026-12-17). Here the aircraft fly on their own interpreter; the test talks
to the child over a pipe:

- the child prints ``ready`` once every endpoint listens, then ``t0 UNIX`` when every vehicle has been
  started (the host time at simulated time 0);
- the parent writes ``go UNIX`` (with ``hold``: when to begin the flight, see LiveFleet), ``drop
  VEHICLE`` to silence that vehicle's link, ``reboot VEHICLE`` to reboot it (LiveFleet.reboot), and closes
  stdin to stop the fleet.

Run as ``python -m sitl_tests.fleet_process CONFIG_JSON``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

from .conftest import ROOT


class FleetProcess:
    """Start with the LiveFleet's arguments (wind as (from_deg, speed_mps)); use as a context manager."""

    def __init__(self, scenario: Path, ports: dict[str, int], sysids: dict[str, int], time_factor: float,
                 wind: tuple[float, float] = (0.0, 0.0), telemetry_hz: float = 50.0, duration_s: float = 600.0,
                 airspeed_limits: tuple[float, float] | None = None, faults: dict[str, set] | None = None,
                 hold: bool = False, shared_port: int | None = None) -> None:
        """``shared_port``: every vehicle also behind that one UDP port (mavlink/router.py, as
        `practice --shared-port` puts them)."""
        cfg = {"hold": hold, "shared_port": shared_port,
               "scenario": str(scenario), "ports": ports, "sysids": sysids, "time_factor": time_factor,
               "wind": list(wind), "telemetry_hz": telemetry_hz, "duration_s": duration_s,
               "airspeed_limits": list(airspeed_limits) if airspeed_limits else None,
               "faults": {v: sorted(f) for v, f in (faults or {}).items()}}
        self.proc = subprocess.Popen([sys.executable, "-m", "sitl_tests.fleet_process", json.dumps(cfg)], cwd=ROOT,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        self.t0_unix: float | None = None
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if not self._ready.wait(60.0):
            self.stop()
            raise RuntimeError("the simulated fleet's process did not get ready within 60 s")

    def _read(self) -> None:
        for line in self.proc.stdout:
            word, _, rest = line.strip().partition(" ")
            if word == "ready":
                self._ready.set()
            elif word == "t0":
                self.t0_unix = float(rest)

    def wait_t0(self, timeout_s: float = 30.0) -> float:
        end = time.monotonic() + timeout_s
        while self.t0_unix is None:
            if time.monotonic() > end or self.proc.poll() is not None:
                raise RuntimeError("the simulated fleet never started flying (not every vehicle was started)")
            time.sleep(0.005)
        return self.t0_unix

    def drop(self, vid: str) -> None:
        self._say(f"drop {vid}")

    def reboot(self, vid: str) -> None:
        self._say(f"reboot {vid}")

    def go(self, unix_s: float) -> None:
        self._say(f"go {unix_s:.6f}")

    def _say(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def stop(self) -> None:
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=15)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()

    def __enter__(self) -> FleetProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _child(cfg: dict) -> None:
    from gcs_planner.scenario import load_scenario
    from gcs_planner.sim import AutopilotParams
    from gcs_planner.sim.live import LiveFleet
    from gcs_planner.wind import Wind, local_wind_vector

    sc = load_scenario(cfg["scenario"])
    params = AutopilotParams(wind_mps=tuple(local_wind_vector(Wind(*cfg["wind"]), sc.frame)))
    limits = tuple(cfg["airspeed_limits"]) if cfg["airspeed_limits"] else None
    fleet = LiveFleet(sc, cfg["ports"], cfg["sysids"], time_factor=cfg["time_factor"], params=params,
                      telemetry_hz=cfg["telemetry_hz"], duration_s=cfg["duration_s"], airspeed_limits=limits,
                      faults={v: set(f) for v, f in cfg["faults"].items()}, hold=cfg["hold"]).start()
    router = None
    if cfg.get("shared_port"):
        from gcs_planner.mavlink.router import UdpRouter

        router = UdpRouter(cfg["shared_port"], list(cfg["ports"].values())).start()

    def report_t0() -> None:
        while fleet.t0_unix is None:
            time.sleep(0.002)
        print(f"t0 {fleet.t0_unix:.6f}", flush=True)

    threading.Thread(target=report_t0, daemon=True).start()
    print("ready", flush=True)
    try:
        for line in sys.stdin:
            word, _, arg = line.strip().partition(" ")
            if word == "drop":
                fleet.endpoints[arg].stop()
            elif word == "go":
                fleet.go(float(arg))
            elif word == "reboot":
                fleet.reboot(arg)
    finally:
        fleet.stop()
        if router is not None:
            router.stop()


if __name__ == "__main__":
    _child(json.loads(sys.argv[1]))
