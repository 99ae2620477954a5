#!/usr/bin/env python3
"""Mutation check of the core rules: break each rule on purpose and see that ``tests/`` fails.

    python3 tests/mutations.py [--list] [NAME ...]

Each mutation below replaces one exact piece of a source file (it must occur exactly once), runs the
tests that guard that rule (``pytest -x``, in a fresh process), and puts the file back, whatever
happened. A mutation that no test notices *survived*: the script lists them and exits 1. Exit 0 means
every mutation was killed. The rules: the bottleneck assignment, the speed window, the read-back
comparison, fly's command rule and the mission files' round trips.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutation:
    name: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]


BITE = "tests/test_rules_bite.py"
MUTATIONS = (
    # the bottleneck assignment
    Mutation("assignment threshold strict", "gcs_planner/assign.py", "if (_matching(c <= vals[mid]) < 0).any():",
             "if (_matching(c < vals[mid]) < 0).any():", ("tests/test_coordinate.py",)),
    Mutation("least-prolongation tie rule inverted", "gcs_planner/assign.py", "w = np.where(ok, tau - c, np.inf)",
             "w = np.where(ok, c - tau, np.inf)", ("tests/test_coordinate.py",)),
    # the speed window
    Mutation("still-air window's lower margin sign", "gcs_planner/coordinate.py",
             "lo = t_req * vtype.min_speed_mps * (1 + SPEED_MARGIN)",
             "lo = t_req * vtype.min_speed_mps * (1 - SPEED_MARGIN)", (BITE,)),
    Mutation("still-air window's upper margin sign", "gcs_planner/coordinate.py",
             "hi = t_req * vtype.max_speed_mps * (1 - SPEED_MARGIN)",
             "hi = t_req * vtype.max_speed_mps * (1 + SPEED_MARGIN)", (BITE,)),
    Mutation("wind window's wind sign", "gcs_planner/coordinate.py",
             "lo = t_req * v0 * (vtype.min_speed_mps * (1 + SPEED_MARGIN) - s) / (v0 - s)",
             "lo = t_req * v0 * (vtype.min_speed_mps * (1 + SPEED_MARGIN) + s) / (v0 + s)", (BITE,)),
    Mutation("airspeed window's margin sign", "gcs_planner/coordinate.py",
             "return vtype.min_speed_mps * (1 + SPEED_MARGIN), vtype.max_speed_mps * (1 - SPEED_MARGIN)",
             "return vtype.min_speed_mps * (1 - SPEED_MARGIN), vtype.max_speed_mps * (1 - SPEED_MARGIN)", (BITE,)),
    Mutation("advised tolerance's margin sign", "gcs_planner/coordinate.py",
             "1.0 - ratio / (1 + SPEED_MARGIN)", "1.0 - ratio / (1 - SPEED_MARGIN)", (BITE,)),
    # the read-back comparison
    Mutation("read-back mismatch ignored", "gcs_planner/mavlink/link.py",
             'raise ReadbackMismatch("read-back differs: "', 'print("read-back differs: "', (BITE,)),
    Mutation("read-back skips a real item", "gcs_planner/mavlink/link.py",
             "skip = 1 if family == ARDUPILOT else 0", "skip = 1", ("tests/test_readback.py", BITE)),
    Mutation("read-back count not compared", "gcs_planner/mavlink/encode.py",
             "    if len(sent) != len(got):\n        return [f\"the vehicle holds",
             "    if False:\n        return [f\"the vehicle holds", ("tests/test_readback.py", BITE)),
    # fly's command rule
    Mutation("force skips the command interval", "gcs_planner/control.py",
             "due = (t - last_t) >= min_interval_s", "due = force | ((t - last_t) >= min_interval_s)",
             (BITE, "tests/test_fly.py")),
    Mutation("deadband against the unclamped request", "gcs_planner/control.py",
             "(np.abs(eas - last_eas) >= deadband_mps) | at_end", "(np.abs(want - last_eas) >= deadband_mps) | at_end",
             (BITE, "tests/test_fly.py")),
    Mutation("no deadband", "gcs_planner/control.py", "(np.abs(eas - last_eas) >= deadband_mps)",
             "(np.abs(eas - last_eas) >= 0.0)", (BITE, "tests/test_fly.py")),
    Mutation("a window end within the deadband never sent", "gcs_planner/control.py",
             "at_end = np.isfinite(end) & (eas != last_eas)", "at_end = end != end", (BITE, "tests/test_fly.py")),
    Mutation("no clamp to the window", "gcs_planner/control.py",
             "    eas = np.minimum(np.maximum(eas, lo), hi)\n", "    eas = eas\n", (BITE, "tests/test_fly.py")),
    # the mission files' round trips
    Mutation(".plan reader ignores autoContinue", "gcs_planner/mavlink/files.py",
             'autocontinue=bool(it.get("autoContinue", True))', "autocontinue=True",
             (BITE, "tests/test_mavlink_files.py")),
    Mutation(".plan writer drops autoContinue", "gcs_planner/mavlink/files.py",
             '"autoContinue": bool(it.autocontinue),', '"autoContinue": True,', (BITE, "tests/test_mavlink_files.py")),
    Mutation(".waypoints writer drops autocontinue", "gcs_planner/mavlink/files.py",
             '"1" if it.autocontinue else "0"', '"1"', (BITE, "tests/test_mavlink_files.py")),
)


def run(m: Mutation) -> tuple[bool, float]:
    """(killed, seconds) for one mutation; the file is restored in any case."""
    path = ROOT / m.file
    original = path.read_text()
    if original.count(m.old) != 1:
        raise SystemExit(f"{m.name}: {m.file} holds its text {original.count(m.old)} times, not once: update "
                         "the mutation to the current source")
    t0 = time.perf_counter()
    try:
        path.write_text(original.replace(m.old, m.new))
        r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *m.tests],
                           cwd=ROOT, capture_output=True, text=True)
    finally:
        path.write_text(original)
    if r.returncode not in (0, 1):  # 1: tests failed (killed); anything else: pytest itself failed
        raise SystemExit(f"{m.name}: pytest exited {r.returncode}:\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
    return r.returncode == 1, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("names", nargs="*", help="only these mutations (default: all)")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    args = ap.parse_args()
    chosen = [m for m in MUTATIONS if not args.names or m.name in args.names]
    if args.list or not chosen:
        for m in MUTATIONS:
            print(f"{m.name:<48} {m.file}")
        return 0 if chosen or args.list else 2
    survived = []
    for k, m in enumerate(chosen, 1):
        killed, dt = run(m)
        print(f"[{k}/{len(chosen)}] {'killed  ' if killed else 'SURVIVED'} {m.name} ({m.file}, {dt:.1f} s)", flush=True)
        if not killed:
            survived.append(m.name)
    print(f"{len(chosen) - len(survived)} of {len(chosen)} mutations killed"
          + (f"; survived: {', '.join(survived)}" if survived else ""))
    return 1 if survived else 0


if __name__ == "__main__":
    raise SystemExit(main())
