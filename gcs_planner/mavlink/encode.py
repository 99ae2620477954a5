"""Mission items <-> MISSION_ITEM_INT messages and MAVLink 2 bytes (pymavlink)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..items import MissionItem

if TYPE_CHECKING:
    from pymavlink.dialects.v20 import common as mavlink2


def _dialect():
    """pymavlink's MAVLink 2 common dialect, imported on first use: comparing items (verify's check of every
    plan) needs none of it, and the module takes 0.03-0.04 s to import."""
    from pymavlink.dialects.v20 import common

    return common

MAV_MISSION_TYPE_MISSION = 0
NAV_COMMANDS_WITH_POSITION = {16, 17, 18, 19, 21, 22, 31, 82}


def deg_to_int(v: float) -> int:
    """Degrees to MAVLink 1e-7 degree integers, rounded (never truncated)."""
    return int(round(v * 1e7))


# MAV_FRAMEs whose x/y are latitude/longitude (1e-7 degree integers in MISSION_ITEM_INT): GLOBAL,
# GLOBAL_RELATIVE_ALT, GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, GLOBAL_TERRAIN_ALT(_INT)
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})


def frame_is_global(frame: int) -> bool:
    return int(frame) in GLOBAL_FRAMES


def is_global(item: MissionItem) -> bool:
    return frame_is_global(item.frame)


def xy_to_int(frame: int, x: float, y: float) -> tuple[int, int]:
    """An item's x/y as MISSION_ITEM_INT integers: degrees x 1e7 in a global frame, else rounded."""
    if frame_is_global(frame):
        return deg_to_int(x), deg_to_int(y)
    return int(round(x)), int(round(y))


def xy_from_int(frame: int, x: int, y: int) -> tuple[float, float]:
    scale = 1e-7 if frame_is_global(frame) else 1.0
    return x * scale, y * scale


def make_mav(src_system: int = 255, src_component: int = 190) -> mavlink2.MAVLink:
    mav = _dialect().MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    return mav


def item_to_msg(item: MissionItem, seq: int, target_system: int = 1, target_component: int = 1,
                current: int = 0, mission_type: int = MAV_MISSION_TYPE_MISSION):
    x, y = xy_to_int(item.frame, item.x, item.y)
    return _dialect().MAVLink_mission_item_int_message(
        target_system, target_component, seq, item.frame, item.command, current, int(item.autocontinue),
        item.param1, item.param2, item.param3, item.param4, x, y, item.z, mission_type)


def msg_to_item(msg) -> MissionItem:
    """MISSION_ITEM_INT (or legacy MISSION_ITEM) -> MissionItem."""
    frame = int(msg.frame)
    if msg.get_type() == "MISSION_ITEM_INT":
        x, y = xy_from_int(frame, msg.x, msg.y)
    else:
        x, y = float(msg.x), float(msg.y)
    return MissionItem(command=int(msg.command), frame=frame, param1=float(msg.param1), param2=float(msg.param2),
                       param3=float(msg.param3), param4=float(msg.param4), x=x, y=y, z=float(msg.z),
                       autocontinue=bool(msg.autocontinue))


def pack_items(items: list[MissionItem], target_system: int = 1, target_component: int = 1) -> bytes:
    """The MISSION_ITEM_INT messages of a mission as MAVLink 2 bytes."""
    mav = make_mav()
    out = bytearray()
    for seq, it in enumerate(items):
        out += item_to_msg(it, seq, target_system, target_component).pack(mav)
    return bytes(out)


def parse_items(data: bytes) -> list[MissionItem]:
    """Parse MAVLink bytes back into items (in sequence order)."""
    mav = make_mav(1, 1)
    msgs = mav.parse_buffer(data) or []
    got = {}
    for m in msgs:
        if m.get_type() == "MISSION_ITEM_INT":
            got[int(m.seq)] = msg_to_item(m)
    return [got[k] for k in sorted(got)]


def items_equal(a: MissionItem, b: MissionItem, deg_tol: float = 1.0000001e-7, tol: float = 1e-4) -> bool:
    """Equal within MAVLink precision: 1e-7 deg for lat/lon, float32 for params and altitude."""
    if (a.command, a.frame, bool(a.autocontinue)) != (b.command, b.frame, bool(b.autocontinue)):
        return False
    for u, v in zip((a.param1, a.param2, a.param3, a.param4, a.z), (b.param1, b.param2, b.param3, b.param4, b.z)):
        if math.isnan(u) or math.isnan(v):
            if not (math.isnan(u) and math.isnan(v)):
                return False
            continue
        if abs(u - v) > tol * max(1.0, abs(u)):
            return False
    dt = deg_tol if is_global(a) else 0.5
    return abs(a.x - b.x) <= dt and abs(a.y - b.y) <= dt


