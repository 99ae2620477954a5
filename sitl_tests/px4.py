"""PX4 SITL instances (the SIH fixed-wing model, airframe 10041) for tests: each in its own temporary
working directory, waited for ("Ready for takeoff!"), stopped by PID.

The binary comes from ``PX4_SITL`` (``bin/px4``; its ``etc/`` is ``../etc`` from it); ``.ci/run`` sets
it when ../shared/px4 exists. PX4's startup script runs its modules as ``px4-<module>`` commands that
are links to the one binary; a copied tree may hold them as plain files, so a directory of real
symbolic links is made for the session. Instance N has system id N + 1 and its ground-station link on
UDP 127.0.0.1:18570 + N. PX4 answers only the first address that talks to it, so every test talks to
an instance from one fixed local port (``udpout:...?local_port=P``). A stale ``px4-sock-N`` in the
system temporary directory (left by a killed instance) is removed before N starts.
"""

from __future__ import annotations

import os
import shutil
import signal
import struct
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

PX4_ENV = "PX4_SITL"
SKIP_REASON = (f"PX4 SITL not configured: set {PX4_ENV} to a PX4 SITL binary (bin/px4 with etc/ beside bin/). "
               ".ci/run does this when ../shared/px4 exists.")
READY_TEXT = "Ready for takeoff!"


def px4_binary() -> str | None:
    b = os.environ.get(PX4_ENV)
    return b if b and Path(b).is_file() else None


requires_px4 = pytest.mark.skipif(px4_binary() is None, reason=SKIP_REASON)


def _link_dir(binary: Path) -> Path:
    """A directory of px4 and px4-<module> as symbolic links to the binary (px4-alias.sh copied)."""
    d = Path(tempfile.mkdtemp(prefix="gcs-px4-bin-"))
    for f in binary.parent.iterdir():
        if f.name == "px4" or (f.name.startswith("px4-") and not f.name.endswith(".sh")):
            (d / f.name).symlink_to(binary)
        elif f.name.endswith(".sh"):
            shutil.copy(f, d / f.name)
    return d


class PX4:
    def __init__(self, instance: int, bin_dir: Path, etc_dir: Path, speedup: float = 1.0,
                 home: tuple[float, float, float] | None = None) -> None:
        self.instance = instance
        self.speedup = speedup
        self.home = home  # (lon, lat, m AMSL) where SIH starts it; None: SIH_LOC_* as shipped
        self.sysid = instance + 1
        self.bin_dir, self.etc_dir = bin_dir, etc_dir
        self.workdir = Path(tempfile.mkdtemp(prefix=f"gcs-px4-{instance}-"))
        self.proc: subprocess.Popen | None = None

    @property
    def port(self) -> int:
        return 18570 + self.instance

    def url(self, local_port: int) -> str:
        return f"udpout:127.0.0.1:{self.port}?local_port={local_port}"

    def onboard_url(self, local_port: int) -> str:
        """PX4's second (onboard/API) MAVLink instance, 127.0.0.1:14580 + N: telemetry beside the GCS link."""
        return f"udpout:127.0.0.1:{14580 + self.instance}?local_port={local_port}"

    def start(self) -> PX4:
        sock = Path(tempfile.gettempdir()) / f"px4-sock-{self.instance}"
        if sock.exists():
            sock.unlink()
        env = dict(os.environ, PX4_SIM_MODEL="sihsim_airplane", PX4_SIMULATOR="sihsim")
        if self.speedup != 1.0:  # lockstep: the vehicle's own clock (time_boot_ms) runs this much faster
            env["PX4_SIM_SPEED_FACTOR"] = f"{self.speedup:g}"
        if self.home is not None:  # px4-rc.simulator sets SIH_LOC_LAT0/LON0/H0 from these
            env.update(PX4_HOME_LON=f"{self.home[0]:.7f}", PX4_HOME_LAT=f"{self.home[1]:.7f}",
                       PX4_HOME_ALT=f"{self.home[2]:g}")
        self.log = open(self.workdir / "px4.log", "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen([str(self.bin_dir / "px4"), "-i", str(self.instance), "-d", str(self.etc_dir)],
                                     cwd=self.workdir, env=env, stdin=subprocess.DEVNULL, stdout=self.log,
                                     stderr=subprocess.STDOUT, process_group=0)
        return self

    def output(self) -> str:
        try:
            return (self.workdir / "px4.log").read_text(errors="replace")
        except OSError:
            return ""

    def wait_ready(self, timeout_s: float = 60.0) -> PX4:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if READY_TEXT in self.output():
                return self
            if self.proc.poll() is not None:
                raise RuntimeError(f"PX4 instance {self.instance} exited:\n{self.output()[-2000:]}")
            time.sleep(0.2)
        raise TimeoutError(f"PX4 instance {self.instance} not ready in {timeout_s} s:\n{self.output()[-2000:]}")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if getattr(self, "log", None):
            self.log.close()
        shutil.rmtree(self.workdir, ignore_errors=True)
        sock = Path(tempfile.gettempdir()) / f"px4-sock-{self.instance}"
        if sock.exists():
            sock.unlink()


