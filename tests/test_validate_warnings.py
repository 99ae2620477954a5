"""`validate` says where the scenario is and warns about plausible mistakes; internal errors stay internal."""

from __future__ import annotations

import json

import pytest

from gcs_planner.cli import main

from .conftest import small_doc


def _run(tmp_path, doc, *args):
    p = tmp_path / "s.geojson"
    p.write_text(json.dumps(doc))
    return main(["validate", str(p), *args])


def _feature(doc, fid):
    return next(f for f in doc["features"] if f["properties"].get("id") == fid)


def test_validate_prints_the_place_and_every_vehicle_and_target(tmp_path, capsys):
    assert _run(tmp_path, small_doc()) == 0
    out, err = capsys.readouterr()
    assert "2 vehicles, 2 targets, 1 obstacle, 1 threat" in out  # singular where it is one
    assert "centred at 47.40000°N 8.40000°E" in out
    assert "vehicle a" in out and "heading 90°" in out and "target  t2" in out and "approach 90°" in out
    assert "warning" not in err


def _radians(doc):
    for f in doc["features"]:
        p = f["properties"]
        if p["kind"] == "vehicle":
            p["heading_deg"] = 1.5708
        elif p["kind"] == "target":
            p["approach_heading_deg"] = 0.7854 if p["id"] == "t1" else 1.5708
    return doc


def _close_headings(doc):
    doc["features"] = [f for f in doc["features"] if f["properties"].get("id") != "t2"]
    _feature(doc, "t1")["properties"]["approach_heading_deg"] = [0, 6]
    return doc


def _big_radius(doc):
    doc["mission"]["vehicle"] = {"speed_mps": 180, "speed_tolerance": 0.1, "max_lateral_accel_mps2": 2,
                                 "maneuver_lateral_accels_mps2": [2]}
    return doc


def _in_hole(doc):
    # a ring-shaped obstacle around target t2 (8.47, 47.37)
    outer = [[8.455, 47.36], [8.485, 47.36], [8.485, 47.38], [8.455, 47.38], [8.455, 47.36]]
    inner = [[8.465, 47.365], [8.475, 47.365], [8.475, 47.375], [8.465, 47.375], [8.465, 47.365]]
    doc["features"].append({"type": "Feature", "properties": {"kind": "obstacle", "id": "ring"},
                            "geometry": {"type": "Polygon", "coordinates": [outer, inner]}})
    return doc


def _too_close(doc):
    # t1 (8.47, 47.42) is approached heading north: a wall 200 m south of it blocks the straight leg
    wall = [[8.465, 47.4175], [8.475, 47.4175], [8.475, 47.418], [8.465, 47.418], [8.465, 47.4175]]
    doc["features"].append({"type": "Feature", "properties": {"kind": "obstacle", "id": "wall"},
                            "geometry": {"type": "Polygon", "coordinates": [wall]}})
    return doc


@pytest.mark.parametrize("mutate, text", [
    (_radians, "were they given in radians?"),
    (_close_headings, "approach headings 0 and 6 deg are only 6.0 deg apart"),
    (_big_radius, "minimum turn radius 16200 m"),
    (_in_hole, "target 't2' lies in a hole of obstacle 'ring'"),
    (_too_close, "target 't1' is closer than one turn radius (500 m) to obstacle 'wall'"),
], ids=["radians", "close-headings", "big-radius", "in-hole", "too-close"])
def test_warnings_and_strict(tmp_path, capsys, mutate, text):
    doc = mutate(small_doc())
    assert _run(tmp_path, doc) == 0
    err = capsys.readouterr().err
    assert f"warning: {text}" in err or (text in err and "warning:" in err), err
    assert _run(tmp_path, doc, "--strict") == 2
    assert "--strict" in capsys.readouterr().err


def test_strict_json_prints_the_summary_and_then_the_error(tmp_path, capsys):
    assert _run(tmp_path, _radians(small_doc()), "--strict", "--json") == 2
    text = capsys.readouterr().out
    first, _, rest = text.partition("\n}\n")
    summary, error = json.loads(first + "\n}"), json.loads(rest)
    assert summary["warnings"] and "radians" in summary["warnings"][0]
    assert error["error"]["exit_code"] == 2 and "--strict" in error["error"]["message"]


def test_an_internal_error_while_loading_is_exit_1_not_invalid_input(tmp_path, capsys, monkeypatch):
    """Only the scenario's own validation reports bad input; a bug elsewhere is a bug (exit 1, traceback)."""
    import gcs_planner.scenario as scenario

    def broken(*a, **k):
        raise ValueError("boom inside the frame")

    monkeypatch.setattr(scenario.LocalFrame, "around", broken)
    assert _run(tmp_path, small_doc()) == 1
    err = capsys.readouterr().err
    assert "boom inside the frame" in err and "internal error" in err and "malformed scenario" not in err


def test_plan_repeats_validates_warnings_before_it_plans(tmp_path, capsys):
    """Headings that look like radians: `plan` says so first (as `validate` does), whatever the planning then
    makes of them; a scenario without such mistakes gets no warning."""
    p = tmp_path / "r.geojson"
    p.write_text(json.dumps(_radians(small_doc())))
    main(["plan", str(p), "--out", str(tmp_path / "r"), "--no-plots", "--no-fallback"])
    err = capsys.readouterr().err
    assert "warning: every heading is at most 1.57: were they given in radians?" in err
    p = tmp_path / "ok.geojson"
    p.write_text(json.dumps(small_doc()))
    assert main(["plan", str(p), "--out", str(tmp_path / "ok"), "--no-plots"]) == 0
    assert "warning" not in capsys.readouterr().err
