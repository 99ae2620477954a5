"""Shared helpers for the tests that talk real MAVLink over loopback."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from . import lanes
from .harness import set_session_niceness

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = sorted((ROOT / "missions").glob("*.geojson"))


_handed_out: set[int] = set()
# The ports free_udp_port hands out: below the kernel's ephemeral ports (32768-60999 on Linux), which any
# socket that sends without binding gets (a lane's or a flight day's udpout link could otherwise take a
# port between a test picking it and binding it: seen once, a params test's fake vehicle never reached),
# and above the SITL instances' fixed ports; one slice of them per process of the suite (PORT_SLICE_ENV,
# set by lanes.py and for the flight days), so that processes running side by side never pick the same.
PORT_RANGE = (20000, 32000)
PORT_SLICES = 8
PORT_SLICE_ENV = "GCS_TESTS_PORT_SLICE"
PORT_SLICE = {"days": {"arduplane": 3, "px4": 4}}  # the main process 0; lanes.py numbers its lanes 1, 2, ...


def _port_slice() -> list[int]:
    """This process's slice of PORT_RANGE, from an offset of its own (a helper process a test starts, such as
    px4_fly_process, inherits its parent's slice: the two scan it from different places)."""
    k = int(os.environ.get(PORT_SLICE_ENV, "0") or 0) % PORT_SLICES
    width = (PORT_RANGE[1] - PORT_RANGE[0]) // PORT_SLICES
    ports = list(range(PORT_RANGE[0] + k * width, PORT_RANGE[0] + (k + 1) * width))
    at = (os.getpid() * 97) % width
    return ports[at:] + ports[:at]


def free_udp_port() -> int:
    """A UDP port free now, from this process's slice of PORT_RANGE (_port_slice), and never one this
    process handed out before (the kernel gives the same port to two binds in a row once the first is closed: seen, two
    practice vehicles of one fleet on one port, and `start` reading the other's mission). Should the
    slice run out, an ephemeral port from the kernel."""
    for port in _port_slice():
        if port in _handed_out:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        _handed_out.add(port)
        return port
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in _handed_out:
            _handed_out.add(port)
            return port


def pytest_collection_modifyitems(config, items):
    """Every test here talks to a real autopilot (or waits on real time with one): marked ``sitl``."""
    here = Path(__file__).resolve().parent
    for item in items:
        if here in Path(str(item.path)).resolve().parents:
            item.add_marker(pytest.mark.sitl)


# Whole flight days (take-off to landing, minutes of real time) run beside the rest of the suite: started in
# processes of their own as soon as the tests are collected, their results read by the tests that asked for
# them (sitl_tests/test_runway_day.py). Each job: (test file, environment variable it needs, command).
BACKGROUND_DAYS = {
    "arduplane": ("test_runway_day.py", "ARDUPILOT_SITL",
                  ["-m", "sitl_tests.runway_day", str(ROOT / "missions" / "sitl4-runway.geojson"), "{out}",
                   "--speedup", "1", "--first-instance", "24", "--wind", "200", "2", "--priority", "5"]),
    # PX4's SIH in lockstep takes 0.15 of a core per instance at speed 1 and 0.56 at speed 5 (measured): at 5 the
    # three took 1.7 cores beside the ArduPlane day and the suite, and the suite's first minutes starved both days
    # (an upload timing out after 300 s, ArduPlane's clocks 16 s behind); at 1 its 14 minutes end before the
    # ArduPlane day's 16
    "px4": ("test_runway_day.py", "PX4_SITL", ["-m", "sitl_tests.px4_runway_day", "{out}", "--speedup", "1",
                                               "--first-instance", "8", "--priority", "5"]),
}
_days: dict[str, tuple[subprocess.Popen, Path]] = {}
DAYS_AHEAD_BY = 4  # niceness the rest of the suite runs at once the days are started


def pytest_collection_finish(session):
    lanes.divide(session, session.items)
    lanes.start_collected()  # before this process yields to the days below: a light lane stays ahead of tests/
    files = {Path(str(item.path)).name for item in session.items}
    for name, (test_file, env, cmd) in BACKGROUND_DAYS.items():
        if test_file not in files or not os.environ.get(env):
            continue
        out = Path(tempfile.mkdtemp(prefix=f"gcs-day-{name}-"))
        log = open(out / "log.txt", "w")  # noqa: SIM115 - closed with the process (pytest_sessionfinish)
        env = dict(os.environ, **{PORT_SLICE_ENV: str(PORT_SLICE["days"][name])})
        proc = subprocess.Popen([sys.executable, *(c.format(out=out) for c in cmd)], cwd=ROOT, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True, env=env)
        _days[name] = (proc, out)
    if _days:
        # the days fly in real (or sped-up) time on this machine's two cores beside the whole suite: this process
        # and everything it starts from now on yields to them, so that a busy stretch of the suite (numba's first
        # compile, a fleet of MAVSDK servers) cannot starve a day's `fly` or its measuring harness for seconds
        os.nice(DAYS_AHEAD_BY)
        # under autogroup scheduling that nice acts only inside this session, and each day is a session of its
        # own (its autopilots in it, started in process groups): the session as a whole yields too, or a day
        # gets no more than an equal share beside the suite's busy stretches (seen: a day's fly without
        # telemetry for 8 s, PX4's mission download timing out, in the suite's first minutes)
        set_session_niceness(DAYS_AHEAD_BY)


def background_day(name: str):
    """(process, output directory) of a day started at collection, or None when it was not started."""
    return _days.get(name)


def pytest_runtest_setup(item):
    lanes.start_before(item)


def pytest_runtest_logreport(report):
    lanes.record(report)


def pytest_terminal_summary(terminalreporter):
    lanes.summary(terminalreporter)


def pytest_sessionfinish(session, exitstatus):
    lanes.stop_all()
    for proc, _ in _days.values():
        lanes.stop_group(proc, 20.0)
