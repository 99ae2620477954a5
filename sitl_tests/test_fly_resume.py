"""`fly` killed mid-flight and resumed, on the practice vehicles (the project's fixed-wing model behind real
MAVLink endpoints, 20x real time): one vehicle reboots while no `fly` runs, another after the resume.

The aircraft are simulated (nothing real can be rebooted on cue or flown 20x faster than real time); `fly`
is the command an operator runs, in its own process, killed with SIGKILL as a crashed laptop is.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs_planner.cli import main
from gcs_planner.journal import read_journal, runs_of
from gcs_planner.wind import Wind

from .conftest import ROOT, free_udp_port
from .fleet_process import FleetProcess
from .test_fly_closed_loop import FACTOR, GO_S, LEAD_S, _with_lead_in

KILL_AFTER_S = 60.0  # mission seconds after the first release
GAP_S = 10.0  # mission seconds without `fly`


def _catching_signals(p, timeout_s=20.0) -> float:
    """Waits until the process catches SIGINT and SIGTERM (its /proc status): the moment from which a stop is
    orderly. Before it (the interpreter starting, for tens of milliseconds) a signal takes its default
    action, as for any program. Returns how long that took after the launch."""
    t0 = time.monotonic()
    want = (1 << (signal.SIGINT - 1)) | (1 << (signal.SIGTERM - 1))
    while time.monotonic() - t0 < timeout_s:
        try:
            status = Path(f"/proc/{p.pid}/status").read_text()
        except FileNotFoundError:
            break
        m = re.search(r"^SigCgt:\s*([0-9a-f]+)", status, re.M)
        if m and int(m.group(1), 16) & want == want:
            return time.monotonic() - t0
        time.sleep(0.002)
    raise AssertionError(f"fly did not catch SIGINT and SIGTERM within {timeout_s} s of its launch")


def _fly_cmd(d, links, *extra):
    return [sys.executable, "-m", "gcs_planner", "fly", str(d), *links, "--time-factor", str(FACTOR),
            "--heartbeat-timeout", "2", "-q", *extra]


def test_fly_killed_and_resumed_keeps_every_arrival_and_the_record(tmp_path):
    plan = tmp_path / "plan"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(plan), "--no-plots", "-q"]) == 0
    d = tmp_path / "flown"
    stagger = {"uav1": 5.0, "uav2": -3.0, "uav3": -3.0, "uav4": 4.0}
    sc = _with_lead_in(plan, d, stagger)
    wind = Wind(0.0, 8.0)
    vids = [v.id for v in sc.vehicles]
    ports = {v: free_udp_port() for v in vids}
    links = [f"--link={v}=udpout:127.0.0.1:{ports[v]}" for v in vids]
    with FleetProcess(d / "scenario.geojson", ports, {v: 90 + k for k, v in enumerate(vids)}, FACTOR,
                      wind=(wind.from_deg, wind.speed_mps), telemetry_hz=50.0, duration_s=900.0,
                      airspeed_limits=(60.0, 140.0), hold=True) as fleet:
        assert main(["upload", str(d), *links, "-q"]) == 0
        assert main(["start", str(d), *links, "-q"]) == 0
        go = time.time() + GO_S
        start_unix = go + LEAD_S / FACTOR  # the mission clock's zero: the releases, give or take the stagger
        first = subprocess.Popen(_fly_cmd(d, links, "--start-time", f"{start_unix:.6f}"), cwd=ROOT,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        fleet.go(go)
        time.sleep(max(start_unix + KILL_AFTER_S / FACTOR - time.time(), 0.0))
        first.send_signal(signal.SIGKILL)
        killed_unix = time.time()
        first.communicate(timeout=10)
        fleet.reboot("uav3")  # while no `fly` runs: the resumed run must notice its clock restarted
        time.sleep(GAP_S / FACTOR)
        # without --resume a new run refuses to guess what the unfinished journal means
        refused = subprocess.run(_fly_cmd(d, links), cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert refused.returncode == 2 and "--resume" in refused.stderr, refused.stderr
        second = subprocess.Popen(_fly_cmd(d, links, "--resume"), cwd=ROOT, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        time.sleep(4.0)  # its start-up (about 2.5 s) and the first commands
        fleet.reboot("uav2")  # while the resumed run follows it
        out, err = second.communicate(timeout=300)
        print(err, file=sys.stderr)
    doc = json.loads((d / "fly.json").read_text())
    errs = {v: r["arrival_error_s"] for v, r in doc["vehicles"].items()}
    print(f"arrival errors {errs}; runs {doc['runs']}; gaps {doc['gaps']}")
    assert second.returncode == 0, (doc, err)
    assert all(e is not None and abs(e) <= 0.5 for e in errs.values()), errs
    # fly.json covers the whole flight: both runs, the gap between them marked
    assert [r["run"] for r in doc["runs"]] == [1, 2] and doc["runs"][0]["end"].startswith("killed")
    assert doc["runs"][1]["resume_of"] == 1 and doc["runs"][1]["end"] == "done"
    (gap,) = doc["gaps"]
    assert GAP_S <= gap["length_s"] <= GAP_S + 3.0 * FACTOR, gap  # the kill, the gap, the resumed start-up
    for vid, r in doc["vehicles"].items():
        lo, hi = r["window_eas_mps"]
        cmds = [c for c in r["commands"] if c["result"] != "no ACK"]
        assert {c["run"] for c in r["commands"]} == {1, 2}, r["commands"]  # commanded in both runs
        assert all(lo - 1e-3 <= c["eas_mps"] <= hi + 1e-3 for c in cmds), (vid, lo, hi, cmds)
        assert not [c for c in r["commands"] if gap["from_s"] < c["t_s"] < gap["to_s"]]
    # nothing commanded to a vehicle before its clock was (re-)established in that run, nor after a reboot
    # before it was measured again
    recs = read_journal(d / "fly.journal")
    killed = [r for r in recs if r["k"] == "run"][1]["u"]
    assert killed >= killed_unix
    run2 = runs_of(recs)[1]
    for vid in vids:
        ok = False
        for r in run2:
            if r.get("v") != vid:
                continue
            if r["k"] == "vclock":
                ok = True
            elif r["k"] == "reboot":
                ok = False
            elif r["k"] == "cmd":
                assert ok, f"{vid} commanded at {r['u']} before its clock was established"
    reboots = {r["v"]: r for r in run2 if r["k"] == "reboot"}
    assert set(reboots) == {"uav2", "uav3"}, reboots
    resumed = {r["v"] for r in run2 if r["k"] == "vclock" and r.get("resumed")}
    # their clocks taken on from the journal and checked (uav2 rebooted later); uav3's measured afresh
    assert resumed == {"uav1", "uav2", "uav4"}, resumed
    # --report rebuilds the same fly.json from the journal
    before = (d / "fly.json").read_text()
    (d / "fly.json").unlink()
    assert main(["fly", str(d), "--report", "-q"]) == 0
    assert json.loads((d / "fly.json").read_text()) == json.loads(before)


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_fly_stops_within_two_seconds_of_a_signal_at_any_moment(sig, code, tmp_path):
    """The signal at several instants, from the start-up (scipy loading, links opening, the mission check) to
    the clock window and the flight; two CPU burners beside it on this 2-core machine. Every time: the exit
    code, within 2 s, the journal ended and fly.json written for this run."""
    plan = tmp_path / "plan"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(plan), "--no-plots", "-q"]) == 0
    d = tmp_path / "flown"
    sc = _with_lead_in(plan, d, {"uav1": 0.0, "uav2": 0.0, "uav3": 0.0, "uav4": 0.0})
    vids = [v.id for v in sc.vehicles]
    ports = {v: free_udp_port() for v in vids}
    links = [f"--link={v}=udpout:127.0.0.1:{ports[v]}" for v in vids]
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        with FleetProcess(d / "scenario.geojson", ports, {v: 110 + k for k, v in enumerate(vids)}, FACTOR,
                          telemetry_hz=50.0, duration_s=900.0, hold=True) as fleet:
            assert main(["upload", str(d), *links, "-q"]) == 0
            assert main(["start", str(d), *links, "-q"]) == 0
            fleet.go(time.time() + 1.0)
            for after in (0.0, 0.3, 0.8, 1.2, 1.6, 2.0, 3.0, 6.0):
                p = subprocess.Popen(_fly_cmd(d, links, "--start-time", f"{time.time() + 2.0:.3f}", "--new"),
                                     cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                caught = _catching_signals(p)
                time.sleep(after)
                os.kill(p.pid, sig)
                t = time.monotonic()
                _, err = p.communicate(timeout=30)
                took = time.monotonic() - t
                print(f"signal {sig.name} {after} s after fly caught signals ({caught:.3f} s after its launch): "
                      f"exit {p.returncode} in {took:.2f} s")
                assert p.returncode == code and took <= 2.0, (after, p.returncode, took, err[-3000:])
                jp = d / "fly.journal"
                recs = read_journal(jp) if jp.exists() else []
                if any(r["k"] == "run" and r["pid"] == p.pid for r in recs):
                    assert recs[-1]["k"] == "end" and recs[-1]["reason"].startswith(
                        "terminated" if sig == signal.SIGTERM else "interrupted"), recs[-1]
                    doc = json.loads((d / "fly.json").read_text())
                    assert doc["interrupted"] is True and doc["runs"][-1]["pid"] == p.pid
                else:  # a signal before the journal was opened (while the command line and DIR are read)
                    assert after < 3.0, "fly had not opened its journal 3 s after its launch"
                    assert not (d / "fly.json").exists() or json.loads(
                        (d / "fly.json").read_text())["runs"][-1]["pid"] != p.pid
    finally:
        for b in burners:
            b.kill()
