"""The terminal tables keep their columns with long vehicle and target ids (ids may be 64 characters)."""

from __future__ import annotations

import copy
import json

from gcs_planner.cli import main

from .conftest import small_doc

LONG = "reconnaissance-aircraft-number-one-of-the-north-flight"


def _long_ids(tmp_path):
    doc = copy.deepcopy(small_doc())
    for f in doc["features"]:
        if f["properties"].get("id") == "a":
            f["properties"]["id"] = LONG
        if f["properties"].get("id") == "t1":
            f["properties"]["id"] = "the-bridge-over-the-river-north-of-the-town"
    p = tmp_path / "long.geojson"
    p.write_text(json.dumps(doc))
    return p


def _columns_line_up(lines: list[str], header: str) -> None:
    """Every row's second column starts where the header's does."""
    head = next(ln for ln in lines if ln.startswith(header))
    start = head.index(head.split()[1])
    rows = [ln for ln in lines[lines.index(head) + 1:] if ln and not ln.startswith("(")][:2]
    assert rows
    for r in rows:
        assert r[start - 1] == " " and r[start] != " ", (head, r)


def test_plan_validate_and_simulate_tables_line_up_with_long_ids(tmp_path, capsys):
    p = _long_ids(tmp_path)
    assert main(["validate", str(p)]) == 0
    lines = capsys.readouterr().out.splitlines()
    vrows = [ln for ln in lines if ln.startswith(("  vehicle ", "  target  "))]
    coords = {ln.index("47.") for ln in vrows}
    assert len(coords) == 1  # the coordinates start in one column
    d = tmp_path / "out"
    assert main(["plan", str(p), "--out", str(d), "--no-plots"]) == 0
    _columns_line_up(capsys.readouterr().out.splitlines(), "vehicle")
    assert main(["simulate", str(d)]) == 0
    _columns_line_up(capsys.readouterr().out.splitlines(), "vehicle")


def test_simulate_out_writes_a_run_of_its_own_and_leaves_dir_alone(tmp_path, capsys):
    from .conftest import ROOT

    d = tmp_path / "fig6"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(d), "-q"]) == 0
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    assert main(["simulate", str(d), "--out", str(tmp_path / "calm"), "-q"]) == 0
    assert main(["simulate", str(d), "--out", str(tmp_path / "windy"), "--wind", "0", "8", "-q"]) in (0, 3)
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before  # DIR is not touched
    for run in ("calm", "windy"):
        assert sorted(p.name for p in (tmp_path / run).iterdir()) == ["flight.html", "flight.json", "flight.png"]
    calm = json.loads((tmp_path / "calm" / "flight.json").read_text())
    windy = json.loads((tmp_path / "windy" / "flight.json").read_text())
    assert calm["settings"]["wind"] != windy["settings"]["wind"]  # two runs side by side, neither replaced


def test_a_single_aircraft_is_planned_written_and_verified(tmp_path, capsys):
    """One aircraft has no pair to measure: summary.json's min_separation_m is null (it was infinity, which is
    not JSON, and the plan failed as an internal error)."""
    doc = copy.deepcopy(small_doc())
    doc["features"] = [f for f in doc["features"] if f["properties"].get("id") not in ("b", "t2")]
    p = tmp_path / "one.geojson"
    p.write_text(json.dumps(doc))
    d = tmp_path / "out"
    assert main(["plan", str(p), "--out", str(d)]) == 0
    assert "one aircraft" in capsys.readouterr().out
    assert json.loads((d / "summary.json").read_text())["min_separation_m"] is None
    assert main(["verify", str(d), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["figures"].get("min_separation_m") is None
