"""Lanes: groups of sitl_tests files run by pytest processes of their own, beside the rest of the suite.

Most SITL tests wait on real time (an autopilot flying, a lossy link retrying): run one after another they
leave this machine's two cores idle most of the time (86 % of a half minute sampled in the middle of them),
and they are most of the suite's time. So the files of each lane (LANES) are run by a child pytest, started
when the tests are collected or when the first sitl_tests test of this session is reached, while this
process runs the others; each test of a lane is reported here under its own name, with the
outcome, failure text or skip reason the child recorded for it (``LaneItem``), once that test is done there.

A lane is only used when this session runs other tests beside it and ``GCS_TESTS_IN_LANES`` is not ``0``
(``GCS_TESTS_IN_LANES=0``: every test in this process, one after another);
a lane's child never starts lanes of its own. The lanes' files use SITL instance numbers no other file
running at the same time uses (ArduPlane 0-5 and 10-13 in "uploads", PX4 6 in "light"; see each file).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HERE = Path(__file__).resolve().parent

# Two lanes beside this process, chosen by the processor they take (machine-wide busy cores sampled while each
# file ran alone, one after another: PX4's flights 1.5-1.8, the ArduPlane flights at 5-10x 1.1-2.0, the lossy
# uploads 0.15-0.5): running the flights side by side starves them (seen: PX4's parameters and heartbeats timing
# out, load average 40), so they stay here, one after another, and only the light files go to lanes.
# "light" starts as soon as the tests are collected and runs beside the processor-bound tests/ (it is ahead
# of them in this session, 0.2 of a core); "uploads" starts at the first sitl_tests test. Their files'
# seconds run one after another: light 342, uploads 432, what stays here 974.
LANES = {
    "light": ("collected", ("test_transport.py", "test_px4_fence.py")),
    "uploads": ("sitl", ("test_ardupilot.py", "test_one_port.py")),
}
# the main process's files that take most of the processor (PX4's flights at 3-5x, 1.5-1.8 cores), and the
# paired study whose 20x practice fleet must not be starved (beside the lanes and the flight days, one pair's
# arrivals differed by 0.129 s against 0.044 s on a quiet machine): run after the lane tests, which wait for
# their lanes to end, so that no lane runs beside them
LAST = ("test_assess_paired.py", "test_px4_flight.py", "test_px4_fly.py")
IN_LANE_ENV = "GCS_TESTS_LANE"  # set in a lane's child: the name of its lane
RESULTS_ENV = "GCS_TESTS_LANE_RESULTS"  # set in a lane's child: where it writes its tests' reports
SWITCH_ENV = "GCS_TESTS_IN_LANES"  # "0": every test in this process, one after another
LANE_TIMEOUT_S = 2400.0  # a lane that has not finished after this is stopped and its remaining tests fail


def stop_group(proc: subprocess.Popen, wait_s: float) -> None:
    """SIGTERM to the process group a process leads, SIGKILL after ``wait_s`` if it is still there."""
    import signal

    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=wait_s)
    except ProcessLookupError:
        pass
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def lane_of(path: Path) -> str | None:
    if path.parent != HERE:
        return None
    return next((name for name, (_, files) in LANES.items() if path.name in files), None)


@dataclass
class Lane:
    name: str
    nodeids: list[str]
    out: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="gcs-lane-")))
    proc: subprocess.Popen | None = None
    started: float = 0.0
    ended: float | None = None
    reports: dict[str, list[dict]] = field(default_factory=dict)
    _read: int = 0

    @property
    def results(self) -> Path:
        return self.out / "reports.jsonl"

    @property
    def log(self) -> Path:
        return self.out / "log.txt"

    def start(self) -> None:
        env = dict(os.environ, **{IN_LANE_ENV: self.name, RESULTS_ENV: str(self.results)})
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q",
                                          "-o", "addopts=", "--durations=8", *self.nodeids], cwd=ROOT, env=env,
                                         stdout=log, stderr=subprocess.STDOUT, process_group=0)
        self.started = time.monotonic()

    def _poll(self) -> None:
        if self.results.exists():
            with open(self.results) as f:
                f.seek(self._read)
                while (line := f.readline()).endswith("\n"):
                    self._read = f.tell()
                    rep = json.loads(line)
                    self.reports.setdefault(rep["nodeid"], []).append(rep)
        if self.ended is None and self.proc is not None and self.proc.poll() is not None:
            self.ended = time.monotonic()

    def wait_for(self, nodeid: str) -> list[dict] | None:
        """The reports of one test once its teardown is reported; None if the lane ended without them."""
        while True:
            self._poll()
            reps = self.reports.get(nodeid, [])
            if any(r["when"] == "teardown" for r in reps):
                return reps
            if self.ended is not None:
                self._poll()  # anything written just before the end
                reps = self.reports.get(nodeid, [])
                return reps if any(r["when"] == "teardown" for r in reps) else None
            if time.monotonic() - self.started > LANE_TIMEOUT_S:
                self.stop()
                continue
            time.sleep(0.2)

    def stop(self) -> None:
        if self.proc is not None:
            stop_group(self.proc, 30.0)
        if self.ended is None:
            self.ended = time.monotonic()

    def log_tail(self, n: int = 3000) -> str:
        return self.log.read_text(errors="replace")[-n:] if self.log.exists() else "(no log)"


class LaneItem(pytest.Item):
    """A test run by a lane's child: its outcome here is the one the child reported for it."""

    def __init__(self, *, lane: Lane, original: pytest.Item, **kw) -> None:
        super().__init__(**kw)
        self.lane = lane
        self.original_location = original.location
        self.own_markers.extend(original.own_markers)  # the module's and class's come with the same parent

    def runtest(self) -> None:
        reps = self.lane.wait_for(self.nodeid)
        if reps is None:
            raise LaneFailure(f"lane {self.lane.name!r} ended (exit {self.lane.proc.poll()}) without running "
                              f"{self.nodeid}; its log ({self.lane.log}) ends:\n{self.lane.log_tail()}")
        failed = [r for r in reps if r["outcome"] == "failed"]
        if failed:
            raise LaneFailure("\n\n".join(f"[{r['when']}, in lane {self.lane.name!r}]\n{r['longrepr']}"
                                          for r in failed))
        skipped = [r for r in reps if r["outcome"] == "skipped"]
        if skipped:  # reported at the test's own place, with the child's reason
            reason = skipped[0]["longrepr"].removeprefix("Skipped: ")
            raise pytest.skip.Exception(reason, _use_item_location=True)

    def repr_failure(self, excinfo):
        if isinstance(excinfo.value, LaneFailure):
            return str(excinfo.value)
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.original_location


