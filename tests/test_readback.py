"""Read-back comparison: the autopilots' normalisations pass, real differences fail."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs_planner.items import MissionItem
from gcs_planner.mavlink.encode import ARDUPILOT, GENERIC, PX4, compare_readback, wire_form

NAN = float("nan")
SPEED = MissionItem(command=178, frame=2, param1=0.0, param2=23.737361907958984, param3=-1.0)
WPS = [MissionItem(command=16, frame=3, param2=63.0, param4=NAN, x=47.41500012345678 + k * 1e-3,
                   y=8.2112345678 + k * 1e-3, z=100.123456789) for k in range(4)]
SENT = [SPEED, *WPS]


def as_ardupilot_returns(it: MissionItem) -> MissionItem:
    """What ArduPlane 4.7 SITL handed back for these items (measured): DO frame 0, NaN -> 0, float32,
    altitude in whole centimetres, coordinates on the 1e-7 degree grid."""
    def f32(v: float) -> float:
        return float(np.float32(v))

    return dataclasses.replace(
        it, frame=0 if it.command >= 100 else it.frame,
        param1=0.0 if math.isnan(it.param1) else f32(it.param1), param2=f32(it.param2), param3=f32(it.param3),
        param4=0.0 if math.isnan(it.param4) else f32(it.param4),
        x=round(it.x * 1e7) / 1e7, y=round(it.y * 1e7) / 1e7, z=f32(round(it.z * 100) / 100))


def test_ardupilot_normalisations_pass():
    got = [as_ardupilot_returns(it) for it in SENT]
    assert compare_readback(SENT, got, ARDUPILOT) == []
    # ... but not under the generic rules (NaN -> 0 and the centimetre grid are ArduPilot's)
    assert compare_readback(SENT, got, GENERIC) != []


def test_px4_frame_6_is_frame_3():
    got = [dataclasses.replace(it, frame=6) if it.command == 16 else it for it in SENT]
    assert compare_readback(SENT, got, PX4) == []
    assert wire_form(WPS[0], PX4) == wire_form(dataclasses.replace(WPS[0], frame=6), PX4)


@pytest.mark.parametrize("change", [
    {"param2": 23.8},  # another speed
    {"command": 17},  # another command
    {"x": WPS[1].x + 2e-7},  # two grid steps away
    {"z": WPS[1].z + 0.02},  # two centimetres higher
    {"param4": 5.0},  # a yaw where NaN (no yaw) was sent
    {"frame": 10},  # another altitude frame (terrain)
    {"autocontinue": False},
])
def test_real_differences_fail(change):
    k = 0 if "param2" in change and change["param2"] == 23.8 else 2
    got = [as_ardupilot_returns(it) for it in SENT]
    got[k] = dataclasses.replace(got[k], **change)
    diff = compare_readback(SENT, got, ARDUPILOT)
    assert len(diff) == 1 and diff[0].startswith(f"item {k} ")


def test_item_count_differs():
    assert compare_readback(SENT, SENT[:-1], ARDUPILOT) == ["the vehicle holds 4 items, 5 were sent"]


def test_nan_sent_must_come_back_as_nan_on_px4():
    got = [dataclasses.replace(it, param4=0.0) if it.command == 16 else it for it in SENT]
    assert compare_readback(SENT, got, PX4) != []


def test_ardupilot_keeps_whole_centimetres_cut_off():
    """Measured in ArduPlane SITL: 129.85 m sent was held (and read back) as 129.84 m: ArduPilot cuts the
    float's product with 100 off to whole centimetres. One centimetre down is the same altitude to it; two
    are not (test_real_differences_fail)."""
    wp = dataclasses.replace(WPS[1], z=129.85)
    assert compare_readback([wp], [dataclasses.replace(wp, z=129.84)], ARDUPILOT) == []
    assert compare_readback([wp], [dataclasses.replace(wp, z=129.83)], ARDUPILOT) != []
    assert compare_readback([wp], [dataclasses.replace(wp, z=129.84)], GENERIC) != []
