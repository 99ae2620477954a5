"""`fly --serve`: the live page in headless Chromium while `fly` follows the practice vehicles (the project's
fixed-wing model behind real MAVLink endpoints, 10x real time); the operator's controls from the page (with
and without the token) and from the terminal."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest

from gcs_planner.cli import main
from gcs_planner.journal import read_journal
from tests.cdp import Browser, find_chromium

from .conftest import ROOT, free_udp_port
from .fleet_process import FleetProcess
from .test_fly_closed_loop import LEAD_S, _with_lead_in

FACTOR = 10.0


def _wait(pred, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"{what}: not within {timeout_s} s")


def test_live_page_follows_the_telemetry_and_its_controls_need_the_token(tmp_path):
    exe = find_chromium()
    if exe is None:
        pytest.skip("no Chromium: install Debian's 'chromium' package (.ci/run does) or set CHROMIUM=/path/to/it")
    import socket

    plan = tmp_path / "plan"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(plan), "--no-plots", "-q"]) == 0
    d = tmp_path / "flown"
    sc = _with_lead_in(plan, d, {"uav1": 5.0, "uav2": -3.0, "uav3": -3.0, "uav4": 4.0})  # as the closed-loop test
    vids = [v.id for v in sc.vehicles]
    ports = {v: free_udp_port() for v in vids}
    links = [f"--link={v}=udpout:127.0.0.1:{ports[v]}" for v in vids]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        http_port = s.getsockname()[1]
    lines: list[str] = []
    browser = Browser(exe)
    try:
        with FleetProcess(d / "scenario.geojson", ports, {v: 130 + k for k, v in enumerate(vids)}, FACTOR,
                          wind=(0.0, 8.0), telemetry_hz=20.0, duration_s=900.0, hold=True) as fleet:
            assert main(["upload", str(d), *links, "-q"]) == 0
            assert main(["start", str(d), *links, "-q"]) == 0
            go = time.time() + 4.0
            p = subprocess.Popen([sys.executable, "-m", "gcs_planner", "fly", str(d), *links, "--time-factor",
                                  str(FACTOR), "--start-time", f"{go + LEAD_S / FACTOR:.6f}", "-q",
                                  "--serve", f"127.0.0.1:{http_port}", "--heartbeat-timeout", "20"], cwd=ROOT,
                                 stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            threading.Thread(target=lambda: lines.extend(p.stderr), daemon=True).start()
            fleet.go(go)
            url = _wait(lambda: next((ln.split()[2] for ln in lines if ln.startswith("live page:")), None), 30,
                        "fly printing the live page's address")
            token = url.split("#token=", 1)[1]
            assert url.startswith(f"http://127.0.0.1:{http_port}/#token=") and len(token) >= 20
            browser.open_url(url)
            _wait(lambda: browser.eval("Object.keys(gcsLive.markers).length") == len(vids), 30,
                  "a marker for every aircraft")
            time.sleep(max(go + 0.5 - time.time(), 0.0))  # the fleet holds at its first positions until `go`
            samples = []
            for _ in range(4):
                samples.append(browser.eval("Object.fromEntries(Object.entries(gcsLive.markers).map(([v, m]) => "
                                            "[v, [Number(m.dataset.x), Number(m.dataset.y)]]))"))
                time.sleep(1.0)
            assert browser.eval("gcsLive.updates") >= 6  # at least two a second
            # without the token nothing is done; with the page's own (from its address) the RTL reaches uav1
            bad = browser.eval("gcsLive.control('rtl', 'uav1', 'not-the-token')")
            assert bad["status"] == 403 and not bad["ok"]
            time.sleep(1.0)
            assert browser.eval("gcsLive.last.vehicles.uav1.mode") == "AUTO"
            browser.eval("document.querySelector('#live-row-uav1 button').click()")
            _wait(lambda: browser.eval("gcsLive.last.vehicles.uav1.mode") == "RTL", 10, "uav1 in RTL on the page")
            assert browser.eval("gcsLive.last.vehicles.uav1.status") == "aborted"
            p.stdin.write("hand uav2\n")  # the terminal's control
            p.stdin.flush()
            _wait(lambda: browser.eval("gcsLive.last.vehicles.uav2.status") == "handed back", 10, "uav2 handed back")
            own = f"http://127.0.0.1:{http_port}/"
            assert [m for m in browser.problems() if not m.startswith(f"network request: {own}")
                    and "403" not in m] == []  # only its own server asked, and the refused control's 403
            p.wait(timeout=120)
    finally:
        browser.close()
    recs = read_journal(d / "fly.journal")
    fixes = {}
    for r in recs:
        if r["k"] == "fix":
            fixes.setdefault(r["v"], []).append((r["x"], r["y"]))
    for smp in samples:  # every marker drawn was a fix the journal holds
        for v, (x, y) in smp.items():
            assert min(abs(x - fx) + abs(y - fy) for fx, fy in fixes[v]) < 0.01, (v, x, y)
    for v in vids:  # and the markers moved with the telemetry
        assert abs(samples[0][v][0] - samples[-1][v][0]) + abs(samples[0][v][1] - samples[-1][v][1]) > 100.0
    ops = [(r["k"], r.get("action"), r.get("v"), r.get("by"), r.get("result")) for r in recs if r["k"].startswith("op")]
    assert ("op", "rtl", "uav1", "page", None) in ops and ("op_ack", "rtl", "uav1", None, "MAV_RESULT_ACCEPTED") in ops
    assert ("op", "hand_back", "uav2", "terminal", None) in ops
    assert ("op_ack", "hand_back", "uav2", None, "MAV_RESULT_ACCEPTED") in ops
    assert not [o for o in ops if o[0] == "op" and o[2] == "uav1" and o[1] != "rtl"]  # the refused one left no trace
    doc = json.loads((d / "fly.json").read_text())
    assert doc["vehicles"]["uav1"]["status"] == "aborted" and doc["vehicles"]["uav2"]["status"] == "handed back"
    t_rtl = next(o["at_s"] for o in doc["operator"] if o["k"] == "op" and o["v"] == "uav1")
    assert not [c for c in doc["vehicles"]["uav1"]["commands"] if c["t_s"] > t_rtl + 0.5]  # nothing after the RTL
    for v in ("uav3", "uav4"):
        assert abs(doc["vehicles"][v]["arrival_error_s"]) <= 0.5, doc["vehicles"][v]
    assert p.returncode == 3  # two aircraft taken off their plan by the operator did not arrive
    assert any("uav1 did not arrive: aborted by the operator" in ln for ln in lines), lines
