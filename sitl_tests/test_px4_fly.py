"""`gcs-planner fly` against three PX4 SITL instances (SIH airplane, 3x speed-up) brings a
25 m/s plan made with ``--firmware px4`` to its targets on time and apart, although the releases are
staggered and one aircraft is commanded 5 % too fast at its release (disturbances the plan does not know;
SIH has no wind).

Times: each SIH instance keeps its own lockstep clock (sped up on two busy cores they run at 3.5-4.9
times the host's, not alike, and not steadily), so the fleet clock is each vehicle's own, counted from
one host instant: fly's zero (fly.json ``clock.zero_unix_s``). `fly` and the harness each read every
vehicle's clock at that instant on their own link (sitl_tests/px4_flight.py ``clock_epochs_at``).
Read at different instants, clocks 0.15-0.3 apart in rate put one aircraft 1 s off (CI, 2026-12-15);
at 5x the simulators were starved enough on a slow day for `fly` itself to miss by 1 s, at 4x two runs
agreed within 0.04 s, every arrival within 0.25 s. On a slower day (2026-12-17) 4x failed two CI rehearsals
of three (arrivals 0.56-2.3 s off; a quarter to most of the DO_CHANGE_SPEED commands never acknowledged,
the instances' clocks 3.4-4.4x, unalike); at 3x one run had every command acknowledged and every arrival
within 0.034 s."""

from __future__ import annotations

import json

import pytest

from .conftest import ROOT
from .px4 import requires_px4
from .px4_fly_process import fly_in_own_process

pytestmark = requires_px4
SPEEDUP = 3.0  # SIH lockstep speed-up (see the docstring)
LEAD_M = 1500.0  # run-ins 1.5 km, the climb ending amid them: the shortest flight (bench/ flies 2.5 km)
# each instance starts near its own run-in (px4_flight.own_start): 4.6 km to the release instead of 8.9 km
# from SIH's one start point, which took 40-50 s more per test (the benches keep the common start)
ALIGNMENT_S = 0.5  # what the harness's independent reading of the clocks may add (measured <= 0.07 s)
PACED_S = 2.5  # releases vs the designed stagger, with the run-ins paced (measured: 1.2 s)


def _paced_off(res) -> dict:
    """The releases' offsets from the designed stagger beyond PACED_S (empty when the flight was paced as
    designed)."""
    rel = {vid: r["release_s"] for vid, r in res["common"]["vehicles"].items()}
    if any(t is None for t in rel.values()):
        return {vid: t for vid, t in rel.items() if t is None}
    want = {vid: (res.get("stagger_s") or {}).get(vid, 0.0) for vid in rel}
    first = min(rel, key=rel.get)
    off = {vid: (rel[vid] - rel[first]) - (want[vid] - want[first]) for vid in rel}
    return {vid: round(o, 2) for vid, o in off.items() if abs(o) > PACED_S}


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """The flight in a fresh interpreter (px4_fly_process.py says why), `fly` in one of its own. Flown once
    more when its releases did not come as designed: then the experiment did not take place (seen once in a
    full suite: one SIH instance's climb stalled for about 40 s of its own clock, its release 20 s late,
    beyond what pacing the run-ins can make up), and `fly` is judged on a flight that had the designed
    disturbances only. test_the_disturbances_were_real checks the flight that is judged."""
    for attempt in (1, 2):
        got = fly_in_own_process(ROOT / "missions" / "uav25.geojson", tmp_path_factory.mktemp("px4fly"), LEAD_M,
                                 SPEEDUP)
        off = _paced_off(got[1])
        if not off:
            break
        print(f"flight {attempt}: releases off the designed stagger by {off} s (more than {PACED_S} s)"
              + ("; flying again" if attempt == 1 else ""))
    return got


def test_fly_brings_the_px4_fleet_on_time(flown):
    d, res, rc, fly = flown
    print(json.dumps({"common": res["common"], "pacing": res["pacing"], "fly": fly}, indent=1))
    assert rc == 0 and fly is not None and fly["ok"]
    for vid, r in fly["vehicles"].items():
        assert r["arrival_error_s"] is not None and abs(r["arrival_error_s"]) <= 0.5, (vid, r)
        assert any(c["result"] == "MAV_RESULT_ACCEPTED" for c in r["commands"]), (vid, r["commands"])
        assert r["clock_rate"] > 1.0  # the vehicle clock ran sped up, and fly measured it
    # the independent measurement on the harness's own link and clock alignment
    for vid, r in res["common"]["vehicles"].items():
        assert r["error_s"] is not None and abs(r["error_s"]) <= 0.5 + ALIGNMENT_S, (vid, r)
    assert res["common"]["min_separation_m"] >= fly["safety_distance_m"]


def test_the_disturbances_were_real(flown):
    """The releases came as staggered as designed (the harness paces the run-ins; within PACED_S of it),
    seconds apart, and `fly` commanded the too-fast aircraft after its release."""
    d, res, rc, fly = flown
    rel = {vid: r["release_s"] for vid, r in res["common"]["vehicles"].items()}
    assert max(rel.values()) - min(rel.values()) >= 3.0, rel
    assert res["speed_scale"] and res["stagger_s"]
    assert not _paced_off(res), (rel, res["stagger_s"], res["pacing"])
    for vid in res["speed_scale"]:  # its mission's DO_CHANGE_SPEED at the release was overridden after it
        r = fly["vehicles"][vid]
        after = [c for c in r["commands"]
                 if c["t_s"] >= r["release_crossing_s"] and c["result"] == "MAV_RESULT_ACCEPTED"]
        assert after, r["commands"]
