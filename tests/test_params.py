"""Aircraft parameter files in the three ground stations' formats (fixtures in tests/data/params written to each
format's documented layout), and `gcs-planner params` against the project's vehicle endpoint."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs_planner.cli import main
from gcs_planner.params import FORMATS, ParamFileError, parse_params, read_params, write_params

from .conftest import ROOT

DATA = ROOT / "tests" / "data" / "params"
ARDUPLANE = {"AIRSPEED_CRUISE": 22.0, "AIRSPEED_MAX": 30.0, "AIRSPEED_MIN": 10.0, "NAVL1_DAMPING": 0.75,
             "NAVL1_PERIOD": 15.0, "ROLL_LIMIT_DEG": 65.0, "WP_RADIUS": 50.0}


@pytest.mark.parametrize("name,fmt", [("arduplane-mission-planner.param", "mission-planner"),
                                      ("arduplane-qgroundcontrol.params", "qgroundcontrol"),
                                      ("arduplane-mavproxy.parm", "mavproxy")])
def test_each_writers_format_reads_the_same_values(name, fmt):
    pf = read_params(DATA / name)
    assert pf.format == fmt and pf.values == ARDUPLANE and pf.firmware == "ardupilot"
    if fmt == "qgroundcontrol":
        assert (pf.vehicle_id, pf.component_id) == (1, 1)


def test_px4_file_is_told_apart():
    pf = read_params(DATA / "px4-qgroundcontrol.params")
    assert pf.firmware == "px4" and pf.values["NPFG_PERIOD"] == 10.0 and pf.values["MIS_TKO_LAND_REQ"] == 0.0


@pytest.mark.parametrize("text,line,what", [
    ("A,1\nB;2\n", 2, "NAME,VALUE"),
    ("# c\nA 1\nB 2 3\n", 3, "NAME VALUE"),
    ("1\t1\tA\t2\t9\n1\t1\tB\tx\t9\n", 2, "VEHICLE_ID<TAB>COMPONENT_ID"),
    ("A,1\nTHIS_NAME_IS_TOO_LONG,2\n", 2, "not a parameter name"),
    ("A,nan\n", 1, "NAME,VALUE"),
])
def test_a_bad_line_is_named_with_its_number(text, line, what):
    with pytest.raises(ParamFileError, match=rf"x\.param:{line}: .*{what}"):
        parse_params(text, "x.param")


def test_an_empty_file_is_an_error(tmp_path):
    (tmp_path / "e.param").write_text("# nothing\n")
    with pytest.raises(ParamFileError, match="no parameters"):
        read_params(tmp_path / "e.param")


@pytest.mark.parametrize("fmt", FORMATS)
def test_written_files_read_back(fmt, tmp_path):
    p = tmp_path / "x"
    write_params(p, ARDUPLANE | {"SYSID_THISMAV": 3.0}, fmt, vehicle_id=3)
    pf = read_params(p)
    assert pf.format == fmt and pf.values == ARDUPLANE | {"SYSID_THISMAV": 3.0}


def test_params_command_reads_every_parameter_of_each_vehicle(tmp_path):
    from gcs_planner.mavlink.vehicle import VehicleEndpoint
    from sitl_tests.conftest import free_udp_port

    # each fake vehicle bound to a port the kernel picks as it binds (no other process's socket can take it
    # between a pick and the bind: the lanes run beside this test)
    eps = [VehicleEndpoint("udpin:127.0.0.1:0", 20 + k) for k in range(2)]
    ports = [ep.conn.port.getsockname()[1] for ep in eps]
    for k, ep in enumerate(eps):
        ep.server.params.update({f"P{i:03d}": float(i + k) for i in range(120)} | {"WP_RADIUS": 60.0 + k})
        ep.start()
    try:
        out = tmp_path / "params"
        assert main(["params", "--link", f"a=udpout:127.0.0.1:{ports[0]}", "--link", f"b=udpout:127.0.0.1:{ports[1]}",
                     "--out", str(out), "--format", "qgroundcontrol", "-q"]) == 0
        a, b = read_params(out / "a.params"), read_params(out / "b.params")
        assert a.vehicle_id == 20 and b.vehicle_id == 21
        assert len(a.values) == 121 and a.values["WP_RADIUS"] == 60.0 and b.values["P119"] == 120.0
        # a vehicle that never answers: exit 4 and nothing written (every vehicle's files or none)
        dead = free_udp_port()
        out2 = tmp_path / "none"
        assert main(["params", "--link", f"a=udpout:127.0.0.1:{ports[0]}", "--link", f"c=udpout:127.0.0.1:{dead}",
                     "--heartbeat-timeout", "1", "--out", str(out2), "-q"]) == 4
        assert not out2.exists() and not list(tmp_path.glob(".none.tmp-*"))
    finally:
        for ep in eps:
            ep.stop()


def test_plan_takes_the_timing_from_the_parameters(tmp_path):
    import json

    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(a), "--no-plots", "-q",
                 "--timing-model", "arduplane", "--l1-period", "15", "--wp-radius", "50"]) == 0
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(b), "--no-plots", "-q",
                 "--params", str(DATA / "arduplane-mission-planner.param")]) == 0
    for f in ("p1.plan", "p3.waypoints", "paths.geojson"):  # the same plan as with the values given by hand
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    s = json.loads((b / "summary.json").read_text())
    ap = s["autopilot_parameters"]
    assert ap["timing_model"] == "arduplane" and s["timing_model"]["wp_radius_m"] == 50.0
    assert ap["vehicles"]["p2"]["parameters"]["WP_RADIUS"] == 50.0
    assert ap["vehicles"]["p2"]["taken"]["nav_period_s"] == {"parameter": "NAVL1_PERIOD", "value": 15.0,
                                                            "file": str(DATA / "arduplane-mission-planner.param")}


def test_plan_refuses_a_speed_outside_the_airspeed_limits_naming_the_parameter(tmp_path, capsys):
    p = tmp_path / "slow.param"
    write_params(p, ARDUPLANE | {"AIRSPEED_MAX": 20.0}, "mission-planner")
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(tmp_path / "o"), "--no-plots",
                 "--params", str(p)]) == 2
    err = capsys.readouterr().err
    assert "above AIRSPEED_MAX = 20" in err and "slow.param" in err and not (tmp_path / "o").exists()


def test_plan_narrows_the_speed_window_to_the_limits(tmp_path):
    import json

    p = tmp_path / "tight.param"
    write_params(p, ARDUPLANE | {"AIRSPEED_MAX": 25.0}, "mission-planner")  # sitl4: 25 m/s TAS at 600 m, +-10 %
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(tmp_path / "o"), "--no-plots", "-q",
                 "--params", str(p)]) == 0
    notes = json.loads((tmp_path / "o" / "summary.json").read_text())["autopilot_parameters"]["notes"]
    assert notes and all("narrowed" in n and "AIRSPEED_MAX = 25" in n for n in notes), notes


def test_upload_refuses_a_vehicle_whose_parameters_changed_after_planning(tmp_path, capsys):
    from gcs_planner.mavlink.vehicle import VehicleEndpoint
    from sitl_tests.conftest import free_udp_port

    d = tmp_path / "plan"
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(d), "--no-plots", "-q",
                 "--params", str(DATA / "arduplane-mavproxy.parm")]) == 0
    ports = {v: free_udp_port() for v in ("p1", "p2", "p3", "p4")}
    eps = {v: VehicleEndpoint(f"udpin:127.0.0.1:{p}", 60 + k) for k, (v, p) in enumerate(ports.items())}
    for v, ep in eps.items():
        ep.server.params.update(ARDUPLANE | ({"WP_RADIUS": 90.0} if v == "p3" else {}))
        ep.start()
    links = [f"--link={v}=udpout:127.0.0.1:{p}" for v, p in ports.items()]
    try:
        assert main(["upload", str(d), *links, "-q", "--no-fence"]) == 4
        err = capsys.readouterr().err
        assert "FAIL p3" in err and "WP_RADIUS is 90 on the vehicle, the plan was made for 50" in err, err
        assert "by the timing model it arrives" in err
        assert not eps["p3"].server.received_missions and eps["p1"].server.received_missions  # p3: nothing sent
        assert main(["upload", str(d), *links, "-q", "--no-fence", "--allow-param-change"]) == 0
        assert eps["p3"].server.received_missions
    finally:
        for ep in eps.values():
            ep.stop()


def test_the_atmosphere_from_a_barometer_at_home():
    """ISA's own pressure at home gives ISA's density everywhere; a warmer day at the same pressure a thinner air
    (ρ ∝ p/T), and 1 % less pressure 1 % less density at home."""
    import numpy as np

    from gcs_planner.geodesy import Atmosphere, density_ratio

    h = np.array([500.0, 600.0, 1500.0])
    isa_home = 1013.25 * (1 - 2.25577e-5 * 500.0) ** 5.25588
    assert np.allclose(Atmosphere(home_alt_amsl_m=500.0, home_pressure_hpa=isa_home).density_ratio(h),
                       density_ratio(h), rtol=1e-7)
    t_isa = 15.0 - 6.5 * 0.5
    warm = Atmosphere(home_alt_amsl_m=500.0, home_pressure_hpa=isa_home, home_temp_c=t_isa + 20.0)
    assert float(warm.density_ratio(500.0)) == pytest.approx(float(density_ratio(500.0)) * (273.15 + t_isa)
                                                             / (273.15 + t_isa + 20.0), rel=1e-7)
    low = Atmosphere(home_alt_amsl_m=500.0, home_pressure_hpa=isa_home * 0.99)
    assert float(low.density_ratio(500.0)) == pytest.approx(0.99 * float(density_ratio(500.0)), rel=1e-7)


def test_params_reads_the_barometers_and_plan_takes_the_air_from_them(tmp_path, capsys):
    from gcs_planner.mavlink.vehicle import VehicleEndpoint
    from sitl_tests.conftest import free_udp_port

    ports = [free_udp_port(), free_udp_port()]
    baro = [(950.0, 20.0), (952.0, 22.0)]
    eps = [VehicleEndpoint(f"udpin:127.0.0.1:{p}", 30 + k, barometer=baro[k],
                           position=lambda: (-35.36, 149.16, 0.5, 0.0)) for k, p in enumerate(ports)]
    for ep in eps:
        ep.server.params.update({"WP_RADIUS": 50.0, "NAVL1_PERIOD": 15.0, "AIRSPEED_MIN": 10.0, "AIRSPEED_MAX": 30.0})
        ep.start()
    try:
        out = tmp_path / "params"
        assert main(["params", "--link", f"p1=udpout:127.0.0.1:{ports[0]}", "--link",
                     f"p2=udpout:127.0.0.1:{ports[1]}", "--out", str(out), "--format", "mavproxy"]) == 0
        said = capsys.readouterr().out
        assert "p1: 4 parameters" in said and "barometer 950.00 hPa, 20.0 °C" in said, said
    finally:
        for ep in eps:
            ep.stop()
    air = json.loads((out / "air.json").read_text())["vehicles"]
    assert air["p1"]["press_abs_hpa"] == 950.0 and air["p2"]["temperature_c"] == 22.0
    assert air["p1"]["relative_alt_m"] == 0.5
    plan = tmp_path / "plan"
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(plan), "--no-plots", "-q",
                 "--params", str(out / "p1.parm"), "--air", str(out / "air.json")]) == 0
    s = json.loads((plan / "summary.json").read_text())
    assert s["air"]["pressure_hpa"] == pytest.approx(951.0) and s["air"]["temperature_c"] == pytest.approx(21.0)
    assert "p1, p2" in s["air"]["pressure_from"] and "barometers' own temperature" in s["air"]["temperature_from"]
    copy = json.loads((plan / "scenario.geojson").read_text())["mission"]
    assert copy["air_pressure_hpa"] == pytest.approx(951.0) and copy["air_temperature_c"] == pytest.approx(21.0)
    # the commanded equivalent airspeed is the planned true airspeed in that air
    from gcs_planner.geodesy import Atmosphere

    v = s["vehicles"]["p1"]
    k = 1.0 / Atmosphere(home_alt_amsl_m=500.0, home_pressure_hpa=951.0, home_temp_c=21.0).density_ratio(600.0) ** 0.5
    assert v["commanded_true_speed_mps"] / v["commanded_speed_mps"] == pytest.approx(k, rel=1e-4)
    assert s["air"]["tas_per_eas_at_mission_altitude"] == pytest.approx(k, rel=1e-4)
    # --air-temperature wins over the barometers' own; a pressure on the command line over the scenario's
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(tmp_path / "p2"), "--no-plots", "-q",
                 "--air", "960", "--air-temperature", "5"]) == 0
    s2 = json.loads((tmp_path / "p2" / "summary.json").read_text())["air"]
    assert (s2["pressure_hpa"], s2["temperature_c"]) == (960.0, 5.0)


@pytest.mark.parametrize("spec,what", [("12", "300…1100 hPa"), ("nofile.json", "neither a pressure"),
                                       ("BADJSON", "not an air.json")])
def test_plan_names_a_bad_air(spec, what, tmp_path, capsys):
    if spec == "BADJSON":
        spec = str(tmp_path / "air.json")
        Path(spec).write_text('{"v": 1}')
    assert main(["plan", str(ROOT / "missions" / "sitl4.geojson"), "--out", str(tmp_path / "p"), "--no-plots",
                 "-q", "--air", spec]) == 2
    assert what in capsys.readouterr().err
    assert not (tmp_path / "p").exists()
