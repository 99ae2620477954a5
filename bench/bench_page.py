#!/usr/bin/env python3
"""The mission page in a real headless Chromium: load time, the cost of one frame and the frame rate
while playing, file size — for fig10 and for the 24-aircraft bench layout (bench/fleet24.geojson) —
and the screenshot in docs/ (fig10 at half its mission time).

    python3 bench/bench_page.py [--write]      (--write: docs/results.md section "mission-page")

Needs Chromium (Debian's package `chromium`, or CHROMIUM=/path).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs_planner.cli import main as cli  # noqa: E402
from tests.cdp import Browser, find_chromium  # noqa: E402


def measure(b: Browser, page: Path) -> dict:
    t0 = time.perf_counter()
    b.open(page)
    load = time.perf_counter() - t0
    assert b.problems() == [], b.problems()
    cost = b.eval("gcsPage.frameCostMs(500)")
    # frames actually drawn while playing for 3 s (requestAnimationFrame, at the display's pace)
    fps = b.eval("""new Promise(res => { gcsPage.setTime(0); let n = 0, t0 = performance.now();
        document.getElementById('play').click();
        const f = () => { n++; if (performance.now() - t0 < 3000) requestAnimationFrame(f);
            else { document.getElementById('play').click(); res(n / ((performance.now() - t0) / 1000)); } };
        requestAnimationFrame(f); })""")
    return {"load_s": load, "frame_ms": cost, "fps": fps, "bytes": page.stat().st_size,
            "vehicles": b.eval("Object.keys(gcsPage.markerScreen()).length")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args()
    exe = find_chromium()
    if exe is None:
        print("no Chromium (apt-get install chromium, or CHROMIUM=/path)", file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, scen in (("fig10", ROOT / "missions" / "fig10.geojson"),
                           ("fleet24", ROOT / "bench" / "fleet24.geojson")):
            d = Path(tmp) / name
            assert cli(["plan", str(scen), "--out", str(d), "-q"]) == 0
            b = Browser(exe)
            try:
                r = measure(b, d / "mission.html")
                if name == "fig10":
                    b.eval("gcsPage.setTime(gcsPage.T / 2)")
                    b.eval("document.getElementById('path-uav3').dispatchEvent(new Event('mouseenter'))")
                    b.screenshot(ROOT / "docs" / "mission-page-fig10.png")
            finally:
                b.close()
            rows.append((name, r))
            print(name, r, flush=True)
    lines = ["## Mission page", "",
             "`DIR/mission.html` opened in headless Chromium on this machine (`python3 bench/bench_page.py`): "
             "frame = one slider update (every marker moved, closest pair found, chart cursor), fps = frames "
             "drawn while playing.", "",
             "| mission | vehicles | file size | load s | frame ms | fps while playing |",
             "| --- | --- | --- | --- | --- | --- |"]
    for name, r in rows:
        lines.append(f"| {name} | {r['vehicles']} | {r['bytes'] / 1024:.0f} KiB | {r['load_s']:.2f} | "
                     f"{r['frame_ms']:.2f} | {r['fps']:.0f} |")
    text = "\n".join(lines)
    print(text)
    if a.write:
        from sections import replace_section

        replace_section(ROOT / "docs" / "results.md", "mission-page", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
