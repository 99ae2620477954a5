"""A flight day from the runway rehearsed on practice vehicles, as the docs describe it: `practice` (on the
runway, a wind the plan does not know, one aircraft released 10 s late), `upload`, `start --arm` on the
take-off schedule, `fly`; at a time factor. Every command in a process of its own, as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from .conftest import ROOT

FACTOR = 20.0
PORT0 = 14761


def _cli(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "gcs_planner", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kw)


@pytest.mark.slow
def test_practice_day_from_the_runway_with_a_late_release(tmp_path):
    d = tmp_path / "day"
    r = subprocess.run([sys.executable, "-m", "gcs_planner", "plan", str(ROOT / "missions" / "sitl4-runway.geojson"),
                        "--out", str(d), "-q"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    vids = ["p1", "p2", "p3", "p4"]
    links = [a for k, v in enumerate(vids) for a in ("--link", f"{v}=udpout:127.0.0.1:{PORT0 + k}")]
    practice = _cli("practice", str(d), "--port", str(PORT0), "--time-factor", str(FACTOR), "--wind", "200", "3",
                    "--late", "p2=10", "--duration", "400")
    try:
        time.sleep(2.0)
        up = subprocess.run([sys.executable, "-m", "gcs_planner", "upload", str(d), *links, "-q"], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
        assert up.returncode == 0, up.stdout + up.stderr
        start = _cli("start", str(d), "--arm", "--time-factor", str(FACTOR), "--countdown", "3", *links)
        fly = _cli("fly", str(d), *links, "--time-factor", str(FACTOR), "--json")
        fly_out, _ = fly.communicate(timeout=240)
        start_out, _ = start.communicate(timeout=60)
    finally:
        practice.terminate()
        practice.communicate(timeout=20)
    assert start.returncode == 0, start_out
    summary = json.loads((d / "summary.json").read_text())
    first = min(v["takeoff_time_s"] for v in summary["vehicles"].values())
    assert "take-off schedule (mission clock)" in start_out and "started (take-off planned at" in start_out
    rec = json.loads((d / "start.json").read_text())
    assert all(v["started"] for v in rec["vehicles"].values())
    doc = json.loads((d / "fly.json").read_text())
    assert fly.returncode == 0, fly_out[-3000:]
    assert doc["clock"]["started_by"] == "start.json"
    assert doc["clock"]["start_unix_s"] == pytest.approx(rec["mission_clock_zero_unix_s"], abs=1e-3)
    errors = {v: r["arrival_error_s"] for v, r in doc["vehicles"].items()}
    assert all(e is not None and abs(e) <= 0.5 for e in errors.values()), errors
    # the late aircraft was commanded faster than the plan on its way to the release
    planned = summary["vehicles"]["p2"]["commanded_speed_mps"]
    assert max(c["eas_mps"] for c in doc["vehicles"]["p2"]["commands"]) > planned + 0.5
    # nothing commanded before the take-off schedule began
    assert all(c["t_s"] >= first for r in doc["vehicles"].values() for c in r["commands"])
    assert doc["separation_failure"] is None


def test_start_ctrl_c_stops_the_aircraft_not_yet_started_and_names_them(tmp_path):
    """SIGINT after the first take-off: exit 130, the first aircraft started, the others not (nothing sent to
    them), and start.json says so."""
    import signal

    d = tmp_path / "day"
    r = subprocess.run([sys.executable, "-m", "gcs_planner", "plan", str(ROOT / "missions" / "sitl4-runway.geojson"),
                        "--out", str(d), "-q"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    summary = json.loads((d / "summary.json").read_text())
    order = [e["vehicle"] for e in summary["schedule"]["runways"]["airfield"]["takeoffs"]]
    vids = ["p1", "p2", "p3", "p4"]
    port0 = PORT0 + 10
    links = [a for k, v in enumerate(vids) for a in ("--link", f"{v}=udpout:127.0.0.1:{port0 + k}")]
    practice = _cli("practice", str(d), "--port", str(port0), "--duration", "120")
    try:
        time.sleep(2.0)
        up = subprocess.run([sys.executable, "-m", "gcs_planner", "upload", str(d), *links, "-q"], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
        assert up.returncode == 0, up.stdout + up.stderr
        start = _cli("start", str(d), "--arm", "--countdown", "1", *links)
        deadline = time.time() + 60
        while time.time() < deadline and not (d / "start.json").exists():
            time.sleep(0.1)
        zero = json.loads((d / "start.json").read_text())["mission_clock_zero_unix_s"]
        time.sleep(max(zero + 5.0 - time.time(), 0.0))  # the first take-off (T+0.2 s) is 5 s past
        start.send_signal(signal.SIGINT)
        out, _ = start.communicate(timeout=20)
    finally:
        practice.terminate()
        practice.communicate(timeout=20)
    assert start.returncode == 130, out
    assert f"started (taking off or airborne): {order[0]};" in out, out
    assert "not started: " + ", ".join(order[1:]) in out, out
    rec = json.loads((d / "start.json").read_text())
    assert rec["vehicles"][order[0]]["started"] is True
    assert all(rec["vehicles"][v]["started"] is False for v in order[1:])