class LaneFailure(Exception):
    pass


_lanes: dict[str, Lane] = {}


def divide(session, items: list) -> None:
    """Replace the items of each lane's files by LaneItems (moved to the end, before the LAST files'), when lanes
    are in use here."""
    if os.environ.get(IN_LANE_ENV) or os.environ.get(SWITCH_ENV, "1") == "0" or session.config.option.collectonly:
        return
    by_lane: dict[str, list] = {}
    for it in items:
        name = lane_of(Path(str(it.path)).resolve())
        if name is not None:
            by_lane.setdefault(name, []).append(it)
    moved = {id(it) for its in by_lane.values() for it in its}
    if not by_lane or len(moved) == len(items):
        return  # nothing would run beside a lane
    last = [it for it in items if id(it) not in moved and Path(str(it.path)).resolve().parent == HERE
            and Path(str(it.path)).name in LAST]
    moved |= {id(it) for it in last}
    rest = [it for it in items if id(it) not in moved]
    tail = []
    for name, its in by_lane.items():
        lane = _lanes[name] = Lane(name, [it.nodeid for it in its])
        for it in its:
            tail.append(LaneItem.from_parent(it.parent, name=it.name, lane=lane, original=it))
    items[:] = rest + tail + last


def start_collected() -> None:
    """Start the lanes that run from the collection on (LANES: "collected")."""
    for name, lane in _lanes.items():
        if LANES[name][0] == "collected" and lane.proc is None:
            lane.start()


def start_before(item) -> None:
    """Start every lane that has not started yet, once the first sitl_tests test (or lane test) is reached."""
    if not _lanes or all(lane.proc is not None for lane in _lanes.values()):
        return
    if isinstance(item, LaneItem) or HERE in Path(str(item.path)).resolve().parents:
        for lane in _lanes.values():
            if lane.proc is None:
                lane.start()


def stop_all() -> None:
    """At the session's end: each lane given a minute to finish on its own (its last teardown is reported before
    its session ends), then stopped."""
    for lane in _lanes.values():
        if lane.proc is not None:
            try:
                lane.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                pass
        lane.stop()


def summary(terminalreporter) -> None:
    for lane in _lanes.values():
        if lane.proc is None:
            continue
        ran = re.findall(r" in ([\d.]+)s\b", lane.log_tail(400))  # the child's own last line
        took = f"{float(ran[-1]):.0f} s" if ran else "did not finish"
        terminalreporter.write_line(f"lane {lane.name}: {len(lane.nodeids)} tests in a pytest of their own, "
                                    f"{took}, exit {lane.proc.poll()}, log {lane.log}")


def record(report) -> None:
    """In a lane's child: every test's setup, call and teardown report, one JSON line each, as they come."""
    path = os.environ.get(RESULTS_ENV)
    if not path:
        return
    if report.outcome == "skipped" and isinstance(report.longrepr, tuple):
        text = report.longrepr[2]
    else:
        text = str(report.longrepr) if report.longrepr else ""
    line = json.dumps({"nodeid": report.nodeid, "when": report.when, "outcome": report.outcome, "longrepr": text,
                       "duration": report.duration})
    with open(path, "a") as f:
        f.write(line + "\n")
