"""`fly_with_controller` (px4_flight.py) in a fresh interpreter, for tests.

In the suite's pytest process the harness's recorders and run-in pacer (threads reading three PX4 links)
shared one interpreter with everything the earlier tests had left running, and on a busy host they lagged:
run-ins paced 2.7 s off the designed stagger, COMMAND_ACKs missed (CI rehearsals of 2026-12-17, while the
same flight passed on its own). Here they have an interpreter to themselves, as in bench/.

Run as ``python -m sitl_tests.px4_fly_process SCENARIO WORKDIR LEAD_M SPEEDUP RESULT_JSON``: plans the
scenario next to the PX4 SIH start point into WORKDIR, flies it with `fly`, writes what the tests read.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from .conftest import ROOT

KEYS = ("common", "pacing", "speed_scale", "stagger_s")  # of the harness result, what the tests check


def fly_in_own_process(scenario: Path, workdir: Path, lead_m: float, speedup: float) -> tuple[Path, dict, int, dict]:
    """(plan directory, harness result (KEYS only), fly's exit code, fly.json); the child's output is
    passed through (pytest shows it for a failing test)."""
    out = Path(workdir) / "result.json"
    p = subprocess.run([sys.executable, "-m", "sitl_tests.px4_fly_process", str(scenario), str(workdir), f"{lead_m:g}",
                        f"{speedup:g}", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=1500)
    print(p.stdout)
    print(p.stderr, file=sys.stderr)
    if p.returncode != 0 or not out.exists():
        raise RuntimeError(f"the PX4 flight's process failed (exit {p.returncode}):\n{p.stderr[-3000:]}")
    doc = json.loads(out.read_text())
    return Path(doc["plan"]), doc["res"], doc["rc"], doc["fly"]


def _child(scenario: str, workdir: str, lead_m: str, speedup: str, result: str) -> int:
    from .px4_flight import fly_with_controller, plan_near_px4_home

    plan = plan_near_px4_home(Path(scenario), Path(workdir), float(lead_m), center=True)
    res, rc, fly = fly_with_controller(plan, use_fly=True, lead_m=float(lead_m), speedup=float(speedup),
                                       own_starts=True)
    Path(result).write_text(json.dumps({"plan": str(plan), "res": {k: res.get(k) for k in KEYS}, "rc": rc,
                                        "fly": fly}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(_child(*sys.argv[1:6]))
