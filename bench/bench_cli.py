#!/usr/bin/env python3
"""Wall time of the whole CLI on a bundled mission, as a user runs it, beside the import floor.

    python3 bench/bench_cli.py [--mission fig6] [--repeat 7] [--write]
    python3 bench/bench_cli.py --mission bench/fleet12.geojson --repeat 5 --write   (the large fleets)

Each row is the median (and min / max) of ``--repeat`` fresh processes, measured from outside:

* *interpreter*: ``python -c pass``;
* *import floor*: ``python -c "import numpy, scipy.sparse.csgraph, shapely, pyproj"``, the libraries
  every ``plan`` needs before it can read a scenario;
* *import floor as ``plan`` loads it*: the same after ``gcs_planner.cli.startup``'s deferrals (what the
  console entry point does first: numpy's unused subpackages and scipy.sparse.linalg left out);
* *+ Pillow*: the import floor plus Pillow's Image, ImageDraw and ImageFont (what the pictures, drawn by
  gcs_planner/raster.py, add before drawing);
* ``gcs-planner plan MISSION --no-plots`` and ``gcs-planner plan MISSION`` (with map.png and
  timeline.png), each into a fresh directory;
* the same with the pictures drawn in the planning process (``GCS_PLANNER_PAINTER=0``, the way it
  was before gcs_planner/painter.py), the baseline for the forked painter.

``--mission`` is a bundled mission's name or a scenario file. ``--write`` puts the table into
docs/benchmarks.md: section "cli" for fig6, "cli-NAME" for any other.

The package's bytecode is compiled first (``compileall``) for this checkout and the baseline: where
PYTHONDONTWRITEBYTECODE is set (as on this machine), Python would otherwise compile gcs_planner's
sources again in every process (0.1 s of each run here), which no installed copy does.

``--baseline DIR``: one more row, ``plan`` (with pictures) run from DIR, another checkout of the
project (``git worktree add DIR REV``), so that a change is compared with the code before it in the
same run. The row names DIR's commit; the command runs with DIR as its working directory, where
``python -m gcs_planner`` imports DIR's package, not this one (checked before measuring).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

FLOOR = "import numpy, scipy.sparse.csgraph, shapely, pyproj"


def wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    from sections import replace_section

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default="fig6", help="a name in missions/ or a scenario file")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--write", action="store_true", help="write the table into docs/benchmarks.md")
    ap.add_argument("--baseline", metavar="DIR", help="another checkout of the project to compare with")
    a = ap.parse_args()
    given = Path(a.mission)
    mission = given.resolve() if given.suffix == ".geojson" else ROOT / "missions" / f"{a.mission}.geojson"
    a.mission = mission.stem
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        runs = {
            "interpreter (`python -c pass`)": lambda k: [py, "-c", "pass"],
            f"import floor (`{FLOOR}`)": lambda k: [py, "-c", FLOOR],
            "import floor as `plan` loads it (cli/startup.py's deferrals first)": lambda k: [
                py, "-c", f"import gcs_planner.cli.startup as s; s.defer_unused_imports(); {FLOOR}"],
            "import floor + Pillow (`PIL.Image, PIL.ImageDraw, PIL.ImageFont`)": lambda k: [
                py, "-c", FLOOR + ", PIL.Image, PIL.ImageDraw, PIL.ImageFont"],
            f"`plan {a.mission} --no-plots`": lambda k: [py, "-m", "gcs_planner", "plan", str(mission), "--out",
                                                        f"{tmp}/n{k}", "-q", "--no-plots"],
            f"`plan {a.mission}` (with map.png and timeline.png)": lambda k: [py, "-m", "gcs_planner", "plan",
                                                                              str(mission), "--out", f"{tmp}/p{k}",
                                                                              "-q"],
            f"`plan {a.mission}`, pictures drawn in the planning process (`GCS_PLANNER_PAINTER=0`)":
                lambda k: ["env", "GCS_PLANNER_PAINTER=0", py, "-m", "gcs_planner", "plan", str(mission), "--out",
                           f"{tmp}/i{k}", "-q"],
        }
        if a.baseline:
            base = Path(a.baseline).resolve()
            found = subprocess.run([py, "-c", "import gcs_planner; print(gcs_planner.__file__)"], cwd=base,
                                   capture_output=True, text=True, check=True).stdout.strip()
            if not Path(found).is_relative_to(base):
                raise SystemExit(f"--baseline {base}: python there imports {found}, not the checkout's own package")
            rev = subprocess.run(["git", "-C", str(base), "log", "-1", "--format=%h"], capture_output=True,
                                 text=True, check=True).stdout.strip()
            runs[f"`plan {a.mission}` (with pictures) at the baseline, commit {rev}"] = lambda k: [
                "env", f"--chdir={base}", py, "-m", "gcs_planner", "plan", str(mission), "--out", f"{tmp}/b{k}", "-q"]
        for d in (ROOT, *([Path(a.baseline).resolve()] if a.baseline else [])):
            subprocess.run([py, "-m", "compileall", "-q", str(d / "gcs_planner")], check=True)
        for cmd in runs.values():  # warm the file cache once
            wall(cmd(-1))
        got = {name: [] for name in runs}
        for k in range(a.repeat):  # interleaved, so that load changes touch every row alike
            for name, cmd in runs.items():
                got[name].append(wall(cmd(k)))
    rows = [f"| {name} | {statistics.median(t):.3f} | {min(t):.3f} | {max(t):.3f} |" for name, t in got.items()]
    text = "\n".join([
        f"## Whole CLI on {a.mission} (`bench/bench_cli.py`)", "",
        f"Wall time of fresh processes measured from outside, {a.repeat} runs each, interleaved, on this machine "
        "(2 cores), the package's bytecode compiled first.", "",
        "| run | median s | min s | max s |", "| --- | --- | --- | --- |", *rows])
    print(text)
    if a.write:
        replace_section(ROOT / "docs" / "benchmarks.md", "cli" if a.mission == "fig6" else f"cli-{a.mission}", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
