"""Scripted protocol faults (the failure modes QGroundControl's plan-manager tests cover).

A small fake vehicle (gcs_planner.mavlink.vehicle.MissionServer) misbehaves on cue; nothing real
can be told to. Messages cross as real MAVLink 2 bytes; time is virtual, so the time every case
takes is exact: the default ack timeout T, item timeout TI and retries R.
"""

from __future__ import annotations

import pytest

from gcs_planner.items import MissionItem
from gcs_planner.mavlink.encode import compare_missions
from gcs_planner.mavlink.protocol import MissionClient, MissionTransferError, ProtocolConfig
from gcs_planner.mavlink.vehicle import MissionServer

from .harness import VirtualLink

CFG = ProtocolConfig()
T, TI, R = CFG.ack_timeout_s, CFG.item_timeout_s, CFG.retries
ITEMS = [MissionItem(command=178, frame=2, param2=98.5, param3=-1.0)] + [
    MissionItem(command=16, frame=3, param4=float("nan"), x=47.0 + k * 1e-3, y=8.0 + k * 1e-3, z=300.0)
    for k in range(6)]


def rig(faults=(), error_code=6, mission=None):
    link = VirtualLink(lambda send, clock: MissionServer(send, 1, faults=set(faults), error_code=error_code,
                                                         clock=clock))
    if mission is not None:
        link.server.mission = list(mission)
    client = MissionClient(link.send, link.recv, 1, 1, CFG, clock=link.clock)
    return link, client


def test_clean_upload_and_download_take_no_waiting():
    link, c = rig()
    c.upload(ITEMS)
    assert not compare_missions(ITEMS, link.server.mission) and link.now == 0.0
    got = c.download()
    assert compare_missions(ITEMS, got) == []


# ---------------------------------------------------------------- upload
def test_upload_no_answer_to_count_fails_after_retries():
    link, c = rig({"ignore_count"})
    with pytest.raises(MissionTransferError, match=f"no answer to MISSION_COUNT after {R} retries"):
        c.upload(ITEMS)
    assert link.now == pytest.approx((R + 1) * T)
    assert link.sent_by_client.count("MISSION_COUNT") == R + 1


def test_upload_first_count_ignored_recovers():
    link, c = rig({"ignore_first_count"})
    c.upload(ITEMS)
    assert not compare_missions(ITEMS, link.server.mission)
    assert link.now == pytest.approx(T)


def test_upload_no_request_for_item_1_fails():
    link, c = rig({"no_request_1"})
    with pytest.raises(MissionTransferError, match="no answer to item 0"):
        c.upload(ITEMS)
    assert link.now == pytest.approx((R + 1) * T)
    assert link.server.mission == []


def test_upload_request_with_wrong_sequence_fails_at_once():
    link, c = rig({"wrong_seq_request"})
    with pytest.raises(MissionTransferError, match="requested item 10, the mission has 7 items"):
        c.upload(ITEMS)
    assert link.now == 0.0


def test_upload_error_ack_instead_of_request():
    link, c = rig({"error_ack_on_count"}, error_code=1)
    with pytest.raises(MissionTransferError, match="MAV_MISSION_ERROR") as ei:
        c.upload(ITEMS)
    assert ei.value.code == 1 and link.now == 0.0


def test_upload_no_final_ack_fails():
    link, c = rig({"no_final_ack"})
    with pytest.raises(MissionTransferError, match="no answer to item 6"):
        c.upload(ITEMS)
    assert link.now == pytest.approx((R + 1) * T)


@pytest.mark.parametrize("code,name", [(6, "MAV_MISSION_INVALID_PARAM1"), (4, "MAV_MISSION_NO_SPACE"),
                                       (2, "MAV_MISSION_UNSUPPORTED_FRAME")])
def test_upload_error_final_ack_names_the_result(code, name):
    link, c = rig({"error_final_ack"}, error_code=code)
    with pytest.raises(MissionTransferError, match=name) as ei:
        c.upload(ITEMS)
    assert ei.value.code == code and link.now == 0.0
    assert link.server.mission == []


def test_upload_ack_before_all_items_is_never_success():
    link, c = rig({"early_ack"})
    with pytest.raises(MissionTransferError, match="before requesting items"):
        c.upload(ITEMS)
    assert link.now == 0.0


# ---------------------------------------------------------------- download
def test_download_no_answer_to_request_list():
    link, c = rig({"ignore_request_list"}, mission=ITEMS)
    with pytest.raises(MissionTransferError, match=f"no MISSION_COUNT after {R} retries"):
        c.download()
    assert link.now == pytest.approx((R + 1) * T)


def test_download_first_request_list_ignored_recovers():
    link, c = rig({"ignore_first_request_list"}, mission=ITEMS)
    assert len(c.download()) == len(ITEMS)
    assert link.now == pytest.approx(T)


