"""ArduPlane SITL instances for tests and benchmarks: started in their own temporary directories,
booted, waited for, and stopped by PID.

The binary comes from ``ARDUPILOT_SITL`` (its defaults file from ``ARDUPILOT_SITL_PARM`` or
``plane.parm`` next to the binary); ``.ci/run`` sets both. Instance N listens on TCP
127.0.0.1:5760+10N (SERIAL0), 5762+10N (SERIAL1) and 5763+10N (SERIAL2). SITL only boots once a
client is connected to SERIAL0: :meth:`ArduPlane.boot` holds that connection (a monitor thread
reads it) so the tests talk to the vehicle on SERIAL1/2 like a second ground station would.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import pytest

SITL_ENV = "ARDUPILOT_SITL"
PARM_ENV = "ARDUPILOT_SITL_PARM"
SKIP_REASON = (f"ArduPilot SITL not configured: set {SITL_ENV} to an arduplane SITL binary (and optionally "
               f"{PARM_ENV} to its defaults file; default: plane.parm next to the binary). .ci/run does this "
               "when ../shared/sitl exists.")


def sitl_binary() -> str | None:
    b = os.environ.get(SITL_ENV)
    return b if b and Path(b).is_file() else None


def sitl_parm() -> str | None:
    p = os.environ.get(PARM_ENV)
    if p:
        return p
    b = sitl_binary()
    if b and (Path(b).parent / "plane.parm").is_file():
        return str(Path(b).parent / "plane.parm")
    return None


requires_sitl = pytest.mark.skipif(sitl_binary() is None, reason=SKIP_REASON)


def _listening(port: int) -> bool:
    """Is something listening on 127.0.0.1:port (read from /proc, without connecting)?"""
    want = f"0100007F:{port:04X}"
    for table in ("/proc/net/tcp",):
        try:
            for line in Path(table).read_text().splitlines()[1:]:
                parts = line.split()
                if parts[1] == want and parts[3] == "0A":
                    return True
        except OSError:
            return False
    return False


class ArduPlane:
    """One ArduPlane SITL process (instance ``instance``) in its own working directory."""

    def __init__(self, instance: int, home: tuple[float, float, float, float], sysid: int = 1,
                 speedup: float = 1.0, params: dict[str, float] | None = None, serial1: str | None = None) -> None:
        """``serial1``: SITL's SERIAL1 device instead of its TCP port, e.g. ``udpclient:127.0.0.1:P``: the
        instance then sends to the ground station's UDP port P (several instances: a fleet on one port)."""
        binary = sitl_binary()
        if binary is None:
            raise RuntimeError(SKIP_REASON)
        self.instance = instance
        self.sysid = sysid
        self.home = home
        self.speedup = speedup
        self.workdir = Path(tempfile.mkdtemp(prefix=f"arduplane{instance}-"))
        defaults = [p for p in (sitl_parm(),) if p]
        extra = dict(params or {})
        (self.workdir / "extra.parm").write_text("".join(f"{k} {v}\n" for k, v in extra.items()))
        defaults.append(str(self.workdir / "extra.parm"))
        lat, lon, alt, hdg = home
        self.cmd = [binary, "--model", "plane", "--speedup", f"{speedup:g}", "-I", str(instance), "-w",
                    "--sysid", str(sysid), "--defaults", ",".join(defaults), "--home", f"{lat},{lon},{alt},{hdg}"]
        if serial1:
            self.cmd += ["--serial1", serial1]
        self.proc: subprocess.Popen | None = None
        self.monitor = None
        self.statustext: list[str] = []
        self.last_hb = None
        self.last_gps = None
        self.positions: list | None = None  # GLOBAL_POSITION_INT on SERIAL0, once record_positions() is called
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ports
    def port(self, serial: int = 0) -> int:
        return 5760 + 10 * self.instance + {0: 0, 1: 2, 2: 3}[serial]

    def url(self, serial: int = 1) -> str:
        return f"tcp:127.0.0.1:{self.port(serial)}"

    def start(self, wait_listen_s: float = 20.0) -> ArduPlane:
        # before starting: is the port free? (checked after the start, it would see the new instance itself)
        free_by = time.monotonic() + 10.0  # a stopped instance's sockets can take a moment to go
        while _listening(self.port(0)):
            if time.monotonic() > free_by:
                self.stop()
                raise RuntimeError(f"port {self.port(0)} is taken (another SITL instance {self.instance} running?)")
            time.sleep(0.2)
        log = open(self.workdir / "sitl.log", "wb")  # noqa: SIM115 - closed with the process
        self.proc = subprocess.Popen(self.cmd, cwd=self.workdir, stdout=log, stderr=subprocess.STDOUT,
                                     process_group=0)
        end = time.monotonic() + wait_listen_s
        while not _listening(self.port(0)):
            if self.proc.poll() is not None:
                tail = (self.workdir / "sitl.log").read_text(errors="replace")[-800:]
                self.stop()
                raise RuntimeError(f"SITL instance {self.instance} exited with {self.proc.returncode}: {tail}")
            if time.monotonic() > end:
                self.stop()
                raise RuntimeError(f"SITL instance {self.instance} does not listen on {self.port(0)}")
            time.sleep(0.05)
        return self

    def boot(self) -> ArduPlane:
        """Connect to SERIAL0 (which lets SITL boot) and keep reading it in a thread."""
        from pymavlink import mavutil

        self.monitor = mavutil.mavlink_connection(self.url(0), source_system=250, source_component=190,
                                                  dialect="ardupilotmega", autoreconnect=False)
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        return self

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.monitor.recv_match(blocking=True, timeout=0.2)
            except Exception:  # noqa: BLE001 - the process went away
                return
            if m is None:
                continue
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcSystem() == self.sysid:
                self.last_hb = m
            elif t == "STATUSTEXT":
                self.statustext.append(str(m.text))
            elif t == "GPS_RAW_INT":
                self.last_gps = m
            elif t == "GLOBAL_POSITION_INT" and self.positions is not None:
                self.positions.append((m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7, m.relative_alt / 1000.0,
                                       time.time()))

    def record_positions(self, hz: float = 10.0) -> list:
        """GLOBAL_POSITION_INT on SERIAL0 at ``hz`` from now on, kept in ``positions`` as (vehicle time s, lat,
        lon, altitude above home m, host Unix time)."""
        self.positions = []
        # every other stream on this port off first: a busy host then keeps up with the port, and the fixes' host
        # times (the vehicle clock's mapping) are not those of a backlog (heartbeats and STATUSTEXT still come)
        self.monitor.mav.request_data_stream_send(self.sysid, 1, 0, 0, 0)  # MAV_DATA_STREAM_ALL, stop
        self.monitor.mav.command_long_send(self.sysid, 1, 511, 0, 33, 1e6 / hz, 0, 0, 0, 0, 0)
        return self.positions

    def wait_ready(self, timeout_s: float = 60.0, gps: bool = True) -> ArduPlane:
        """Until the heartbeat says STANDBY (mission store up) and, with ``gps``, the EKF uses GPS."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            hb_ok = self.last_hb is not None and int(self.last_hb.system_status) >= 3
            gps_ok = not gps or any("is using GPS" in t for t in self.statustext)
            if hb_ok and gps_ok:
                return self
            time.sleep(0.1)
        raise RuntimeError(f"SITL instance {self.instance} not ready after {timeout_s:g} s "
                           f"(last STATUSTEXT: {self.statustext[-3:]})")

    def mission(self, serial: int = 2) -> list:
        """The mission the vehicle holds, read through a clean link of its own (seq 0, home, dropped)."""
        from gcs_planner.mavlink.link import Link
        from gcs_planner.mavlink.protocol import MissionClient

        link = Link(self.url(serial), source_system=253)
        try:
            hb = link.heartbeat(5)
            return MissionClient(link.send, link.recv, hb.get_srcSystem(), 1).download()[1:]
        finally:
            link.close()

    def stop(self) -> None:
        self._stop.set()
        if self.monitor is not None:
            try:
                self.monitor.close()
            except Exception:  # noqa: BLE001
                pass
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
        if self._thread is not None:
            self._thread.join(timeout=2)
        shutil.rmtree(self.workdir, ignore_errors=True)


class ArduPlaneFleet:
    """Several instances started together (instance numbers ``first``..), stopped together."""

    def __init__(self, homes: list[tuple[float, float, float, float]], first: int = 0, sysid0: int = 1,
                 speedup: float = 1.0, params: dict[str, float] | None = None, serial1: str | None = None) -> None:
        self.planes = [ArduPlane(first + k, h, sysid0 + k, speedup, params, serial1) for k, h in enumerate(homes)]

    def __enter__(self) -> ArduPlaneFleet:
        try:
            for p in self.planes:
                p.start()
        except BaseException:
            self.stop()
            raise
        return self

    def boot(self, gps: bool = False, timeout_s: float = 60.0) -> ArduPlaneFleet:
        for p in self.planes:
            p.boot()
        for p in self.planes:
            p.wait_ready(timeout_s, gps=gps)
        return self

    def stop(self) -> None:
        for p in self.planes:
            p.stop()

    def __exit__(self, *exc) -> None:
        self.stop()
