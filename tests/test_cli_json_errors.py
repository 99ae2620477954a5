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


def test_the_console_entry_ends_plan_at_once_with_everything_written(tmp_path):
    """`python -m gcs_planner plan` (cli.run) ends the process with os._exit after plan: the JSON result
    and the messages still arrive whole, the directory is complete, and the exit codes are main's."""
    import subprocess
    import sys

    from .conftest import ROOT

    src = tmp_path / "small.geojson"
    src.write_text(json.dumps(small_doc()))
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "gcs_planner", "plan", str(src), "--out", str(out), "--json"],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)  # the whole result, flushed before the exit
    listed = json.loads((out / "manifest.json").read_text())["files"]
    assert set(doc["vehicles"]) == {"a", "b"} and {"a.plan", "b.plan", "map.png"} <= set(listed)
    assert sorted(f.name for f in out.iterdir()) == sorted([*listed, "manifest.json", "timings.json"])
    doc2 = small_doc()
    doc2["mission"]["safety_distance_m"] = 50000
    src.write_text(json.dumps(doc2))
    p = subprocess.run([sys.executable, "-m", "gcs_planner", "plan", str(src), "--out", str(tmp_path / "o2"),
                        "--no-fallback", "--json"], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 3 and json.loads(p.stdout)["error"]["exit_code"] == 3 and "error:" in p.stderr
    assert not (tmp_path / "o2").exists()
