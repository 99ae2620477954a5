"""MAVLink mission protocol, ground side (devguide "Mission Protocol"), on injected send/receive.

``send(msg)`` transmits a pymavlink message; ``recv(timeout_s)`` returns the next received
message or None when the timeout passes. No sockets in here, so every branch is unit-testable.
Upload: MISSION_COUNT -> answer MISSION_REQUEST_INT and legacy MISSION_REQUEST with
MISSION_ITEM_INT (re-requests are answered again) -> MISSION_ACK. Download: MISSION_REQUEST_LIST
-> MISSION_COUNT -> MISSION_REQUEST_INT per item -> MISSION_ITEM_INT -> our MISSION_ACK.
Only a fully accepted transfer is a success; messages of other systems or mission types are ignored.
A MISSION_ACK with MAV_MISSION_INVALID_SEQUENCE during an upload is not final: ArduPilot sends it for
a repeated or out-of-order item and keeps the transfer open, so the client keeps answering requests.
STATUSTEXTs of the vehicle are kept (``stats.statustext``) so a refusal can say what the vehicle said.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from ..errors import LinkError
from ..items import MissionItem
from .encode import item_to_msg, msg_to_item

MAV_MISSION_ERROR = 1
NOT_FINAL_ACKS = frozenset({13})  # MAV_MISSION_INVALID_SEQUENCE: the vehicle still waits for the item it asked for
RETRYABLE_UPLOAD_CODES = frozenset({15})  # MAV_MISSION_OPERATION_CANCELLED (ArduPilot's transfer timeout)
RESULT_NAMES = {k: v.name for k, v in mavlink2.enums["MAV_MISSION_RESULT"].items() if k < 100}


def result_name(code: int) -> str:
    return RESULT_NAMES.get(int(code), f"MAV_MISSION_RESULT {code}")


class MissionTransferError(LinkError):
    """A mission transfer failed; ``code`` is the MAV_MISSION_RESULT when the vehicle sent one (never
    made up). An upload the vehicle refused with a result code is not retryable, unless the code says
    the transfer was only cancelled (RETRYABLE_UPLOAD_CODES)."""

    def __init__(self, message: str, code: int | None = None, statustext: tuple[str, ...] = (),
                 outcome_unknown: bool = False, refused: bool = False) -> None:
        super().__init__(message)
        self.code = code
        self.statustext = statustext
        self.retryable = not (refused and code not in RETRYABLE_UPLOAD_CODES)
        # every item was requested and sent, but the vehicle's final MISSION_ACK never arrived (or only its
        # generic error answer to a repeated last item did): whether the vehicle stored the mission is unknown
        self.outcome_unknown = outcome_unknown


class ReadbackMismatch(MissionTransferError):
    """The mission read back from the vehicle differs from the one sent (another attempt may fix it)."""


# consecutive item timeouts of a download (1 s at the default item timeout) after which it starts again from
# MISSION_REQUEST_LIST: an autopilot that has given a download up (MAVSDK's mission server through a lossy
# link) answers no further item request, however often it is repeated
DOWNLOAD_RESTART_AFTER = 4
DOWNLOAD_RESTARTS = 5  # at most this many fresh starts of one download


class _Stalled(Exception):
    """A download's item went unanswered DOWNLOAD_RESTART_AFTER times: start the transfer over."""

    def __init__(self, seq: int) -> None:
        super().__init__(seq)
        self.seq = seq


@dataclass(frozen=True, slots=True, kw_only=True)
class ProtocolConfig:
    # Defaults chosen from measurements against ArduPlane SITL through a 30 %-loss link (docs/results.md):
    # the devguide's 1.5 s / 5 retries gave up in 3 of 3 fleet uploads; these succeed 10 of 10.
    ack_timeout_s: float = 0.5  # waiting for a request / MISSION_COUNT / MISSION_ACK (ArduPilot re-requests at 1 s)
    item_timeout_s: float = 0.25  # waiting for one item on download
    retries: int = 15  # consecutive timeouts of one step before giving up (upload 7.5 s, download 3.75 s)
    mission_type: int = 0


@dataclass
class TransferStats:
    retries: int = 0
    resent_items: int = 0
    ignored: int = 0
    nonfinal_acks: int = 0
    restarts: int = 0  # downloads started again from MISSION_REQUEST_LIST
    seconds: float = 0.0
    log: list[str] = field(default_factory=list)
    statustext: list[str] = field(default_factory=list)