class PX4Fleet:
    def __init__(self, n: int, first: int = 0, speedup: float = 1.0,
                 homes: list[tuple[float, float, float]] | None = None) -> None:
        """``homes``: each instance's start point (lon, lat, m AMSL); by default all start at SIH's own."""
        binary = Path(px4_binary()).resolve()
        self.bin_dir = _link_dir(binary)
        etc = binary.parent.parent / "etc"
        self.vehicles = [PX4(first + k, self.bin_dir, etc, speedup, None if homes is None else homes[k])
                         for k in range(n)]

    def __enter__(self) -> PX4Fleet:
        try:
            for v in self.vehicles:
                v.start()
            for v in self.vehicles:
                v.wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        for v in self.vehicles:
            v.stop()
        shutil.rmtree(self.bin_dir, ignore_errors=True)

    def __exit__(self, *exc) -> None:
        self.stop()


def set_int_param(url: str, sysid: int, name: str, value: int, timeout_s: float = 10.0) -> int:
    """PARAM_SET of an INT32 parameter the way PX4 encodes integers (byte-wise in the float field);
    returns the value PX4 confirms."""
    return int(set_params(url, sysid, {name: value}, timeout_s)[name])


def set_params(url: str, sysid: int, values: dict[str, int | float], timeout_s: float = 10.0) -> dict[str, float]:
    """PARAM_SET of each parameter (a Python int as INT32, byte-wise as PX4 wants it; a float as REAL32)
    over one link; returns the values PX4 confirms."""
    from pymavlink.dialects.v20 import common as mav

    from gcs_planner.mavlink.link import Link, param_value

    link = Link(url)
    out: dict[str, float] = {}
    try:
        link.heartbeat(timeout_s, sysid)
        for name, value in values.items():
            is_int = isinstance(value, int)
            raw = struct.unpack("<f", struct.pack("<i", value))[0] if is_int else float(value)
            kind = mav.MAV_PARAM_TYPE_INT32 if is_int else mav.MAV_PARAM_TYPE_REAL32
            end = time.monotonic() + timeout_s
            while name not in out and time.monotonic() < end:
                link.send(mav.MAVLink_param_set_message(sysid, 1, name.encode(), raw, kind))
                t1 = time.monotonic() + 1.0
                while time.monotonic() < t1:
                    m = link.recv(0.2)
                    if m is not None and m.get_type() == "PARAM_VALUE":
                        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
                        if pid.rstrip("\x00") == name:
                            out[name] = param_value(m, is_int)
                            break
            if name not in out:
                raise TimeoutError(f"PX4 {sysid}: no PARAM_VALUE for {name}")
        return out
    finally:
        link.close()


def get_params(url: str, sysid: int, names: list[str], timeout_s: float = 10.0) -> dict[str, float | None]:
    """The current values of float parameters (None for one PX4 does not answer)."""
    from gcs_planner.mavlink.link import Link, read_param

    link = Link(url)
    try:
        hb = link.heartbeat(timeout_s, sysid)
        return {n: read_param(link, sysid, hb.get_srcComponent(), n) for n in names}
    finally:
        link.close()


# what PX4 SITL's ground-station link streams at 50 Hz (20 Hz, 10 Hz) as started by px4-rc.mavlink
SITL_GCS_STREAMS = {"POSITION_TARGET_LOCAL_NED": 85, "LOCAL_POSITION_NED": 32, "GLOBAL_POSITION_INT": 33,
                    "ATTITUDE": 30, "ATTITUDE_QUATERNION": 31, "ATTITUDE_TARGET": 83, "SERVO_OUTPUT_RAW": 36,
                    "RC_CHANNELS": 65, "OPTICAL_FLOW_RAD": 106}


# what its onboard link (14580 + N) streams unasked, above a few Hz: at 4x about 1,600 messages a second per
# vehicle, which kept the harness's recorders (three in the test process) busy on a core that `fly` and the
# simulators needed (measured; `fly` then saw seconds without a position fix and half its ACKs late)
SITL_ONBOARD_STREAMS = {"ATTITUDE": 30, "HIGHRES_IMU": 105, "ATTITUDE_QUATERNION": 31, "LOCAL_POSITION_NED": 32,
                        "ODOMETRY": 331, "ALTITUDE": 141, "DISTANCE_SENSOR": 132, "ATTITUDE_TARGET": 83,
                        "NAV_CONTROLLER_OUTPUT": 62, "POSITION_TARGET_LOCAL_NED": 85, "ESTIMATOR_STATUS": 230,
                        "VIBRATION": 241, "SCALED_IMU": 26, "SERVO_OUTPUT_RAW": 36, "ACTUATOR_CONTROL_TARGET": 140,
                        "EXTENDED_SYS_STATE": 245, "GPS_RAW_INT": 24, "SYS_STATUS": 1, "BATTERY_STATUS": 147}


def quiet_streams(url: str, sysid: int, hz: float = 2.0) -> None:
    """Turn the SITL ground-station link's high-rate streams down to ``hz`` (on the vehicle clock).
    Sped up five times, they bring ~1,700 messages a second per vehicle; Python clients reading three
    such links on two busy cores read COMMAND_ACKs seconds late (measured: ARM and MISSION_START
    reported unacknowledged although accepted)."""
    from gcs_planner.mavlink.link import Link

    from .sitl_flight import _msg_interval

    link = Link(url)
    try:
        link.heartbeat(10, sysid)
        for mid in SITL_GCS_STREAMS.values():
            link.send(_msg_interval(sysid, mid, hz))
            time.sleep(0.02)
    finally:
        link.close()
