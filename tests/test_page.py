"""The mission page (DIR/mission.html): self-contained, and in a real headless Chromium it loads without
errors or network requests and puts every aircraft where its timed path says, at any slider time."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from gcs_planner.cli import main

from .cdp import Browser, find_chromium
from .conftest import ROOT


@pytest.fixture(scope="module")
def fig10_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("page") / "fig10"
    assert main(["plan", str(ROOT / "missions" / "fig10.geojson"), "--out", str(d), "-q"]) == 0
    return d


@pytest.fixture(scope="module")
def browser():
    exe = find_chromium()
    if exe is None:
        pytest.skip("no Chromium: install Debian's 'chromium' package (.ci/run does) or set CHROMIUM=/path/to/it")
    b = Browser(exe)
    yield b
    b.close()


def test_plan_writes_a_self_contained_page_listed_in_the_manifest(fig10_dir):
    html = (fig10_dir / "mission.html").read_text()
    manifest = json.loads((fig10_dir / "manifest.json").read_text())
    assert "mission.html" in manifest["files"]
    # nothing to fetch: no external script, style, image or font; the only URL is the SVG namespace name
    assert not re.search(r"""(src|href)\s*=\s*["'](?!#)""", html)
    assert set(re.findall(r"https?://[^\s\"'<>)]+", html)) <= {"http://www.w3.org/2000/svg"}
    assert "default-src 'none'" in html  # and the page forbids itself any request
    data = json.loads(re.search(r'<script type="application/json" id="data">(.*?)</script>', html, re.S).group(1))
    assert {v["id"] for v in data["vehicles"]} == {f"uav{k}" for k in range(1, 7)}
    assert {o["name"] for o in data["obstacles"]} >= {"obstacle 10"} and data["threats"]


def _expected_screen(d, t: float, ctm, view) -> dict:
    """Where each vehicle's timed path (paths.geojson: coordinates with times_s) puts it at t, on screen:
    the page's documented projection, then the SVG's screen matrix."""
    out = {}
    a, b, c, dd, e, f = ctm
    for feat in json.loads((d / "paths.geojson").read_text())["features"]:
        lonlat = np.asarray(feat["geometry"]["coordinates"])
        ts = np.asarray(feat["properties"]["times_s"])
        lon, lat = np.interp(t, ts, lonlat[:, 0]), np.interp(t, ts, lonlat[:, 1])
        x = (lon - view["lon0"]) * view["coslat"]
        y = -(lat - view["lat0"])
        out[feat["properties"]["vehicle"]] = (a * x + c * y + e, b * x + dd * y + f)
    return out


def test_page_loads_clean_and_markers_follow_the_timed_paths(fig10_dir, browser, tmp_path):
    browser.open(fig10_dir / "mission.html")
    assert browser.problems() == []
    assert browser.requests() == [(fig10_dir / "mission.html").resolve().as_uri()]
    T = browser.eval("gcsPage.T")
    summary = json.loads((fig10_dir / "summary.json").read_text())
    assert T == pytest.approx(summary["mission_time_s"])
    view, ctm = browser.eval("gcsPage.view"), browser.eval("gcsPage.screenCTM()")
    seen = {}
    for t in (0.0, T / 2):
        # move the slider as a user does: set its value and fire its input event
        browser.eval(f"(() => {{ const s = document.getElementById('t'); s.value = {t}; "
                     "s.dispatchEvent(new Event('input')); })()")
        assert browser.eval("gcsPage.time()") == pytest.approx(t, abs=0.05)
        browser.screenshot(tmp_path / f"t{t:.0f}.png")
        assert (tmp_path / f"t{t:.0f}.png").stat().st_size > 20_000
        got = browser.eval("gcsPage.markerScreen()")
        want = _expected_screen(fig10_dir, t, ctm, view)
        assert set(got) == set(want)
        for vid, (x, y) in want.items():
            assert np.hypot(got[vid][0] - x, got[vid][1] - y) < 2.0, (t, vid, got[vid], (x, y))
        seen[t] = got
    moved = [np.hypot(seen[0.0][v][0] - seen[T / 2][v][0], seen[0.0][v][1] - seen[T / 2][v][1]) for v in seen[0.0]]
    assert min(moved) > 20  # the slider moved every aircraft (by screen pixels)
    assert browser.problems() == []