class MissionClient:
    def __init__(self, send: Callable, recv: Callable, target_system: int, target_component: int = 1,
                 config: ProtocolConfig | None = None, clock: Callable[[], float] = time.monotonic,
                 progress: Callable[[int, int], None] | None = None) -> None:
        self.send = send
        self.recv = recv
        self.ts = int(target_system)
        self.tc = int(target_component)
        self.cfg = config or ProtocolConfig()
        self.clock = clock
        self.progress = progress
        self.stats = TransferStats()

    # ------------------------------------------------------------------ helpers
    def _mine(self, msg) -> bool:
        if msg is None or msg.get_type() == "BAD_DATA":
            return False
        if msg.get_srcSystem() != self.ts:
            return False
        if msg.get_type() == "STATUSTEXT":
            text = str(msg.text).strip("\x00 ")
            if not self.stats.statustext or self.stats.statustext[-1] != text:
                self.stats.statustext.append(text)
                del self.stats.statustext[:-8]
            return False
        mt = getattr(msg, "mission_type", 0)
        if msg.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_COUNT",
                              "MISSION_ITEM_INT", "MISSION_ITEM") and mt != self.cfg.mission_type:
            self.stats.ignored += 1
            return False
        return True

    def _wait(self, types: tuple[str, ...], timeout: float):
        """Next message of ours of one of ``types`` within ``timeout`` (None on timeout)."""
        end = self.clock() + timeout
        while True:
            left = end - self.clock()
            if left <= 0:
                return None
            msg = self.recv(left)
            if msg is None:
                continue
            if self._mine(msg) and msg.get_type() in types:
                return msg

    # ------------------------------------------------------------------ upload
    def upload(self, items: list[MissionItem]) -> TransferStats:
        t0 = self.clock()
        n = len(items)
        cfg = self.cfg
        count = mavlink2.MAVLink_mission_count_message(self.ts, self.tc, n, cfg.mission_type)
        self.send(count)
        sent: set[int] = set()
        last_sent: int | None = None
        tries = 0
        want = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        while True:
            msg = self._wait(want, cfg.ack_timeout_s)
            if msg is None:
                tries += 1
                self.stats.retries += 1
                if tries > cfg.retries:
                    what = "MISSION_COUNT" if last_sent is None else f"item {last_sent}"
                    raise MissionTransferError(f"upload failed: no answer to {what} after {cfg.retries} retries "
                                               f"({cfg.ack_timeout_s:g} s each)", outcome_unknown=n - 1 in sent)
                if last_sent is None:
                    self.send(count)
                else:
                    self.send(item_to_msg(items[last_sent], last_sent, self.ts, self.tc,
                                          mission_type=cfg.mission_type))
                    self.stats.resent_items += 1
                continue
            if msg.get_type() == "MISSION_ACK":
                code = int(msg.type)
                if code in NOT_FINAL_ACKS:
                    self.stats.nonfinal_acks += 1
                    self.stats.log.append(f"non-final MISSION_ACK {result_name(code)} after item {last_sent}")
                    continue
                if code == 0 and n > 0 and not sent:
                    self.stats.ignored += 1  # a stale or duplicated ACK of an earlier transfer
                    continue
                if code != 0:
                    said = tuple(self.stats.statustext[-3:])
                    hint = f" (vehicle said: {' / '.join(said)})" if said else ""
                    # ArduPilot answers an item that arrives after the transfer ended with MAV_MISSION_ERROR:
                    # after the last item that is no verdict on the upload (its ACCEPTED may have been lost)
                    unknown = code == MAV_MISSION_ERROR and n - 1 in sent
                    raise MissionTransferError(f"upload rejected by the vehicle: {result_name(code)} ({code}){hint}",
                                               code, said, outcome_unknown=unknown, refused=True)
                missing = sorted(set(range(n)) - sent)
                if missing:
                    raise MissionTransferError(f"vehicle acknowledged the upload before requesting items "
                                               f"{missing[:5]}{'...' if len(missing) > 5 else ''}: not accepted")
                self.stats.seconds = self.clock() - t0
                return self.stats
            seq = int(msg.seq)
            if seq >= n or seq < 0:
                raise MissionTransferError(f"upload failed: vehicle requested item {seq}, the mission has {n} items")
            if seq in sent:
                self.stats.resent_items += 1
            tries = 0
            self.send(item_to_msg(items[seq], seq, self.ts, self.tc, mission_type=cfg.mission_type))
            sent.add(seq)
            last_sent = seq if last_sent is None else max(last_sent, seq)  # a late repeated request goes back
            if self.progress:
                self.progress(len(sent), n)

    # ------------------------------------------------------------------ download
    def download(self) -> list[MissionItem]:
        t0 = self.clock()
        cfg = self.cfg
        while True:  # a transfer the vehicle gave up starts over from the list: its server may insist on seq 0 first
            n = self._request_count()
            items: list[MissionItem] = []
            try:
                for seq in range(n):
                    items.append(self._download_item(seq))
                    if self.progress:
                        self.progress(seq + 1, n)
                break
            except _Stalled as e:
                self.stats.restarts += 1
                self.stats.log.append(f"no item {e.seq} after {DOWNLOAD_RESTART_AFTER} requests: download started "
                                      "again")
        self.send(mavlink2.MAVLink_mission_ack_message(self.ts, self.tc, 0, cfg.mission_type))
        self.stats.seconds = self.clock() - t0
        return items

    def _request_count(self) -> int:
        """MISSION_REQUEST_LIST until the vehicle answers with MISSION_COUNT; the count."""
        cfg = self.cfg
        req_list = mavlink2.MAVLink_mission_request_list_message(self.ts, self.tc, cfg.mission_type)
        self.send(req_list)
        tries = 0
        last_ack: int | None = None
        while True:
            msg = self._wait(("MISSION_COUNT", "MISSION_ACK"), cfg.ack_timeout_s)
            if msg is not None and msg.get_type() == "MISSION_ACK" and int(msg.type) != 0:
                # a refusal, or a late answer to the upload before it (lossy links reorder and repeat):
                # ask once more at once; the same answer twice in a row is the vehicle's verdict
                code = int(msg.type)
                if last_ack == code:
                    raise MissionTransferError(f"download refused: {result_name(code)} ({code})", code)
                last_ack = code
                self.stats.log.append(f"MISSION_ACK {result_name(code)} while waiting for MISSION_COUNT")
                self.send(req_list)
                continue
            if msg is not None and msg.get_type() == "MISSION_COUNT":
                return int(msg.count)
            tries += 1
            self.stats.retries += 1
            if tries > cfg.retries:
                said = f" (the vehicle answered {result_name(last_ack)})" if last_ack is not None else ""
                raise MissionTransferError(f"download failed: no MISSION_COUNT after {cfg.retries} retries{said}",
                                           last_ack)
            self.send(req_list)

    def _download_item(self, seq: int) -> MissionItem:
        """Item ``seq``. After DOWNLOAD_RESTART_AFTER timeouts in a row, while the download has started again
        fewer than DOWNLOAD_RESTARTS times, raises _Stalled (the download starts over from MISSION_REQUEST_LIST:
        a vehicle that gave it up answers no item request); then on to the step's retries."""
        cfg = self.cfg
        req = mavlink2.MAVLink_mission_request_int_message(self.ts, self.tc, seq, cfg.mission_type)
        self.send(req)
        tries = 0
        item_ack: int | None = None
        while True:
            msg = self._wait(("MISSION_ITEM_INT", "MISSION_ACK", "MISSION_COUNT"), cfg.item_timeout_s)
            if msg is not None and msg.get_type() == "MISSION_ACK" and int(msg.type) != 0:
                code = int(msg.type)
                if item_ack == code:  # the same refusal twice in a row: not a stale message
                    raise MissionTransferError(f"download aborted by the vehicle at item {seq}: "
                                               f"{result_name(code)} ({code})", code)
                item_ack = code
                self.send(req)
                continue
            if msg is not None and msg.get_type() == "MISSION_ITEM_INT":
                if int(msg.seq) == seq:
                    return msg_to_item(msg)
                self.stats.ignored += 1
                self.stats.log.append(f"item {int(msg.seq)} received while waiting for {seq}")
                continue
            if msg is not None:
                continue  # a repeated MISSION_COUNT: keep waiting for the item
            tries += 1
            self.stats.retries += 1
            if tries > cfg.retries:
                again = f"; {self.stats.restarts} restarts from MISSION_REQUEST_LIST" if self.stats.restarts else ""
                raise MissionTransferError(f"download failed: no item {seq} after {cfg.retries} retries "
                                           f"({cfg.item_timeout_s:g} s each{again})")
            if tries == DOWNLOAD_RESTART_AFTER and self.stats.restarts < DOWNLOAD_RESTARTS:
                raise _Stalled(seq)
            self.send(req)

    def clear_all(self) -> None:
        msg = mavlink2.MAVLink_mission_clear_all_message(self.ts, self.tc, self.cfg.mission_type)
        for _ in range(self.cfg.retries + 1):
            self.send(msg)
            ack = self._wait(("MISSION_ACK",), self.cfg.ack_timeout_s)
            if ack is not None:
                if int(ack.type) != 0:
                    raise MissionTransferError(f"clear refused: {result_name(ack.type)}", int(ack.type))
                return
        raise MissionTransferError("no answer to MISSION_CLEAR_ALL")
