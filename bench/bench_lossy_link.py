#!/usr/bin/env python3
"""Fleet uploads through a lossy link to real ArduPlane SITL, with the CLI's *default* options.

    ARDUPILOT_SITL=/path/to/arduplane python3 bench/bench_lossy_link.py [--runs 10] [--drop 0.3]

Three ArduPlane instances (p2, p3, p4 of missions/sitl4.geojson planned with --xtrack-tol 0.5:
73, 96 and 119 items with the home item); between the client and each, a MAVLink-frame-level fault
proxy (sitl_tests/harness.py FrameFaultProxy: UDP to the client, TCP to SITL's SERIAL1): ``--drop`` of
the frames dropped in each direction, 5 % duplicated, 10 % delayed 5-80 ms (out of order). Every run
is one `gcs-planner upload`; afterwards every vehicle is read back through a clean link (SERIAL2) and
compared with the plan. Also timed: a dead link (nothing listening), which must fail with exit 4.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _row(run: int, rc: int, took: float, equal: bool, doc: dict) -> dict:
    """One fleet upload's figures from its exit code, wall time, clean read-back and `upload --json`."""
    vs = doc["vehicles"]
    return {"run": run + 1, "rc": rc, "s": took, "equal": equal, "retries": sum(v["retries"] for v in vs),
            "upload_s": max(v["upload_s"] for v in vs), "readback_s": max(v["readback_s"] for v in vs),
            "attempts": max(v.get("transfer_attempts", 0) for v in vs),
            "errors": [v["error"] for v in vs if v["error"]]}


def main() -> int:
    from gcs_planner.cli import main as cli
    from gcs_planner.mavlink.encode import ARDUPILOT, compare_readback
    from gcs_planner.mavlink.files import read_plan
    from sitl_tests.ardupilot import ArduPlaneFleet, sitl_binary
    from sitl_tests.harness import FrameFaultProxy

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--drop", type=float, default=0.3)
    ap.add_argument("--first-instance", type=int, default=0)
    ap.add_argument("--write", action="store_true", help="put the printed lines into docs/results.md")
    ap.add_argument("--section", default="lossy-link", help="section of docs/results.md to write (default "
                                                             "lossy-link)")
    ap.add_argument("--extra", default="", help="extra upload options in one string (default: none)")
    a = ap.parse_args()
    if sitl_binary() is None:
        print("set ARDUPILOT_SITL to the arduplane SITL binary", file=sys.stderr)
        return 2
    lines: list[str] = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    vids = ["p2", "p3", "p4"]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "out"
        assert cli(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(d), "--no-plots", "-q",
                    "--xtrack-tol", "0.5"]) == 0
        plans = {v: read_plan(d / f"{v}.plan")[1] for v in vids}
        homes = [(47.40 + 0.01 * k, 8.20, 500.0, 90.0) for k in range(len(vids))]
        rows = []
        with ArduPlaneFleet(homes, first=a.first_instance, sysid0=21) as fleet:
            fleet.boot(gps=False, timeout_s=60)
            proxies, links = [], []
            for k, (vid, p) in enumerate(zip(vids, fleet.planes)):
                port = free_udp_port()
                proxies.append(FrameFaultProxy(port, p.port(1), drop=a.drop, seed=k).start())
                links.append(f"--link={vid}=udpout:127.0.0.1:{port}")
            try:
                for run in range(a.runs):
                    out = io.StringIO()
                    t0 = time.monotonic()
                    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
                        rc = cli(["upload", str(d), *links, "--json", *a.extra.split()])
                    took = time.monotonic() - t0
                    doc = json.loads(out.getvalue())
                    clean = []
                    for vid, p in zip(vids, fleet.planes):
                        clean.append(compare_readback(plans[vid], p.mission(), ARDUPILOT) == [])
                    rows.append(_row(run, rc, took, all(clean), doc))
                    r = rows[-1]
                    say(f"run {r['run']:2d}: exit {rc}, {took:5.1f} s, read back equal through a clean link: "
                          f"{r['equal']}, slowest upload {r['upload_s']:.1f} s + read-back {r['readback_s']:.1f} s, "
                          f"{r['retries']} protocol retries, max {r['attempts']} transfer attempt(s)"
                          + (f"  {r['errors']}" if r["errors"] else ""))
            finally:
                stats = [p.stats for p in proxies]
                for p in proxies:
                    p.stop()
        ok = sum(1 for r in rows if r["rc"] == 0 and r["equal"])
        secs = [r["s"] for r in rows]
        sizes = ", ".join(str(len(plans[v]) + 1) for v in vids)
        say()
        say(f"{ok}/{len(rows)} fleet uploads of {len(vids)} ArduPlanes ({sizes} items) exit 0 and read back equal; "
              f"{a.drop:.0%} frames dropped each way; "
              f"median {statistics.median(secs):.1f} s, max {max(secs):.1f} s per fleet upload")
        say(f"proxy: {stats}")
        port = free_udp_port()
        t0 = time.monotonic()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            rc = cli(["upload", str(d), f"--link=p2=udpout:127.0.0.1:{port}"])
        say(f"dead link: exit {rc} after {time.monotonic() - t0:.1f} s")
    if a.write:
        _write(a, lines)
    return 0 if ok == len(rows) else 1


def _write(a, lines: list[str]) -> None:
    """docs/results.md's section: what was run, then the printed lines."""
    from sections import replace_section

    head = (f"## Uploads through a lossy link to ArduPlane SITL (`bench/bench_lossy_link.py`)\n\n"
            f"Default options{(' + ' + a.extra) if a.extra else ''}; three ArduPlane SITL instances behind "
            f"MAVLink-frame fault proxies ({a.drop:.0%} of frames dropped each way, 5 % duplicated, 10 % "
            "delayed 5–80 ms); after every fleet upload each vehicle is read back through a clean link.\n\n")
    if a.section != "lossy-link":
        head = head.replace("## Uploads", "### For comparison: uploads", 1)
    replace_section(ROOT / "docs" / "results.md", a.section, head + "```\n" + "\n".join(lines) + "\n```\n")


if __name__ == "__main__":
    sys.exit(main())
