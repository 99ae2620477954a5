"""A re-plan replaces the output directory as a whole."""

from __future__ import annotations

import json

from gcs_planner.cli import main

from .conftest import ROOT, small_doc


def test_replan_leaves_no_stale_files(tmp_path):
    out = tmp_path / "out"
    assert main(["plan", str(ROOT / "missions" / "sitl3seq.geojson"), "--out", str(out), "--no-plots", "-q"]) == 0
    assert (out / "s3.plan").exists()
    (out / "flight.json").write_text("{}")
    p = tmp_path / "small.geojson"
    p.write_text(json.dumps(small_doc()))
    assert main(["plan", str(p), "--out", str(out), "--no-plots", "-q"]) == 0
    names = sorted(f.name for f in out.iterdir())
    assert "s3.plan" not in names and "flight.json" not in names and "a.plan" in names
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".out.")]  # no temporary left behind


def test_failed_plan_keeps_the_old_directory(tmp_path):
    out = tmp_path / "out"
    assert main(["plan", str(ROOT / "missions" / "sitl3seq.geojson"), "--out", str(out), "--no-plots", "-q"]) == 0
    before = sorted(f.name for f in out.iterdir())
    doc = small_doc()
    doc["mission"]["safety_distance_m"] = 50000  # infeasible
    p = tmp_path / "bad.geojson"
    p.write_text(json.dumps(doc))
    assert main(["plan", str(p), "--out", str(out), "--no-plots", "-q", "--no-fallback"]) == 3
    assert sorted(f.name for f in out.iterdir()) == before
