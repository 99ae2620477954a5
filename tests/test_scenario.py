"""Scenario loading and validation: valid missions, ≥ 30 malformed cases, fuzzing."""

from __future__ import annotations

import copy
import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_planner.cli import main
from gcs_planner.errors import ScenarioError
from gcs_planner.scenario import load_scenario, parse_scenario

from .conftest import MISSIONS, small_doc


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_bundled_missions_validate(path, capsys):
    assert main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    assert "valid" in out and "vehicles" in out


def test_small_loads(small):
    sc = parse_scenario(small)
    assert [v.id for v in sc.vehicles] == ["a", "b"]
    assert sc.mission.vehicle.speed_mps == 50
    assert sc.mission.safety_distance_m == 300
    assert sc.targets[0].approach_headings_deg == (0.0,)
    assert len(sc.obstacles) == 1 and len(sc.threats) == 1
    assert 14 < (sc.area.bounds[2] - sc.area.bounds[0]) / 1000 < 16


def test_defaults_without_mission_and_area(small):
    small.pop("mission")
    small["features"] = [f for f in small["features"] if f["properties"]["kind"] != "area"]
    sc = parse_scenario(small)
    assert sc.mission.vehicle.speed_mps == 100 and sc.mission.lines == 300 and sc.mission.seed == 1
    assert sc.mission.vehicle.maneuver_lateral_accels_mps2 == (10.0, 5.0)
    assert not sc.area_given
    # bounding box of all features grown by 5 km
    xs = [v.xy[0] for v in sc.vehicles] + [t.xy[0] for t in sc.targets]
    assert sc.area.bounds[0] == pytest.approx(min(xs) - 5000, abs=1.0)


def feat(d, fid):
    return next(f for f in d["features"] if f["properties"].get("id") == fid)


