#!/usr/bin/env python3
"""Plan every bundled mission at many seeds (and the small test layout at 25, 50 and 100 m/s) and check
each written directory with `gcs-planner verify` and, when given, an external verifier.

    python3 bench/sweep_verify.py [--seeds 1-20] [--external-verifier PATH/verify_plan.py] [--write]

The external verifier is run as ``python3 PATH SCENARIO DIR``; exit 0 counts as a pass. Prints one
row per mission with passes, refusals (plan exit 3: no coordinated plan, nothing written) and
failures, and lists every failure with the verifier's first lines. Exit 1 if any written plan fails.
"""

from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def _speed_docs() -> dict[str, dict]:
    """The test layout (tests/conftest.small_doc) at 25, 50 and 100 m/s, turn radius 10 v."""
    sys.path.insert(0, str(ROOT))
    from tests.conftest import small_doc

    out = {}
    for v in (25, 50, 100):
        doc = copy.deepcopy(small_doc())
        a = v / 10.0
        doc["mission"]["vehicle"].update(speed_mps=v, max_lateral_accel_mps2=a, maneuver_lateral_accels_mps2=[a, a / 2])
        out[f"small@{v}"] = doc
    return out


def _report(a, rows: list, failures: list[str], seconds: float) -> str:
    """The table of every mission's counts, and each mission's first failure."""
    ext = " | external verifier" if a.external_verifier else ""
    lines = [f"Every plan `plan` wrote at seeds {a.seeds}, checked by `gcs-planner verify`"
             + (" and by an external verifier" if ext else "") + f" ({seconds:.0f} s; "
             "`python3 bench/sweep_verify.py`; small@V: the test layout at V m/s, turn radius 10 V; (TAS): the "
             "scenario sets its own air temperature, which the external verifier does not read, so it checks the "
             "same plan written with `--speed-as-true`).", "",
             f"| mission | planned | refused (exit 3) | gcs-planner verify{ext} |",
             "| --- | --- | --- | --- |" + (" --- |" if ext else "")]
    for name, c in rows:
        lines.append(f"| {name} | {c['planned']} | {c['refused']} | {c['ours']}/{c['planned']}"
                     + (f" | {c['external']}/{c['planned']}" + (" (TAS)" if c.get("as_tas") else "")
                        if ext else "") + " |")
    firsts = {}
    for f in failures:
        firsts.setdefault(f.split(" seed ")[0], f)
    if firsts:
        lines += ["", "First failure of each mission:", ""] + [f"- {f}" for f in firsts.values()]
    return "\n".join(lines)


def main() -> int:
    from gcs_planner.cli import main as cli

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1-20", help="seed range, e.g. 1-20 (default)")
    ap.add_argument("--external-verifier", metavar="PATH", help="a second verifier: python3 PATH SCENARIO DIR")
    ap.add_argument("--missions", nargs="*", help="mission names (default: all of missions/ and small@25/50/100)")
    ap.add_argument("--write", action="store_true", help="write the table into docs/results.md")
    a = ap.parse_args()
    seeds = _seeds(a.seeds)
    scenarios: dict[str, dict] = {p.stem: json.loads(p.read_text())
                                  for p in sorted((ROOT / "missions").glob("*.geojson"))}
    scenarios |= _speed_docs()
    if a.missions:
        scenarios = {k: v for k, v in scenarios.items() if k in a.missions}
    rows, failures = [], []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for name, doc in scenarios.items():
            counts = {"planned": 0, "refused": 0, "ours": 0, "external": 0}
            for seed in seeds:
                d = copy.deepcopy(doc)
                d.setdefault("mission", {}).setdefault("network", {})["seed"] = seed
                scen = Path(tmp) / f"{name}-{seed}.geojson"
                scen.write_text(json.dumps(d))
                out = Path(tmp) / f"{name}-{seed}"
                rc = cli(["plan", str(scen), "--out", str(out), "--no-plots", "-q"])
                if rc == 3:
                    counts["refused"] += 1
                    continue
                if rc != 0:
                    failures.append(f"{name} seed {seed}: plan exit {rc}")
                    continue
                counts["planned"] += 1
                if cli(["verify", str(out), "-q"]) == 0:
                    counts["ours"] += 1
                else:
                    failures.append(f"{name} seed {seed}: gcs-planner verify failed")
                if a.external_verifier:
                    ext_dir, extra = out, []
                    if d["mission"].get("air_temperature_c") is not None:
                        # the external verifier turns EAS into TAS in the standard atmosphere; a scenario
                        # with its own air temperature is checked on the same plan written as true airspeed
                        ext_dir, extra = Path(tmp) / f"{name}-{seed}-tas", ["--speed-as", "true"]
                        assert cli(["plan", str(scen), "--out", str(ext_dir), "--no-plots", "-q",
                                    "--speed-as-true"]) == 0
                        counts["as_tas"] = True
                    r = subprocess.run([sys.executable, a.external_verifier, str(ext_dir / "scenario.geojson"),
                                        str(ext_dir), *extra], capture_output=True, text=True)
                    if r.returncode == 0:
                        counts["external"] += 1
                    else:
                        head = " | ".join((r.stdout + r.stderr).strip().splitlines()[-3:])
                        failures.append(f"{name} seed {seed}: external verifier exit {r.returncode}: {head}")
            rows.append((name, counts))
            print(f"{name}: {counts}", file=sys.stderr, flush=True)
    text = _report(a, rows, failures, time.perf_counter() - t0)
    print("\n" + text)
    for f in failures:
        print("FAIL " + f)
    if a.write:
        from sections import replace_section

        replace_section(ROOT / "docs" / "results.md", "verify-sweep", "## Verification sweep\n\n" + text)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
