"""verify looks at the exit leg and at the clearance the scenario asks for; plan shortens an exit leg that
would run into an obstacle, a threat or out of the area."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs_planner.cli import main
from gcs_planner.mavlink.files import read_plan, write_plan, write_waypoints

from .conftest import small_doc


def _plan(tmp_path, doc, name="out", quiet=True):
    src = tmp_path / f"{name}.geojson"
    src.write_text(json.dumps(doc))
    d = tmp_path / name
    rc = main(["plan", str(src), "--out", str(d), "--no-plots", *(["-q"] if quiet else [])])
    return rc, d


def _blocked_exit(doc):
    # t2 (8.47, 47.37) is approached heading east (90): a wall 500 m east of it across the exit leg
    wall = [[8.4765, 47.365], [8.478, 47.365], [8.478, 47.375], [8.4765, 47.375], [8.4765, 47.365]]
    doc["features"].append({"type": "Feature", "properties": {"kind": "obstacle", "id": "wall"},
                            "geometry": {"type": "Polygon", "coordinates": [wall]}})
    return doc


def test_an_exit_leg_into_an_obstacle_is_shortened_and_said(tmp_path, capsys):
    rc, d = _plan(tmp_path, _blocked_exit(small_doc()), quiet=False)
    assert rc == 0
    err = capsys.readouterr().err
    assert "the exit leg of 1000 m past t2 crosses obstacle 'wall': shortened to" in err, err
    assert main(["verify", str(d), "-q"]) == 0


def test_verify_fails_an_exit_leg_into_an_obstacle(tmp_path, capsys):
    """The same scenario planned with the obstacle added afterwards: the files' exit leg crosses it."""
    rc, d = _plan(tmp_path, small_doc())
    assert rc == 0
    (d / "scenario.geojson").write_text(json.dumps(_blocked_exit(small_doc())))
    assert main(["verify", str(d), "-q"]) == 3
    err = capsys.readouterr().err
    assert "the exit leg past t2 enters an obstacle or threat" in err, err


def test_verify_fails_an_exit_leg_out_of_the_area(tmp_path, capsys):
    rc, d = _plan(tmp_path, small_doc())
    assert rc == 0
    summary = json.loads((d / "summary.json").read_text())
    vid = next(v for v, r in summary["vehicles"].items() if r["target"] == "t2")
    home, items, _ = read_plan(d / f"{vid}.plan")
    last = items[-1]
    items[-1] = type(last)(**{**{f: getattr(last, f) for f in last.__dataclass_fields__}, "y": 8.6})  # far east
    write_plan(d / f"{vid}.plan", items, home, cruise_speed=50.0)
    write_waypoints(d / f"{vid}.waypoints", items, home)
    assert main(["verify", str(d), "-q"]) == 3
    assert f"{vid}: the exit leg past t2 leaves the operating area" in capsys.readouterr().err


def test_verify_checks_the_clearance_the_scenario_asks_for(tmp_path, capsys):
    rc, d = _plan(tmp_path, small_doc())
    assert rc == 0
    assert main(["verify", str(d), "-q"]) == 0
    doc = json.loads((d / "scenario.geojson").read_text())
    doc["mission"]["network"]["clearance_m"] = 900  # more than any path keeps from the hill or the threat
    (d / "scenario.geojson").write_text(json.dumps(doc))
    assert main(["verify", str(d), "-q"]) == 3
    err = capsys.readouterr().err
    assert "the scenario asks for 900 m (network.clearance_m" in err, err


def test_plan_never_writes_files_that_fail_verify(tmp_path, capsys, monkeypatch):
    """plan runs verify's checks on the finished files before it moves them in: a failure is exit 3 and
    leaves the previous output exactly as it was."""
    import gcs_planner.verify as verify

    rc, d = _plan(tmp_path, small_doc())
    assert rc == 0
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    assert json.loads((d / "summary.json").read_text())["checked_before_write"]["failures"] == 0
    real = verify.verify_dir

    def failing(sc, out_dir, **kw):
        res = real(sc, out_dir, **kw)
        res["failures"].append("a: one waypoint turns 10.0 deg (max 10)")
        return res

    monkeypatch.setattr(verify, "verify_dir", failing)
    src = tmp_path / "out.geojson"
    # a plan failing its own check is a bug in gcs-planner, not an infeasible mission: exit 1
    assert main(["plan", str(src), "--out", str(d), "--no-plots", "--seed", "7", "--json"]) == 1
    captured = capsys.readouterr()
    err = json.loads(captured.out)["error"]
    assert err["kind"] == "InternalError" and err["exit_code"] == 1 and "Traceback" in captured.err
    err = err["message"]
    assert "fail 1 of verify's checks, so nothing was written: a: one waypoint turns 10.0 deg" in err
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_plans_over_seeds_and_speeds_pass_verify(tmp_path):
    """25, 50 and 100 m/s (turn radius 250 m ... 1 km) at five seeds each: every plan is written (its own
    pre-write check passed) and re-verifies from the files."""
    import copy

    base = small_doc()
    for speed in (25, 50, 100):
        for seed in range(1, 6):
            doc = copy.deepcopy(base)
            a = speed / 10.0  # turn radius v^2 / a = 10 v: 250 m at 25 m/s, 1 km at 100 m/s
            doc["mission"]["vehicle"].update(speed_mps=speed, max_lateral_accel_mps2=a,
                                             maneuver_lateral_accels_mps2=[a, a / 2])
            doc["mission"]["network"]["seed"] = seed
            rc, d = _plan(tmp_path, doc, name=f"v{speed}s{seed}")
            assert rc == 0, (speed, seed)
            assert main(["verify", str(d), "-q"]) == 0, (speed, seed)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_min_separation_skipping_far_pairs_gives_every_pair_measured(seed, monkeypatch):
    """checks.min_separation_at leaves out the pairs its chunk-box bound keeps further apart than the closest
    so far: the same distance, pair and step as measuring every pair, with tracks of different lengths,
    vehicles sharing targets (the exemption) and near misses."""
    from gcs_planner.checks import min_separation_at
    from gcs_planner.separation import SeparationRule, closest_approach, shared_target_exemption

    rng = np.random.default_rng(seed)
    targets = rng.uniform(-2000, 2000, (3, 2))
    tracks = {}
    for n in range(9):
        k = int(rng.integers(1, 400))
        start = rng.uniform(-20000, 20000, 2)
        tgt = targets[n % 3]
        steps = np.linspace(0.0, 1.0, k)[:, None]
        wobble = rng.normal(0, 300, (k, 2)).cumsum(0) * 0.05
        tracks[f"v{n}"] = (start + (tgt - start) * steps + wobble, tgt)
    ids = list(tracks)
    want = (float("inf"), None, -1)
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            (pa, ta), (pb, tb) = tracks[ids[a]], tracks[ids[b]]
            d, k = closest_approach(pa, pb, shared_target_exemption(pa, pb, ta, tb, 500.0))
            if d < want[0]:
                want = (d, (ids[a], ids[b]), k)
    from gcs_planner import checks

    measured = []
    monkeypatch.setattr(checks, "closest_approach", lambda *a: measured.append(1) or closest_approach(*a))
    assert min_separation_at(tracks, SeparationRule(500.0, shared_target_exempt=True)) == want
    assert np.isfinite(want[0]) and 0 < len(measured) < len(ids) * (len(ids) - 1) // 2  # some pairs were left out
