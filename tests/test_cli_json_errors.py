"""--json prints a JSON error object for every non-zero exit."""

from __future__ import annotations

import json

from gcs_planner.cli import main

from .conftest import small_doc


def test_invalid_scenario_json_error(tmp_path, capsys):
    doc = small_doc()
    doc["features"][1]["properties"]["heading_deg"] = 400
    p = tmp_path / "bad.geojson"
    p.write_text(json.dumps(doc))
    assert main(["validate", str(p), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert err["exit_code"] == 2 and err["kind"] == "ScenarioError"
    assert any("heading_deg" in q for q in err["problems"])


def test_missing_file_and_infeasible_json_errors(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "none.geojson"), "--out", str(tmp_path / "o"), "--json"]) == 2
    assert json.loads(capsys.readouterr().out)["error"]["exit_code"] == 2
    doc = small_doc()
    doc["mission"]["safety_distance_m"] = 50000
    p = tmp_path / "far.geojson"
    p.write_text(json.dumps(doc))
    assert main(["plan", str(p), "--out", str(tmp_path / "o"), "--json", "--no-fallback", "-q"]) == 3
    err = json.loads(capsys.readouterr().out)["error"]
    assert err["exit_code"] == 3 and err["kind"] == "InfeasibleError" and err["attempts"]
