"""The project's own vehicle side of the mission protocol, and a UDP vehicle endpoint.

Used where nothing real can stand in: scripted protocol faults (a real autopilot cannot be told
to misbehave on cue), a receiver that insists on MAVLink 2 signatures, and simulated aircraft
streaming GLOBAL_POSITION_INT for the closed-loop tests. ``faults`` names misbehaviours:

upload:   ignore_count, ignore_first_count, no_request_1, wrong_seq_request, error_ack_on_count,
          no_final_ack, error_final_ack, early_ack, stale_ack_on_count (an ACK 0 before the first request),
          invalid_seq_ack (answer a repeated or out-of-order item with MISSION_ACK INVALID_SEQUENCE and keep
          the transfer open, as ArduPilot does), repeat_request_1 (ask for item 1 twice),
          lose_final_ack (store the mission, but the final ACK is lost; a repeated last item is then
          answered with MAV_MISSION_ERROR, as ArduPilot answers items after a transfer),
          cancel_first_upload / cancel_uploads (after item 1 of the first / of every upload, end the
          transfer with MAV_MISSION_OPERATION_CANCELLED, as ArduPilot does when no item reached it for 8 s),
          store_altered (accept the upload but store its last item 5 m higher: only a read-back shows it),
          fence_altered (store the geofence with its first vertex 11 m north of where it was sent),
          fence_error_once (answer the first fence upload with MAV_MISSION_ERROR)
booting:  ``booting_s`` > 0: for that long the heartbeat says MAV_STATE_CALIBRATING and a MISSION_COUNT is
          refused with MAV_MISSION_NO_SPACE and STATUSTEXT "Only 0 items are supported" (ArduPlane SITL's
          first second after its SERIAL0 connection); ``booting_status=False`` keeps the heartbeat ACTIVE
download: ignore_request_list, ignore_first_request_list, no_item_0, no_item_1, drop_item_1_once,
          wrong_seq_item, error_ack_on_list, abandon_download_at_1 (from item 1 on, answer no item request
          until a new MISSION_REQUEST_LIST: a server that gave the transfer up)
commands: lose_start_ack (MAV_CMD_MISSION_START starts the mission but is never answered);
          refuse_speed (MAV_CMD_DO_CHANGE_SPEED answered MAV_RESULT_FAILED); otherwise DO_CHANGE_SPEED is
          accepted once the mission runs, for an airspeed inside AIRSPEED_MIN..AIRSPEED_MAX when those
          are in ``params`` (as ArduPlane does), and handed to ``on_speed``
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from ..items import MissionItem
from .encode import item_to_msg, msg_to_item
from .link import force_mavlink2

ITEM_TIMEOUT_S = 0.5
ITEM_RETRIES = 10


class ArduPlaneMode:
    """The custom modes the simulated vehicle reports in its heartbeat, by ArduPlane's numbers."""

    MANUAL = 0
    AUTO = 10
    RTL = 11


