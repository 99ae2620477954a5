"""``udpout:HOST:PORT?local_port=N`` sends from a fixed local port (PX4 answers only the first address
that talked to it); PX4's byte-wise integer parameters are decoded by their type."""

from __future__ import annotations

import socket
import struct

import pytest
from pymavlink.dialects.v20 import common as mav

from gcs_planner.errors import UsageError
from gcs_planner.mavlink.link import Link, param_value, split_local_port


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_url_suffix_is_parsed_and_checked():
    assert split_local_port("udpout:127.0.0.1:18570?local_port=24570") == ("udpout:127.0.0.1:18570", 24570)
    assert split_local_port("tcp:127.0.0.1:5760") == ("tcp:127.0.0.1:5760", None)
    for bad in ("tcp:127.0.0.1:5760?local_port=1", "udpout:127.0.0.1:1?local_port=70000"):
        with pytest.raises(UsageError):
            split_local_port(bad)


def test_every_link_to_the_vehicle_comes_from_the_same_port():
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(3)
    port, local = vehicle.getsockname()[1], _free_port()
    seen = []
    for _ in range(2):  # two commands, one after the other, as upload then start
        link = Link(f"udpout:127.0.0.1:{port}?local_port={local}")
        link.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        _, addr = vehicle.recvfrom(1024)
        seen.append(addr[1])
        link.close()
    vehicle.close()
    assert seen == [local, local]


def test_px4_integer_parameters_are_decoded_bytewise():
    raw = struct.unpack("<f", struct.pack("<i", 2))[0]
    m = mav.MAVLink_param_value_message(b"MIS_TKO_LAND_REQ", raw, mav.MAV_PARAM_TYPE_INT32, 1, 0)
    assert param_value(m, bytewise=True) == 2
    assert param_value(m, bytewise=False) == pytest.approx(2.8e-45, rel=0.01)  # what a float reader sees
    f = mav.MAVLink_param_value_message(b"FW_AIRSPD_TRIM", 15.0, mav.MAV_PARAM_TYPE_REAL32, 1, 0)
    assert param_value(f, bytewise=True) == 15.0