def m_set(path, value):
    def f(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value
        return d
    return f


def p_set(fid, key, value):
    def f(d):
        feat(d, fid)["properties"][key] = value
        return d
    return f


def p_del(fid, key):
    def f(d):
        del feat(d, fid)["properties"][key]
        return d
    return f


def g_set(fid, coords, gtype=None):
    def f(d):
        g = feat(d, fid)["geometry"]
        g["coordinates"] = coords
        if gtype:
            g["type"] = gtype
        return d
    return f


def add(feature):
    def f(d):
        d["features"].append(feature)
        return d
    return f


def seq(d):
    d["mission"]["arrival"] = "sequential"
    return d


BOWTIE = [[[8.39, 47.39], [8.41, 47.41], [8.41, 47.39], [8.39, 47.41], [8.39, 47.39]]]

CASES = [
    ("top-not-fc", lambda d: {"type": "Feature"}, "FeatureCollection"),
    ("features-not-list", m_set(["features"], {}), "features"),
    ("unknown-kind", p_set("a", "kind", "vehicel"), "did you mean 'vehicle'"),
    ("missing-id", p_del("a", "id"), "properties.id"),
    ("duplicate-id", p_set("b", "id", "a"), "duplicates"),
    ("unsafe-id", p_set("a", "id", "../etc"), "properties.id"),
    ("heading-string", p_set("a", "heading_deg", "east"), "heading_deg"),
    ("heading-360", p_set("a", "heading_deg", 360), "heading_deg"),
    ("heading-nan", p_set("a", "heading_deg", float("nan")), "heading_deg"),
    ("heading-bool", p_set("a", "heading_deg", True), "heading_deg"),
    ("heading-missing", p_del("a", "heading_deg"), "heading_deg"),
    ("lat-out-of-range", g_set("a", [8.32, 95.0]), "latitude"),
    ("lon-out-of-range", g_set("a", [200.0, 47.4]), "longitude"),
    ("lat-inf", g_set("b", [8.32, float("inf")]), "latitude"),
    ("radius-zero", p_set("sam", "radius_m", 0), "radius_m"),
    ("radius-missing", p_del("sam", "radius_m"), "radius_m"),
    ("tolerance-1.5", m_set(["mission", "vehicle", "speed_tolerance"], 1.5), "speed_tolerance"),
    ("speed-negative", m_set(["mission", "vehicle", "speed_mps"], -1), "speed_mps"),
    ("mission-typo", m_set(["mission", "safty_distance_m"], 300), "did you mean 'safety_distance_m'"),
    ("vehicle-typo", m_set(["mission", "vehicle", "roll_rate"], 5), "roll_rate_dps"),
    ("network-typo", m_set(["mission", "network", "line"], 5), "did you mean 'lines'"),
    ("bowtie-obstacle", g_set("hill", BOWTIE), "not a valid polygon"),
    ("ring-not-closed", g_set("hill", [[[8.39, 47.39], [8.41, 47.39], [8.41, 47.41], [8.39, 47.41]]]), "closed"),
    ("vehicle-in-obstacle", g_set("a", [8.40, 47.40]), "inside obstacle"),
    ("target-in-threat", g_set("t1", [8.44, 47.431]), "inside threat"),
    ("vehicle-outside-area", g_set("b", [8.25, 47.40]), "outside the operating area"),
    ("counts-mismatch", add({"type": "Feature", "properties": {"kind": "target", "id": "t3", "approach_heading_deg": 0},
                             "geometry": {"type": "Point", "coordinates": [8.46, 47.40]}}), "targets need 3"),
    ("sequential-two-targets", lambda d: m_set(["mission", "delays_s"], [10])(seq(d)), "exactly one target"),
    ("delays-length", lambda d: m_set(["mission", "delays_s"], [1, 2])(seq(d)), "delays_s"),
    ("negative-delay", lambda d: m_set(["mission", "delays_s"], [-5])(seq(d)), "delays_s[0]"),
    ("delays-in-simultaneous", m_set(["mission", "delays_s"], [5]), "delays_s"),
    ("arrival-unknown", m_set(["mission", "arrival"], "together"), "mission.arrival"),
    ("delay-mode-unknown", m_set(["mission", "delay_mode"], "strict"), "delay_mode"),
    ("vehicles-zero", p_set("t1", "vehicles", 0), "properties.vehicles"),
    ("headings-vs-vehicles", lambda d: p_set("t1", "vehicles", 3)(p_set("t1", "approach_heading_deg", [0, 90])(d)),
     "properties.vehicles"),
    ("same-heading-simultaneous", p_set("t1", "vehicles", 2), "distinct headings"),
    ("vehicle-polygon", g_set("a", BOWTIE, "Polygon"), "geometry.type"),
    ("maneuver-above-max", m_set(["mission", "vehicle", "maneuver_lateral_accels_mps2"], [8]),
     "maneuver_lateral_accels_mps2"),
    ("lines-negative", m_set(["mission", "network", "lines"], -5), "mission.network.lines"),
    ("seed-fraction", m_set(["mission", "network", "seed"], 1.5), "mission.network.seed"),
    ("no-vehicles", lambda d: {**d, "features": [f for f in d["features"] if f["properties"]["kind"] != "vehicle"]},
     "no vehicle"),
    ("properties-missing", lambda d: (d["features"][1].pop("properties"), d)[1], "properties"),
    ("altitude-zero", p_set("a", "altitude_m", 0), "altitude_m"),
    ("approach-missing", p_del("t1", "approach_heading_deg"), "approach_heading_deg"),
    ("mission-not-object", m_set(["mission"], [1, 2]), "mission"),
    ("property-typo", p_set("a", "heading", 5), "did you mean 'heading_deg'"),
    ("area-multipolygon", lambda d: (d["features"][0]["geometry"].update(type="MultiPolygon"), d)[1],
     "geometry.type"),
    ("safety-negative", m_set(["mission", "safety_distance_m"], -1), "safety_distance_m"),
]


@pytest.mark.parametrize("name,mutate,expect", CASES, ids=[c[0] for c in CASES])
def test_malformed_exit_2_names_field(tmp_path, capsys, name, mutate, expect):
    doc = mutate(copy.deepcopy(small_doc()))
    p = tmp_path / "bad.geojson"
    p.write_text(json.dumps(doc))  # NaN / inf written as bare tokens, which the loader must reject too
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err
    if name in ("heading-nan", "lat-inf"):
        assert "not allowed in JSON" in err or expect in err
        # and through the dict API the field itself is named
        with pytest.raises(ScenarioError, match="finite"):
            parse_scenario(doc)
    else:
        assert expect in err, err


def _mission_fields():
    from gcs_planner.scenario import MISSION_DEFAULTS, NETWORK_DEFAULTS, VEHICLE_DEFAULTS

    return ([("mission", k) for k in MISSION_DEFAULTS if k not in ("vehicle", "network")]
            + [("mission", "vehicle", k) for k in VEHICLE_DEFAULTS]
            + [("mission", "network", k) for k in NETWORK_DEFAULTS])


@pytest.mark.parametrize("path", _mission_fields(), ids=lambda p: ".".join(p))
def test_every_mission_field_is_validated(path):
    """Each setting the format defines (the defaults are the list) rejects a wrong value and names itself;
    a new setting without validation fails here."""
    doc = copy.deepcopy(small_doc())
    node = doc
    for k in path[:-1]:
        node = node.setdefault(k, {})
    node[path[-1]] = {"not": "a valid value"}
    with pytest.raises(ScenarioError) as e:
        parse_scenario(doc)
    assert ".".join(path) in str(e.value), str(e.value)


def test_not_json(tmp_path, capsys):
    p = tmp_path / "x.geojson"
    p.write_text("{not json")
    assert main(["validate", str(p)]) == 2
    assert "not valid JSON" in capsys.readouterr().err


def test_missing_file(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "nope.geojson")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_all_errors_collected(small):
    p_set("a", "heading_deg", 400)(small)
    m_set(["mission", "vehicle", "speed_tolerance"], 0)(small)
    p_set("sam", "radius_m", -3)(small)
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(small)
    msg = str(ei.value)
    assert len(ei.value.problems) >= 3
    assert "heading_deg" in msg and "speed_tolerance" in msg and "radius_m" in msg
    assert "feature 1 (id 'a')" in msg


def test_sequential_ok():
    from .conftest import sequential_doc

    sc = parse_scenario(sequential_doc())
    assert sc.mission.arrival == "sequential" and sc.targets[0].vehicles == 2


def test_load_from_file(small_path):
    sc = load_scenario(small_path)
    assert sc.source == str(small_path)


# ------------------------------------------------------------------ fuzzing
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=12,
)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


