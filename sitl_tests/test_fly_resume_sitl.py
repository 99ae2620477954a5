"""ArduPlane SITL: `fly` killed with SIGKILL 60 s after the first release and started again with --resume 10 s
later, four aircraft in a wind the plan does not know (planned for 3.5 m/s from 220 deg, flown in SIM_WIND 5 m/s
from 250 deg, as bench/bench_fly_sitl.py), the whole fleet on one ground-station port, speed-up 5. The resumed
run serves the live page and lingers 8 s after the arrivals: once p1 has arrived, the page's RTL control (refused
without the token) puts p1 in RTL."""

from __future__ import annotations

import json
import os
import socket
import time
import urllib.error
import urllib.request

import pytest

from gcs_planner.cli import main
from gcs_planner.journal import read_journal, runs_of

from .conftest import ROOT, free_udp_port

pytestmark = pytest.mark.skipif(not os.environ.get("ARDUPILOT_SITL"),
                                reason="set ARDUPILOT_SITL (and ARDUPILOT_SITL_PARM) to the ArduPlane SITL binary")


def _post(port: int, body: dict, token: str | None) -> int:
    req = urllib.request.Request(f"http://127.0.0.1:{port}/control", data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json", **({"X-Token": token} if token else {})})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


def _rtl_after_arrival(http_port: int, got: dict):
    """During the resumed run: the live page's control, without and then with the token, once p1 arrived."""
    from gcs_planner.journal import read_journal

    def during(d, err_path):
        end = time.monotonic() + 300
        token = None
        while token is None and time.monotonic() < end:
            for line in err_path.read_text().splitlines():
                if line.startswith("live page:"):
                    token = line.split("#token=", 1)[1].split()[0]
            time.sleep(0.1)
        got["no_token"] = _post(http_port, {"action": "rtl", "vehicle": "p1"}, None)
        got["wrong_token"] = _post(http_port, {"action": "rtl", "vehicle": "p1"}, "x" + (token or ""))
        while time.monotonic() < end:
            runs = runs_of(read_journal(d / "fly.journal"))
            if any(r["k"] == "set" and r.get("v") == "p1" and r["f"] == "arrival_t" for r in runs[-1]):
                break
            time.sleep(0.1)
        got["with_token"] = _post(http_port, {"action": "rtl", "vehicle": "p1"}, token)
    return during


def test_fly_killed_and_resumed_in_arduplane_sitl(tmp_path):
    from .sitl_flight import fly_one_port

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        http_port = s.getsockname()[1]
    got: dict = {}

    plan = tmp_path / "plan"
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(plan), "--no-plots", "-q",
                 "--timing-model", "arduplane", "--l1-period", "15", "--wp-radius", "50", "--wind", "220", "3.5"]) == 0
    res = fly_one_port(plan, tmp_path, free_udp_port(), speedup=5.0, first_instance=20,
                       params={"SIM_WIND_DIR": 250.0, "SIM_WIND_SPD": 5.0}, log=lambda *a: print(*a),
                       kill_resume=(60.0, 10.0), resume_extra=("--serve", f"127.0.0.1:{http_port}", "--linger", "8"),
                       during_resume=_rtl_after_arrival(http_port, got))
    fly = res["fly"]
    assert fly is not None, res["fly_stderr"]
    errs = {v: r["arrival_error_s"] for v, r in fly["vehicles"].items()}
    print(f"kill and resume: exit {res['fly_rc']}, arrival errors {errs}, runs {fly['runs']}, gaps {fly['gaps']}, "
          f"harness errors { {v: r['error_s'] for v, r in res['vehicles'].items()} }")
    assert res["fly_rc"] == 0, res["fly_stderr"]
    assert len(errs) == 4 and all(e is not None and abs(e) <= 0.5 for e in errs.values()), errs
    assert [r["run"] for r in fly["runs"]] == [1, 2] and fly["runs"][0]["end"].startswith("killed")
    (gap,) = fly["gaps"]
    assert gap["length_s"] >= 10.0, gap
    recs = read_journal(tmp_path / "flown" / "fly.journal")
    for vid, r in fly["vehicles"].items():
        lo, hi = r["window_eas_mps"]
        assert all(lo - 1e-3 <= c["eas_mps"] <= hi + 1e-3 for c in r["commands"]), (vid, r["commands"])
        assert not [c for c in r["commands"] if gap["from_s"] < c["t_s"] < gap["to_s"]]
        assert {c["run"] for c in r["commands"]} == {1, 2}, r["commands"]
    for run in runs_of(recs):  # no command to a vehicle before that run established its clock
        ok = set()
        for r in run:
            if r["k"] == "vclock":
                ok.add(r["v"])
            elif r["k"] == "cmd":
                assert r["v"] in ok, r
    assert res["fleet"]["min_separation_m"] >= fly["safety_distance_m"]
    # the live page's control reached the real autopilot: ArduPlane acknowledged it and its heartbeat said RTL
    assert got == {"no_token": 403, "wrong_token": 403, "with_token": 200}, got
    run2 = runs_of(recs)[-1]
    ack = [r for r in run2 if r["k"] == "op_ack" and r["v"] == "p1"]
    assert [a["result"] for a in ack] == ["MAV_RESULT_ACCEPTED"], ack
    modes = [r["mode"] for r in run2 if r["k"] == "mode" and r["v"] == "p1" and r["u"] >= ack[0]["u"] - 1.0]
    assert "RTL" in modes, modes
    assert fly["vehicles"]["p1"]["status"] == "aborted"  # after its arrival, which stands