def compare_missions(sent: list[MissionItem], got: list[MissionItem]) -> list[str]:
    """Differences between two item lists ([] when equal), e.g. a file and its re-read copy."""
    if len(sent) != len(got):
        return [f"{len(got)} items, {len(sent)} expected"]
    return [f"item {k} differs: {a} != {b}" for k, (a, b) in enumerate(zip(sent, got)) if not items_equal(a, b)]


# ---------------------------------------------------------------------------- read-back from a vehicle
# What an autopilot hands back is not what was sent byte for byte; compared here is what the
# protocol carries and what the autopilot keeps (docs/mavlink.md, "What the autopilots hand back"):
#  - every autopilot: params and z travel as float32; x/y of global frames as int32 1e-7 degrees;
#    the *_INT frame numbers (5, 6, 11) are the same frames as 0, 3, 10;
#    commands without a position (DO_*, CONDITION_*: id >= 100) have no frame to keep;
#  - ArduPilot (measured on ArduPlane 4.7 SITL): DO items come back in frame 0, NaN params as 0,
#    altitudes on a 1 cm grid (it stores centimetres), seq 0 is its home position (skipped by the caller);
#  - PX4: waypoints sent in frame 3 come back in frame 6 (GLOBAL_RELATIVE_ALT_INT), covered above.
ARDUPILOT, PX4, GENERIC = "ardupilot", "px4", "generic"
_SAME_FRAME = {5: 0, 6: 3, 11: 10}
NAV_COMMAND_LIMIT = 100  # MAV_CMD ids below this are NAV commands (with a position); DO/CONDITION above


def _f32(v: float) -> float:
    return float(np.float32(v))


def wire_form(item: MissionItem, autopilot: str = GENERIC) -> tuple:
    """The item as an autopilot stores it: equal wire forms mean the vehicle holds what was planned."""
    nav = item.command < NAV_COMMAND_LIMIT
    frame = _SAME_FRAME.get(item.frame, item.frame) if nav else None
    params = []
    for v in (item.param1, item.param2, item.param3, item.param4):
        if math.isnan(v):
            params.append(0.0 if autopilot == ARDUPILOT else "nan")
        else:
            params.append(_f32(v))
    if autopilot == ARDUPILOT and item.command == 21:  # NAV_LAND: ArduPlane keeps only param4's sign (loiter direction)
        params[3] = -1.0 if params[3] < 0 else 1.0
    if autopilot == PX4 and item.command == 22:  # NAV_TAKEOFF: PX4 keeps no minimum pitch (param1 read back 0)
        params[0] = 0.0
    if nav and is_global(item):
        x, y = deg_to_int(item.x), deg_to_int(item.y)
    else:
        x, y = _f32(item.x), _f32(item.y)
    z = round(item.z * 100.0) if autopilot == ARDUPILOT else _f32(item.z)
    return (item.command, frame, bool(item.autocontinue), *params, x, y, z)


_FIELDS = ("command", "frame", "autocontinue", "param1", "param2", "param3", "param4", "x", "y", "z")


def compare_readback(sent: list[MissionItem], got: list[MissionItem], autopilot: str = GENERIC) -> list[str]:
    """Real differences between the items sent and the items a vehicle handed back ([] when it holds the plan)."""
    if len(sent) != len(got):
        return [f"the vehicle holds {len(got)} items, {len(sent)} were sent"]
    out = []
    for k, (a, b) in enumerate(zip(sent, got)):
        wa, wb = wire_form(a, autopilot), wire_form(b, autopilot)
        if wa != wb and autopilot == ARDUPILOT and wa[:-1] == wb[:-1] and abs(wa[-1] - wb[-1]) <= 1:
            continue  # ArduPilot keeps whole centimetres and cuts off the float's last digits: 129.85 m -> 12984 cm
        if wa != wb:
            bad = ", ".join(f"{n} {u!r} != {v!r}" for n, u, v in zip(_FIELDS, wa, wb) if u != v)
            out.append(f"item {k} (command {a.command}) differs: {bad} (sent != read back)")
    return out
