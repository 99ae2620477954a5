"""An infeasible plan explains itself: attempts grouped by cause, one line each, with numbers to act on."""

from __future__ import annotations

import json
import re

from gcs_planner.cli import main

from .conftest import ROOT


def _plan(tmp_path, mutate, *extra):
    doc = json.loads((ROOT / "missions" / "sitl4.geojson").read_text())
    mutate(doc["mission"])
    src = tmp_path / "s.geojson"
    src.write_text(json.dumps(doc))
    return main(["plan", str(src), "--out", str(tmp_path / "out"), "--no-plots", "-q", *extra]), src


def test_speed_window_too_narrow_is_one_line_per_vehicle_with_the_tolerance_needed(tmp_path, capsys):
    rc, src = _plan(tmp_path, lambda m: m["vehicle"].update(speed_tolerance=0.002))
    assert rc == 3
    err = capsys.readouterr().err
    causes = [ln for ln in err.splitlines() if ln.startswith("  - ")]
    assert err.startswith("error: no feasible coordinated plan after 18 attempts (seeds 1, 2, 3; 120, 180, 240 lines)")
    # 18 attempts, 3 distinct causes: each line names its vehicle, its attempts and the tolerance it needs
    assert len(causes) == 3 and len({c.split(":")[0] for c in causes}) == 3, err
    need = [float(x) for x in re.findall(r"speed_tolerance >= ([\d.]+)", err)]
    assert len(need) == 3 and all(0.002 < x < 0.01 for x in need)
    assert sum(len(re.search(r"\(attempts? ([\d, ]+)\)", c).group(1).split(",")) for c in causes) == 18
    doc = json.loads(src.read_text())
    doc["mission"]["vehicle"]["speed_tolerance"] = max(need) + 0.001
    src.write_text(json.dumps(doc))
    assert main(["plan", str(src), "--out", str(tmp_path / "out"), "--no-plots", "-q"]) == 0


def test_separation_causes_name_the_pair_and_the_distance_the_geometry_allows(tmp_path, capsys):
    rc, _ = _plan(tmp_path, lambda m: m.update(safety_distance_m=3000), "--no-fallback")
    assert rc == 3
    err = capsys.readouterr().err
    m = re.search(r"  - (p\d): all \d+ closest candidate paths come closer than 3004 m to (p\d)[^,]*, the best keeps "
                  r"(\d+) m \(attempt 1\) -> a safety_distance_m of at most (\d+) m would let the best of them pass",
                  err)
    assert m, err
    # paths are planned 4 m further apart than the safety distance (both polylines' 2 m cross-track tolerance)
    assert m.group(1) != m.group(2) and abs(int(m.group(4)) - (int(m.group(3)) - 4)) <= 1 and 0 < int(m.group(3)) < 3000
    assert "planned 4 m further apart" in err
