#!/usr/bin/env python3
"""`gcs-planner fly` following a fleet in real time on one core: CPU use and decision latency.

Practice vehicles (`gcs-planner practice`, the project's fixed-wing model behind real MAVLink endpoints, real
time, in a 6 m/s wind from the north the plan does not know, so that `fly` has airspeeds to command) on one core
stream GLOBAL_POSITION_INT and VFR_HUD at the rate given; `fly` runs pinned to the other
core (taskset) for ``--seconds``. Measured from outside: fly's CPU seconds per wall second over its steady part
(/proc/PID/stat between 15 s after its launch and its end), and from its journal: the fixes it used per second
against those sent, and each command's latency (``lat_ms``: host time from the arrival of the batch holding
the fix that caused it to the command's send) and each decision's (``decided``: from the fix's arrival to the end
of the airspeed decision it fed, commanded or not: the controller decides on the newest fix of every batch).

    python3 bench/bench_fly_scale.py [--seconds 45] [--write]   (--write: docs/benchmarks.md section "fly-scale")
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

CASES = [("missions/sitl4.geojson", 4, 50.0), ("missions/sitl4.geojson", 4, 10.0),
         ("bench/fleet12-24km.geojson", 12, 10.0), ("bench/fleet24.geojson", 24, 10.0)]


def _free_port_block(n: int) -> int:
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + n < 65000:
            return base


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_case(scenario: str, n: int, hz: float, seconds: float, work: Path) -> dict:
    cli = [sys.executable, "-m", "gcs_planner"]
    d = work / f"{n}x{hz:g}"
    subprocess.run(cli + ["plan", str(ROOT / scenario), "--out", str(d), "--no-plots", "-q"], check=True, cwd=ROOT)
    vids = json.loads((d / "summary.json").read_text())["vehicles"]
    port = _free_port_block(len(vids))
    links = [f"--link={v}=udpout:127.0.0.1:{port + k}" for k, v in enumerate(vids)]
    practice = subprocess.Popen(["taskset", "-c", "0", *cli, "practice", str(d), "--port", str(port), "--time-factor",
                                 "1", "--telemetry-hz", f"{hz:g}", "--duration", str(seconds + 60), "--wind", "0", "6",
                                 "-q"], cwd=ROOT)
    try:
        time.sleep(2.0)
        subprocess.run(cli + ["upload", str(d), *links, "-q"], check=True, cwd=ROOT)
        subprocess.run(cli + ["start", str(d), *links, "-q"], check=True, cwd=ROOT)
        started = time.time()  # the practice vehicles fly from their release points once started: the mission clock
        fly = subprocess.Popen(["taskset", "-c", "1", *cli, "fly", str(d), *links, "--timeout", str(seconds), "-q",
                                "--start-time", f"{started:.3f}"],
                               cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        time.sleep(15.0)
        c0, w0, u_steady = _cpu_s(fly.pid), time.monotonic(), time.time()
        while fly.poll() is None and time.monotonic() - w0 < seconds - 16.0:
            time.sleep(0.2)
            c1, w1 = _cpu_s(fly.pid), time.monotonic()
        fly.wait(timeout=60)
    finally:
        practice.terminate()
        practice.wait(timeout=30)
    recs = [json.loads(x) for x in (d / "fly.journal").read_text().splitlines() if x.strip()]
    fixes = [r for r in recs if r["k"] == "fix" and r["u"] >= u_steady]
    u = [r["u"] for r in fixes]
    span = max(u) - min(u) if u else 0.0
    lat = sorted(r["lat_ms"] for r in recs if r["k"] == "cmd" and r.get("lat_ms") is not None and r["u"] >= u_steady)
    dec = sorted(r["lat_ms"] for r in recs if r["k"] == "decided" and r["u"] >= u_steady)
    return {"aircraft": n, "hz": hz, "cpu_share": (c1 - c0) / (w1 - w0),
            "fixes_per_s": len(fixes) / span if span else 0,
            "sent_per_s": n * hz, "commands": len(lat),
            "lat_median_ms": statistics.median(lat) if lat else None,
            "lat_p95_ms": lat[int(0.95 * (len(lat) - 1))] if lat else None, "lat_max_ms": lat[-1] if lat else None,
            "decisions": len(dec), "dec_median_ms": statistics.median(dec) if dec else None,
            "dec_p95_ms": dec[int(0.95 * (len(dec) - 1))] if dec else None, "dec_max_ms": dec[-1] if dec else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=45.0)
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scenario, n, hz in CASES:
            r = run_case(scenario, n, hz, a.seconds, Path(tmp))
            rows.append(r)
            print(json.dumps(r), flush=True)
    table = ["| aircraft | telemetry Hz each | fly CPU (share of one core) | fixes used / s | nominal fixes / s | "
             "decisions | fix to decision median / p95 / max ms | commands | fix to command median / max ms |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]

    def ms(*v):
        return " / ".join("–" if x is None else f"{x:.1f}" for x in v)
    for r in rows:
        if not r["decisions"]:
            raise SystemExit(f"no decision in the steady part for {r['aircraft']} aircraft: nothing to time")
        table.append(f"| {r['aircraft']} | {r['hz']:g} | {r['cpu_share']:.2f} | {r['fixes_per_s']:.0f} | "
                     f"{r['sent_per_s']:.0f} | {r['decisions']} | "
                     f"{ms(r['dec_median_ms'], r['dec_p95_ms'], r['dec_max_ms'])} | {r['commands']} | "
                     f"{ms(r['lat_median_ms'], r['lat_max_ms'])} |")
    text = ("## `fly` following a fleet on one core (`bench/bench_fly_scale.py`)\n\n"
            f"Practice vehicles in real time on one core, `fly` pinned to the other, {a.seconds:g} s each; CPU over "
            "the steady part (from 15 s after the launch), latencies from the journal (a fix's arrival to the end of "
            "the decision it fed, and to the command it caused: a command goes only for a change of 0.2 m/s or more, "
            "at most every 2 s). *Nominal fixes*: aircraft x rate; the practice vehicles' own loop sends a few "
            "per cent fewer.\n\n" + "\n".join(table) + "\n")
    print(text)
    if a.write:
        from sections import replace_section

        replace_section(ROOT / "docs" / "benchmarks.md", "fly-scale", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
