"""A fleet of ArduPlane SITL instances behind one ground-station port, told apart by system id: the whole
flight over one port (upload with read-back, start --arm, fly), a fleet upload through that port with
loss, duplication and reordering, and the wrong plan directory refused before anything is started.

Skipped with a reason unless ARDUPILOT_SITL names the binary (.ci/run sets it). Instances 10-13.
"""

from __future__ import annotations

import json
import time

import pytest

from gcs_planner.cli import main
from gcs_planner.mavlink.encode import ARDUPILOT, compare_readback
from gcs_planner.mavlink.files import read_plan
from gcs_planner.mavlink.router import UdpRouter

from .ardupilot import ArduPlaneFleet, requires_sitl
from .conftest import ROOT, free_udp_port

pytestmark = requires_sitl

HOMES = [(47.40 + 0.01 * k, 8.20, 500.0, 90.0) for k in range(4)]
VIDS = ["p1", "p2", "p3", "p4"]
SYSIDS = {v: 41 + k for k, v in enumerate(VIDS)}


def _plan(out, *extra) -> None:
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(out), "--no-plots", "-q",
                 "--l1-period", "15", "--wp-radius", "50", *extra]) == 0


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    """Plan A (the ArduPlane timing model) and plan B (geometric timing: other speeds), same vehicle ids."""
    d = tmp_path_factory.mktemp("one-port")
    _plan(d / "A", "--timing-model", "arduplane")
    _plan(d / "B")
    assert compare_readback(read_plan(d / "A" / "p1.plan")[1], read_plan(d / "B" / "p1.plan")[1], ARDUPILOT)
    return d / "A", d / "B"


def test_four_aircraft_upload_start_and_fly_over_one_port(plans, tmp_path):
    from .sitl_flight import fly_one_port

    res = fly_one_port(plans[0], tmp_path, free_udp_port(), speedup=5.0, first_instance=10,
                       log=lambda *a: print(*a))
    fly = res["fly"]
    assert fly is not None, res["fly_stderr"]
    errs = {v: r["arrival_error_s"] for v, r in fly["vehicles"].items()}
    print(f"one port: fly exit {res['fly_rc']}, arrival errors {errs}, measured separation "
          f"{fly['measured_min_separation_m']} m, wall {res['wall_s']} s, harness errors "
          f"{ {v: r['error_s'] for v, r in res['vehicles'].items()} }")
    assert res["fly_rc"] == 0, res["fly_stderr"]
    assert len(errs) == 4 and all(e is not None and abs(e) <= 1.0 for e in errs.values()), errs
    assert all(r["mission_check"] == "holds the plan's mission" and r["commands"] for r in fly["vehicles"].values())
    assert {v: r["sysid"] for v, r in fly["vehicles"].items()} == {f"p{k + 1}": 31 + k for k in range(4)}
    assert res["fleet"]["min_separation_m"] >= fly["safety_distance_m"]


@pytest.fixture(scope="module")
def fleet():
    with ArduPlaneFleet(HOMES, first=10, sysid0=41) as f:
        f.boot(gps=True, timeout_s=90)
        yield f


def _router_links(port: int) -> list[str]:
    return [f"--link={v}=udpout:127.0.0.1:{port}" for v in VIDS] + [f"--sysid={v}={n}" for v, n in SYSIDS.items()]


def test_fleet_upload_through_one_lossy_port_with_default_options(plans, fleet, capsys):
    """One router port in front of the fleet (mavlink/router.py), and between it and each aircraft a
    MAVLink-frame fault proxy: 30 % of frames dropped each way, 5 % duplicated, 10 % delayed 5-80 ms
    (reordered). A fleet upload with the default options over the one port verifies every vehicle, and
    each holds its plan when read back through a clean link."""
    from .harness import FrameFaultProxy

    proxies = []
    try:
        for k, p in enumerate(fleet.planes):
            proxies.append(FrameFaultProxy(free_udp_port(), p.port(1), drop=0.3, dup=0.05, delay=0.1,
                                           seed=300 + k).start())
        with UdpRouter(free_udp_port(), [int(x.udp.getsockname()[1]) for x in proxies]) as router:
            t0 = time.monotonic()
            rc = main(["upload", str(plans[0]), *_router_links(router.port), "--json"])
            took = time.monotonic() - t0
            out = capsys.readouterr()
        doc = json.loads(out.out)
        assert rc == 0, (out.err, [x.stats for x in proxies])
        assert [(v["vehicle"], v["sysid"], v["verified"]) for v in doc["vehicles"]] == \
            [(v, SYSIDS[v], True) for v in VIDS]
        for vid, p in zip(VIDS, fleet.planes):
            assert compare_readback(read_plan(plans[0] / f"{vid}.plan")[1], p.mission(), ARDUPILOT) == [], vid
        assert all(x.stats["dropped"] > 100 and x.stats["duplicated"] > 0 and x.stats["delayed"] > 0
                   for x in proxies)
        print(f"one lossy port: {took:.1f} s, retries {[v['retries'] for v in doc['vehicles']]}")
    finally:
        for x in proxies:
            x.stop()


def test_the_wrong_directory_is_refused_before_anything_starts(plans, fleet, capsys):
    """Plan A on board; `start B --arm` (same vehicle ids): exit 4, each vehicle named, none armed or switched
    to AUTO; `fly B` commands none of them."""
    rc = main(["upload", str(plans[0]), *[f"--link={v}={p.url(1)}" for v, p in zip(VIDS, fleet.planes)], "-q"])
    assert rc == 0
    rc = main(["start", str(plans[1]), "--arm", *[f"--link={v}={p.url(1)}" for v, p in zip(VIDS, fleet.planes)],
               *[f"--sysid={v}={n}" for v, n in SYSIDS.items()], "--json"])
    out = capsys.readouterr()
    results = json.loads(out.out)
    assert rc == 4, out
    for vid in VIDS:
        assert "does not hold the plan's mission" in results[vid]["error"], results[vid]
    time.sleep(1.0)
    for p in fleet.planes:
        hb = p.last_hb
        assert not (int(hb.base_mode) & 128), "armed"  # MAV_MODE_FLAG_SAFETY_ARMED
        assert int(hb.custom_mode) != 10, "in AUTO"
    rc = main(["fly", str(plans[1]), *[f"--link={v}={p.url(1)}" for v, p in zip(VIDS, fleet.planes)],
               "--timeout", "5", "--heartbeat-timeout", "5", "-q"])
    doc = json.loads((plans[1] / "fly.json").read_text())
    assert rc == 4
    for vid in VIDS:
        r = doc["vehicles"][vid]
        assert r["status"] == "failed" and r["error"].startswith("not commanded: it holds another mission")
        assert r["commands"] == []