BASE = small_doc()
ALL_PATHS = [p for p in _paths(BASE) if p]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(ALL_PATHS), st.sampled_from(["set", "del"]), json_values), min_size=1,
                max_size=4))
def test_fuzz_loader_raises_only_scenario_error(mutations):
    doc = copy.deepcopy(BASE)
    for path, op, value in mutations:
        obj = doc
        try:
            for k in path[:-1]:
                obj = obj[k]
            if op == "del":
                del obj[path[-1]]
            else:
                obj[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    try:
        sc = parse_scenario(doc)
    except ScenarioError as e:
        assert str(e)
    else:
        assert len(sc.vehicles) >= 1
        assert all(math.isfinite(v.xy[0]) for v in sc.vehicles)


def test_obstacles_and_threats_are_named_by_their_name_when_they_have_no_id():
    """A file's 'name' names an obstacle or threat in messages (id first, the feature index only when
    neither is given)."""
    from shapely.geometry import LineString

    from gcs_planner.checks import leg_conflict

    doc = copy.deepcopy(small_doc())
    for f in doc["features"]:
        if f["properties"]["kind"] in ("obstacle", "threat"):
            f["properties"]["name"] = f["properties"].pop("id").capitalize() + " north"
    sc = parse_scenario(doc)
    hill, sam = sc.obstacles[0], sc.threats[0]
    assert hill.label == "obstacle 'Hill north'" and sam.label == "threat 'Sam north'"
    c = hill.polygon.centroid
    assert leg_conflict(sc, LineString([(c.x - 1e4, c.y), (c.x + 1e4, c.y)])) is not None
    across = LineString([(c.x, c.y - 1.0), (c.x, c.y + 1.0)])
    assert leg_conflict(sc, across) == "crosses obstacle 'Hill north'"
    assert leg_conflict(sc, LineString([sam.xy, (sam.xy[0] + 1.0, sam.xy[1])])) == "enters threat 'Sam north'"
    # a release point inside the named obstacle is reported with the name
    b = next(f for f in doc["features"] if f["properties"].get("id") == "b")
    b["geometry"]["coordinates"] = [float(v) for v in sc.frame.to_lonlat(c.x, c.y)]
    with pytest.raises(ScenarioError, match="lies inside obstacle 'Hill north'"):
        parse_scenario(doc)