def test_closest_pair_fleet_minimum_and_vehicle_details(fig10_dir, browser):
    browser.open(fig10_dir / "mission.html")
    summary = json.loads((fig10_dir / "summary.json").read_text())
    fm = browser.eval("document.getElementById('fleetmin').textContent")
    m = re.search(r"(\w+)–(\w+) (\d+) m at ([\d.]+) s", fm)
    assert m, fm
    assert float(m.group(3)) == pytest.approx(summary["min_separation_m"], abs=3)
    assert sorted(m.group(1, 2)) == sorted(summary["min_separation_pair"])
    browser.eval("document.getElementById('jump').click()")  # jumps to the moment of the minimum
    assert browser.eval("gcsPage.time()") == pytest.approx(float(m.group(4)), abs=0.05)
    now = float(browser.eval("document.getElementById('closest').dataset.metres"))
    assert now == pytest.approx(summary["min_separation_m"], abs=10)
    # hovering a path shows that vehicle: its target, airspeeds, length, arrival
    v = summary["vehicles"]["uav4"]
    browser.eval("document.getElementById('path-uav4').dispatchEvent(new Event('mouseenter'))")
    info = browser.eval("document.getElementById('info').textContent")
    assert f"target {v['target']}" in info and f"{v['airspeed_mps']:.2f} m/s" in info
    assert f"{v['commanded_speed_mps']:.2f} m/s" in info and f"{v['length_m'] / 1000:.3f} km" in info
    assert f"arrival {v['arrival_time_s']:.2f} s" in info
    # playing advances time
    browser.eval("gcsPage.setTime(0); document.getElementById('play').click()")
    browser.eval("new Promise(r => setTimeout(r, 400))")
    assert browser.eval("gcsPage.playing()") and browser.eval("gcsPage.time()") > 0.5
    browser.eval("document.getElementById('play').click()")
    assert browser.problems() == []


def test_simulate_writes_the_flown_page_with_arrival_errors(fig10_dir, browser):
    assert main(["simulate", str(fig10_dir), "-q"]) == 0
    flight = json.loads((fig10_dir / "flight.json").read_text())
    browser.open(fig10_dir / "flight.html")
    assert browser.problems() == []
    assert browser.eval("document.querySelectorAll('polyline.flown').length") == 6
    row = browser.eval("document.getElementById('row-uav1').textContent")
    assert f"{flight['vehicles']['uav1']['error_s']:.2f}" in row
    # the manifest still matches: flight.html is not one of the plan's files
    assert main(["verify", str(fig10_dir), "-q"]) == 0


def test_sequential_page_shows_slots(tmp_path, browser):
    d = tmp_path / "seq"
    assert main(["plan", str(ROOT / "missions" / "sitl3seq.geojson"), "--out", str(d), "-q"]) == 0
    browser.open(d / "mission.html")
    assert browser.problems() == []
    order = json.loads((d / "summary.json").read_text())["sequence"]["order"]
    for k, vid in enumerate(order, 1):
        cells = browser.eval(f"[...document.getElementById('row-{vid}').cells].map(c => c.textContent)")
        assert cells[3] == str(k)


def test_holes_names_colours_and_wind(tmp_path, browser):
    """An obstacle with a hole is one even-odd path of two rings (the hole stays open), obstacles and threats
    carry their names, each vehicle has its PNG colour, and a plan in wind shows the wind arrow."""
    from gcs_planner import load_scenario
    from gcs_planner.plot import vehicle_color

    from .conftest import small_doc

    doc = small_doc()
    outer = [[8.42, 47.36], [8.445, 47.36], [8.445, 47.38], [8.42, 47.38], [8.42, 47.36]]
    inner = [[8.428, 47.365], [8.437, 47.365], [8.437, 47.375], [8.428, 47.375], [8.428, 47.365]]
    doc["features"].append({"type": "Feature", "properties": {"kind": "obstacle", "id": "ring"},
                            "geometry": {"type": "Polygon", "coordinates": [outer, inner]}})
    doc["mission"]["wind"] = {"from_deg": 250, "speed_mps": 6}
    src = tmp_path / "s.geojson"
    src.write_text(json.dumps(doc))
    d = tmp_path / "o"
    assert main(["plan", str(src), "--out", str(d), "-q"]) == 0
    browser.open(d / "mission.html")
    assert browser.problems() == []
    rings = browser.eval("[...document.querySelectorAll('path.obstacle')].map(p => "
                         "[p.getAttribute('d').split('M').length - 1, p.getAttribute('fill-rule')])")
    assert sorted(rings) == [[1, "evenodd"], [2, "evenodd"]]
    names = browser.eval("[...document.querySelectorAll('#names text')].map(t => t.textContent)")
    assert {"hill", "ring", "sam"} <= set(names)
    sc = load_scenario(src)
    for v in sc.vehicles:
        got = browser.eval(f"document.getElementById('path-{v.id}').getAttribute('stroke')")
        assert got == vehicle_color(sc, v.id)
    assert browser.eval("document.getElementById('windlabel').textContent") == "wind 250° 6.0 m/s"


