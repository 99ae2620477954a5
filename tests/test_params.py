"""Aircraft parameter files in the three ground stations' formats (fixtures in tests/data/params written to each
format's documented layout), and `gcs-planner params` against the project's vehicle endpoint."""

from __future__ import annotations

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

    ports = [free_udp_port(), free_udp_port()]
    eps = [VehicleEndpoint(f"udpin:127.0.0.1:{p}", 20 + k) for k, p in enumerate(ports)]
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