class MissionServer:
    """Vehicle-side mission protocol state machine on an injected ``send``."""

    def __init__(self, send: Callable, sysid: int, compid: int = 1, faults: set[str] | None = None,
                 error_code: int = 6, clock: Callable[[], float] = time.monotonic,
                 item_timeout_s: float = ITEM_TIMEOUT_S, item_retries: int = ITEM_RETRIES,
                 booting_s: float = 0.0) -> None:
        self.booting_until = clock() + booting_s
        self.mode = ArduPlaneMode.MANUAL
        self.on_rtl: Callable[[], None] | None = None
        self.item_timeout_s = item_timeout_s
        self.item_retries = item_retries
        self.send = send
        self.sysid = sysid
        self.compid = compid
        self.faults = set(faults or ())
        self.error_code = error_code
        self.clock = clock
        self.mission: list[MissionItem] = []
        self.stores: dict[int, list[MissionItem]] = {1: [], 2: []}  # the fence and the rally points
        self.incoming_type = 0  # the mission type of the upload in progress
        self.fence_failed = False  # fence_error_once: the first fence upload was answered with an error
        self.incoming: list[MissionItem | None] | None = None
        self.expect = 0
        self.peer = (255, 190)
        self.last_request = 0.0
        self.request_tries = 0
        self.counts_seen = 0
        self.lists_seen = 0
        self.dropped_item_1 = False
        self.abandoned = False  # abandon_download_at_1: the download given up, until the next request list
        self.uploads_cancelled = 0
        self.received_missions: list[list[MissionItem]] = []
        self.current = 0
        self.started = False
        self.armed = False
        self.commands: list[int] = []
        self.params: dict[str, float] = {}  # answered to PARAM_REQUEST_READ by name
        self.on_speed: Callable[[float], None] | None = None
        self.speeds: list[tuple[float, int]] = []  # every DO_CHANGE_SPEED airspeed and the result sent
        # MAV_CMD_REQUEST_MESSAGE: message id -> a function building that message (answered after the ACK)
        self.message_sources: dict[int, Callable[[], object]] = {}

    def _ack(self, code: int, mission_type: int = 0) -> None:
        self.send(mavlink2.MAVLink_mission_ack_message(self.peer[0], self.peer[1], code, mission_type))

    def _request(self, seq: int) -> None:
        if "wrong_seq_request" in self.faults:
            seq = len(self.incoming or []) + 3
        self.send(mavlink2.MAVLink_mission_request_int_message(self.peer[0], self.peer[1], seq, self.incoming_type))
        self.last_request = self.clock()

    def handle(self, msg) -> None:
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        if getattr(msg, "target_system", self.sysid) not in (self.sysid, 0):
            return
        self.peer = (msg.get_srcSystem(), msg.get_srcComponent())
        on = {"MISSION_COUNT": self._on_count, "MISSION_ITEM_INT": self._on_item, "MISSION_ITEM": self._on_item,
              "MISSION_REQUEST_LIST": self._on_request_list, "MISSION_REQUEST_INT": self._on_request,
              "MISSION_REQUEST": self._on_request, "MISSION_CLEAR_ALL": self._on_clear,
              "PARAM_REQUEST_READ": self._on_param_request, "PARAM_SET": self._on_param_set,
              "PARAM_REQUEST_LIST": self._on_param_list,
              "COMMAND_LONG": self._on_command}.get(t)
        if on is not None:
            on(msg)

    def _on_count(self, msg) -> None:
        self.counts_seen += 1
        if self.booting():
            self.send(mavlink2.MAVLink_statustext_message(3, b"Only 0 items are supported"))
            self._ack(4)
            return
        if "ignore_count" in self.faults or ("ignore_first_count" in self.faults and self.counts_seen == 1):
            return
        if "error_ack_on_count" in self.faults:
            self._ack(self.error_code)
            return
        n = int(msg.count)
        self.incoming_type = int(getattr(msg, "mission_type", 0))
        if self.incoming_type not in (0, *self.stores):
            self._ack(3, self.incoming_type)  # MAV_MISSION_UNSUPPORTED
            return
        if "stale_ack_on_count" in self.faults:
            self._ack(0)
        self.incoming = [None] * n
        self.expect = 0
        self.request_tries = 0
        if n == 0:
            self._finish_upload()
        else:
            self._request(0)

    def _on_item(self, msg) -> None:
        if self.incoming is None:
            if "lose_final_ack" in self.faults:
                self._ack(1)
            # the last item again after we finished: our ACK was lost, say it again
            elif self.received_missions and int(msg.seq) == len(self.mission) - 1 and "no_final_ack" not in self.faults:
                self._ack(0)
            return
        seq = int(msg.seq)
        if seq != self.expect:
            if "invalid_seq_ack" in self.faults:
                self._ack(13)
            return  # a duplicate or stale item: the pending request will be repeated
        self.incoming[seq] = msg_to_item(msg)
        self.expect += 1
        self.request_tries = 0
        if seq == 1 and ("cancel_uploads" in self.faults
                         or ("cancel_first_upload" in self.faults and self.uploads_cancelled == 0)):
            self.uploads_cancelled += 1
            self.incoming = None
            self._ack(15)
            return
        if "early_ack" in self.faults and seq == 0 and len(self.incoming) > 1:
            self._ack(0)
            self.incoming = None
            return
        if self.expect >= len(self.incoming):
            self._finish_upload()
        elif not ("no_request_1" in self.faults and self.expect == 1):
            self._request(self.expect)
            if "repeat_request_1" in self.faults and self.expect == 1:
                self._request(1)
        else:
            self.last_request = float("inf")

    def _store(self, msg) -> list[MissionItem]:
        t = int(getattr(msg, "mission_type", 0))
        return self.mission if t == 0 else self.stores.get(t, [])

    def _on_request_list(self, msg) -> None:
        t = int(getattr(msg, "mission_type", 0))
        if t != 0:  # the fence or the rally points: no scripted faults
            self.send(mavlink2.MAVLink_mission_count_message(self.peer[0], self.peer[1], len(self._store(msg)), t))
            return
        self.lists_seen += 1
        self.abandoned = False
        if "ignore_request_list" in self.faults or ("ignore_first_request_list" in self.faults
                                                     and self.lists_seen == 1):
            return
        if "error_ack_on_list" in self.faults:
            self._ack(self.error_code)
            return
        self.send(mavlink2.MAVLink_mission_count_message(self.peer[0], self.peer[1], len(self.mission), 0))

    def _on_request(self, msg) -> None:
        seq = int(msg.seq)
        t = int(getattr(msg, "mission_type", 0))
        if t != 0:
            store = self._store(msg)
            if seq >= len(store):
                self._ack(13, t)
            else:
                self.send(item_to_msg(store[seq], seq, self.peer[0], self.peer[1], mission_type=t))
            return
        if seq >= len(self.mission):
            self._ack(13)
            return
        if ("no_item_0" in self.faults and seq == 0) or ("no_item_1" in self.faults and seq == 1):
            return
        if "abandon_download_at_1" in self.faults and seq >= 1 and self.lists_seen == 1:
            self.abandoned = True
        if self.abandoned:
            return
        if "drop_item_1_once" in self.faults and seq == 1 and not self.dropped_item_1:
            self.dropped_item_1 = True
            return
        out = seq + 1 if "wrong_seq_item" in self.faults and seq + 1 < len(self.mission) else seq
        self.send(item_to_msg(self.mission[out], out, self.peer[0], self.peer[1]))

    def _on_clear(self, msg) -> None:
        t = int(getattr(msg, "mission_type", 0))
        if t == 0:
            self.mission = []
        elif t in self.stores:
            self.stores[t] = []
        self._ack(0, t)

    def _on_param_list(self, msg) -> None:
        names = sorted(self.params)
        for k, n in enumerate(names):
            self.send(mavlink2.MAVLink_param_value_message(n.encode(), float(self.params[n]), 9, len(names), k))

    def _on_param_request(self, msg) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name = name.rstrip("\x00")
        if not name and 0 <= int(msg.param_index) < len(self.params):  # by index
            name = sorted(self.params)[int(msg.param_index)]
        if name in self.params:
            names = sorted(self.params)
            self.send(mavlink2.MAVLink_param_value_message(name.encode(), float(self.params[name]), 9,
                                                           len(names), names.index(name)))

    def _on_param_set(self, msg) -> None:
        """PARAM_SET of a parameter it has: stored (as ArduPilot stores a float) and echoed in PARAM_VALUE."""
        name = (msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()).rstrip("\x00")
        if name in self.params:
            self.params[name] = float(msg.param_value)
            self._on_param_request(msg)

    def _on_command(self, msg) -> None:
        cmd = int(msg.command)
        self.commands.append(cmd)
        if cmd == mavlink2.MAV_CMD_DO_CHANGE_SPEED:
            eas = float(msg.param2)
            lo, hi = self.params.get("AIRSPEED_MIN", 0.0), self.params.get("AIRSPEED_MAX", float("inf"))
            ok = self.started and "refuse_speed" not in self.faults and int(msg.param1) == 0 and lo <= eas <= hi
            result = 0 if ok else 4  # MAV_RESULT_FAILED, as ArduPlane outside AUTO or its airspeed range
            self.speeds.append((eas, result))
            if ok and self.on_speed is not None:
                self.on_speed(eas)
        elif cmd == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            source = self.message_sources.get(int(msg.param1))
            self.send(mavlink2.MAVLink_command_ack_message(cmd, 0 if source else 3, 0, 0, self.peer[0], self.peer[1]))
            if source is not None:
                self.send(source())
            return
        elif cmd == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.mode = ArduPlaneMode.RTL  # reported in the heartbeat; the simulated aircraft is told by on_rtl
            result = 0
            if self.on_rtl is not None:
                self.on_rtl()
        else:
            ok = cmd in (mavlink2.MAV_CMD_MISSION_START, mavlink2.MAV_CMD_DO_SET_MODE,
                         mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
            if cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = bool(msg.param1)
            if cmd == mavlink2.MAV_CMD_MISSION_START:
                self.started = True
                self.mode = ArduPlaneMode.AUTO
                if "lose_start_ack" in self.faults:  # started, but the answer never arrives
                    return
            result = 0 if ok else 3
        self.send(mavlink2.MAVLink_command_ack_message(cmd, result, 0, 0, self.peer[0], self.peer[1]))

    def booting(self) -> bool:
        return self.clock() < self.booting_until

    def _finish_upload(self) -> None:
        items = list(self.incoming or [])
        self.incoming = None
        if self.incoming_type != 0:  # the fence or the rally points: stored as sent
            if "fence_error_once" in self.faults and self.incoming_type == 1 and not self.fence_failed:
                self.fence_failed = True  # ArduPilot's MAV_MISSION_ERROR when a lossy link broke the transfer up
                self._ack(1, 1)
                return
            if "fence_altered" in self.faults and self.incoming_type == 1 and items:
                items[0] = dataclasses.replace(items[0], x=items[0].x + 1e-4)
            self.stores[self.incoming_type] = items
            self._ack(0, self.incoming_type)
            return
        if "no_final_ack" in self.faults:
            return
        if "error_final_ack" in self.faults:
            self._ack(self.error_code)
            return
        if "store_altered" in self.faults and items:
            items[-1] = dataclasses.replace(items[-1], z=items[-1].z + 5.0)
        self.mission = items
        self.received_missions.append(items)
        if "lose_final_ack" not in self.faults:
            self._ack(0)

    def poll(self) -> None:
        """Re-request a pending item after a timeout (the vehicle drives the upload)."""
        if self.incoming is None or self.expect >= len(self.incoming):
            return
        if self.clock() - self.last_request > self.item_timeout_s:
            self.request_tries += 1
            if self.request_tries > self.item_retries:
                self.incoming = None
                return
            self._request(self.expect)


class VehicleEndpoint:
    """A simulated vehicle on a UDP port: heartbeats, the mission protocol, optional telemetry.

    ``armed``: the vehicle starts armed (already flying, as the closed-loop aircraft are); otherwise
    it arms on MAV_CMD_COMPONENT_ARM_DISARM.

    ``position`` (optional) returns (lat_deg, lon_deg, alt_m, heading_deg) for GLOBAL_POSITION_INT, or
    (lat, lon, alt, heading, v_north, v_east, airspeed_eas): then GLOBAL_POSITION_INT carries the ground
    velocity and VFR_HUD the airspeed.
    ``signing_key`` makes the endpoint accept only messages signed with that key.
    """

    def __init__(self, url: str, sysid: int, faults: set[str] | None = None, signing_key: bytes | None = None,
                 autopilot: int = mavlink2.MAV_AUTOPILOT_GENERIC, position: Callable | None = None,
                 telemetry_hz: float = 10.0, error_code: int = 6, item_timeout_s: float = ITEM_TIMEOUT_S,
                 item_retries: int = ITEM_RETRIES, time_fn: Callable[[], float] | None = None,
                 armed: bool = False, booting_s: float = 0.0, booting_status: bool = True,
                 stream_before_start: bool = False, barometer: tuple[float, float] | None = None) -> None:
        """``stream_before_start``: telemetry from the start (an aircraft on its runway), not only once started.
        ``barometer``: (hPa, °C) sent as SCALED_PRESSURE when asked for by MAV_CMD_REQUEST_MESSAGE (a made-up
        reading: practice vehicles have no air), as GLOBAL_POSITION_INT is when ``position`` is given."""
        self.time_fn = time_fn
        self.stream_before_start = stream_before_start
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=1, dialect="common")
        force_mavlink2(self.conn)
        self.conn.mav.robust_parsing = True
        self.rejected = 0
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=self._unsigned)
        self.server = MissionServer(self._send, sysid, faults=faults, error_code=error_code,
                                    item_timeout_s=item_timeout_s, item_retries=item_retries, booting_s=booting_s)
        self.server.armed = armed
        self.booting_status = booting_status
        self.autopilot = autopilot
        self.position = position
        self.telemetry_hz = telemetry_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._lock = threading.Lock()
        self.boot = time.monotonic()
        self.silent_until = 0.0  # host monotonic s: nothing is sent before it (a vehicle rebooting)
        if barometer is not None:
            self.server.message_sources[mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE] = (
                lambda: mavlink2.MAVLink_scaled_pressure_message(self._time_ms(), float(barometer[0]), 0.0,
                                                                 int(round(barometer[1] * 100))))
        if position is not None:
            self.server.message_sources[mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = self._position_message

    def _time_ms(self) -> int:
        return int((self.time_fn() if self.time_fn else time.monotonic() - self.boot) * 1000) & 0xFFFFFFFF

    def _position_message(self, p=None):
        p = self.position() if p is None else p
        lat, lon, alt, hdg = p[:4]
        vn, ve = (p[4], p[5]) if len(p) > 4 else (0.0, 0.0)
        return mavlink2.MAVLink_global_position_int_message(
            self._time_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(alt * 1000), int(alt * 1000),
            int(round(vn * 100)), int(round(ve * 100)), 0, int(round(hdg * 100)) % 36000)

    def _unsigned(self, mav, msg_id) -> bool:
        self.rejected += 1
        return False

    def _send(self, msg) -> None:
        with self._lock:
            try:
                self.conn.mav.send(msg)
            except OSError:
                pass  # no peer address yet

    def start(self) -> VehicleEndpoint:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()

    def __enter__(self) -> VehicleEndpoint:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        next_hb = 0.0
        next_pos = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.server.armed else 0)
                status = 2 if self.booting_status and self.server.booting() else 4  # CALIBRATING / ACTIVE
                if now >= self.silent_until:
                    self._send(mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_FIXED_WING, self.autopilot,
                                                                  base_mode, self.server.mode, status, 3))
                next_hb = now + 1.0
            if self.position is not None and now >= next_pos and now >= self.silent_until and (
                    self.server.started or self.stream_before_start):
                p = self.position()
                _, _, alt, hdg = p[:4]
                vn, ve = (p[4], p[5]) if len(p) > 4 else (0.0, 0.0)
                self._send(self._position_message(p))
                if len(p) > 6:
                    self._send(mavlink2.MAVLink_vfr_hud_message(float(p[6]), float(math.hypot(vn, ve)),
                                                                int(round(hdg)) % 360, 50, float(alt), 0.0))
                next_pos = now + 1.0 / self.telemetry_hz
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.02)
            except OSError:
                msg = None
            if msg is not None:
                self.server.handle(msg)
            self.server.poll()
