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


def free_udp_port() -> int:
    """A UDP port free now, and never one this process handed out before: the kernel can give the same
    ephemeral port to two binds in a row once the first is closed (seen: two practice vehicles of one fleet
    on one port, and `start` reading the other's mission)."""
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
        proc = subprocess.Popen([sys.executable, *(c.format(out=out) for c in cmd)], cwd=ROOT, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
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
