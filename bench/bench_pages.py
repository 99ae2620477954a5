"""What fresh memory costs on this machine with numpy's transparent huge pages and without them, and what
that does to a network's build (arrays.small_pages: planning and network builds run without them).

    python3 bench/bench_pages.py [--repeat 3] [--write]

Each figure is measured in a fresh process (memory a process has freed and takes again is cheap; the
first write into memory new to it is not): ms per MB of a numpy array written once, and the build of the
12-aircraft bench network (1000 lines) with ``NUMPY_MADVISE_HUGEPAGE=1`` (numpy's default: huge pages)
against ``0`` (4 KiB pages, what small_pages sets), interleaved, medians. What fresh huge pages cost
depends on what the machine did just before: here, right after another process freed as much memory they
are cheap, after a few seconds idle (the freed memory given back to the hypervisor) they are not; so each
figure is taken after ``--idle`` seconds without work (a plan started by hand), and the arrays once more
right after the same process ran before.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_TOUCH = """
import json, time, numpy as np
t0 = time.perf_counter(); a = np.ones({mb} * 2**20 // 8); t = time.perf_counter() - t0
print(json.dumps({{"ms_per_mb": t * 1e3 / {mb}}}))
"""

_BUILD = """
import json, resource, sys, time, numpy as np
sys.path[:0] = [{root!r}, {bench!r}]
from scenarios import fleet_doc
from gcs_planner.scenario import parse_scenario
from gcs_planner.network.build import build_network
sc = parse_scenario(fleet_doc(12, 1000))
r0 = resource.getrusage(resource.RUSAGE_SELF)
t0 = time.perf_counter()
net = build_network(sc, sc.vehicles[0].type, np.random.default_rng(sc.mission.seed), n_lines=1000)
t = time.perf_counter() - t0
r1 = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({{"build_s": t, "graph_s": net.stats["timings_s"]["graph"], "sys_s": r1.ru_stime - r0.ru_stime}}))
"""


def _run(code: str, huge: bool, idle: float = 0.0) -> dict:
    time.sleep(idle)
    env = dict(os.environ, NUMPY_MADVISE_HUGEPAGE="1" if huge else "0")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="fresh processes per figure (default 3)")
    ap.add_argument("--idle", type=float, default=5.0, help="seconds without work before each process (default 5)")
    ap.add_argument("--write", action="store_true", help="rewrite this bench's section of docs/benchmarks.md")
    a = ap.parse_args(argv)
    rows = []
    touch = _TOUCH.format(mb=1024)
    for label, code, keys, idle, twice in (
            (f"a numpy array of 1024 MB written once, after {a.idle:g} s idle", touch, ("ms_per_mb",), a.idle, False),
            ("the same, right after the same process ran and freed it", touch, ("ms_per_mb",), a.idle, True),
            (f"the 12-aircraft bench network's build (1000 lines), after {a.idle:g} s idle",
             _BUILD.format(root=str(ROOT), bench=str(ROOT / "bench")), ("build_s", "graph_s", "sys_s"), a.idle,
             False)):
        got = {True: [], False: []}
        for _ in range(a.repeat):
            for huge in (True, False):
                got[huge].append(_run(code, huge, idle))
                if twice:
                    got[huge][-1] = _run(code, huge)
                print(f"{label}, huge pages {huge}: {got[huge][-1]}", file=sys.stderr, flush=True)
        med = {h: {k: statistics.median(r[k] for r in got[h]) for k in keys} for h in got}
        rows.append((label, med))
    out = ["## Fresh memory and huge pages (`python3 bench/bench_pages.py`)", "",
           f"Each figure the median of {a.repeat} fresh processes, interleaved, on this machine. *huge pages*: "
           "numpy's default (`NUMPY_MADVISE_HUGEPAGE=1`); *4 KiB pages*: what `arrays.small_pages` sets while a "
           "plan or a network build runs (`NUMPY_MADVISE_HUGEPAGE=0`). small_pages keeps a variable set in the "
           "environment, so the variable decides the network build's pages here. Fresh huge pages are cheap "
           "right after another process freed as much memory, and dear once the machine has sat idle for a few "
           "seconds (its freed memory given back to the hypervisor), which is how a plan started by hand finds "
           "it; 4 KiB pages cost about the same either way.", "",
           "| what | huge pages | 4 KiB pages |", "| --- | --- | --- |"]
    units = {"ms_per_mb": ("ms a MB", 2), "build_s": ("s build", 3), "graph_s": ("s graph phase", 3),
             "sys_s": ("s in the kernel", 2)}
    for label, med in rows:
        for k in med[True]:
            unit, nd = units[k]
            out.append(f"| {label}: {unit} | {med[True][k]:.{nd}f} | {med[False][k]:.{nd}f} |")
    text = "\n".join(out)
    print(text)
    if a.write:
        sys.path.insert(0, str(ROOT / "bench"))
        from sections import replace_section

        replace_section(ROOT / "docs" / "benchmarks.md", "pages", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