def test_fig10_page_shows_the_altitude_strip_and_the_layers(fig10_dir, browser):
    """fig10's pairs on one target fly layers: the page draws every aircraft's altitude over time, names the
    layers, and its live closest pair leaves out a pair one layer apart (the rule `verify` applies)."""
    browser.open(fig10_dir / "mission.html")
    assert browser.problems() == []
    summary = json.loads((fig10_dir / "summary.json").read_text())
    assert browser.eval("document.getElementById('altstrip').hidden") is False
    assert browser.eval("document.querySelectorAll('#altchart polyline').length") == 6
    text = browser.eval("document.getElementById('layers').textContent")
    assert text.startswith("altitude layers (30 m vertical spacing)")
    for tid, vs in summary["shared_targets"]["targets"].items():
        for vid, r in vs.items():
            assert f"{vid} {r['altitude_m']:.0f} m" in text and tid in text
    # at the mission time every pair sharing a target is over it, 40 m apart vertically: not the closest pair
    browser.eval(f"gcsPage.setTime({summary['mission_time_s']} - 0.01)")
    now = browser.eval("document.getElementById('closest').dataset.metres")
    assert now == "" or float(now) >= summary["safety_distance_m"]
    info_alt = summary["shared_targets"]["targets"]["t1"]["uav2"]["altitude_m"]
    browser.eval("document.getElementById('path-uav2').dispatchEvent(new Event('mouseenter'))")
    assert f"over the target at {info_alt:.0f} m" in browser.eval("document.getElementById('info').textContent")


def test_a_page_without_altitude_changes_has_no_strip(tmp_path, browser):
    d = tmp_path / "fig6"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(d), "-q"]) == 0
    browser.open(d / "mission.html")
    assert browser.problems() == []
    assert browser.eval("document.getElementById('altstrip').hidden") is True
    assert browser.eval("document.getElementById('layers').textContent") == ""


def test_graticule_labels_carry_their_hemisphere(tmp_path, browser):
    """uav25 lies west of Greenwich: its page's longitude labels end in W, its latitude labels in N; none is
    a bare number of degrees."""
    d = tmp_path / "uav25"
    assert main(["plan", str(ROOT / "missions" / "uav25.geojson"), "--out", str(d), "-q"]) == 0
    browser.open(d / "mission.html")
    assert browser.problems() == []
    labels = browser.eval("[...document.querySelectorAll('#map text')].map(t => t.textContent)"
                          ".filter(s => s.includes('°') && /^[0-9.]+°/.test(s))")
    assert labels and all(s[-1] in "NSEW" for s in labels), labels
    assert any(s.endswith("W") for s in labels) and any(s.endswith("N") for s in labels)
    assert not any(s.endswith("E") or s.endswith("S") for s in labels)


def test_a_page_from_the_runway_shows_the_legs_and_the_schedule(tmp_path, browser):
    d = tmp_path / "runway"
    assert main(["plan", str(ROOT / "missions" / "sitl4-runway.geojson"), "--out", str(d), "-q"]) == 0
    browser.open(d / "mission.html")
    assert browser.problems() == []
    summary = json.loads((d / "summary.json").read_text())
    text = browser.eval("document.getElementById('schedule').textContent")
    first = summary["schedule"]["runways"]["airfield"]["takeoffs"][0]
    assert text.startswith(f"airfield: take-offs {first['vehicle']} T+{first['time_s']:.1f} s"), text
    assert "; landings " in text
    legs = browser.eval("[...document.querySelectorAll('#paths .leg')].map(e => e.id).sort()")
    assert legs == sorted(f"{k}-{v}" for k in ("departure", "recovery") for v in summary["vehicles"])
