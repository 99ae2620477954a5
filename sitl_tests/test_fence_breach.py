"""The uploaded geofence acting in a real autopilot. ArduPlane SITL flies its plan: sitl4's p2, planned with
40 m of clearance and a 30 m fence margin, taking off on its release line. `start --arm --enable-fence` sets
FENCE_ENABLE / FENCE_TYPE / FENCE_ACTION; then the test (and only the test) sends the aircraft across the
obstacle "ridge". The autopilot must take the breach action (RTL, seen in its HEARTBEAT) before the aircraft
is inside the obstacle itself: the fence lies --fence-margin outside it.

Skipped with a reason unless ARDUPILOT_SITL names the binary (.ci/run sets it). Instance 18.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav
from shapely.geometry import Point

from gcs_planner.cli import main
from gcs_planner.scenario import load_scenario

from .ardupilot import ArduPlane, requires_sitl
from .conftest import ROOT

pytestmark = requires_sitl

ARDUPLANE_RTL = 11
ARDUPLANE_GUIDED = 15
# the fence this far outside the obstacles (sitl4 planned with 40 m of clearance, so the paths stay clear of it):
# ArduPlane SITL said "Polygon fence breached" about 11 m past a fence 12 m out at 25 m/s (~0.45 s late)
CLEARANCE_M = 40.0
MARGIN_M = 30.0


def test_arduplane_takes_its_breach_action_before_the_exclusion_zone(tmp_path, capsys):
    from .sitl_flight import flown_dir

    doc = json.loads((ROOT / "missions" / "sitl4.geojson").read_text())
    doc["mission"]["network"]["clearance_m"] = CLEARANCE_M
    src = tmp_path / "sitl4-clear.geojson"
    src.write_text(json.dumps(doc))
    d = tmp_path / "plan"
    assert main(["plan", str(src), "--out", str(d), "--no-plots", "-q", "--fence-margin", str(MARGIN_M)]) == 0
    flown = tmp_path / "flown"
    # the take-off 700 m behind p2's release point: inside the area (the inclusion fence)
    homes = flown_dir(d, flown, lead_m=700.0, lead_in_m=350.0)
    sc = load_scenario(flown / "scenario.geojson")
    k = [v.id for v in sc.vehicles].index("p2")
    plane = ArduPlane(18, homes[k], sysid=48, speedup=5.0).start()
    try:
        plane.boot()
        plane.wait_ready(90)
        link = f"--link=p2={plane.url(1)}"
        assert main(["upload", str(flown), link, "-q"]) == 0
        assert main(["start", str(flown), link, "--arm", "--enable-fence", "--json"]) == 0
        res = json.loads(capsys.readouterr().out)["p2"]
        assert res["fence"].startswith("enabled by start, breach action RTL"), res
        ridge = next(o for o in sc.obstacles if o.id == "ridge").polygon
        track: list = []  # (vehicle time, x, y, custom_mode)
        stop = threading.Event()
        conn = mavutil.mavlink_connection(plane.url(2), source_system=253, dialect="ardupilotmega")

        breach_at: list = []  # the last fix when the autopilot said the fence was breached (STATUSTEXT, at once)

        def watch():
            mode = None
            while not stop.is_set():
                m = conn.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT", "STATUSTEXT"], blocking=True,
                                    timeout=0.2)
                if m is None:
                    continue
                if m.get_type() == "STATUSTEXT" and "fence breached" in str(m.text).lower() and track:
                    breach_at.append(track[-1])
                elif m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 48:
                    mode = int(m.custom_mode)
                elif m.get_type() == "GLOBAL_POSITION_INT":
                    x, y = sc.frame.to_xy(m.lon / 1e7, m.lat / 1e7)
                    track.append((m.time_boot_ms / 1000.0, float(x), float(y), mode))

        conn.wait_heartbeat(timeout=10)
        conn.mav.request_data_stream_send(48, 1, mav.MAV_DATA_STREAM_POSITION, 10, 1)
        th = threading.Thread(target=watch, daemon=True)
        th.start()
        release = np.asarray(sc.vehicle("p2").xy)
        end = time.monotonic() + 120
        while time.monotonic() < end and not (track and np.hypot(*(np.asarray(track[-1][1:3]) - release)) < 80):
            time.sleep(0.2)  # until the aircraft is over its release point, on its mission
        assert track and np.hypot(*(np.asarray(track[-1][1:3]) - release)) < 80, "never reached the release point"
        # the test's own commands (an operator's mistake, a wrong mission). A guided destination inside the ridge
        # is refused by the fence itself; one beyond it, on the far side, is taken, and the way there crosses it
        def reposition(x: float, y: float) -> int | None:
            lon, lat = sc.frame.to_lonlat(x, y)
            c2 = mavutil.mavlink_connection(plane.url(1), source_system=252, dialect="ardupilotmega")
            try:
                c2.wait_heartbeat(timeout=10)
                for _ in range(3):
                    c2.mav.command_int_send(48, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_CMD_DO_REPOSITION, 0, 0,
                                            -1, mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0,
                                            int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), 100.0)
                    ack = c2.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
                    if ack is not None and int(ack.command) == mav.MAV_CMD_DO_REPOSITION:
                        return int(ack.result)
                return None
            finally:
                c2.close()

        c = ridge.centroid
        assert reposition(c.x, c.y) == mav.MAV_RESULT_DENIED  # into the zone: refused by the fence
        x1 = ridge.bounds[2] + 400.0
        y_now = track[-1][2]
        assert reposition(x1, y_now) == mav.MAV_RESULT_ACCEPTED  # beyond it: the straight way crosses the ridge
        end = time.monotonic() + 90
        while time.monotonic() < end and not any(t[3] == ARDUPLANE_RTL for t in track):
            time.sleep(0.2)
        stop.set()
        th.join(timeout=2)
        conn.close()
        guided = [t for t in track if t[3] == ARDUPLANE_GUIDED]
        rtl = next((t for t in track if t[3] == ARDUPLANE_RTL), None)
        modes = sorted({t[3] for t in track if t[3] is not None})
        assert guided, f"the aircraft never took the guided command (modes seen {modes}; {plane.statustext[-6:]})"
        assert rtl is not None, f"no RTL after the breach (last modes {[t[3] for t in track[-5:]]})"
        assert breach_at, "no 'fence breached' STATUSTEXT"
        b = breach_at[0]
        d_breach = ridge.exterior.distance(Point(b[1], b[2]))
        # RTL as the heartbeat (1 Hz) first shows it: up to a second after the switch, a bound on where it was
        d_rtl = ridge.exterior.distance(Point(rtl[1], rtl[2]))
        print(f"fence breach: said {d_breach:.1f} m outside the ridge (fence {MARGIN_M:g} m out), RTL seen "
              f"{d_rtl:.1f} m {'inside' if ridge.contains(Point(rtl[1], rtl[2])) else 'outside'}, "
              f"{b[0] - guided[0][0]:.1f} s after the guided command; statustext {plane.statustext[-2:]}")
        assert not ridge.contains(Point(b[1], b[2])) and d_breach > 0.0  # the action began outside the zone
        assert rtl[0] - b[0] <= 1.5  # and the mode was RTL by the next heartbeat
        # before the RTL the aircraft had headed for the ridge: the command was real, the fence stopped it
        first = np.asarray(guided[0][1:3])
        assert np.hypot(*(np.asarray(rtl[1:3]) - np.array([c.x, c.y]))) < np.hypot(*(first - np.array([c.x, c.y])))
        assert d_breach <= MARGIN_M + 15.0  # at the fence, not far off
    finally:
        plane.stop()
