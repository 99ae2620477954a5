"""map.png and timeline.png drawn beside the planning, in a forked process.

Drawing the two pictures (raster.py) takes 0.1-0.2 s of processor time on fig6, more on a large
fleet's map. `gcs-planner plan` therefore forks a painter once the scenario is read, before it plans:
while the parent plans on the other core, the painter lays out the map and draws everything on it that
the scenario alone decides (plot.prepare_map) and sets up the timeline's canvas.
Once the files are about to be written, the parent sends what the pictures show of the plan (a Sketch:
nothing the painter would have to import the planning's modules for) and writes the mission files
while the painter adds the paths to the prepared map and a second fork of it draws the timeline. The
parent waits for both before anything is checked, listed in the manifest or moved in.

If the painter is not there or fails in any way (no fork on this platform, one core, a crash), the
parent draws the pictures itself, so the output is the same and a real drawing error is raised in
the parent with its own traceback.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import traceback
from pathlib import Path

NICE = 10  # the painter's priority below the planning's (see _serve)
ENV_SWITCH = "GCS_PLANNER_PAINTER"  # "0": always draw in the planning process (the baseline bench_cli compares)


def usable() -> bool:
    """Forking is safe and worth it (forked.usable: Linux, two cores or more, no other thread in this
    process), and not switched off by GCS_PLANNER_PAINTER=0."""
    from . import forked

    return forked.usable() and os.environ.get(ENV_SWITCH, "1") != "0"


@dataclasses.dataclass(frozen=True, slots=True)
class VehicleSketch:
    """What the pictures show of a coordinate.VehiclePlan."""

    vehicle_id: str
    target_id: str
    critical: bool
    arrival_time_s: float  # the timed flight's (release to target), as VehiclePlan's
    trajectory: object  # trajectory.Trajectory
    release_time_s: float = 0.0  # mission clock of the release (from a runway; else 0)


@dataclasses.dataclass(frozen=True, slots=True)
class Sketch:
    """What the pictures show of a coordinate.FleetPlan (plot.py draws either): sent to the painter in its
    place, so that the painter never imports the planning's modules (scipy and all) to unpickle it."""

    scenario: object  # None on the way to a painter that holds the plan's own scenario
    arrival: str
    mission_time_s: float
    min_separation_m: float
    vehicles: tuple[VehicleSketch, ...]

    @classmethod
    def of(cls, plan, scenario=True) -> Sketch:
        return cls(scenario=plan.scenario if scenario else None, arrival=plan.arrival,
                   mission_time_s=plan.mission_time_s, min_separation_m=plan.min_separation_m,
                   vehicles=tuple(VehicleSketch(v.vehicle_id, v.target_id, v.critical, v.arrival_time_s,
                                                v.trajectory, v.release_time_s) for v in plan.vehicles))


class Painter:
    """A forked process that will draw map.png and timeline.png; use as a context manager.

    ``scenario``: the scenario that will be planned; its part of the map is prepared before the plan
    comes (a plan of another scenario object is drawn from scratch). ``draw(plan, directory)`` hands it
    the plan; ``wait()`` returns True once both files are written, False when the painter failed (the
    caller then draws them itself). Leaving the context without ``wait()`` ends the painter (it exits
    as soon as it sees that no plan comes) and reaps it.
    """

    def __init__(self, scenario=None) -> None:
        self._scenario = scenario
        self._pid: int | None = None
        self._job: int | None = None
        self._res: int | None = None
        self._sent = False
        if not usable():
            return
        from . import forked

        job_r, job_w = os.pipe()
        res_r, res_w = os.pipe()

        def painter() -> int:
            os.close(job_w)
            os.close(res_r)
            return _serve(job_r, res_w, scenario)

        pid = forked.child(painter)
        os.close(job_r)
        os.close(res_w)
        self._pid, self._job, self._res = pid, job_w, res_r

    def draw(self, plan, directory: Path) -> bool:
        """Send the plan to be drawn into ``directory``; False if the painter cannot take it."""
        if self._pid is None or self._sent:
            return False
        # the painter's own copy of the scenario stands in for the plan's when it is the same one
        prepared = self._scenario is not None and plan.scenario is self._scenario
        payload = pickle.dumps((Sketch.of(plan, scenario=not prepared), str(directory)),
                               protocol=pickle.HIGHEST_PROTOCOL)
        try:
            _write_all(self._job, payload)
        except OSError:
            self.close()
            return False
        finally:
            self._close_job()
        self._sent = True
        return True

    def wait(self) -> bool:
        """Wait for the pictures; True when the painter wrote both."""
        if self._pid is None or not self._sent:
            self.close()
            return False
        msg = self._reap()
        return msg == b"ok"

    def close(self) -> None:
        """End the painter without pictures (or after them) and reap it."""
        self._close_job()
        if self._pid is not None:
            self._reap()

    def _close_job(self) -> None:
        if self._job is not None:
            os.close(self._job)
            self._job = None

    def _reap(self) -> bytes:
        msg = b""
        if self._res is not None:
            with os.fdopen(self._res, "rb") as f:
                msg = f.read()
            self._res = None
        _, status = os.waitpid(self._pid, 0)
        self._pid = None
        return msg if status == 0 else b"painter exit status %d" % status

    def __enter__(self) -> Painter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _serve(job_r: int, res_w: int, scenario) -> int:
    """The painter's life: import, prepare the map and warm up, wait for a plan, draw it (the timeline in a
    second fork).
    At a lower priority (nice +NICE): it uses a core the planning leaves idle, and yields it to the two
    tree workers of a large plan instead of slowing them down."""
    try:
        os.nice(NICE)
    except OSError:  # not allowed here: draw at the planning's priority
        pass
    from . import plot

    if scenario is not None:  # drawing the scenario's part of the map loads the fonts as well
        sheet = plot.prepare_map(scenario)
    else:
        sheet = None
        plot.warm_up()
    timeline = plot.prepare_timeline()
    with os.fdopen(job_r, "rb") as f:
        data = f.read()
    if not data:
        os.close(res_w)
        return 0  # no plan is coming
    plan, directory = pickle.loads(data)
    prepared = plan.scenario is None
    if prepared:
        plan = dataclasses.replace(plan, scenario=scenario)
    directory = Path(directory)
    from . import forked

    try:
        # a failing timeline exits non-zero: the parent then redraws both and raises the real error
        pid = forked.child(lambda: plot.finish_timeline(timeline, plan, directory / "timeline.png"))
        if prepared:
            plot.finish_map(sheet, plan, directory / "map.png")
        else:
            plot.plot_map(plan, directory / "map.png")
        _, status = os.waitpid(pid, 0)
        msg = b"ok" if status == 0 else b"timeline failed"
    except BaseException:  # noqa: BLE001
        msg = traceback.format_exc().encode()[-4000:]
    _write_all(res_w, msg)
    os.close(res_w)
    return 0