@pytest.mark.parametrize("fault,seq", [("no_item_0", 0), ("no_item_1", 1)])
def test_download_missing_item_fails_after_retries(fault, seq):
    """An item never sent: the download starts over DOWNLOAD_RESTARTS times (after DOWNLOAD_RESTART_AFTER
    timeouts each), then the step's R retries run out."""
    from gcs_planner.mavlink.protocol import DOWNLOAD_RESTART_AFTER, DOWNLOAD_RESTARTS

    link, c = rig({fault}, mission=ITEMS)
    with pytest.raises(MissionTransferError, match=f"no item {seq} after {R} retries"):
        c.download()
    assert link.now == pytest.approx((DOWNLOAD_RESTARTS * DOWNLOAD_RESTART_AFTER + R + 1) * TI)
    assert c.stats.restarts == DOWNLOAD_RESTARTS


def test_download_item_1_dropped_once_recovers():
    link, c = rig({"drop_item_1_once"}, mission=ITEMS)
    assert len(c.download()) == len(ITEMS)
    assert link.now == pytest.approx(TI)
    assert c.stats.retries == 1


def test_download_given_up_by_the_vehicle_starts_again_from_the_request_list():
    """The vehicle answers items 0 only, then nothing until a new MISSION_REQUEST_LIST (MAVSDK's mission
    server after loss): after DOWNLOAD_RESTART_AFTER timeouts the download asks for the list again and goes
    on at item 1 — where repeating the one request would have failed after R retries."""
    from gcs_planner.mavlink.protocol import DOWNLOAD_RESTART_AFTER

    link, c = rig({"abandon_download_at_1"}, mission=ITEMS)
    got = c.download()
    assert compare_missions(ITEMS, got) == []
    assert c.stats.restarts == 1 and c.stats.retries == DOWNLOAD_RESTART_AFTER
    assert link.sent_by_client.count("MISSION_REQUEST_LIST") == 2
    assert link.now == pytest.approx(DOWNLOAD_RESTART_AFTER * TI)


def test_download_item_with_wrong_sequence_fails():
    from gcs_planner.mavlink.protocol import DOWNLOAD_RESTART_AFTER, DOWNLOAD_RESTARTS

    link, c = rig({"wrong_seq_item"}, mission=ITEMS)
    with pytest.raises(MissionTransferError, match=f"no item 0 after {R} retries"):
        c.download()
    tries = DOWNLOAD_RESTARTS * DOWNLOAD_RESTART_AFTER + R + 1
    assert link.now == pytest.approx(tries * TI)
    assert c.stats.ignored == tries


def test_download_error_ack():
    link, c = rig({"error_ack_on_list"}, error_code=14, mission=ITEMS)
    with pytest.raises(MissionTransferError, match="MAV_MISSION_DENIED"):
        c.download()
    assert link.now == 0.0


def test_other_mission_types_and_systems_are_ignored():
    from pymavlink.dialects.v20 import common as mavlink2

    link, c = rig()
    # a stray fence-type request and a request from another system before the real ones
    fence_req = mavlink2.MAVLink_mission_request_int_message(255, 190, 3, 1)  # mission_type FENCE
    other = mavlink2.MAVLink_mission_ack_message(255, 190, 1, 0)  # an error ACK from system 9
    link.to_client.extend(link.c_parse.parse_buffer(fence_req.pack(link.s_mav)))
    link.to_client.extend(link.c_parse.parse_buffer(other.pack(mavlink2.MAVLink(None, srcSystem=9))))
    c.upload(ITEMS)
    assert not compare_missions(ITEMS, link.server.mission)
    assert c.stats.ignored == 1  # the fence request; the other system's ACK is not even looked at


# ---------------------------------------------------------------- ArduPilot's ways
def test_invalid_sequence_ack_is_not_final():
    """ArduPilot answers a repeated item with MISSION_ACK INVALID_SEQUENCE and keeps the transfer open."""
    link, c = rig({"invalid_seq_ack", "repeat_request_1"})
    st = c.upload(ITEMS)
    assert not compare_missions(ITEMS, link.server.mission)
    assert st.nonfinal_acks == 1 and "INVALID_SEQUENCE" in st.log[0]


def test_stale_accept_before_any_request_is_ignored():
    link, c = rig({"stale_ack_on_count"})
    st = c.upload(ITEMS)
    assert not compare_missions(ITEMS, link.server.mission) and st.ignored == 1


def test_final_refusal_names_the_code_and_what_the_vehicle_said():
    from pymavlink.dialects.v20 import common as mavlink2

    link, c = rig({"error_final_ack"}, error_code=4)
    link._server_send(mavlink2.MAVLink_statustext_message(3, b"Only 0 items are supported"))
    with pytest.raises(MissionTransferError) as e:
        c.upload(ITEMS)
    assert e.value.code == 4 and "MAV_MISSION_NO_SPACE (4)" in str(e.value)
    assert "Only 0 items are supported" in str(e.value) and e.value.statustext == ("Only 0 items are supported",)


@pytest.mark.parametrize("fault", ["lose_final_ack", "no_final_ack"])
def test_lost_final_ack_is_an_unknown_outcome_not_a_success(fault):
    """Every item went across but no ACCEPTED came back: the client does not call that a success; it says the
    outcome is unknown so that only a read-back can decide (stored: lose_final_ack; not stored: no_final_ack)."""
    link, c = rig({fault})
    with pytest.raises(MissionTransferError) as e:
        c.upload(ITEMS)
    assert e.value.outcome_unknown
    assert (not compare_missions(ITEMS, link.server.mission)) == (fault == "lose_final_ack")
